"""taichi_swim: differentiable humanoid swimming in Taichi."""
from .runtime import init

__version__ = "0.1.0"

