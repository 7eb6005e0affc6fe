"""MJCF both ways: a MuJoCo model -> ModelSpec (``load_mjcf``), and ModelSpec -> MJCF (``spec_to_mjcf``) to
cross-check the kernels against MuJoCo on the same model.

**Loading** (``load_mjcf``): the ``mujoco`` package parses and compiles the file (the reference parser); the
loader turns its compiled body tree into a :class:`ModelSpec`:

* one free-jointed body under the world is the root (body 0); bodies fixed to the world (no joint) are static
  obstacles (``MjcfModel.world_geoms``), geoms of the world body itself (the floor) are ignored;
* a body with k hinge/slide joints becomes k spec bodies, the first k-1 massless, each joint rotating about its
  anchor in the frame the earlier joints left (MuJoCo's order). A spec body's frame is the MuJoCo body's frame
  moved to its last joint's anchor, so ``MjcfModel.body_origin`` records where each MuJoCo body's own origin
  (``xpos``) is in its spec body;
* bodies without joints (the hands, the feet) are welded into their parent: mass, inertia and geoms merged;
* joint ranges, damping, armature, stiffness (towards qpos0 = 0) per DoF; motor gears and control ranges give
  ``joint_max_torque`` = gear × control limit, and ``MjcfModel.gear``;
* ``connect`` equalities between a body and the world (sites, or body + anchor) become grips:
  ``MjcfModel.grip_body``/``grip_point`` (spec body, point in its frame) held at ``grip_anchor`` (world).

Not supported (an error names the element): ball joints, a free joint below the root, several roots, tendons
that act (stiffness, limits or actuators), actuators other than joint motors, equalities other than
body-to-world connects. Geoms keep their type; ``geom_half`` is the geom's box (capsule: radius, radius,
half length + radius along its axis), which the kernels' sphere proxies and the renderer use.

**Export** (``spec_to_mjcf``): one MuJoCo body per spec body, nested as in the spec tree (children in spec order),
each at its joint frame (``pos``/``quat`` = ``joint_pos``/``joint_rot``) with one hinge/slide joint at the body
origin and an explicit ``<inertial>`` (``compiler inertiafromgeom="false"``). Geoms are exported as boxes of
``geom_half`` (the simulator's collision/water shapes), mass-less. A body named ``world`` is renamed ``world_``
(MuJoCo's world body owns that name).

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
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .spec import GEOM_BOX, GEOM_CAPSULE, GEOM_CYLINDER, GEOM_SPHERE, PRISMATIC, REVOLUTE, ROOT_FREE, ModelSpec, \
    mat_to_quat


class MjcfError(ValueError):
    """A model file MuJoCo cannot compile, or one with an element the loader does not support."""


@dataclass
class MjcfModel:
    """A loaded MJCF: the articulated body as a ModelSpec plus what the spec does not describe."""

    spec: ModelSpec
    gear: np.ndarray            #: (nj,) motor gear per DoF (0: no motor) [N·m per unit control]
    ctrl_limit: np.ndarray      #: (nj,) control limit per DoF (|ctrl| <= this)
    body_names: list[str]       #: MuJoCo names of the articulated bodies (welded ones included), MuJoCo order
    body_origin: np.ndarray     #: (len(body_names), 4): spec body, then the body's origin in that body's frame [m]
    grip_body: np.ndarray       #: (G,) spec body of each grip
    grip_point: np.ndarray      #: (G, 3) grip point in that body's frame [m]
    grip_anchor: np.ndarray     #: (G, 3) world point the grip is held at [m]
    grip_names: list[str]       #: (G,) the connect equalities' names
    world_geoms: list[dict]     #: static obstacles: name, type ('capsule', 'sphere', 'box', ...), pos, rot, size
    timestep: float             #: the file's <option timestep> [s]
    source: str                 #: file path (or '<string>')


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


def _quat_mat(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _geom_box(gtype: int, size: np.ndarray) -> tuple[int, np.ndarray, float]:
    """Spec geom type, box half extents (along the geom's own axes; a capsule's axis is z) and exact volume."""
    import mujoco

    g = mujoco.mjtGeom
    gtype = int(gtype)
    if gtype == g.mjGEOM_SPHERE:
        r = size[0]
        return GEOM_SPHERE, np.full(3, r), 4 / 3 * np.pi * r ** 3
    if gtype == g.mjGEOM_CAPSULE:
        r, h = size[0], size[1]
        return GEOM_CAPSULE, np.array([r, r, h + r]), np.pi * r * r * (2 * h + 4 / 3 * r)
    if gtype == g.mjGEOM_CYLINDER:
        r, h = size[0], size[1]
        return GEOM_CYLINDER, np.array([r, r, h]), np.pi * r * r * 2 * h
    if gtype == g.mjGEOM_BOX:
        return GEOM_BOX, np.array(size[:3]), 8 * float(np.prod(size[:3]))
    raise ValueError(f"geom type {int(gtype)}")


def _compile(source: str | Path):
    import mujoco

    text = str(source)
    try:
        if isinstance(source, Path) or (not text.lstrip().startswith("<") and text.endswith(".xml")):
            path = Path(source)
            if not path.is_file():
                raise MjcfError(f"MJCF file {path} does not exist")
            return mujoco.MjModel.from_xml_path(str(path)), str(path)
        return mujoco.MjModel.from_xml_string(text), "<string>"
    except ValueError as exc:      # mujoco's parse and compile errors name the element and line
        if isinstance(exc, MjcfError):
            raise
        raise MjcfError(f"MJCF {source if isinstance(source, Path) else 'model'}: {exc}") from None


def load_mjcf(source: str | Path) -> MjcfModel:
    """Load an MJCF file (a path, or the XML text itself) into a :class:`MjcfModel` (see the module doc).

    Raises :class:`MjcfError` naming the file and element for what MuJoCo cannot compile or the loader cannot
    represent."""
    import mujoco

    m, where = _compile(source)
    obj = mujoco.mjtObj

    def name(kind, i):
        return mujoco.mj_id2name(m, kind, i) or f"#{i}"

    def fail(msg):
        raise MjcfError(f"MJCF {where}: {msg}")

    HINGE, SLIDE, BALL, FREE = (int(x) for x in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE,
                                                 mujoco.mjtJoint.mjJNT_BALL, mujoco.mjtJoint.mjJNT_FREE))
    free_roots = [b for b in range(1, m.nbody) if m.body_parentid[b] == 0 and m.body_jntnum[b] > 0]
    if len(free_roots) != 1:
        fail(f"needs exactly one jointed body under the world, found {[name(obj.mjOBJ_BODY, b) for b in free_roots]}")
    root = free_roots[0]
    if m.body_jntnum[root] != 1 or m.jnt_type[m.body_jntadr[root]] != FREE:
        fail(f"body '{name(obj.mjOBJ_BODY, root)}': the root needs exactly one free joint")
    for j in range(m.njnt):
        if m.jnt_type[j] == BALL:
            fail(f"joint '{name(obj.mjOBJ_JOINT, j)}': ball joints are not supported")
        if m.jnt_type[j] == FREE and m.jnt_bodyid[j] != root:
            fail(f"joint '{name(obj.mjOBJ_JOINT, j)}': a free joint below the root is not supported")
    for t in range(m.ntendon):
        if m.tendon_stiffness[t] != 0 or m.tendon_limited[t] or np.any(
                (m.actuator_trntype == int(mujoco.mjtTrn.mjTRN_TENDON)) & (m.actuator_trnid[:, 0] == t)):
            fail(f"tendon '{name(obj.mjOBJ_TENDON, t)}': tendons that act are not supported")

    # MuJoCo bodies of the articulation, in MuJoCo order (parents first); welded ones fold into their parent
    articulated = [root] + [b for b in range(root + 1, m.nbody) if _is_descendant(m, b, root)]
    spec_of, offset = {}, {}    # MuJoCo body -> spec body holding it, and its frame in that spec body's frame
    parent, jtype, jpos, jrot, jaxis, lower, upper = [-1], [ROOT_FREE], [np.zeros(3)], [np.eye(3)], [np.zeros(3)], \
        [-np.inf], [np.inf]
    damping, armature, stiffness, friction, names, jnames = [0.0], [0.0], [0.0], [0.0], [], [""]
    dof_joint = []     # MuJoCo joint of each spec DoF
    names.append(name(obj.mjOBJ_BODY, root))
    spec_of[root], offset[root] = 0, (np.zeros(3), np.eye(3))
    for b in articulated[1:]:
        p = m.body_parentid[b]
        if p not in spec_of:
            fail(f"body '{name(obj.mjOBJ_BODY, b)}': its parent is not part of the articulation")
        sp, (po, pr) = spec_of[p], offset[p]
        pos_b, rot_b = po + pr @ m.body_pos[b], pr @ _quat_mat(m.body_quat[b])   # b's frame in spec body sp
        if m.body_jntnum[b] == 0:
            spec_of[b], offset[b] = sp, (pos_b, rot_b)
            continue
        prev_anchor = None
        for k in range(m.body_jntnum[b]):
            j = m.body_jntadr[b] + k
            if m.jnt_type[j] not in (HINGE, SLIDE):
                fail(f"joint '{name(obj.mjOBJ_JOINT, j)}': only hinge and slide joints are supported below the root")
            anchor = m.jnt_pos[j].astype(np.float64)
            if prev_anchor is None:
                parent.append(sp)
                jpos.append(pos_b + rot_b @ anchor)
                jrot.append(rot_b)
            else:
                parent.append(len(parent) - 1)
                jpos.append(anchor - prev_anchor)
                jrot.append(np.eye(3))
            prev_anchor = anchor
            jtype.append(REVOLUTE if m.jnt_type[j] == HINGE else PRISMATIC)
            jaxis.append(m.jnt_axis[j] / np.linalg.norm(m.jnt_axis[j]))
            limited = bool(m.jnt_limited[j])
            lower.append(m.jnt_range[j, 0] if limited else -np.inf)
            upper.append(m.jnt_range[j, 1] if limited else np.inf)
            d = m.jnt_dofadr[j]
            damping.append(float(m.dof_damping[d]))
            armature.append(float(m.dof_armature[d]))
            friction.append(float(m.dof_frictionloss[d]))
            stiffness.append(float(m.jnt_stiffness[j]))
            if stiffness[-1] and abs(m.qpos_spring[m.jnt_qposadr[j]] - m.qpos0[m.jnt_qposadr[j]]) > 1e-12:
                fail(f"joint '{name(obj.mjOBJ_JOINT, j)}': springref other than the reference pose is not supported")
            jnames.append(name(obj.mjOBJ_JOINT, j))
            names.append(name(obj.mjOBJ_BODY, b) if k == m.body_jntnum[b] - 1 else
                         f"{name(obj.mjOBJ_BODY, b)}:{jnames[-1]}")
            dof_joint.append(j)
        spec_of[b], offset[b] = len(parent) - 1, (-prev_anchor, np.eye(3))
    nb = len(parent)

    # masses and inertias (welded bodies merged), geoms
    mass, com_sum, inertia_sum = np.zeros(nb), np.zeros((nb, 3)), np.zeros((nb, 3, 3))
    parts: list[list[tuple[float, np.ndarray, np.ndarray]]] = [[] for _ in range(nb)]
    for b in articulated:
        o, R = offset[b]
        c = o + R @ m.body_ipos[b]
        Ri = R @ _quat_mat(m.body_iquat[b])
        parts[spec_of[b]].append((float(m.body_mass[b]), c, Ri @ np.diag(m.body_inertia[b]) @ Ri.T))
    for i in range(nb):
        total = sum(p[0] for p in parts[i])
        mass[i] = total
        if total > 0:
            com_sum[i] = sum(p[0] * p[1] for p in parts[i]) / total
            for mi, ci, Ii in parts[i]:
                d = ci - com_sum[i]
                inertia_sum[i] += Ii + mi * (d @ d * np.eye(3) - np.outer(d, d))
    geom_body, geom_type, geom_pos, geom_rot, geom_half, geom_vol, geom_names = [], [], [], [], [], [], []
    world_geoms = []
    for g in range(m.ngeom):
        b = m.geom_bodyid[g]
        if b == 0:
            continue
        try:
            gt, half, vol = _geom_box(m.geom_type[g], m.geom_size[g])
        except ValueError:
            fail(f"geom '{name(obj.mjOBJ_GEOM, g)}': type {int(m.geom_type[g])} is not supported")
        if b in spec_of:
            o, R = offset[b]
            geom_body.append(spec_of[b])
            geom_pos.append(o + R @ m.geom_pos[g])
            geom_rot.append(R @ _quat_mat(m.geom_quat[g]))
            geom_type.append(gt), geom_half.append(half), geom_vol.append(vol)
            geom_names.append(name(obj.mjOBJ_GEOM, g))
        elif m.body_jntnum[b] == 0 and _is_static(m, b):
            pos, rot = _static_pose(m, b)
            world_geoms.append(dict(name=name(obj.mjOBJ_GEOM, g), type=gt, pos=pos + rot @ m.geom_pos[g],
                                    rot=rot @ _quat_mat(m.geom_quat[g]), size=m.geom_size[g].copy(),
                                    collides=bool(m.geom_contype[g] or m.geom_conaffinity[g])))
        else:
            fail(f"geom '{name(obj.mjOBJ_GEOM, g)}': its body is neither static nor part of the articulation")

    # motors
    nj = nb - 1
    gear, ctrl = np.zeros(nj), np.zeros(nj)
    for a in range(m.nu):
        if m.actuator_trntype[a] != int(mujoco.mjtTrn.mjTRN_JOINT) or m.actuator_dyntype[a] != 0 or \
                m.actuator_gaintype[a] != 0 or m.actuator_biastype[a] != 0:
            fail(f"actuator '{name(obj.mjOBJ_ACTUATOR, a)}': only motors on joints are supported")
        j = m.actuator_trnid[a, 0]
        if j not in dof_joint:
            fail(f"actuator '{name(obj.mjOBJ_ACTUATOR, a)}': joint '{name(obj.mjOBJ_JOINT, j)}' is not a DoF")
        k = dof_joint.index(j)
        gear[k] = m.actuator_gear[a, 0]
        limit = np.max(np.abs(m.actuator_ctrlrange[a])) if m.actuator_ctrllimited[a] else 1.0
        ctrl[k] = limit
    max_torque = np.concatenate([[0.0], np.abs(gear) * ctrl])

    # grips: connect equalities between an articulated body and the static world
    grip_body, grip_point, grip_anchor, grip_names = [], [], [], []
    for e in range(m.neq):
        ename = name(obj.mjOBJ_EQUALITY, e)
        if m.eq_type[e] != int(mujoco.mjtEq.mjEQ_CONNECT):
            fail(f"equality '{ename}': only connect equalities are supported")
        if m.eq_objtype[e] == int(obj.mjOBJ_SITE):
            s1, s2 = m.eq_obj1id[e], m.eq_obj2id[e]
            b1, b2 = m.site_bodyid[s1], m.site_bodyid[s2]
            p1, p2 = m.site_pos[s1], m.site_pos[s2]
        else:
            b1, b2 = m.eq_obj1id[e], m.eq_obj2id[e]
            p1 = m.eq_data[e, 0:3]
            p2 = m.eq_data[e, 3:6]
        if b1 in spec_of and (b2 == 0 or (b2 not in spec_of and _is_static(m, b2))):
            body, point, wbody, wpoint = b1, p1, b2, p2
        elif b2 in spec_of and (b1 == 0 or (b1 not in spec_of and _is_static(m, b1))):
            body, point, wbody, wpoint = b2, p2, b1, p1
        else:
            fail(f"equality '{ename}': only connects between the articulation and the static world are supported")
        o, R = offset[body]
        pos, rot = _static_pose(m, wbody)
        grip_body.append(spec_of[body])
        grip_point.append(o + R @ point)
        grip_anchor.append(pos + rot @ wpoint)
        grip_names.append(ename)

    body_origin = np.array([[spec_of[b], *offset[b][0]] for b in articulated])
    root_pos = m.body_pos[root].astype(np.float64)
    spec = ModelSpec(
        name=Path(where).stem if where != "<string>" else "mjcf", body_names=names,
        joint_names=jnames, parent=np.array(parent), joint_type=np.array(jtype), joint_pos=np.array(jpos),
        joint_rot=np.array(jrot), joint_axis=np.array(jaxis), joint_lower=np.array(lower),
        joint_upper=np.array(upper), joint_damping=np.array(damping), joint_friction=np.array(friction),
        joint_max_torque=max_torque, body_mass=mass, body_com=com_sum, body_inertia=inertia_sum,
        geom_body=np.array(geom_body, dtype=np.int64), geom_type=np.array(geom_type, dtype=np.int64),
        geom_pos=np.array(geom_pos).reshape(-1, 3), geom_rot=np.array(geom_rot).reshape(-1, 3, 3),
        geom_half=np.array(geom_half).reshape(-1, 3), geom_volume=np.array(geom_vol), geom_names=geom_names,
        root_pos=root_pos, root_rot=_quat_mat(m.body_quat[root]), joint_armature=np.array(armature),
        joint_stiffness=np.array(stiffness))
    try:
        spec.validate()
    except ValueError as exc:
        fail(str(exc))
    return MjcfModel(spec=spec, gear=gear, ctrl_limit=ctrl, body_names=[name(obj.mjOBJ_BODY, b) for b in articulated],
                     body_origin=body_origin, grip_body=np.array(grip_body, dtype=np.int64),
                     grip_point=np.array(grip_point).reshape(-1, 3), grip_anchor=np.array(grip_anchor).reshape(-1, 3),
                     grip_names=grip_names, world_geoms=world_geoms, timestep=float(m.opt.timestep), source=where)


def _is_descendant(m, b: int, ancestor: int) -> bool:
    while b > 0:
        if b == ancestor:
            return True
        b = m.body_parentid[b]
    return False


def _is_static(m, b: int) -> bool:
    """True if body b and all its ancestors are welded to the world."""
    while b > 0:
        if m.body_jntnum[b]:
            return False
        b = m.body_parentid[b]
    return True


def _static_pose(m, b: int) -> tuple[np.ndarray, np.ndarray]:
    """World position and rotation of a static body (from the body tree, no simulation)."""
    pos, rot = np.zeros(3), np.eye(3)
    chain = []
    while b > 0:
        chain.append(b)
        b = m.body_parentid[b]
    for c in reversed(chain):
        pos = pos + rot @ m.body_pos[c]
        rot = rot @ _quat_mat(m.body_quat[c])
    return pos, rot
