"""The batched simulator: state, control, per-body stages, fast and differentiable stepping.

Per simulation step t -> t+1 the stages are
  kinematics (root to leaves) -> forces (floor contact, self-collision, water) -> ABA init ->
  ABA articulated inertias (leaves to root) -> accelerations (root to leaves) -> integration -> water.
"""

import numpy as np
import taichi as ti

from .. import runtime
from ..model.spec import mat_to_quat
from ..model.spec import REVOLUTE
from .articulation import Model
from .spatial import (cross_force, cross_motion, inertia_mul, mm, mtv, mv, project_joint, quat_to_mat,
                      rigid_inertia, rotate_sym, rigid_momentum, sigmoid, softplus, solve_spd6, sym, tanh)

# Corners farther than this many contact widths above the floor are skipped: the softplus force there is
# ~exp(-30) of the width times the stiffness (1e-12 N), so skipping is continuous to round-off. (At 10 widths
# the ~1e-3 N jump showed in finite differences of contact rollouts.)
CONTACT_CUTOFF_WIDTHS = 30.0
# Tree levels per launch of the articulated-inertia pass's kernel: its adjoint's compile time grows steeply with
# the copies of the per-body code (all 9 levels of the humanoid in one kernel: > 10 min), 3 compile in ~1 min.
ABA_LEVELS_PER_LAUNCH = 3
# The differentiable path's body-stage loops (the root, one tree level, the ABA init, the contacts, the water
# wrenches, the integration) run on the calling thread on the CPU up to this many envs: a parallel loop costs a
# thread-pool hand-off (tens of µs, more on a loaded machine) and its adjoint accumulates into the gradients
# with atomic compare-and-swap loops (contended for the shared parameters' gradients), which Taichi demotes to
# plain adds in a serial loop. At 64 envs this took bench_grad.py's backward from ~3.3x to ~2.7x its forward.
# Each tree level keeps its own loop (see ``k_kinematics``): serial or not, a loop's adjoint is wrong if it
# reads what the same loop wrote.
SERIAL_LEVEL_MAX_ENVS = 256
# Adjoint kernels compiled without Taichi's advanced IR optimisations (``runtime.adjoint_compile``): these passes
# take most of their compile time (k_kinematics 23 -> 5.6 s, k_grips 46 -> 11 s on the development machine) and
# the kernels run as fast, or up to 80 µs slower per launch, without them (benchmarks/bench_compile.py,
# benchmarks/README.md). The other adjoints compile in about a second or two.
LIGHT_ADJOINTS = frozenset({"k_kinematics", "k_aba_levels", "k_accelerations_integrate", "k_water", "k_grips"})


@ti.func
def box_corner_sign(k):
    """Signs (+-1, 3-vector) of corner k (0..7) of a box along its x, y, z half extents (bits 0, 1, 2 of k)."""
    return ti.Vector([float(k & 1), float((k >> 1) & 1), float((k >> 2) & 1)]) * 2.0 - 1.0


