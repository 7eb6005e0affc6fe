"""Plain-numpy description of an articulated model: the contract between the URDF loader and the kernels.

Bodies are in topological order (``parent[i] < i``); body 0 is the root. Every non-root body carries exactly one
degree of freedom (a revolute or prismatic joint to its parent). A multi-axis joint (a URDF chain through massless
intermediate links) is a compound joint: its first axes are bodies with zero mass, the last one carries the link's
mass. Fixed joints are folded into the parent (their geometry and inertia are merged into it).

Units: metres, kilograms, seconds, radians. Frames: z up.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ROOT_FREE = 0      #: floating base: 7 position coordinates (xyz, quaternion wxyz), 6 velocities
ROOT_FIXED = 1     #: base welded to the world at ``root_pos``/``root_rot``
REVOLUTE = 2       #: rotation about ``joint_axis`` (continuous joints are revolute without limits)
PRISMATIC = 3      #: translation along ``joint_axis``

GEOM_BOX, GEOM_SPHERE, GEOM_CYLINDER, GEOM_CAPSULE, GEOM_MESH = range(5)
GEOM_NAMES = {"box": GEOM_BOX, "sphere": GEOM_SPHERE, "cylinder": GEOM_CYLINDER, "capsule": GEOM_CAPSULE,
              "mesh": GEOM_MESH}


@dataclass
class ModelSpec:
    """Arrays describing one articulated model (no env dimension). nb bodies, ng collision geoms."""

    name: str
    body_names: list[str]                 #: (nb,) the URDF link carrying the body's mass (or an intermediate name)
    joint_names: list[str]                #: (nb,) joint into each body; "" for the root
    parent: np.ndarray                    #: (nb,) int, -1 for the root
    joint_type: np.ndarray                #: (nb,) int, ROOT_FREE / ROOT_FIXED for body 0, REVOLUTE / PRISMATIC otherwise
    joint_pos: np.ndarray                 #: (nb, 3) joint frame origin in the parent body frame
    joint_rot: np.ndarray                 #: (nb, 3, 3) joint frame orientation in the parent body frame (columns = axes)
    joint_axis: np.ndarray                #: (nb, 3) unit axis in the joint frame (= body frame of the child)
    joint_lower: np.ndarray               #: (nb,) rad or m; -inf when unlimited
    joint_upper: np.ndarray               #: (nb,) rad or m; +inf when unlimited
    joint_damping: np.ndarray             #: (nb,) N·m·s/rad
    joint_friction: np.ndarray            #: (nb,) N·m (Coulomb, smoothed in the kernels)
    joint_max_torque: np.ndarray          #: (nb,) N·m (effort limit)
    body_mass: np.ndarray                 #: (nb,) kg
    body_com: np.ndarray                  #: (nb, 3) centre of mass in the body frame
    body_inertia: np.ndarray              #: (nb, 3, 3) rotational inertia about the COM, body frame axes
    geom_body: np.ndarray                 #: (ng,) int body each collision geom belongs to
    geom_type: np.ndarray                 #: (ng,) int GEOM_*
    geom_pos: np.ndarray                  #: (ng, 3) geom centre in its body frame
    geom_rot: np.ndarray                  #: (ng, 3, 3) geom orientation in its body frame
    geom_half: np.ndarray                 #: (ng, 3) half extents of the geom's box (or bounding box for non-boxes)
    geom_volume: np.ndarray               #: (ng,) m^3 exact volume of the geom
    geom_names: list[str] = field(default_factory=list)  #: (ng,) URDF link each geom came from
    root_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))   #: initial/fixed root position
    root_rot: np.ndarray = field(default_factory=lambda: np.eye(3))     #: initial/fixed root orientation
    joint_armature: np.ndarray | None = None   #: (nb,) kg·m² added to each joint's inertia (rotor); None: zeros
    joint_stiffness: np.ndarray | None = None  #: (nb,) N·m/rad spring towards angle 0; None: zeros

    def __post_init__(self):
        nb = len(self.parent)
        self.joint_armature = np.zeros(nb) if self.joint_armature is None else np.asarray(self.joint_armature, float)
        self.joint_stiffness = (np.zeros(nb) if self.joint_stiffness is None
                                else np.asarray(self.joint_stiffness, float))

    @property
    def num_bodies(self) -> int:
        return len(self.parent)

    @property
    def num_dofs(self) -> int:
        """Actuated joint DoFs (excludes the floating base's 6)."""
        return self.num_bodies - 1

    @property
    def floating(self) -> bool:
        return int(self.joint_type[0]) == ROOT_FREE

    @property
    def dof_names(self) -> list[str]:
        return self.joint_names[1:]

    def depth(self) -> np.ndarray:
        """(nb,) number of joints between each body and the root (root = 0)."""
        d = np.zeros(self.num_bodies, dtype=np.int64)
        for i in range(1, self.num_bodies):
            d[i] = d[self.parent[i]] + 1
        return d

    def total_mass(self) -> float:
        return float(self.body_mass.sum())

    def validate(self) -> None:
        """Raise ValueError naming the first inconsistent array."""
        nb, ng = self.num_bodies, len(self.geom_body)
        shapes = {"parent": (nb,), "joint_type": (nb,), "joint_pos": (nb, 3), "joint_rot": (nb, 3, 3),
                  "joint_axis": (nb, 3), "joint_lower": (nb,), "joint_upper": (nb,), "joint_damping": (nb,),
                  "joint_friction": (nb,), "joint_max_torque": (nb,), "joint_armature": (nb,), "joint_stiffness": (nb,), "body_mass": (nb,), "body_com": (nb, 3),
                  "body_inertia": (nb, 3, 3), "geom_type": (ng,), "geom_pos": (ng, 3), "geom_rot": (ng, 3, 3),
                  "geom_half": (ng, 3), "geom_volume": (ng,)}
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name))
            if value.shape != shape:
                raise ValueError(f"ModelSpec.{name} has shape {value.shape}, expected {shape}")
        if self.parent[0] != -1 or any(self.parent[i] >= i or self.parent[i] < 0 for i in range(1, nb)):
            raise ValueError("ModelSpec.parent must list bodies in topological order with parent[0] == -1")
        if self.joint_type[0] not in (ROOT_FREE, ROOT_FIXED):
            raise ValueError("body 0 must be the root (ROOT_FREE or ROOT_FIXED)")
        if any(t not in (REVOLUTE, PRISMATIC) for t in self.joint_type[1:]):
            raise ValueError("non-root bodies must have REVOLUTE or PRISMATIC joints")
        for name in ("joint_armature", "joint_stiffness", "joint_damping"):
            value = getattr(self, name)
            if np.any(value < 0) or not np.all(np.isfinite(value)):
                raise ValueError(f"ModelSpec.{name} must be finite and non-negative")
        if np.any(self.body_mass < 0) or not np.all(np.isfinite(self.body_mass)):
            raise ValueError("ModelSpec.body_mass must be finite and non-negative")
        if np.any(np.abs(np.linalg.norm(self.joint_axis[1:], axis=1) - 1) > 1e-6):
            raise ValueError("ModelSpec.joint_axis must be unit vectors")
        if np.any(self.geom_body < 0) or np.any(self.geom_body >= nb):
            raise ValueError("ModelSpec.geom_body refers to a body that does not exist")


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (w, x, y, z) of a (3, 3) rotation matrix."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.zeros(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q)
