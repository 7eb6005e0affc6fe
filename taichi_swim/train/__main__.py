"""``python -m taichi_swim.train``: see ``taichi_swim.train.run`` (``--help`` lists every setting)."""
import sys

from .run import main

if __name__ == "__main__":
    sys.exit(main())
