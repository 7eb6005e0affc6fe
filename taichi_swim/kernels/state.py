"""A batched ``State`` and ``Control`` in memory the user owns, and ``step`` from one state to the next.

``State`` is the one state type of the project: the fast path (``step``), the differentiable path
(``taichi_swim.kernels.autodiff.control_step``) and the envs all pass it around. Both hold torch tensors (on the
CPU for the CPU backend, on CUDA for CUDA) of the simulator's precision, leading env dimension N. Taichi kernels
read and write that memory in place, so ``state.q`` is the simulated data itself and ``state.numpy()`` gives
numpy views of it (no copy on the CPU)::

    sim = Simulator(model, num_envs=64)
    state, nxt, control = State.reference(sim), State.zeros(sim), Control.zeros(sim)
    control.target[:] = ...                   # or control.numpy()["target"][:] = ...
    step(sim, state, control, nxt, steps=10)  # nxt = state after 10 simulation steps (fast path)
    state, nxt = nxt, state

The simulator's time-slot fields are its internal scratch space for the steps in between: ``step`` loads the
state into slot 0 and the control into the control fields (``load``: one launch, two with a water grid), runs
the fast kernels (three launches per simulation step) and writes slot ``steps`` with its body poses into the
output (``store``: one launch, two with a water grid). With a water grid the State also holds the water's
surface, velocities and the body displacement already in the water, so a state is complete: stepping it twice
from a copy gives the same result twice. For gradients through steps use ``taichi_swim.kernels.autodiff``
(State in, State out, with autograd).

Units: q [m, quaternion wxyz, rad], qd [m/s (world), rad/s (root body frame), rad/s]; body poses and velocities
in the world frame, velocities of the body-frame origin; forces [N] and torques [N·m] in the world frame,
torques about the body-frame origin.
"""

from dataclasses import dataclass, fields

import numpy as np
import taichi as ti
import torch

from .. import runtime
from .dynamics import Simulator


def _torch_dtype():
    return torch.float64 if runtime.ensure_init().precision == "float64" else torch.float32


def _device() -> str:
    return "cuda" if runtime.ensure_init().arch in ("cuda", "gpu") and torch.cuda.is_available() else "cpu"


#: State fields of the water grid, in the order the kernels take them
WATER_FIELDS = ("water_eta", "water_u", "water_v", "water_disp_in")
#: a generalised coordinate beyond this magnitude (m or rad, or a non-finite one) marks a blown-up env
Q_LIMIT = 1e3


def _state_shapes(sim: Simulator) -> dict:
    m, N = sim.model, sim.N
    shapes = {"q": (N, m.nq), "qd": (N, m.nv), "body_pos": (N, m.nb, 3), "body_rot": (N, m.nb, 3, 3),
              "body_lin_vel": (N, m.nb, 3), "body_ang_vel": (N, m.nb, 3)}
    if sim.has_grid:
        R = sim.water.R
        shapes.update(water_eta=(N, R, R), water_u=(N, R + 1, R), water_v=(N, R, R + 1), water_disp_in=(N, R, R))
    return shapes


def _control_shapes(sim: Simulator) -> dict:
    m, N = sim.model, sim.N
    return {"tau": (N, max(m.nj, 1)), "target": (N, max(m.nj, 1)), "body_force": (N, m.nb, 3),
            "body_torque": (N, m.nb, 3)}