@ti.data_oriented
class Simulator:
    """N environments of one model. ``time_len`` slots of state; step t reads slot t and writes slot t+1.

    water: optional object with the water coupling interface (see ``taichi_swim.kernels.water``):
    ``box_wrench(t, e, center, rot, half, v_origin, omega, origin) -> (force, torque)`` (world),
    ``refresh_every`` (int), and for a grid: ``clear_sources_env``, ``step_env`` and the differentiable kernels.
    """

    def __init__(self, model: Model, num_envs: int, time_len: int = 11, water=None, requires_grad: bool = False,
                 serial_levels: bool | None = None):
        if model.generation != runtime.generation():
            raise RuntimeError("the Model was built before Taichi was re-initialised; build it again")
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if time_len < 2:
            raise ValueError("time_len must be at least 2")
        self.model, self.N, self.T = model, int(num_envs), int(time_len)
        self.water = water
        self.requires_grad = requires_grad
        self.serial = runtime.serial_loops()    # fast-path loops on the calling thread (see runtime.serial_loops)
        if serial_levels is None:   # differentiable-path loops on the calling thread (see SERIAL_LEVEL_MAX_ENVS)
            serial_levels = runtime.ensure_init().arch == "cpu" and self.N <= SERIAL_LEVEL_MAX_ENVS
        self.serial_levels = bool(serial_levels)
        real = runtime.real()
        N, nb, nj, T = self.N, model.nb, model.nj, self.T
        g = requires_grad
        self.q = ti.field(real, (T, N, model.nq), needs_grad=g)
        self.qd = ti.field(real, (T, N, model.nv), needs_grad=g)
        self.tau = ti.field(real, (N, max(nj, 1)), needs_grad=g)
        self.target = ti.field(real, (N, max(nj, 1)), needs_grad=g)
        self.water_f = ti.Vector.field(3, real, (T, N, nb), needs_grad=g)
        self.water_t = ti.Vector.field(3, real, (T, N, nb), needs_grad=g)
        vec = lambda: ti.Vector.field(3, real, (N, nb), needs_grad=g)
        mat = lambda: ti.Matrix.field(3, 3, real, (N, nb), needs_grad=g)
        sca = lambda: ti.field(real, (N, nb), needs_grad=g)
        self.Rw, self.pw = mat(), vec()
        self.Sw, self.Sv = vec(), vec()             # the joint's motion subspace (see the note above _kin_root)
        self.w, self.v, self.cw, self.cv = vec(), vec(), vec(), vec()
        self.IA, self.IB, self.IC = mat(), mat(), mat()
        self.pn, self.pf = vec(), vec()
        self.Uw, self.Uv, self.D, self.u = vec(), vec(), sca(), sca()
        self.tauj, self.arm = sca(), sca()          # joint torque and implicit joint inertia from _joint_torque
        self.aw, self.av = vec(), vec()
        self.ext_f, self.ext_t = vec(), vec()      # world force and torque about the body origin (contacts)
        self.water_acc_f, self.water_acc_t = vec(), vec()        # water accumulators of the current refresh
        # user external wrench (world, about the body origin); an input without gradient
        self.user_f, self.user_t = (ti.Vector.field(3, real, (N, nb)) for _ in range(2))
        self.qdd = ti.field(real, (N, model.nv), needs_grad=g)
        self.corner_near = ti.field(ti.i32, (N, max(model.ng, 1) * 8))   # contact flags of the current step
        self.pair_touch = ti.field(ti.i32, (N, max(model.num_pairs, 1)))    # valid where group_touch is set
        self.group_touch = ti.field(ti.i32, (N, max(model.num_groups, 1)))  # the bodies' bounding spheres overlap
        self.bound_c = ti.Vector.field(3, real, (N, nb))                    # world bounding-sphere centres
        # grips (loop closures): per test force k (3 per grip) its bias change along the grip's path, the root's,
        # and the grip points' acceleration response; the free grip accelerations; the solved grip forces; and
        # the corrections they make to the joint biases u and the root's bias force
        G, C = model.num_grips, 3 * model.num_grips
        self.t_du = ti.field(real, (N, max(C, 1), nb), needs_grad=g)
        self.t_dpn, self.t_dpf = (ti.Vector.field(3, real, (N, max(C, 1)), needs_grad=g) for _ in range(2))
        self.t_resp = ti.Vector.field(3, real, (N, max(C, 1), max(G, 1)), needs_grad=g)
        self.grip_free = ti.Vector.field(3, real, (N, max(G, 1)), needs_grad=g)  # reference minus free accel
        self.grip_force = ti.Vector.field(3, real, (N, max(G, 1)), needs_grad=g)  # world force on each grip [N]
        self.du = ti.field(real, (N, nb), needs_grad=g)
        self.dpn, self.dpf = (ti.Vector.field(3, real, N, needs_grad=g) for _ in range(2))
        self.bar_touch = ti.field(ti.i32, (N, max(model.num_bar_geoms, 1)))
        self.diag = ti.field(real, (N, 12))   # kinetic, potential, momentum (3), angular momentum (3), COM (3), mass
        self.refresh_every = 1 if water is None else int(water.refresh_every)
        self.has_water = water is not None
        self.has_grid = water is not None and bool(water.has_grid)
        self.reset_all()

    # ------------------------------------------------------------------ per-body stages (funcs)
    # Every spatial quantity of the dynamics is expressed in one frame per env and step: world axes, origin at the
    # root body's origin (pw[e, 0]). Motions (w, v): w the body's angular velocity, v the velocity of the body-fixed
    # point at that origin (a point p moves with v + w x (p - pw[e, 0])); forces (pn, pf): the moment about that
    # origin and the force. Parent and child share the frame, so the articulated-inertia pass adds a child's
    # inertia and bias force to its parent's without a transform (per-body frames' transforms were a third of a
    # step). The joint's motion subspace (Sw, Sv) of a hinge is (axis, d x axis) with d its point from the origin.
    # Keeping the origin at the root keeps the lever arms within the body's size; float32 still pays some
    # round-off under large contact forces (docs/experiments/engine_speed.md).
    @ti.func
    def _kin_root(self, t, e):
        m = self.model
        R = m.root_rot[None]
        p = m.root_pos[None]
        w = ti.Vector.zero(float, 3)
        v = ti.Vector.zero(float, 3)
        if ti.static(m.floating):
            qw, qx, qy, qz = self.q[t, e, 3], self.q[t, e, 4], self.q[t, e, 5], self.q[t, e, 6]
            inv = 1.0 / ti.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            R = quat_to_mat(qw * inv, qx * inv, qy * inv, qz * inv)
            p = ti.Vector([self.q[t, e, 0], self.q[t, e, 1], self.q[t, e, 2]])
            v = ti.Vector([self.qd[t, e, 0], self.qd[t, e, 1], self.qd[t, e, 2]])
            w = mv(R, ti.Vector([self.qd[t, e, 3], self.qd[t, e, 4], self.qd[t, e, 5]]))
        self.Rw[e, 0] = R
        self.pw[e, 0] = p
        self.w[e, 0] = w
        self.v[e, 0] = v
        self.cw[e, 0] = ti.Vector.zero(float, 3)
        self.cv[e, 0] = ti.Vector.zero(float, 3)
        self._zero_body_forces(e, 0)

    @ti.func
    def _zero_body_forces(self, e, b):
        self.ext_f[e, b] = ti.Vector.zero(float, 3)
        self.ext_t[e, b] = ti.Vector.zero(float, 3)
        if ti.static(self.has_water):
            self.water_acc_f[e, b] = ti.Vector.zero(float, 3)
            self.water_acc_t[e, b] = ti.Vector.zero(float, 3)

    # Branch-free formulations below: Taichi 1.7 can return stale values for locals re-assigned inside
    # branches (taichi-dev/taichi#8744), and its reverse mode is only reliable without them.
    @ti.func
    def _kin_body(self, t, e, b):
        m = self.model
        p = m.parent[b]
        angle = self.q[t, e, m.q_off + b - 1]
        rate = self.qd[t, e, m.v_off + b - 1]
        revolute = ti.cast(m.jtype[b] == REVOLUTE, float)
        turn = angle * revolute
        Rj = m.jrot[b] + ti.sin(turn) * m.jrot_k1[b] + (1.0 - ti.cos(turn)) * m.jrot_k2[b]
        r = m.jpos[b] + m.jaxis_parent[b] * (angle * (1.0 - revolute))
        Rp = self.Rw[e, p]
        pos = self.pw[e, p] + mv(Rp, r)
        self.Rw[e, b] = mm(Rp, Rj)
        self.pw[e, b] = pos
        axis = mv(Rp, m.jaxis_parent[b])
        sw = axis * revolute
        sv = (pos - self.pw[e, 0]).cross(sw) + axis * (1.0 - revolute)
        self.Sw[e, b] = sw
        self.Sv[e, b] = sv
        w = self.w[e, p] + sw * rate
        v = self.v[e, p] + sv * rate
        self.w[e, b] = w
        self.v[e, b] = v
        cw, cv = cross_motion(w, v, sw * rate, sv * rate)
        self.cw[e, b] = cw
        self.cv[e, b] = cv
        self._zero_body_forces(e, b)

    @ti.func
    def _point_velocity(self, e, b, point):
        """World velocity of a world point rigidly attached to body b."""
        return self.v[e, b] + self.w[e, b].cross(point - self.pw[e, 0])

    @ti.func
    def _corner(self, e, g, k):
        """Body, world position and floor penetration [m] of corner k (0..7) of geom g's box."""
        m = self.model
        b = m.geom_body[g]
        sign = box_corner_sign(k)
        corner = self.pw[e, b] + mv(self.Rw[e, b], m.geom_pos[g] + mv(m.geom_rot[g], sign * m.geom_half[g]))
        return b, corner, m.params.floor_height - corner[2]

    @ti.func
    def _floor_contact_corner(self, e, g, k):
        """Penalty contact of corner k (0..7) of geom g's box with the floor plane. Callers run it only for corners
        flagged in ``corner_near`` (so far corners cost nothing, in reverse too)."""
        m = self.model
        b, corner, pen = self._corner(e, g, k)
        vel = self._point_velocity(e, b, corner)
        depth = softplus(pen, m.params.contact_width)
        fn = ti.max(m.params.contact_stiffness * depth
                    - m.params.contact_damping * vel[2] * sigmoid(pen, m.params.contact_width), 0.0)
        vt = ti.Vector([vel[0], vel[1], 0.0])
        ft = -m.params.contact_friction * fn * vt / ti.sqrt(vt.norm_sqr() + m.params.contact_slip_velocity ** 2)
        force = ft + ti.Vector([0.0, 0.0, fn])
        self.ext_f[e, b] += force
        self.ext_t[e, b] += (corner - self.pw[e, b]).cross(force)

    @ti.func
    def _pair(self, e, k):
        """Bodies a, b, sphere centres ca, cb (world) and penetration [m] of self-collision pair k."""
        m = self.model
        i, j = m.pair[k][0], m.pair[k][1]
        a, b = m.sphere_body[i], m.sphere_body[j]
        ca = self.pw[e, a] + mv(self.Rw[e, a], m.sphere_pos[i])
        cb = self.pw[e, b] + mv(self.Rw[e, b], m.sphere_pos[j])
        dist = ti.sqrt((cb - ca).norm_sqr() + 1e-12)
        return a, b, ca, cb, dist, m.sphere_radius[i] + m.sphere_radius[j] - dist

    @ti.func
    def _self_collision_pair(self, e, k):
        m = self.model
        a, b, ca, cb, dist, pen = self._pair(e, k)
        if pen > 0:
            n = (cb - ca) / dist
            vrel = self._point_velocity(e, b, cb) - self._point_velocity(e, a, ca)
            fn = ti.max(m.params.self_stiffness * pen - m.params.self_damping * vrel.dot(n), 0.0)
            f = fn * n
            self.ext_f[e, b] += f
            self.ext_t[e, b] += (cb - self.pw[e, b]).cross(f)
            self.ext_f[e, a] -= f
            self.ext_t[e, a] -= (ca - self.pw[e, a]).cross(f)

    @ti.func
    def _mark_contacts_env(self, e):
        """Flag the corners near the floor and the touching sphere pairs of env e (from its kinematics).

        The same tests as ``_corner`` and ``_pair`` (penetration > -cutoff, > 0), computed with fewer operations:
        a corner's height is its box centre's plus the signed half extents along the box axes' z components, and
        the sphere pairs of two bodies are tested only when the bodies' bounding spheres overlap (``group_touch``;
        ``pair_touch`` is left stale otherwise). Most of the 304 pairs of the humanoid are far apart in most
        poses: testing all of them took as long as the kinematics."""
        m = self.model
        if ti.static(m.params.floor):
            cutoff = CONTACT_CUTOFF_WIDTHS * m.params.contact_width
            for g in range(m.ng):
                b = m.geom_body[g]
                R = self.Rw[e, b]
                centre = self.pw[e, b] + mv(R, m.geom_pos[g])
                low = centre[2] - m.geom_reach[g] < m.params.floor_height + cutoff   # any corner may be near
                if low:
                    G, half = m.geom_rot[g], m.geom_half[g]
                    # z components of the box's half axes in the world
                    hz = ti.Vector([(R[2, 0] * G[0, k] + R[2, 1] * G[1, k] + R[2, 2] * G[2, k]) * half[k]
                                    for k in ti.static(range(3))])
                    for k in range(8):
                        sign = box_corner_sign(k)
                        pen = m.params.floor_height - (centre[2] + sign.dot(hz))
                        self.corner_near[e, g * 8 + k] = ti.cast(pen > -cutoff, ti.i32)
                else:
                    for k in range(8):
                        self.corner_near[e, g * 8 + k] = 0
        if ti.static(m.has_bar):
            for i in range(m.num_bar_geoms):
                gap = self._bar_gap(e, i)
                self.bar_touch[e, i] = ti.cast(gap[3] > 0, ti.i32)
        if ti.static(m.has_pairs):
            for b in range(m.nb):
                self.bound_c[e, b] = self.pw[e, b] + mv(self.Rw[e, b], m.bound_pos[b])
            for gi in range(m.num_groups):
                a, b = m.group_body[gi][0], m.group_body[gi][1]
                rr = m.bound_radius[a] + m.bound_radius[b]
                near = (self.bound_c[e, b] - self.bound_c[e, a]).norm_sqr() < rr * rr
                self.group_touch[e, gi] = ti.cast(near, ti.i32)
                if near:
                    for k in range(m.group_start[gi], m.group_start[gi + 1]):
                        self.pair_touch[e, k] = ti.cast(self._pair(e, k)[5] > 0, ti.i32)

    @ti.func
    def _water_geom(self, t, e, g):
        m = self.model
        b = m.geom_body[g]
        R = mm(self.Rw[e, b], m.geom_rot[g])
        c = self.pw[e, b] + mv(self.Rw[e, b], m.geom_pos[g])
        f, tq = self.water.box_wrench(t, e, c, R, m.geom_half[g], self._point_velocity(e, b, self.pw[e, b]),
                                      self.w[e, b], self.pw[e, b])
        self.water_acc_f[e, b] += f
        self.water_acc_t[e, b] += tq

    @ti.func
    def _water_geom_no_deposit(self, t, e, g):
        """``_water_geom`` without the water source deposits (same wrench)."""
        m = self.model
        b = m.geom_body[g]
        R = mm(self.Rw[e, b], m.geom_rot[g])
        c = self.pw[e, b] + mv(self.Rw[e, b], m.geom_pos[g])
        f, tq = self.water.box_wrench_no_deposit(t, e, c, R, m.geom_half[g],
                                                 self._point_velocity(e, b, self.pw[e, b]), self.w[e, b], self.pw[e, b])
        self.water_acc_f[e, b] += f
        self.water_acc_t[e, b] += tq

    @ti.func
    def _water_commit(self, t, e, b):
        """Water wrench of slot t: freshly computed on refresh steps, held from slot t-1 otherwise."""
        if t % self.refresh_every == 0:
            self.water_f[t, e, b] = self.water_acc_f[e, b]
            self.water_t[t, e, b] = self.water_acc_t[e, b]
        else:
            self.water_f[t, e, b] = self.water_f[t - 1, e, b]
            self.water_t[t, e, b] = self.water_t[t - 1, e, b]

    @ti.func
    def _joint_torque(self, t, e, b):
        """Joint torque with implicit parts folded into (explicit torque, added joint inertia)."""
        m = self.model
        dt = m.params.dt
        j = b - 1
        angle = self.q[t, e, m.q_off + j]
        rate = self.qd[t, e, m.v_off + j]
        tmax = m.max_torque[b]
        predicted = angle + dt * rate
        tau = -m.stiffness[b] * predicted      # spring towards 0, implicit
        arm = m.damping[b] * dt + m.stiffness[b] * dt * dt + m.armature[b]
        tau -= m.damping[b] * rate
        tau -= m.friction[b] * tanh(rate / m.params.friction_velocity)
        if ti.static(m.params.position_control):
            kp = m.params.kp_per_max_torque * tmax
            kd = m.params.kd_per_kp * kp
            raw = self.tau[e, j] + kp * (self.target[e, j] - predicted) - kd * rate
            th = tanh(raw / (tmax + 1e-9))
            tau += tmax * th
            arm += (1.0 - th * th) * (kp * dt * dt + kd * dt)
        else:
            limit = tmax
            if ti.static(m.params.torque_speed_limit > 0):
                limit = tmax / (1.0 + (rate / m.params.torque_speed_limit) ** 2)
            tau += ti.min(ti.max(self.tau[e, j], -limit), limit)
        kl = m.params.limit_stiffness_per_max_torque * m.max_torque[b]
        cl = m.params.limit_damping_per_max_torque * m.max_torque[b]
        above = ti.cast(m.has_upper[b] * (predicted > m.upper[b]), float)     # active if the step would cross
        below = ti.cast(m.has_lower[b] * (predicted < m.lower[b]), float)
        over = ti.max(ti.abs(rate) - m.params.max_joint_velocity, 0.0)
        fast = ti.cast(over > 0, float)
        tau -= fast * m.params.speed_damping_per_max_torque * tmax * (rate - ti.math.sign(rate) * m.params.max_joint_velocity)
        arm += fast * m.params.speed_damping_per_max_torque * tmax * dt
        tau -= above * (kl * (predicted - m.upper[b]) + cl * rate) + below * (kl * (predicted - m.lower[b]) + cl * rate)
        arm += (above + below) * (kl * dt * dt + cl * dt)
        return tau, arm

    @ti.func
    def _aba_init(self, t, e, b, skip_massless: ti.template()):
        """Body b's rigid inertia, bias force (external forces included) and joint torque. ``skip_massless``
        (fast path): a body without mass or inertia gets zero inertia without the arithmetic (a branch, which
        the differentiable path leaves out)."""
        m = self.model
        origin = self.pw[e, b] - self.pw[e, 0]      # body origin from the root origin
        fw = self.ext_f[e, b] + self.user_f[e, b]
        tw = self.ext_t[e, b] + self.user_t[e, b]
        if ti.static(self.has_water):
            fw += self.water_f[t, e, b]
            tw += self.water_t[t, e, b]
        if ti.static(skip_massless):
            if m.massive[b]:
                self._rigid_inertia_bias(e, b, origin, fw, tw)
            else:
                self.IA[e, b] = ti.Matrix.zero(float, 3, 3)
                self.IB[e, b] = ti.Matrix.zero(float, 3, 3)
                self.IC[e, b] = ti.Matrix.zero(float, 3, 3)
                self.pn[e, b] = -tw - origin.cross(fw)
                self.pf[e, b] = -fw
        else:
            self._rigid_inertia_bias(e, b, origin, fw, tw)
        if b > 0:
            tau, arm = self._joint_torque(t, e, b)
            self.tauj[e, b] = tau
            self.arm[e, b] = arm

    @ti.func
    def _rigid_inertia_bias(self, e, b, origin, fw, tw):
        """Body b's spatial inertia and its bias force: velocity product, gravity and the external force fw, torque
        tw about the body origin (world)."""
        m = self.model
        s = m.mass_scale[None]
        mass = m.mass[b] * s
        R = self.Rw[e, b]
        com_arm = mv(R, m.com[b])                   # COM from the body origin
        com = origin + com_arm
        A, B, C = rigid_inertia(mass, com, rotate_sym(R, m.inertia[b] * s))
        self.IA[e, b] = A
        self.IB[e, b] = B
        self.IC[e, b] = C
        w, v = self.w[e, b], self.v[e, b]
        hn, hf = rigid_momentum(mass, com, A, w, v)
        pn, pf = cross_force(w, v, hn, hf)
        f = fw + mass * m.gravity[None]
        self.pn[e, b] = pn - tw - com_arm.cross(mass * m.gravity[None]) - origin.cross(f)
        self.pf[e, b] = pf - f

    @ti.func
    def _aba_body(self, e, b):
        """Leaves-to-root pass, body b > 0: project its joint out of its articulated inertia and add the projected
        inertia and bias force to its parent (the same frame: no transform). Reads only body b's entries, writes
        only its parent's (and its own U, D, u), so one kernel can run a whole tree level and stay
        differentiable."""
        sw, sv = self.Sw[e, b], self.Sv[e, b]
        A, B, C = sym(self.IA[e, b]), self.IB[e, b], sym(self.IC[e, b])
        Uw, Uv = inertia_mul(A, B, C, sw, sv)
        D = sw.dot(Uw) + sv.dot(Uv) + self.arm[e, b]
        pn, pf = self.pn[e, b], self.pf[e, b]
        u = self.tauj[e, b] - sw.dot(pn) - sv.dot(pf)
        self.Uw[e, b] = Uw
        self.Uv[e, b] = Uv
        self.D[e, b] = D
        self.u[e, b] = u
        inv_d = 1.0 / D
        Kw, Kv = Uw * inv_d, Uv * inv_d
        Aa, Ba, Ca = project_joint(A, B, C, Kw, Kv, Uw, Uv)
        # I^a c + U u / D with I^a = I - U U^T / D: I c + K (u - U . c)
        cw, cv = self.cw[e, b], self.cv[e, b]
        hn, hf = inertia_mul(A, B, C, cw, cv)
        g = u - Uw.dot(cw) - Uv.dot(cv)
        jn = pn + hn + Kw * g
        jf = pf + hf + Kv * g
        p = self.model.parent[b]
        self.IA[e, p] += Aa
        self.IB[e, p] += Ba
        self.IC[e, p] += Ca
        self.pn[e, p] += jn
        self.pf[e, p] += jf

    @ti.func
    def _aba_root_acc(self, e):
        m = self.model
        aw = ti.Vector.zero(float, 3)
        av = ti.Vector.zero(float, 3)
        if ti.static(m.floating):
            pn, pf = self.pn[e, 0], self.pf[e, 0]
            if ti.static(m.num_grips):
                pn += self.dpn[e]
                pf += self.dpf[e]
            aw, av = solve_spd6(self.IA[e, 0], self.IB[e, 0], self.IC[e, 0], -pn, -pf)
            acc = av + self.w[e, 0].cross(self.v[e, 0])      # the root origin's, classical
            alpha = mtv(self.Rw[e, 0], aw)                   # body frame
            for k in ti.static(range(3)):
                self.qdd[e, k] = acc[k]
                self.qdd[e, 3 + k] = alpha[k]
        self.aw[e, 0] = aw
        self.av[e, 0] = av

    @ti.func
    def _aba_acc_body(self, e, b):
        m = self.model
        p = m.parent[b]
        aw = self.aw[e, p] + self.cw[e, b]
        av = self.av[e, p] + self.cv[e, b]
        u = self.u[e, b]
        if ti.static(m.num_grips):
            u += self.du[e, b]
        acc = (u - self.Uw[e, b].dot(aw) - self.Uv[e, b].dot(av)) / self.D[e, b]
        self.aw[e, b] = aw + self.Sw[e, b] * acc
        self.av[e, b] = av + self.Sv[e, b] * acc
        self.qdd[e, m.v_off + b - 1] = acc

    # ------------------------------------------------------------------ grips (loop closures) and the bar
    # Featherstone's loop closure on top of the ABA pass: once the articulated inertias are known, a unit world
    # force at grip point k changes only the bias forces on the grip's path to the root (``_grip_test_up``), and
    # the root's and the path bodies' accelerations follow (``_grip_test_down``): the columns of J M^-1 J^T at the
    # grip points, M including the implicit joint terms. The grip forces solve J M^-1 J^T f = a_ref - a_free
    # (``_grip_solve``), a_ref driving the grip's velocity and position error to zero (``_grip_free``); their bias
    # changes (a sum of the test columns') then enter the accelerations pass.
    @ti.func
    def _grip_test_up(self, e, k):
        """Test force k (unit world force along axis k % 3 at grip k // 3): bias changes on its path, root's."""
        m = self.model
        direction = ti.Vector([ti.cast(k % 3 == i, float) for i in ti.static(range(3))])
        root_n = ti.Vector.zero(float, 3)
        root_f = ti.Vector.zero(float, 3)
        for h in ti.static(range(m.num_grips)):
            path = ti.static(m.grip_paths[h])
            force = direction * ti.cast(k // 3 == h, float)
            pn = -self._grip_arm(e, h).cross(force)
            pf = -force
            for i in ti.static(range(len(path))):
                b = ti.static(path[len(path) - 1 - i])
                du = -(self.Sw[e, b].dot(pn) + self.Sv[e, b].dot(pf))
                self.t_du[e, k, b] = du
                inv_d = 1.0 / self.D[e, b]
                pn = pn + self.Uw[e, b] * (du * inv_d)
                pf = pf + self.Uv[e, b] * (du * inv_d)
            root_n += pn
            root_f += pf
        self.t_dpn[e, k] = root_n
        self.t_dpf[e, k] = root_f

    @ti.func
    def _grip_arm(self, e, h: ti.template()):
        """Grip h's point on its body, from the root origin (world) [m]."""
        m = self.model
        gb = ti.static(m.grip_paths[h][-1])
        return self.pw[e, gb] - self.pw[e, 0] + mv(self.Rw[e, gb], m.grip_point[h])

    @ti.func
    def _grip_root_acc(self, e, pn, pf):
        """Root spatial acceleration (angular, linear) under root bias force (pn, pf)."""
        aw = ti.Vector.zero(float, 3)
        av = ti.Vector.zero(float, 3)
        if ti.static(self.model.floating):
            aw, av = solve_spd6(self.IA[e, 0], self.IB[e, 0], self.IC[e, 0], -pn, -pf)
        return aw, av

    @ti.func
    def _grip_test_down(self, e, k):
        """Acceleration of every grip point (world) caused by test force k (no velocity terms)."""
        m = self.model
        aw0, av0 = self._grip_root_acc(e, self.t_dpn[e, k], self.t_dpf[e, k])
        for h in ti.static(range(m.num_grips)):
            path = ti.static(m.grip_paths[h])
            aw, av = aw0, av0
            for b in ti.static(path):
                acc = (self.t_du[e, k, b] - self.Uw[e, b].dot(aw) - self.Uv[e, b].dot(av)) / self.D[e, b]
                aw = aw + self.Sw[e, b] * acc
                av = av + self.Sv[e, b] * acc
            self.t_resp[e, k, h] = av + aw.cross(self._grip_arm(e, h))

    @ti.func
    def _grip_free(self, e):
        """Per grip: the reference acceleration (drift correction) minus the unconstrained one, world [m/s²]."""
        m = self.model
        b_ref, k_ref = ti.static(m.grip_gains)
        aw0, av0 = self._grip_root_acc(e, self.pn[e, 0], self.pf[e, 0])
        for h in ti.static(range(m.num_grips)):
            path = ti.static(m.grip_paths[h])
            aw, av = aw0, av0
            for b in ti.static(path):
                aw = aw + self.cw[e, b]
                av = av + self.cv[e, b]
                acc = (self.u[e, b] - self.Uw[e, b].dot(aw) - self.Uv[e, b].dot(av)) / self.D[e, b]
                aw = aw + self.Sw[e, b] * acc
                av = av + self.Sv[e, b] * acc
            gb = ti.static(path[-1])
            c = self._grip_arm(e, h)
            w = self.w[e, gb]
            vel = self.v[e, gb] + w.cross(c)
            acc_free = av + aw.cross(c) + w.cross(vel)
            err = self.pw[e, 0] + c - m.grip_anchor[h]
            self.grip_free[e, h] = -vel * b_ref - err * k_ref - acc_free

    @ti.func
    def _grip_solve(self, e):
        """Grip forces from the response columns, then their bias changes ``du``, ``dpn``, ``dpf``."""
        m = self.model
        eps = m.params.grip_compliance
        f0 = ti.Vector.zero(float, 3)
        f1 = ti.Vector.zero(float, 3)
        if ti.static(m.num_grips == 1):
            K = ti.Matrix([[self.t_resp[e, j, 0][i] + (eps if i == j else 0.0) for j in ti.static(range(3))]
                           for i in ti.static(range(3))])
            f0 = mv(K.inverse(), self.grip_free[e, 0])
        else:
            # [[A, B], [B^T, C]]: A, C the grips' own responses, B grip 0's response to forces at grip 1
            A = ti.Matrix([[self.t_resp[e, j, 0][i] + (eps if i == j else 0.0) for j in ti.static(range(3))]
                           for i in ti.static(range(3))])
            B = ti.Matrix([[self.t_resp[e, 3 + j, 0][i] for j in ti.static(range(3))] for i in ti.static(range(3))])
            C = ti.Matrix([[self.t_resp[e, 3 + j, 1][i] + (eps if i == j else 0.0) for j in ti.static(range(3))]
                           for i in ti.static(range(3))])
            f0, f1 = solve_spd6(sym(A), B, sym(C), self.grip_free[e, 0], self.grip_free[e, 1])
            self.grip_force[e, 1] = f1
        self.grip_force[e, 0] = f0
        fs = [f0[0], f0[1], f0[2], f1[0], f1[1], f1[2]]
        dpn = ti.Vector.zero(float, 3)
        dpf = ti.Vector.zero(float, 3)
        for k in ti.static(range(3 * m.num_grips)):
            lam = fs[k]
            dpn += lam * self.t_dpn[e, k]
            dpf += lam * self.t_dpf[e, k]
        self.dpn[e] = dpn
        self.dpf[e] = dpf
        for b in ti.static(range(1, m.nb)):
            du = 0.0
            for h in ti.static(range(m.num_grips)):
                if ti.static(b in m.grip_paths[h]):
                    for i in ti.static(range(3)):
                        du += fs[3 * h + i] * self.t_du[e, 3 * h + i, b]
            self.du[e, b] = du

    @ti.func
    def _bar_gap(self, e, i):
        """Bar-geom i (an index into ``bar_geom``): its body, the point of its axis nearest the bar's axis (world),
        the unit normal from the bar to it and the penetration [m]. The geom is the capsule along its z axis
        inscribed in its box (radius: its x half extent), the bar its infinite axis (the body stays between its
        ends)."""
        m = self.model
        g = m.bar_geom[i]
        b = m.geom_body[g]
        R = self.Rw[e, b]
        half = m.geom_half[g]
        centre = self.pw[e, b] + mv(R, m.geom_pos[g])
        G = m.geom_rot[g]
        axis = mv(R, ti.Vector([G[0, 2], G[1, 2], G[2, 2]])) * ti.max(half[2] - half[0], 0.0)
        u = (m.bar_to[None] - m.bar_from[None]).normalized()
        rel = centre - m.bar_from[None]
        c_perp = rel - rel.dot(u) * u
        v_perp = axis - axis.dot(u) * u
        t = ti.min(ti.max(-c_perp.dot(v_perp) / (v_perp.norm_sqr() + 1e-12), -1.0), 1.0)
        d = c_perp + t * v_perp
        dist = ti.sqrt(d.norm_sqr() + 1e-12)
        return b, centre + t * axis, d / dist, half[0] + m.bar_radius[None] - dist

    @ti.func
    def _bar_contact(self, e, i):
        """Penalty contact of bar-geom i with the bar, along the normal."""
        m = self.model
        b, point, n, pen = self._bar_gap(e, i)
        vn = self._point_velocity(e, b, point).dot(n)
        f = ti.max(m.params.bar_stiffness * pen - m.params.bar_damping * vn, 0.0) * n
        self.ext_f[e, b] += f
        self.ext_t[e, b] += (point - self.pw[e, b]).cross(f)

    @ti.func
    def _integrate_dof(self, t, e, k):
        """Semi-implicit Euler for joint DoF k."""
        m = self.model
        dt = m.params.dt
        vel = self.qd[t, e, m.v_off + k] + dt * self.qdd[e, m.v_off + k]
        self.qd[t + 1, e, m.v_off + k] = vel
        self.q[t + 1, e, m.q_off + k] = self.q[t, e, m.q_off + k] + dt * vel

    @ti.func
    def _integrate_root(self, t, e):
        m = self.model
        dt = m.params.dt
        if ti.static(m.floating):
            v = ti.Vector([self.qd[t, e, k] + dt * self.qdd[e, k] for k in ti.static(range(3))])
            w = ti.Vector([self.qd[t, e, 3 + k] + dt * self.qdd[e, 3 + k] for k in ti.static(range(3))])
            for k in ti.static(range(3)):
                self.qd[t + 1, e, k] = v[k]
                self.qd[t + 1, e, 3 + k] = w[k]
            pos = self.pw[e, 0] + dt * v
            for k in ti.static(range(3)):
                self.q[t + 1, e, k] = pos[k]
            qw, qx, qy, qz = self.q[t, e, 3], self.q[t, e, 4], self.q[t, e, 5], self.q[t, e, 6]
            h = 0.5 * dt
            nw = qw - h * (qx * w[0] + qy * w[1] + qz * w[2])
            nx = qx + h * (qw * w[0] + qy * w[2] - qz * w[1])
            ny = qy + h * (qw * w[1] + qz * w[0] - qx * w[2])
            nz = qz + h * (qw * w[2] + qx * w[1] - qy * w[0])
            inv = 1.0 / ti.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            self.q[t + 1, e, 3] = nw * inv
            self.q[t + 1, e, 4] = nx * inv
            self.q[t + 1, e, 5] = ny * inv
            self.q[t + 1, e, 6] = nz * inv

    # ------------------------------------------------------------------ fast path
    # One launch for all the steps of ``steps``: each env's steps one after the other in one thread, every stage
    # reading and writing only its own env's entries. Per launch this saves ~50 µs times 3 launches per step,
    # which at 64 envs was a third of a step (benchmarks/README.md, bench_step.py); it compiles in about twice
    # the time of the three stage kernels, which the reverse pass's recompute and bench_step's breakdown use.
    @ti.func
    def _kinematics_contacts_env(self, t, e):
        """One env's body poses and velocities of slot t (root to leaves), then its floor and self-collision
        forces, serially in the calling thread (fast path and its recompute)."""
        m = self.model
        self._kin_root(t, e)
        for b in range(1, m.nb):
            self._kin_body(t, e, b)
        self._mark_contacts_env(e)
        if ti.static(m.params.floor):
            for g, k in ti.ndrange(m.ng, 8):
                if self.corner_near[e, g * 8 + k]:
                    self._floor_contact_corner(e, g, k)
        if ti.static(m.has_pairs):
            for gi in range(m.num_groups):
                if self.group_touch[e, gi]:
                    for k in range(m.group_start[gi], m.group_start[gi + 1]):
                        if self.pair_touch[e, k]:
                            self._self_collision_pair(e, k)
        if ti.static(m.has_bar):
            for i in range(m.num_bar_geoms):
                if self.bar_touch[e, i]:
                    self._bar_contact(e, i)

    @ti.func
    def _forces_env(self, t, e):
        """Stage 1 of env e's step t: poses, velocities, contacts and (on refresh steps) the water's wrenches."""
        m = self.model
        self._kinematics_contacts_env(t, e)
        if ti.static(self.has_water):
            if t % self.refresh_every == 0:
                if ti.static(self.has_grid):
                    self.water.clear_sources_env(t, e)
                for g in range(m.ng):
                    self._water_geom(t, e, g)

    @ti.func
    def _articulated_inertia_env(self, t, e):
        """Stage 2: articulated inertias and bias forces (leaves to root) and the grip forces."""
        m = self.model
        for b in range(m.nb):
            if ti.static(self.has_water):
                self._water_commit(t, e, b)
            self._aba_init(t, e, b, True)
        for i in range(m.nb - 1):
            self._aba_body(e, m.nb - 1 - i)
        if ti.static(m.num_grips):
            self._grips_env(e)

    @ti.func
    def _advance_env(self, t, e):
        """Stage 3: accelerations, slot t+1 of the state and the water's step."""
        self._accelerations_integrate_env(t, e)
        if ti.static(self.has_grid):
            self.water.step_env(t, e, self.model.params.dt)

    @ti.kernel
    def _fast_steps_fused(self, t0: ti.i32, count: ti.i32):
        ti.loop_config(serialize=self.serial)
        for e in range(self.N):
            for t in range(t0, t0 + count):
                self._forces_env(t, e)
                self._articulated_inertia_env(t, e)
                self._advance_env(t, e)

    @ti.kernel
    def _fast_kinematics_forces(self, t: ti.i32):
        ti.loop_config(serialize=self.serial)
        for e in range(self.N):
            self._forces_env(t, e)

    @ti.kernel
    def _fast_articulated_inertia(self, t: ti.i32):
        ti.loop_config(serialize=self.serial)
        for e in range(self.N):
            self._articulated_inertia_env(t, e)

    @ti.func
    def _grips_env(self, e):
        """One env's grip forces and their bias changes, serially (fast path and its recompute)."""
        for k in range(3 * self.model.num_grips):
            self._grip_test_up(e, k)
        for k in range(3 * self.model.num_grips):
            self._grip_test_down(e, k)
        self._grip_free(e)
        self._grip_solve(e)

    @ti.func
    def _accelerations_integrate_env(self, t, e):
        """One env's accelerations (root to leaves), then its slot t+1 of the state, serially in the calling
        thread (fast path and its recompute)."""
        m = self.model
        self._aba_root_acc(e)
        for b in range(1, m.nb):
            self._aba_acc_body(e, b)
        for k in range(m.nj):
            self._integrate_dof(t, e, k)
        self._integrate_root(t, e)

    @ti.kernel
    def _fast_accelerations_integrate(self, t: ti.i32):
        ti.loop_config(serialize=self.serial)
        for e in range(self.N):
            self._advance_env(t, e)

    @ti.kernel
    def _recompute_step(self, t: ti.i32):
        """Step t's intermediates for a reverse pass, in one launch: first zeroes the gradients of the step's
        intermediates (the adjoints accumulate into them), then the three stages of the fast path without the
        water's deposits and step (the adjoints need no water values after slot t; slot t+1 is in place). Its env
        loop runs on the calling thread when ``serial_levels``, as the adjoints' loops do: at 64 envs Taichi's
        thread pool made the three stage kernels of the recompute take twice a fused forward step."""
        m = self.model
        ti.loop_config(serialize=self.serial_levels or self.serial)
        for e in range(self.N):
            self._zero_intermediate_grads_env(e)
            self._kinematics_contacts_env(t, e)
            if ti.static(self.has_water):
                if t % self.refresh_every == 0:
                    for g in range(m.ng):
                        self._water_geom_no_deposit(t, e, g)
            self._articulated_inertia_env(t, e)
            self._accelerations_integrate_env(t, e)

    @ti.kernel
    def _fast_kinematics(self, t: ti.i32):
        ti.loop_config(serialize=self.serial)
        for e in range(self.N):
            self._kin_root(t, e)
            for b in range(1, self.model.nb):
                self._kin_body(t, e, b)

    def settle_water(self, env_mask) -> None:
        """After placing bodies (reset): count their current displacement as already in the water of slot 0,
        so a body put into the pool does not raise a spurious hump. ``env_mask`` (N,) bool."""
        if not self.has_grid:
            return
        self._fast_kinematics(0)
        self.water.clear_sources(0)
        self.k_water(0)
        self.water.settle(env_mask)

    def kinematics(self, t: int) -> None:
        """Body poses and velocities of slot t into ``pw``, ``Rw``, ``w``, ``v`` (one launch)."""
        self._fast_kinematics(t)

    def check_steps(self, t0: int, count: int) -> None:
        """Raise ValueError if ``count`` steps from slot t0 leave the time slots or, with grid water, do not start
        and end on water-refresh steps (or end on the last slot): the water advances once per refresh interval."""
        end = t0 + count
        if t0 < 0 or end >= self.T + (0 if count else 1):
            raise ValueError(f"steps {t0}..{end} exceed the {self.T} time slots")
        if self.has_grid and count and (t0 % self.refresh_every or end % self.refresh_every and end != self.T - 1):
            raise ValueError(f"steps {t0}..{end}: with grid water a run of steps starts on a water-refresh step and "
                             f"ends on one or on slot {self.T - 1} (refresh every {self.refresh_every} steps)")

    def steps(self, t0: int, count: int) -> None:
        """Advance all envs ``count`` steps from slot t0 (fast path, one launch; not differentiable)."""
        self.check_steps(t0, count)
        if count:
            # Taichi's caching of loop-invariant field loads miscompiles this kernel's step loop for the grips
            # (the hands left the bar within seconds); without it the kernel matches the stage kernels.
            with runtime.compile_settings(cache_loop_invariant_global_vars=False):
                self._fast_steps_fused(t0, count)

    # ------------------------------------------------------------------ differentiable path kernels
    @ti.kernel
    def k_kinematics(self, t: ti.i32):
        """Body poses and velocities of slot t: the root, then one loop per tree level (unrolled; each loop reads
        only what earlier loops wrote, and the adjoint kernel runs the loops' adjoints in reverse). The loops run
        on the calling thread when ``serial_levels`` (see ``SERIAL_LEVEL_MAX_ENVS``), in parallel otherwise."""
        m = self.model
        ti.loop_config(serialize=self.serial_levels)
        for e in range(self.N):
            self._kin_root(t, e)
        for d in ti.static(range(1, m.num_levels)):
            ti.loop_config(serialize=self.serial_levels)
            for e, i in ti.ndrange(self.N, ti.static(len(m.levels[d]))):
                self._kin_body(t, e, m.level_body[d, i])

    @ti.kernel
    def k_mark_contacts(self):
        """Contact flags of the current kinematics (integer data: forward only, no adjoint)."""
        for e in range(self.N):
            self._mark_contacts_env(e)

    @ti.kernel
    def k_contacts(self):
        """Floor contact of the flagged box corners and self-collision of the touching sphere pairs, in one loop
        (one parallel task: both only add to ext_f / ext_t)."""
        m = self.model
        corners = ti.static(m.ng * 8 if m.params.floor else 0)
        pairs = ti.static(m.num_pairs if m.has_pairs else 0)
        bars = ti.static(m.num_bar_geoms)
        ti.loop_config(serialize=self.serial_levels)
        for e, c in ti.ndrange(self.N, corners + pairs + bars):
            if c < corners:
                if ti.static(m.params.floor):
                    if self.corner_near[e, c]:
                        self._floor_contact_corner(e, c // 8, c % 8)
            elif c < corners + pairs:
                if ti.static(m.has_pairs):
                    if self.group_touch[e, m.pair_group[c - corners]] and self.pair_touch[e, c - corners]:
                        self._self_collision_pair(e, c - corners)
            else:
                if ti.static(m.has_bar):
                    if self.bar_touch[e, c - corners - pairs]:
                        self._bar_contact(e, c - corners - pairs)

    @ti.kernel
    def k_water(self, t: ti.i32):
        ti.loop_config(serialize=self.serial_levels)
        for e, g in ti.ndrange(self.N, self.model.ng):
            self._water_geom(t, e, g)

    @ti.kernel
    def k_aba_init(self, t: ti.i32):
        ti.loop_config(serialize=self.serial_levels)
        for e, b in ti.ndrange(self.N, self.model.nb):
            if ti.static(self.has_water):
                self._water_commit(t, e, b)
            self._aba_init(t, e, b, False)

    @ti.kernel
    def k_aba_levels(self, level: ti.i32, counts: ti.types.vector(ABA_LEVELS_PER_LAUNCH, ti.i32)):
        """Leaves-to-root pass over tree levels level, level-1, ... (one loop each, serial when ``serial_levels``;
        counts[k] bodies of level level-k, 0 past the root)."""
        for k in ti.static(range(ABA_LEVELS_PER_LAUNCH)):
            ti.loop_config(serialize=self.serial_levels)
            for e, i in ti.ndrange(self.N, counts[k]):
                self._aba_body(e, self.model.level_body[level - k, i])

    @ti.kernel
    def k_grips(self):
        """Grip forces: the test columns' bias changes, their responses, the free accelerations, the solve (one
        loop each; each reads only what earlier loops and kernels wrote)."""
        C = ti.static(3 * self.model.num_grips)
        ti.loop_config(serialize=self.serial_levels)
        for e, k in ti.ndrange(self.N, C):
            self._grip_test_up(e, k)
        ti.loop_config(serialize=self.serial_levels)
        for e, k in ti.ndrange(self.N, C):
            self._grip_test_down(e, k)
        ti.loop_config(serialize=self.serial_levels)
        for e in range(self.N):
            self._grip_free(e)
        ti.loop_config(serialize=self.serial_levels)
        for e in range(self.N):
            self._grip_solve(e)

    @ti.kernel
    def k_accelerations_integrate(self, t: ti.i32):
        """The root's acceleration, then the bodies', one loop per tree level (unrolled, as in ``k_kinematics``),
        then slot t+1 of the state."""
        m = self.model
        ti.loop_config(serialize=self.serial_levels)
        for e in range(self.N):
            self._aba_root_acc(e)
        for d in ti.static(range(1, m.num_levels)):
            ti.loop_config(serialize=self.serial_levels)
            for e, i in ti.ndrange(self.N, ti.static(len(m.levels[d]))):
                self._aba_acc_body(e, m.level_body[d, i])
        ti.loop_config(serialize=self.serial_levels)
        for e, k in ti.ndrange(self.N, m.nj):
            self._integrate_dof(t, e, k)
        ti.loop_config(serialize=self.serial_levels)
        for e in range(self.N):
            self._integrate_root(t, e)

    def step_launches(self, t: int, adjoint: bool = False) -> list:
        """The differentiable path of step t as a list of (kernel, args) launches, in order. ``adjoint``: only
        those with an adjoint (the contact flags come from the fast recompute then)."""
        m = self.model
        launches = [(self.k_kinematics, (t,))]
        if m.params.floor or m.has_pairs or m.has_bar:
            if not adjoint:
                launches.append((self.k_mark_contacts, ()))
            launches.append((self.k_contacts, ()))
        if self.water is not None and t % self.refresh_every == 0:
            if self.water.has_grid:
                launches.append((self.water.clear_sources, (t,)))
            launches.append((self.k_water, (t,)))
        launches.append((self.k_aba_init, (t,)))
        for d in range(m.num_levels - 1, 0, -ABA_LEVELS_PER_LAUNCH):
            counts = [len(m.levels[d - k]) if d - k > 0 else 0 for k in range(ABA_LEVELS_PER_LAUNCH)]
            launches.append((self.k_aba_levels, (d, counts)))
        if m.num_grips:
            launches.append((self.k_grips, ()))
        launches.append((self.k_accelerations_integrate, (t,)))
        if self.water is not None and self.water.has_grid:
            launches.extend(self.water.step_launches(t, m.params.dt))
        return launches

    def step_diff(self, t: int) -> None:
        """Step t -> t+1 through the differentiable kernels (same result as the fast path)."""
        for kernel, args in self.step_launches(t):
            kernel(*args)

    @ti.kernel
    def _zero_intermediate_grads(self):
        for e in range(self.N):
            self._zero_intermediate_grads_env(e)

    @ti.func
    def _zero_intermediate_grads_env(self, e):
        """Zero env e's gradients of the per-step intermediates (serial over its bodies)."""
        for b in range(self.model.nb):
            for f in ti.static(self._intermediate_vector_fields()):
                f.grad[e, b] = ti.Vector.zero(float, 3)
            for f in ti.static(self._intermediate_matrix_fields()):
                f.grad[e, b] = ti.Matrix.zero(float, 3, 3)
            for f in ti.static([self.D, self.u, self.tauj, self.arm, self.du]):
                f.grad[e, b] = 0.0
        for k in range(self.model.nv):
            self.qdd.grad[e, k] = 0.0
        if ti.static(self.model.num_grips):
            for k in range(3 * self.model.num_grips):
                self.t_dpn.grad[e, k] = ti.Vector.zero(float, 3)
                self.t_dpf.grad[e, k] = ti.Vector.zero(float, 3)
                for b in range(self.model.nb):
                    self.t_du.grad[e, k, b] = 0.0
                for h in range(self.model.num_grips):
                    self.t_resp.grad[e, k, h] = ti.Vector.zero(float, 3)
            for h in range(self.model.num_grips):
                self.grip_free.grad[e, h] = ti.Vector.zero(float, 3)
                self.grip_force.grad[e, h] = ti.Vector.zero(float, 3)
            self.dpn.grad[e] = ti.Vector.zero(float, 3)
            self.dpf.grad[e] = ti.Vector.zero(float, 3)

    def _intermediate_vector_fields(self):
        return [self.Sw, self.Sv, self.pw, self.w, self.v, self.cw, self.cv, self.pn, self.pf, self.Uw, self.Uv, self.aw,
                self.av, self.ext_f, self.ext_t, self.water_acc_f, self.water_acc_t]

    def _intermediate_matrix_fields(self):
        return [self.Rw, self.IA, self.IB, self.IC]

    def backward_step(self, t: int) -> None:
        """Reverse-mode through step t: recompute its body intermediates from slot t (fast path, which leaves
        every intermediate as the differentiable launches do), then run the adjoints of those launches.

        Gradients w.r.t. slot t+1 (``q.grad[t+1]`` ...) must be set, and with a water grid those of the sources
        of slot t zeroed (``water.zero_intermediate_grads``); they are propagated into slot t, the control
        fields and the model parameters (accumulated). Reads the water state of slot t only.
        """
        with runtime.compile_settings(cache_loop_invariant_global_vars=False):   # as ``steps``
            self._recompute_step(t)
        for kernel, args in reversed(self.step_launches(t, adjoint=True)):
            self.adjoint(kernel, *args)

    @staticmethod
    def adjoint(kernel, *args) -> None:
        """``kernel.grad(*args)``, compiled without the advanced IR passes for the ``LIGHT_ADJOINTS``."""
        if kernel.__name__ in LIGHT_ADJOINTS:
            with runtime.adjoint_compile():
                kernel.grad(*args)
        else:
            kernel.grad(*args)

    @ti.kernel
    def _diagnostics(self, t: ti.i32):
        m = self.model
        for e in range(self.N):
            self._kin_root(t, e)
            for b in range(1, m.nb):
                self._kin_body(t, e, b)
            for k in ti.static(range(12)):
                self.diag[e, k] = 0.0
            for b in range(m.nb):
                mass = m.mass[b] * m.mass_scale[None]
                R = self.Rw[e, b]
                com = self.pw[e, b] + mv(R, m.com[b])
                w = self.w[e, b]
                vcom = self._point_velocity(e, b, com)
                Iw = mm(mm(R, m.inertia[b] * m.mass_scale[None]), R.transpose())
                self.diag[e, 0] += 0.5 * mass * vcom.norm_sqr() + 0.5 * w.dot(mv(Iw, w))
                self.diag[e, 1] += -mass * m.gravity[None].dot(com)
                h = mass * vcom
                L = com.cross(h) + mv(Iw, w)
                for k in ti.static(range(3)):
                    self.diag[e, 2 + k] += h[k]
                    self.diag[e, 5 + k] += L[k]
                    self.diag[e, 8 + k] += mass * com[k]
                self.diag[e, 11] += mass
            for k in ti.static(range(3)):
                self.diag[e, 8 + k] /= self.diag[e, 11]

    def diagnostics(self, t: int) -> dict:
        """Per-env physics diagnostics of slot t: kinetic/potential energy [J], linear momentum [kg·m/s],
        angular momentum about the world origin [kg·m²/s], COM [m], total mass [kg]. Overwrites kinematics."""
        self._diagnostics(t)
        d = self.diag.to_numpy()
        return {"kinetic": d[:, 0], "potential": d[:, 1], "energy": d[:, 0] + d[:, 1], "momentum": d[:, 2:5],
                "angular_momentum": d[:, 5:8], "com": d[:, 8:11], "mass": d[:, 11]}

    # ------------------------------------------------------------------ state access
    def reset_all(self) -> None:
        """Every env to the model's reference pose (root at ``spec.root_pos``, joints 0, at rest)."""
        q0 = self.default_q()
        self.set_state(0, np.tile(q0, (self.N, 1)), np.zeros((self.N, self.model.nv)))
        self.tau.fill(0)
        self.target.fill(0)
        for f in (self.user_f, self.user_t, self.water_f, self.water_t):
            f.fill(0)

    def default_q(self) -> np.ndarray:
        """(nq,) reference configuration."""
        m = self.model
        q0 = np.zeros(m.nq)
        if m.floating:
            q0[:3] = m.spec.root_pos
            q0[3:7] = mat_to_quat(m.spec.root_rot)
        return q0

    def set_state(self, t: int, q, qd, envs=None) -> None:
        """Write q (n, nq) and qd (n, nv) into slot t for the listed envs (default all)."""
        q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
        allq, allqd = self.q.to_numpy(), self.qd.to_numpy()
        idx = np.arange(self.N) if envs is None else np.asarray(envs)
        allq[t, idx], allqd[t, idx] = q, qd
        self.q.from_numpy(allq)
        self.qd.from_numpy(allqd)

    @ti.kernel
    def _read_slot(self, src: ti.template(), t: ti.i32, out: ti.types.ndarray()):
        ti.loop_config(serialize=self.serial)
        for e, k in ti.ndrange(out.shape[0], out.shape[1]):
            out[e, k] = src[t, e, k]

    def _slot(self, src, t: int, width: int) -> np.ndarray:
        if not 0 <= t < self.T:
            raise ValueError(f"time slot {t} outside 0..{self.T - 1}")
        out = np.empty((self.N, width), dtype=runtime.numpy_real())
        self._read_slot(src, t, out)
        return out

    def get_q(self, t: int) -> np.ndarray:
        """(N, nq) copy of slot t (one launch, that slot only)."""
        return self._slot(self.q, t, self.model.nq)

    def get_qd(self, t: int) -> np.ndarray:
        """(N, nv) copy of slot t (one launch, that slot only)."""
        return self._slot(self.qd, t, self.model.nv)

    def set_control(self, tau=None, target=None) -> None:
        """Feed-forward torques and/or PD targets, each (N, nj)."""
        if tau is not None:
            self.tau.from_numpy(np.asarray(tau, dtype=runtime.numpy_real()).reshape(self.N, -1))
        if target is not None:
            self.target.from_numpy(np.asarray(target, dtype=runtime.numpy_real()).reshape(self.N, -1))

    def body_poses(self):
        """World body-frame positions (N, nb, 3) and rotations (N, nb, 3, 3) from the last kinematics pass."""
        return self.pw.to_numpy(), self.Rw.to_numpy()

    @ti.kernel
    def copy_slot(self, src: ti.i32, dst: ti.i32):
        """Copy state (and held water wrench) from slot src to slot dst."""
        ti.loop_config(serialize=self.serial)
        for e, k in ti.ndrange(self.N, self.model.nq):
            self.q[dst, e, k] = self.q[src, e, k]
        ti.loop_config(serialize=self.serial)
        for e, k in ti.ndrange(self.N, self.model.nv):
            self.qd[dst, e, k] = self.qd[src, e, k]
        ti.loop_config(serialize=self.serial)
        for e, b in ti.ndrange(self.N, self.model.nb):
            self.water_f[dst, e, b] = self.water_f[src, e, b]
            self.water_t[dst, e, b] = self.water_t[src, e, b]
