"""Model descriptions: ``ModelSpec`` (plain numpy arrays), the URDF loader and the MJCF export to MuJoCo.

Nothing here imports Taichi; ``taichi_swim.kernels`` builds its simulator from a ``ModelSpec``.
"""
from .spec import ModelSpec
from .urdf import HUMANOID_URDF, URDFError, humanoid_spec, load_urdf

__all__ = ["HUMANOID_URDF", "ModelSpec", "URDFError", "humanoid_spec", "load_urdf"]
