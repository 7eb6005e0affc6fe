"""Batched reduced-coordinate articulated-body dynamics (Featherstone's ABA) in Taichi.

Layout (N environments, nb bodies, nq/nv generalised coordinates/velocities, T time slots):

* ``Model``   static description and tunable parameters (Taichi fields without env dimension).
* state     ``q`` (T, N, nq) and ``qd`` (T, N, nv) time slots of the ``Simulator`` (the user-facing batched
  ``State`` and ``Control`` objects and ``step`` are in ``kernels/state.py``). Floating base: q = [xyz, quat wxyz, joints],
  qd = [velocity of the root origin (world frame), angular velocity (body frame), joint rates]
  (MuJoCo's free-joint convention).
* ``Control`` ``tau`` (N, nj) feed-forward torques [N·m] and ``target`` (N, nj) PD targets [rad].

One simulation step goes from time slot t to t+1. Two executions share the same per-body code:

* the fast path: one kernel launch runs many steps; each env is advanced serially by one thread;
* the differentiable path: one parallel loop per stage and tree level (a loop never reads an element it wrote;
  a kernel may hold several such loops, whose adjoints Taichi runs in reverse order), so Taichi's reverse mode
  is exact. Intermediates have no time axis and are recomputed in backward.

Joint springs (PD, limits) and damping are integrated implicitly: their stiffness and damping enter the
joint-space inertia as ``dt·b + dt²·k`` (exact implicit Euler for diagonal joint-space springs).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import taichi as ti

from .. import runtime
from ..model.spec import REVOLUTE, ModelSpec


@dataclass
class SimParams:
    """Physical and numerical parameters of the articulated simulation (SI units)."""

    dt: float = 1.0 / 480.0
    """simulation time step [s]"""
    gravity: tuple = (0.0, 0.0, -9.81)
    """gravity [m/s^2]"""
    position_control: bool = True
    """True: PD to ``Control.target`` (+ feed-forward tau), smoothly saturated at max torque. False: torque control."""
    kp_per_max_torque: float = 20.0
    """PD stiffness = this × max torque [1/rad] (full torque at 1/20 rad error)"""
    kd_per_kp: float = 0.05
    """PD damping = this × stiffness [s]"""
    torque_speed_limit: float = 0.0
    """torque control: max torque scaled by 1/(1+(q̇/limit)²) [rad/s]; 0 disables"""
    limit_stiffness_per_max_torque: float = 1000.0
    """joint-limit spring = this × max torque [1/rad]"""
    limit_damping_per_max_torque: float = 10.0
    """joint-limit damper (when beyond the limit) = this × max torque [s/rad]"""
    max_joint_velocity: float = 40.0
    """joint speed beyond which a strong implicit damper acts (motor back-EMF, keeps max-torque flailing stable) [rad/s]"""
    speed_damping_per_max_torque: float = 1.0
    """that damper = this × max torque [s/rad]"""
    friction_velocity: float = 0.05
    """joint Coulomb friction smoothing velocity [rad/s]"""
    floor: bool = True
    """contact with the floor plane z = floor_height"""
    floor_height: float = 0.0
    """floor height [m]"""
    contact_stiffness: float = 2.0e4
    """floor penalty stiffness per box corner [N/m]"""
    contact_damping: float = 100.0
    """floor penalty damping per box corner [N·s/m]"""
    contact_friction: float = 1.0
    """floor Coulomb friction coefficient"""
    contact_slip_velocity: float = 0.2
    """friction regularisation velocity [m/s]"""
    contact_width: float = 1.0e-3
    """softplus width of the penetration depth [m]"""
    self_collision: bool = True
    """sphere-proxy penalty between non-adjacent links"""
    self_stiffness: float = 3.0e3
    """self-collision stiffness [N/m]"""
    self_damping: float = 30.0
    """self-collision damping along the normal [N·s/m]"""
    bar_stiffness: float = 1.0e5
    """penalty stiffness between a body's geoms and the bar (``Grips.bar_*``) [N/m]"""
    bar_damping: float = 1000.0
    """damping of that contact along its normal [N·s/m]"""
    grip_time_constant: float = 0.0
    """time constant of the grips' drift correction [s]; 0: deadbeat (a position error is corrected in one step)"""
    grip_compliance: float = 1.0e-6
    """regularisation added to the grips' 3x3 / 6x6 response matrix [m/s² per N] (keeps it invertible)"""

    def validate(self) -> None:
        if not (np.isfinite(self.dt) and 0 < self.dt <= 0.05):
            raise ValueError(f"SimParams.dt must be in (0, 0.05] s, got {self.dt}")
        for name in ("kp_per_max_torque", "kd_per_kp", "torque_speed_limit", "limit_stiffness_per_max_torque",
                     "max_joint_velocity", "speed_damping_per_max_torque",
                     "limit_damping_per_max_torque", "contact_stiffness", "contact_damping", "contact_friction",
                     "self_stiffness", "self_damping", "bar_stiffness", "bar_damping", "grip_time_constant",
                     "grip_compliance"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"SimParams.{name} must be finite and >= 0, got {getattr(self, name)}")
        for name in ("friction_velocity", "contact_slip_velocity", "contact_width"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SimParams.{name} must be > 0, got {getattr(self, name)}")
        if len(self.gravity) != 3:
            raise ValueError("SimParams.gravity must be a 3-vector")


@dataclass
class Grips:
    """Points of the body held at fixed world points (loop closures; each a ball joint, 3 constraint rows), and an
    optional bar (a fixed capsule, treated as its infinite axis) the body's geoms collide with.

    Each grip's path to the root must meet the others' only at the root (the two arms of a humanoid)."""

    body: np.ndarray                  #: (G,) spec body of each grip, G <= 2
    point: np.ndarray                 #: (G, 3) grip point in that body's frame [m]
    anchor: np.ndarray                #: (G, 3) world point it is held at [m]
    bar_from: np.ndarray | None = None   #: (3,) one end of the bar's axis (world) [m]
    bar_to: np.ndarray | None = None     #: (3,) its other end [m]
    bar_radius: float = 0.0              #: [m]

    def validate(self, spec: ModelSpec) -> None:
        G = len(self.body)
        if not 1 <= G <= 2:
            raise ValueError(f"Grips: 1 or 2 grips are supported, got {G}")
        if np.shape(self.point) != (G, 3) or np.shape(self.anchor) != (G, 3):
            raise ValueError("Grips.point and Grips.anchor must have shape (G, 3)")
        if any(not 0 < b < spec.num_bodies for b in self.body):
            raise ValueError(f"Grips.body must name non-root bodies, got {list(self.body)}")
        paths = [grip_path(spec, b) for b in self.body]
        if G == 2 and set(paths[0]) & set(paths[1]):
            raise ValueError("Grips: the two grips' paths to the root must meet only at the root")


def grip_path(spec: ModelSpec, body: int) -> list[int]:
    """Bodies from the root's child down to ``body`` (the root excluded)."""
    path = []
    while body > 0:
        path.append(int(body))
        body = int(spec.parent[body])
    return path[::-1]


def sphere_proxies(spec: ModelSpec):
    """Spheres covering each box geom: one, or two along the longest axis of an elongated box.

    Returns (body (ns,), centre in the body frame (ns, 3), radius (ns,)). Radius = middle half extent.
    """
    bodies, centres, radii = [], [], []
    for g in range(len(spec.geom_body)):
        half = spec.geom_half[g]
        axis = int(np.argmax(half))
        radius = float(np.sort(half)[1])
        span = half[axis] - radius
        offsets = [0.0] if span < 0.5 * radius else [-span, span]
        for off in offsets:
            offset = np.zeros(3)
            offset[axis] = off
            bodies.append(int(spec.geom_body[g]))
            centres.append(spec.geom_pos[g] + spec.geom_rot[g] @ offset)
            radii.append(radius)
    return np.array(bodies, dtype=np.int64), np.array(centres).reshape(-1, 3), np.array(radii)


def massive_ancestor(spec: ModelSpec, b: int) -> int:
    """Nearest strict ancestor of body b with mass (compound-joint intermediates are skipped)."""
    p = spec.parent[b]
    while p > 0 and spec.body_mass[p] == 0:
        p = spec.parent[p]
    return int(p)


def massive_depth_gap(spec: ModelSpec, a: int, b: int) -> int:
    """Number of massive links on the tree path between links a and b (0 = adjacent or the same)."""
    def chain(x):
        out = [x]
        while x > 0:
            x = massive_ancestor(spec, x)
            out.append(x)
        return out
    ca, cb = chain(a), chain(b)
    common = next(x for x in ca if x in cb)
    return max(ca.index(common) + cb.index(common) - 1, 0)


def self_collision_pairs(spec: ModelSpec, bodies, radii, world_centres):
    """Sphere pairs on links at least two massive links apart that do not touch in the reference pose."""
    pairs = []
    for i in range(len(bodies)):
        for j in range(i + 1, len(bodies)):
            if massive_depth_gap(spec, int(bodies[i]), int(bodies[j])) < 2:
                continue
            gap = np.linalg.norm(world_centres[i] - world_centres[j]) - radii[i] - radii[j]
            if gap > 0.01:
                pairs.append((i, j))
    return np.array(pairs, dtype=np.int32).reshape(-1, 2)


def massive(spec: ModelSpec) -> np.ndarray:
    """(nb,) int32: 1 for a body with mass or inertia."""
    return ((spec.body_mass != 0) | np.any(spec.body_inertia != 0, axis=(1, 2))).astype(np.int32)


def pair_groups(bodies, pairs):
    """The sphere pairs sorted by their bodies, and the groups of pairs between the same two bodies: (pairs (np, 2),
    each group's bodies (ng, 2), group g's pairs pairs[start[g]:start[g + 1]] (start: (ng + 1,)))."""
    keys = np.array([tuple(sorted((bodies[i], bodies[j]))) for i, j in pairs], dtype=np.int64).reshape(-1, 2)
    order = np.lexsort((keys[:, 1], keys[:, 0]))
    pairs, keys = pairs[order], keys[order]
    first = np.flatnonzero(np.r_[True, np.any(keys[1:] != keys[:-1], axis=1)]) if len(keys) else np.zeros(0, int)
    return pairs, keys[first], np.r_[first, len(keys)]


def bounding_spheres(nb: int, bodies, centres, radii):
    """Per body a sphere (body frame centre (nb, 3), radius (nb,)) holding all its proxy spheres; radius 0 for a body
    without any."""
    pos, radius = np.zeros((nb, 3)), np.zeros(nb)
    for b in range(nb):
        own = bodies == b
        if own.any():
            pos[b] = centres[own].mean(axis=0)
            radius[b] = np.max(np.linalg.norm(centres[own] - pos[b], axis=1) + radii[own])
    return pos, radius


@ti.data_oriented
class Model:
    """Static model on the device: tree, inertias, joints, geoms, plus tunable parameters (fields)."""

    def __init__(self, spec: ModelSpec, params: SimParams | None = None, requires_grad: bool = False,
                 grips: Grips | None = None):
        runtime.ensure_init()
        spec.validate()
        self.spec = spec
        self.params = params or SimParams()
        self.params.validate()
        if grips is not None:
            grips.validate(spec)
        self.grips = grips
        self.generation = runtime.generation()
        real = runtime.real()
        nb, ng = spec.num_bodies, len(spec.geom_body)
        self.nb, self.ng, self.nj = nb, ng, spec.num_dofs
        self.floating = spec.floating
        self.q_off = 7 if self.floating else 0
        self.v_off = 6 if self.floating else 0
        self.nq, self.nv = self.q_off + self.nj, self.v_off + self.nj
        depth = spec.depth()
        self.num_levels = int(depth.max()) + 1
        self.levels = [np.nonzero(depth == d)[0] for d in range(self.num_levels)]
        width = max(len(x) for x in self.levels)
        self.level_body = ti.field(ti.i32, shape=(self.num_levels, width))
        lb = np.zeros((self.num_levels, width), dtype=np.int32)
        for d, bodies in enumerate(self.levels):
            lb[d, :len(bodies)] = bodies
        self.level_body.from_numpy(lb)

        self.parent = ti.field(ti.i32, nb)
        self.jtype = ti.field(ti.i32, nb)
        self.jpos, self.jaxis = ti.Vector.field(3, real, nb), ti.Vector.field(3, real, nb)
        self.jrot = ti.Matrix.field(3, 3, real, nb)
        # Rodrigues with the joint frame folded in: jrot Rot(axis, angle) = jrot + sin(angle) jrot_k1
        # + (1 - cos(angle)) jrot_k2 with jrot_k1 = jrot [axis]x, jrot_k2 = jrot [axis]x^2; jaxis_parent = jrot axis
        self.jrot_k1, self.jrot_k2 = ti.Matrix.field(3, 3, real, nb), ti.Matrix.field(3, 3, real, nb)
        self.jaxis_parent = ti.Vector.field(3, real, nb)
        self.lower, self.upper = ti.field(real, nb), ti.field(real, nb)
        self.has_lower, self.has_upper = ti.field(ti.i32, nb), ti.field(ti.i32, nb)
        # requires_grad: gradients of the differentiable parameters only (max_torque, mass_scale); the per-body
        # masses, inertias and damping have none, so the adjoints skip their per-body atomic accumulations
        self.damping, self.friction = ti.field(real, nb), ti.field(real, nb)
        self.armature, self.stiffness = ti.field(real, nb), ti.field(real, nb)
        self.max_torque = ti.field(real, nb, needs_grad=requires_grad)
        self.mass = ti.field(real, nb)
        self.massive = ti.field(ti.i32, nb)     # mass or inertia non-zero (0: a compound joint's intermediate link)
        self.com = ti.Vector.field(3, real, nb)
        self.inertia = ti.Matrix.field(3, 3, real, nb)
        self.mass_scale = ti.field(real, (), needs_grad=requires_grad)
        ngf = max(ng, 1)
        self.geom_body = ti.field(ti.i32, ngf)
        self.geom_pos, self.geom_half = ti.Vector.field(3, real, ngf), ti.Vector.field(3, real, ngf)
        self.geom_rot = ti.Matrix.field(3, 3, real, ngf)
        self.geom_volume = ti.field(real, ngf)
        self.geom_reach = ti.field(real, ngf)   # centre-to-corner distance of the geom's box [m]
        self.gravity = ti.Vector.field(3, real, ())
        self.root_pos = ti.Vector.field(3, real, ())
        self.root_rot = ti.Matrix.field(3, 3, real, ())

        fnp = runtime.numpy_real()      # host arrays in the fields' precision (no narrowing on upload)
        self.parent.from_numpy(spec.parent.astype(np.int32))
        self.jtype.from_numpy(spec.joint_type.astype(np.int32))
        self.jpos.from_numpy(spec.joint_pos.astype(fnp))
        self.jrot.from_numpy(spec.joint_rot.astype(fnp))
        axis = spec.joint_axis.astype(fnp).copy()
        axis[0] = (0, 0, 1)
        self.jaxis.from_numpy(axis)
        skew = np.zeros((nb, 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
        skew -= skew.transpose(0, 2, 1)
        k1 = spec.joint_rot @ skew
        self.jrot_k1.from_numpy(k1.astype(fnp))
        self.jrot_k2.from_numpy((k1 @ skew).astype(fnp))
        self.jaxis_parent.from_numpy(np.einsum("bij,bj->bi", spec.joint_rot, axis).astype(fnp))
        self.lower.from_numpy(np.where(np.isfinite(spec.joint_lower), spec.joint_lower, 0.0).astype(fnp))
        self.upper.from_numpy(np.where(np.isfinite(spec.joint_upper), spec.joint_upper, 0.0).astype(fnp))
        self.has_lower.from_numpy(np.isfinite(spec.joint_lower).astype(np.int32))
        self.has_upper.from_numpy(np.isfinite(spec.joint_upper).astype(np.int32))
        self.damping.from_numpy(spec.joint_damping.astype(fnp))
        self.friction.from_numpy(spec.joint_friction.astype(fnp))
        self.armature.from_numpy(spec.joint_armature.astype(fnp))
        self.stiffness.from_numpy(spec.joint_stiffness.astype(fnp))
        self.max_torque.from_numpy(spec.joint_max_torque.astype(fnp))
        self.mass.from_numpy(spec.body_mass.astype(fnp))
        self.com.from_numpy(spec.body_com.astype(fnp))
        self.inertia.from_numpy(spec.body_inertia.astype(fnp))
        self.massive.from_numpy(massive(spec))
        self.mass_scale[None] = 1.0
        for f, a in ((self.geom_body, spec.geom_body.astype(np.int32)), (self.geom_pos, spec.geom_pos),
                     (self.geom_rot, spec.geom_rot), (self.geom_half, spec.geom_half),
                     (self.geom_volume, spec.geom_volume)):
            if ng:
                f.from_numpy(np.asarray(a) if a.dtype == np.int32 else np.asarray(a, dtype=fnp))
        if ng:
            self.geom_reach.from_numpy(np.linalg.norm(spec.geom_half, axis=1).astype(fnp))
        self.gravity[None] = self.params.gravity
        self.root_pos[None] = spec.root_pos.tolist()
        self.root_rot[None] = spec.root_rot.tolist()

        bodies, centres, radii = sphere_proxies(spec)
        world = reference_body_poses(spec)
        world_centres = np.array([world[0][b] + world[1][b] @ c for b, c in zip(bodies, centres)]).reshape(-1, 3)
        pairs = self_collision_pairs(spec, bodies, radii, world_centres)
        pairs, group_bodies, group_start = pair_groups(bodies, pairs)
        bound_pos, bound_radius = bounding_spheres(spec.num_bodies, bodies, centres, radii)
        self.num_spheres, self.num_pairs, self.num_groups = len(bodies), len(pairs), len(group_bodies)
        self.has_pairs = len(pairs) > 0 and self.params.self_collision
        self.sphere_body = ti.field(ti.i32, max(len(bodies), 1))
        self.sphere_pos = ti.Vector.field(3, real, max(len(bodies), 1))
        self.sphere_radius = ti.field(real, max(len(bodies), 1))
        self.pair = ti.Vector.field(2, ti.i32, max(len(pairs), 1))
        if len(bodies):
            self.sphere_body.from_numpy(bodies.astype(np.int32))
            self.sphere_pos.from_numpy(centres.astype(fnp))
            self.sphere_radius.from_numpy(radii.astype(fnp))
        # broad phase: the pairs grouped by their two bodies, each body's bounding sphere (body frame)
        self.group_body = ti.Vector.field(2, ti.i32, max(len(group_bodies), 1))
        self.group_start = ti.field(ti.i32, len(group_start))
        self.pair_group = ti.field(ti.i32, max(len(pairs), 1))
        self.bound_pos = ti.Vector.field(3, real, nb)
        self.bound_radius = ti.field(real, nb)
        self.group_start.from_numpy(group_start.astype(np.int32))
        self.bound_pos.from_numpy(bound_pos.astype(fnp))
        self.bound_radius.from_numpy(bound_radius.astype(fnp))
        if len(pairs):
            self.pair.from_numpy(pairs)
            self.group_body.from_numpy(group_bodies.astype(np.int32))
            self.pair_group.from_numpy(np.repeat(np.arange(len(group_bodies)), np.diff(group_start)).astype(np.int32))
        self._init_grips(grips)

    def _init_grips(self, grips: Grips | None) -> None:
        """Grip fields and the static paths of the grips' loop closures (see ``Simulator._grip_*``)."""
        real, fnp = runtime.real(), runtime.numpy_real()
        G = 0 if grips is None else len(grips.body)
        self.num_grips = G
        self.grip_bodies = [] if grips is None else [int(b) for b in grips.body]
        self.grip_paths = [grip_path(self.spec, b) for b in self.grip_bodies]
        # drift correction a_ref = -b v - k e: deadbeat by default (b = 1/dt, k = 1/dt²: under semi-implicit Euler
        # a linear error is gone after one step, leaving only that step's second-order drift), else critically
        # damped with the time constant tc (b = 2/tc, k = 1/tc²)
        tc, dt = self.params.grip_time_constant, self.params.dt
        self.grip_gains = (1.0 / dt, 1.0 / dt ** 2) if tc == 0 else (2.0 / tc, 1.0 / tc ** 2)
        self.grip_point = ti.Vector.field(3, real, max(G, 1))
        self.grip_anchor = ti.Vector.field(3, real, max(G, 1))
        if G:
            self.grip_point.from_numpy(np.asarray(grips.point, dtype=fnp))
            self.grip_anchor.from_numpy(np.asarray(grips.anchor, dtype=fnp))
        self.has_bar = grips is not None and grips.bar_from is not None and grips.bar_radius > 0
        # the bar touches every geom but those of the gripping bodies (the hands close around it), each geom as
        # the capsule along its z axis inscribed in its box (exact for capsules and spheres)
        self.bar_geoms = [g for g in range(self.ng) if int(self.spec.geom_body[g]) not in self.grip_bodies] \
            if self.has_bar else []
        self.num_bar_geoms = len(self.bar_geoms)
        self.bar_geom = ti.field(ti.i32, max(self.num_bar_geoms, 1))
        self.bar_from = ti.Vector.field(3, real, ())
        self.bar_to = ti.Vector.field(3, real, ())
        self.bar_radius = ti.field(real, ())
        if self.has_bar:
            self.bar_geom.from_numpy(np.array(self.bar_geoms, dtype=np.int32))
            self.bar_from[None] = np.asarray(grips.bar_from, dtype=fnp).tolist()
            self.bar_to[None] = np.asarray(grips.bar_to, dtype=fnp).tolist()
            self.bar_radius[None] = float(grips.bar_radius)

    def reload_inertia(self, spec: ModelSpec) -> None:
        """Load masses, COMs, inertias and joint parameters of ``spec`` (same tree) into the fields."""
        if spec.num_bodies != self.nb or len(spec.geom_body) != self.ng:
            raise ValueError("reload_inertia needs a model with the same tree and geoms")
        fnp = runtime.numpy_real()
        self.mass.from_numpy(spec.body_mass.astype(fnp))
        self.com.from_numpy(spec.body_com.astype(fnp))
        self.inertia.from_numpy(spec.body_inertia.astype(fnp))
        self.massive.from_numpy(massive(spec))
        self.max_torque.from_numpy(spec.joint_max_torque.astype(fnp))
        self.damping.from_numpy(spec.joint_damping.astype(fnp))
        self.armature.from_numpy(spec.joint_armature.astype(fnp))
        self.stiffness.from_numpy(spec.joint_stiffness.astype(fnp))
        self.lower.from_numpy(np.where(np.isfinite(spec.joint_lower), spec.joint_lower, 0.0).astype(fnp))
        self.upper.from_numpy(np.where(np.isfinite(spec.joint_upper), spec.joint_upper, 0.0).astype(fnp))
        self.has_lower.from_numpy(np.isfinite(spec.joint_lower).astype(np.int32))
        self.has_upper.from_numpy(np.isfinite(spec.joint_upper).astype(np.int32))
        self.spec = spec

    def set_max_torque(self, values) -> None:
        """Set per-DoF max torques [N·m], shape (nj,)."""
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (self.nj,) or np.any(values < 0) or not np.all(np.isfinite(values)):
            raise ValueError(f"max torques must be {self.nj} finite non-negative values")
        full = self.max_torque.to_numpy()
        full[1:] = values
        self.max_torque.from_numpy(full)

    def set_mass_scale(self, scale: float) -> None:
        """Scale every body's mass and inertia (e.g. 1.05 for the +5 % task)."""
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"mass scale must be finite and > 0, got {scale}")
        self.mass_scale[None] = scale


def reference_body_poses(spec: ModelSpec, q_joints=None):
    """World positions (nb, 3) and rotations (nb, 3, 3) of the body frames at root pose and joint angles (numpy)."""
    nb = spec.num_bodies
    q_joints = np.zeros(nb - 1) if q_joints is None else q_joints
    pos, rot = np.zeros((nb, 3)), np.zeros((nb, 3, 3))
    pos[0], rot[0] = spec.root_pos, spec.root_rot
    for b in range(1, nb):
        p = spec.parent[b]
        angle = q_joints[b - 1]
        a = spec.joint_axis[b]
        if spec.joint_type[b] == REVOLUTE:
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            Rj = spec.joint_rot[b] @ (np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K)
            r = spec.joint_pos[b]
        else:
            Rj = spec.joint_rot[b]
            r = spec.joint_pos[b] + spec.joint_rot[b] @ a * angle
        rot[b] = rot[p] @ Rj
        pos[b] = pos[p] + rot[p] @ r
    return pos, rot