class _Arrays:
    """Common part of State and Control: named torch tensors, numpy views, shape and dtype checks."""

    def tensors(self) -> dict:
        """{name: tensor} of the fields that are set (a State without water grid has no water tensors)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    def numpy(self) -> dict:
        """Numpy views of the tensors (shared memory on the CPU: writing one changes the other)."""
        return {name: x.numpy() for name, x in self.tensors().items()}

    def clone(self):
        """A deep copy in new memory."""
        return type(self)(**{name: x.clone() for name, x in self.tensors().items()})

    def detach(self):
        """The same tensors cut from their autograd graphs (no copy)."""
        return type(self)(**{name: x.detach() for name, x in self.tensors().items()})

    def where(self, mask: torch.Tensor, other):
        """A new instance with ``other``'s rows where the (N,) bool ``mask`` is true, this one's elsewhere
        (differentiable in both)."""
        return type(self)(**{name: torch.where(mask.view(-1, *([1] * (x.dim() - 1))), getattr(other, name).to(x.dtype),
                                               x) for name, x in self.tensors().items()})

    @staticmethod
    def shapes(sim: Simulator) -> dict:
        """{tensor name: shape} for ``sim``."""
        raise NotImplementedError

    @classmethod
    def zeros(cls, sim: Simulator):
        """All zeros, for ``sim`` (a State's q too: not a valid pose until written; see ``State.reference``)."""
        return cls(**{k: torch.zeros(s, dtype=_torch_dtype(), device=_device()) for k, s in cls.shapes(sim).items()})

    def check(self, sim: Simulator) -> None:
        """Raise a ValueError naming the first tensor whose type, shape, dtype, device or layout does not fit."""
        dtype, kind, shapes = _torch_dtype(), type(self).__name__, self.shapes(sim)
        extra = [name for name in self.tensors() if name not in shapes]
        if extra:
            raise ValueError(f"{kind}.{extra[0]} is set, but the simulator has no water grid")
        for name, shape in shapes.items():
            x = getattr(self, name)
            if not isinstance(x, torch.Tensor):
                raise ValueError(f"{kind}.{name} must be a torch.Tensor, got {type(x).__name__}")
            if tuple(x.shape) != shape:
                raise ValueError(f"{kind}.{name} has shape {tuple(x.shape)}, the simulator needs {shape}")
            if x.dtype != dtype:
                raise ValueError(f"{kind}.{name} is {x.dtype}, the simulator runs in {dtype}")
            if x.device.type != _device():
                raise ValueError(f"{kind}.{name} is on {x.device}, the simulator needs {_device()}")
            if not x.is_contiguous():
                raise ValueError(f"{kind}.{name} is not contiguous (kernels write it in place)")


@dataclass(eq=False)
class State(_Arrays):
    """Batched articulated state of N envs (nq, nv, nb of the model)."""

    q: torch.Tensor
    """(N, nq) generalised coordinates: floating base [x, y, z, qw, qx, qy, qz], then joint angles"""
    qd: torch.Tensor
    """(N, nv) generalised velocities: root origin velocity (world), root angular velocity (body), joint rates"""
    body_pos: torch.Tensor
    """(N, nb, 3) world positions of the body frames [m], for q"""
    body_rot: torch.Tensor
    """(N, nb, 3, 3) world rotations of the body frames (body to world), for q"""
    body_lin_vel: torch.Tensor
    """(N, nb, 3) world velocity of each body-frame origin [m/s], for q and qd"""
    body_ang_vel: torch.Tensor
    """(N, nb, 3) world angular velocity of each body [rad/s], for q and qd"""
    water_eta: torch.Tensor | None = None
    """(N, R, R) water surface height above the rest depth per cell [m] (water grid only)"""
    water_u: torch.Tensor | None = None
    """(N, R+1, R) water velocity along x on the cells' x faces [m/s] (water grid only)"""
    water_v: torch.Tensor | None = None
    """(N, R, R+1) water velocity along y on the cells' y faces [m/s] (water grid only)"""
    water_disp_in: torch.Tensor | None = None
    """(N, R, R) body volume per cell area already displacing the water [m] (water grid only)"""

    shapes = staticmethod(_state_shapes)

    @classmethod
    def from_q(cls, sim: Simulator, q, qd=None) -> "State":
        """State of q (N, nq) and qd (N, nv) (default: at rest), with its body poses and velocities."""
        state = cls.zeros(sim)
        state.q[:] = torch.as_tensor(np.asarray(q), dtype=state.q.dtype)
        if qd is not None:
            state.qd[:] = torch.as_tensor(np.asarray(qd), dtype=state.qd.dtype)
        update_bodies(sim, state)
        return state

    @classmethod
    def reference(cls, sim: Simulator) -> "State":
        """Every env in the model's reference pose (root at ``spec.root_pos``, joints 0), at rest, in still water
        settled around the body."""
        state = cls.from_q(sim, np.tile(sim.default_q(), (sim.N, 1)))
        place(sim, state)
        return state

    def blown_up(self, qd_limit: float) -> torch.Tensor:
        """(N,) bool: envs with a non-finite entry, a coordinate beyond ``Q_LIMIT`` or a velocity beyond
        ``qd_limit`` [m/s or rad/s], or a non-finite water state."""
        bad = ~(self.q.abs() < Q_LIMIT).all(dim=1) | ~(self.qd.abs() < qd_limit).all(dim=1)
        for name in WATER_FIELDS:
            x = getattr(self, name)
            if x is not None:
                bad = bad | ~torch.isfinite(x).flatten(1).all(dim=1)
        return bad


@dataclass(eq=False)
class Control(_Arrays):
    """Batched control of N envs (nj joints, nb bodies). Torques and targets are in joint order (the model's
    DoFs after the floating base)."""

    tau: torch.Tensor
    """(N, nj) feed-forward joint torques [N·m] (torque control; added to the PD torque)"""
    target: torch.Tensor
    """(N, nj) PD position targets [rad] (position control)"""
    body_force: torch.Tensor
    """(N, nb, 3) external force on each body [N], world frame, applied at the body-frame origin"""
    body_torque: torch.Tensor
    """(N, nb, 3) external torque on each body [N·m], world frame"""

    shapes = staticmethod(_control_shapes)


@ti.kernel
def _load(sim: ti.template(), q: ti.types.ndarray(), qd: ti.types.ndarray(), tau: ti.types.ndarray(),
          target: ti.types.ndarray(), force: ti.types.ndarray(), torque: ti.types.ndarray()):
    """State into slot 0, control into the control fields."""
    ti.loop_config(serialize=sim.serial)
    for e in range(sim.N):
        for k in range(q.shape[1]):
            sim.q[0, e, k] = q[e, k]
        for k in range(qd.shape[1]):
            sim.qd[0, e, k] = qd[e, k]
        for k in range(tau.shape[1]):
            sim.tau[e, k] = tau[e, k]
            sim.target[e, k] = target[e, k]
        for b in range(force.shape[1]):
            sim.user_f[e, b] = ti.Vector([force[e, b, 0], force[e, b, 1], force[e, b, 2]])
            sim.user_t[e, b] = ti.Vector([torque[e, b, 0], torque[e, b, 1], torque[e, b, 2]])


@ti.kernel
def _copy_water(w: ti.template(), k: ti.i32, to_fields: ti.template(), eta: ti.types.ndarray(),
                u: ti.types.ndarray(), v: ti.types.ndarray(), disp_in: ti.types.ndarray()):
    """The water state between internal slot k of the grid and the flattened (1-D) arrays (``to_fields``: arrays
    into slot k). One flat index per array: 5x faster than indexing the arrays by (env, i, j)."""
    R = ti.static(w.R)
    ti.loop_config(serialize=w.serial)
    for e in range(w.E):
        for f, a, cols in ti.static(((w.eta, eta, R), (w.disp_in, disp_in, R), (w.u, u, R), (w.v, v, R + 1))):
            n = ti.static(f.shape[2] * f.shape[3])
            for ij in range(n):
                if ti.static(to_fields):
                    f[k, e, ij // cols, ij % cols] = a[e * n + ij]
                else:
                    a[e * n + ij] = f[k, e, ij // cols, ij % cols]


@ti.kernel
def _bodies(sim: ti.template(), t: ti.i32, from_arrays: ti.template(), q: ti.types.ndarray(),
            qd: ti.types.ndarray(), pos: ti.types.ndarray(), rot: ti.types.ndarray(), lin: ti.types.ndarray(),
            ang: ti.types.ndarray()):
    """Body kinematics of slot t into the output arrays, and slot t's q, qd into ``q``, ``qd``
    (``from_arrays``: the other way round, ``q``, ``qd`` into slot t first)."""
    ti.loop_config(serialize=sim.serial)
    for e in range(sim.N):
        for k in range(q.shape[1]):
            if ti.static(from_arrays):
                sim.q[t, e, k] = q[e, k]
            else:
                q[e, k] = sim.q[t, e, k]
        for k in range(qd.shape[1]):
            if ti.static(from_arrays):
                sim.qd[t, e, k] = qd[e, k]
            else:
                qd[e, k] = sim.qd[t, e, k]
        sim._kin_root(t, e)
        for b in range(1, sim.model.nb):
            sim._kin_body(t, e, b)
        for b in range(sim.model.nb):
            R = sim.Rw[e, b]
            v = sim._point_velocity(e, b, sim.pw[e, b])
            w = sim.w[e, b]
            for i in ti.static(range(3)):
                pos[e, b, i] = sim.pw[e, b][i]
                lin[e, b, i] = v[i]
                ang[e, b, i] = w[i]
                for j in ti.static(range(3)):
                    rot[e, b, i, j] = R[i, j]


def _water(state: State) -> list:
    """The state's water tensors, flattened (views: ``State.check`` demands contiguous tensors)."""
    return [getattr(state, name).detach().view(-1) for name in WATER_FIELDS]


def load(sim: Simulator, state: State, control: Control) -> None:
    """Internal: ``state`` into the simulator's slot 0 (and the water grid's), ``control`` into its control
    fields. Tensors are read as values (detached)."""
    _load(sim, state.q.detach(), state.qd.detach(), control.tau.detach(), control.target.detach(),
          control.body_force.detach(), control.body_torque.detach())
    if sim.has_grid:
        _copy_water(sim.water, 0, True, *_water(state))


def store(sim: Simulator, t: int, out: State) -> State:
    """Internal: slot ``t`` of the simulator (and the water grid's matching slot) into ``out`` with its body poses
    and velocities; returns ``out``."""
    _bodies(sim, int(t), False, out.q, out.qd, out.body_pos, out.body_rot, out.body_lin_vel, out.body_ang_vel)
    if sim.has_grid:
        _copy_water(sim.water, int(t) * sim.water.S, False, *_water(out))
    return out


def update_bodies(sim: Simulator, state: State) -> None:
    """Recompute ``state``'s body poses and velocities from its q and qd (after editing them by hand)."""
    state.check(sim)
    _bodies(sim, 0, True, state.q, state.qd, state.body_pos, state.body_rot, state.body_lin_vel,
            state.body_ang_vel)


def place(sim: Simulator, state: State, env_mask=None) -> None:
    """After writing q and qd of some envs by hand (a reset): recompute every env's body poses and velocities,
    and with a water grid make still water around the bodies of the envs where ``env_mask`` (N,) is true
    (None: all): a flat surface raised by the displaced volume, counted as already displaced, so that placing a
    body makes no wave. The other envs' water is kept."""
    update_bodies(sim, state)
    if not sim.has_grid:
        return
    mask = np.ones(sim.N, dtype=bool) if env_mask is None else np.asarray(env_mask, dtype=bool)
    _copy_water(sim.water, 0, True, *_water(state))
    sim.water.reset(mask)
    sim.settle_water(mask)
    _copy_water(sim.water, 0, False, *_water(state))


def step(sim: Simulator, state: State, control: Control, out: State, steps: int = 1) -> State:
    """Advance every env ``steps`` simulation steps (fast path, not differentiable) from ``state`` under
    ``control`` (held over the steps) and write the result into ``out`` (may be ``state`` itself); returns ``out``.

    Raises ValueError for tensors of the wrong shape, dtype or device, a non-finite control, more steps than
    the simulator's time slots (``sim.T - 1``), or with grid water a count that ends inside a water-refresh
    interval. Envs whose new state is non-finite or absurdly fast are listed by
    ``out.blown_up(qd_limit)`` (the caller resets them).
    """
    if not (isinstance(steps, (int, np.integer)) and 1 <= steps <= sim.T - 1):
        raise ValueError(f"steps must be an integer in 1..{sim.T - 1} (the simulator's time slots), got {steps!r}")
    sim.check_steps(0, int(steps))            # before anything is loaded: a refused step writes nothing
    state.check(sim)
    out.check(sim)
    control.check(sim)
    check_finite(control)
    load(sim, state, control)
    sim.steps(0, int(steps))
    return store(sim, int(steps), out)


def check_finite(control: Control) -> None:
    """Raise a ValueError naming the first control tensor with a NaN or inf."""
    total = sum(x.detach().sum() for x in control.tensors().values())    # NaN or inf in any entry shows
    if not np.isfinite(float(total)):
        bad = next((name for name, x in control.tensors().items() if not bool(torch.isfinite(x).all())), None)
        raise ValueError(f"Control.{bad} contains NaN or inf" if bad else "Control's entries are too large: "
                         "their sum overflows")
