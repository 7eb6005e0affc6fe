"""ModelSpec -> MuJoCo MJCF, to cross-check the kernels against MuJoCo on the same model.

The export is one MuJoCo body per spec body, nested as in the spec tree (children in spec order), each at its
joint frame (``pos``/``quat`` = ``joint_pos``/``joint_rot``) with one hinge/slide joint at the body origin and an
explicit ``<inertial>`` (``compiler inertiafromgeom="false"``). Geoms are exported as boxes of ``geom_half``
(the simulator's collision/water shapes), mass-less. A body named ``world`` is renamed ``world_`` (MuJoCo's world
body owns that name).

Approximation: MuJoCo refuses moving bodies with zero mass or inertia ("mass and inertia of moving bodies must be
larger than mjMINVAL"), so every massless spec body (the intermediate links of multi-axis joints) gets
``massless_mass`` (default 1e-9 kg) at its origin with isotropic inertia ``massless_mass * 1e-4`` kg m^2. This
changes the total mass by that much per body and joint accelerations by ~1e-9 relative for the humanoid.

Not exported: ``joint_friction`` (MuJoCo's frictionloss is a constraint, the kernels smooth Coulomb friction)
and effort limits. The integrator is Euler with ``eulerdamp`` disabled, so that ``mj_step`` is plain semi-implicit
Euler with explicit joint damping (qacc is unaffected by this flag).

MuJoCo state layout (see :func:`mujoco_qpos_qvel_maps`): with a floating root, ``qpos[0:7]`` = root position (world, m)
and orientation quaternion (w, x, y, z); ``qvel[0:3]`` = root linear velocity in the WORLD frame and
``qvel[3:6]`` = angular velocity in the root BODY (local) frame; joint coordinates follow in MuJoCo body order.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import NamedTuple

import numpy as np

from .spec import PRISMATIC, ModelSpec, mat_to_quat


class MujocoMaps(NamedTuple):
    """Index maps from a spec to the MuJoCo model built by :func:`spec_to_mujoco_model`."""

    body: np.ndarray   #: (nb,) MuJoCo body id of spec body i (world is MuJoCo body 0)
    qpos: np.ndarray   #: (num_dofs,) qpos address of spec DoF i (the joint of spec body i + 1)
    qvel: np.ndarray   #: (num_dofs,) qvel (dof) address of spec DoF i


def _num(values) -> str:
    return " ".join(f"{float(v):.17g}" for v in np.atleast_1d(values))


def _children(spec: ModelSpec) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in range(spec.num_bodies)]
    for i in range(1, spec.num_bodies):
        kids[int(spec.parent[i])].append(i)
    return kids


def _preorder(spec: ModelSpec) -> list[int]:
    """Spec body indices in MuJoCo's body order (depth-first pre-order of the nested XML)."""
    kids, order, stack = _children(spec), [], [0]
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(kids[i]))
    return order


def mujoco_qpos_qvel_maps(spec: ModelSpec) -> MujocoMaps:
    """Body, qpos and qvel index maps from spec indices to the exported MuJoCo model (see the module doc)."""
    order = _preorder(spec)
    body = np.zeros(spec.num_bodies, dtype=np.int64)
    body[order] = np.arange(1, spec.num_bodies + 1)
    rank = np.empty(spec.num_dofs, dtype=np.int64)  # position of each DoF among MuJoCo's hinge/slide joints
    rank[np.array(order[1:]) - 1] = np.arange(spec.num_dofs)
    return MujocoMaps(body=body, qpos=rank + (7 if spec.floating else 0), qvel=rank + (6 if spec.floating else 0))


def spec_to_mjcf(spec: ModelSpec, timestep: float = 1 / 480, gravity=(0.0, 0.0, -9.81), damping: bool = True,
                 limits: bool = False, contact: bool = False, massless_mass: float = 1e-9) -> str:
    """MJCF XML text of ``spec`` (see the module doc). timestep s; gravity (3,) m/s^2; damping: export
    ``joint_damping``; limits: export finite joint ranges; contact: let the geoms collide (no floor is added);
    massless_mass kg: stand-in mass of massless bodies."""
    root = ET.Element("mujoco", model=spec.name)
    ET.SubElement(root, "compiler", angle="radian", inertiafromgeom="false", autolimits="false")
    option = ET.SubElement(root, "option", timestep=_num(timestep), gravity=_num(gravity), integrator="Euler")
    ET.SubElement(option, "flag", eulerdamp="disable")
    world = ET.SubElement(root, "worldbody")
    kids = _children(spec)
    geoms_of: list[list[int]] = [[] for _ in range(spec.num_bodies)]
    for g, b in enumerate(spec.geom_body):
        geoms_of[int(b)].append(g)
    collide = "1" if contact else "0"

    def add_body(parent_elem: ET.Element, i: int) -> None:
        pos, rot = (spec.root_pos, spec.root_rot) if i == 0 else (spec.joint_pos[i], spec.joint_rot[i])
        name = spec.body_names[i] if spec.body_names[i] != "world" else "world_"  # MuJoCo's own world body
        body = ET.SubElement(parent_elem, "body", name=name, pos=_num(pos), quat=_num(mat_to_quat(rot)))
        if i == 0:
            if spec.floating:
                ET.SubElement(body, "freejoint", name="root")
        else:
            attrs = {"name": spec.joint_names[i], "type": "slide" if spec.joint_type[i] == PRISMATIC else "hinge",
                     "axis": _num(spec.joint_axis[i]), "armature": "0",
                     "damping": _num(spec.joint_damping[i] if damping else 0.0), "limited": "false"}
            lo, hi = spec.joint_lower[i], spec.joint_upper[i]
            if limits and np.isfinite(lo) and np.isfinite(hi):
                attrs.update(limited="true", range=_num([lo, hi]))
            ET.SubElement(body, "joint", **attrs)
        mass, inertia, com = spec.body_mass[i], spec.body_inertia[i], spec.body_com[i]
        if mass <= 0:
            mass, inertia, com = massless_mass, np.eye(3) * massless_mass * 1e-4, np.zeros(3)
        I = inertia
        ET.SubElement(body, "inertial", pos=_num(com), mass=_num(mass),
                      fullinertia=_num([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]))
        for g in geoms_of[i]:
            ET.SubElement(body, "geom", name=f"{spec.geom_names[g] if spec.geom_names else 'geom'}_{g}",
                          type="box", size=_num(spec.geom_half[g]), pos=_num(spec.geom_pos[g]),
                          quat=_num(mat_to_quat(spec.geom_rot[g])), contype=collide, conaffinity=collide)
        for k in kids[i]:
            add_body(body, k)

    add_body(world, 0)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def spec_to_mujoco_model(spec: ModelSpec, **kw):
    """``mujoco.MjModel`` compiled from :func:`spec_to_mjcf` (keyword arguments are passed on)."""
    import mujoco

    return mujoco.MjModel.from_xml_string(spec_to_mjcf(spec, **kw))
