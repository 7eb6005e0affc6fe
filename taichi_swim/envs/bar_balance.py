"""A model-based balance controller for the high bar: LQR about a handstand equilibrium.

The body on the bar keeps one unactuated rotation (about the bar) and the grips' loop: 23 coordinates (root position,
root rotation, 17 joints) on a 17-dimensional manifold where both hands are at their grips. ``BalanceController``

1. finds a handstand at rest that is an equilibrium (``handstand_equilibrium``): the maximum reward's pose with every
   joint ``margin`` inside its range (a joint on its range's end would make the dynamics non-smooth there), the
   loop closed again by the root and the arms, turned about the bar until the centre of mass is straight above it,
   and the torques that hold it (bounded least squares on the next control step's joint rates);
2. linearises one control step of the simulator there (``linearise``): central differences along an orthonormal
   basis of the manifold's tangent space, for the positions and the velocities, and along each action, all in one
   batched step, giving ``z' = A z + B (a - a0)`` in reduced coordinates z (34,);
3. solves the discrete Riccati equation for the gain K and the cost-to-go z'Pz.

``controller(q, qd)`` gives the actions ``a0 - K z`` of states (N, nq), (N, nv), clipped to [-1, 1] (``unclipped``:
before the clip); ``value`` their cost-to-go, small inside the region it recovers from. It is the bar's reference for
what balancing takes: ``benchmarks/bench_bar_lqr.py`` measures it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.linalg import solve_discrete_are
from scipy.optimize import least_squares, lsq_linear
from scipy.spatial.transform import Rotation

from .. import runtime
from ..kernels.state import Control, State, place, step
from .bar import BAR_HEIGHT, BarConfig, BarVectorEnv, com_angle, forward


def _rotation(quat_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(quat_wxyz, scalar_first=True)


def to_tangent(q: np.ndarray, qd: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """(N, 46) offsets of states (N, nq), (N, nv) from coordinates q0 (nq,): root position (world) [m], root rotation
    (rotation vector in q0's root frame) [rad], joint angles [rad], then qd as it is."""
    dp = q[:, :3] - q0[:3]
    dth = (_rotation(q0[3:7]).inv() * _rotation(q[:, 3:7])).as_rotvec()
    return np.concatenate([dp, dth, q[:, 7:] - q0[7:], qd], axis=1)


def from_tangent(x: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The states (q (N, nq), qd (N, nv)) of tangent offsets x (N, 46) from q0: the inverse of ``to_tangent``."""
    nv = x.shape[1] // 2
    q = np.empty((len(x), len(q0)))
    q[:, :3] = q0[:3] + x[:, :3]
    q[:, 3:7] = (_rotation(q0[3:7]) * Rotation.from_rotvec(x[:, 3:6])).as_quat(scalar_first=True)
    q[:, 7:] = q0[7:] + x[:, 6:nv]
    return q, x[:, nv:].copy()


class _Stepper:
    """One control step of a batch of bar states under given actions, on the fast path (no env bookkeeping)."""

    def __init__(self, config: BarConfig, num_envs: int):
        self.env = BarVectorEnv(num_envs, config=config)
        self.state, self.next = State.zeros(self.env.sim), State.zeros(self.env.sim)
        self.control = Control.zeros(self.env.sim)
        self.max_torque = torch.as_tensor(self.env.max_torque)

    def __call__(self, q: np.ndarray, qd: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(q)
        dtype = self.state.q.dtype
        self.state.q[:n] = torch.as_tensor(q, dtype=dtype)
        self.state.qd[:n] = torch.as_tensor(qd, dtype=dtype)
        place(self.env.sim, self.state)
        self.control.tau[:n] = (torch.as_tensor(np.clip(actions, -1, 1)) * self.max_torque).to(dtype)
        step(self.env.sim, self.state, self.control, self.next, self.env.config.control_skip)
        return self.next.q[:n].double().numpy().copy(), self.next.qd[:n].double().numpy().copy()

    def close(self):
        self.env.close()


def _grip_points(env: BarVectorEnv, q: np.ndarray) -> np.ndarray:
    """(6,) both grip points of coordinates q (nq,) [m]."""
    P, R = forward(env.model_spec, q)
    return np.concatenate([P[b] + R[b] @ c for b, c in zip(env.mjcf.grip_body, env.mjcf.grip_point)])


def handstand_equilibrium(stepper: _Stepper, margin: float = 0.05, iterations: int = 8):
    """Coordinates q0 (nq,) of a handstand at rest with the COM straight above the bar, every joint ``margin`` [rad]
    inside its range, and the actions a0 (nj,) that hold it; also the largest joint rate [rad/s] left after one
    control step from rest under a0 (the equilibrium's residual)."""
    env = stepper.env
    spec, centre = env.model_spec, env.bar_centre.numpy()
    handstand = env._reset_poses[-1]
    lower, upper = env.lower + margin, env.upper - margin
    joints = np.clip(handstand[7:], lower, upper)
    # the shoulders and elbows close the loop through the bar with the root's pose
    arm = np.array([k for k, name in enumerate(spec.dof_names) if "shoulder" in name or "elbow" in name])
    anchors = env.grip_anchor.numpy().ravel()

    def pose(v):   # v: root position (3), root rotation change (3, world), arm joints (6)
        q = handstand.copy()
        q[:3] = v[:3]
        q[3:7] = (Rotation.from_rotvec(v[3:6]) * _rotation(handstand[3:7])).as_quat(scalar_first=True)
        q[7:] = joints
        q[7 + arm] = v[6:]
        return q

    def residual(v):   # grips closed (weighted), arms near the clipped handstand's
        return np.concatenate([1e3 * (_grip_points(env, pose(v)) - anchors), v[6:] - joints[arm]])

    v0 = np.concatenate([handstand[:3], np.zeros(3), joints[arm]])
    bounds = (np.r_[np.full(6, -np.inf), lower[arm]], np.r_[np.full(6, np.inf), upper[arm]])
    q0 = pose(least_squares(residual, v0, bounds=bounds, xtol=1e-12, ftol=1e-12).x)
    for _ in range(3):   # turn about the bar (its axis is y) until the COM is straight above it
        _, com = com_angle(spec, q0, centre)
        turn = Rotation.from_rotvec([0.0, -np.arctan2(com[0] - centre[0], com[2] - centre[2]), 0.0])
        q0[:3] = centre + turn.apply(q0[:3] - centre)
        q0[3:7] = (turn * _rotation(q0[3:7])).as_quat(scalar_first=True)
    nj, nv = env.nj, env.model.nv
    a0, h = np.zeros(nj), 1e-4
    for _ in range(iterations):   # the joint rates after one step from rest are linear in the actions
        _, qd = stepper(np.repeat(q0[None], nj + 1, 0), np.zeros((nj + 1, nv)), np.vstack([a0, a0 + h * np.eye(nj)]))
        response = (qd[1:] - qd[0]).T / h
        system = np.vstack([response, 1e-2 * np.eye(nj)])
        a0 = a0 + lsq_linear(system, np.r_[-qd[0], np.zeros(nj)], bounds=(-1 - a0, 1 - a0)).x
    _, qd = stepper(q0[None], np.zeros((1, nv)), a0[None])
    return q0, a0, float(np.abs(qd).max())


def grip_tangent_basis(env: BarVectorEnv, q0: np.ndarray) -> np.ndarray:
    """(23, 17) orthonormal basis of the coordinate offsets (``to_tangent``'s first 23) that keep both hands at their
    grips to first order: the null space of the grip points' Jacobian (central differences)."""
    n, h = env.model.nv, 1e-7
    jac = np.zeros((6, n))
    for i in range(n):
        x = np.zeros((2, 2 * n))
        x[0, i], x[1, i] = h, -h
        q, _ = from_tangent(x, q0)
        jac[:, i] = (_grip_points(env, q[0]) - _grip_points(env, q[1])) / (2 * h)
    return np.linalg.svd(jac)[2][6:].T


def linearise(stepper: _Stepper, q0: np.ndarray, a0: np.ndarray, basis: np.ndarray, eps: float):
    """A (2k, 2k), B (2k, nj) of one control step about the state (q0, rest) under a0, in reduced coordinates
    z = (basisᵀ position offset, basisᵀ velocity) with k = basis.shape[1]: central differences of step ``eps``,
    2 (2k + nj) states in one batched step."""
    k, nj, nv = basis.shape[1], len(a0), basis.shape[0]
    n = 2 * (2 * k + nj)
    x, actions = np.zeros((n, 2 * nv)), np.tile(a0, (n, 1))
    for i in range(k):
        for sign, row in ((1, 2 * i), (-1, 2 * i + 1)):
            x[row, :nv] = sign * eps * basis[:, i]
            x[2 * k + row, nv:] = sign * eps * basis[:, i]
    for j in range(nj):
        actions[4 * k + 2 * j, j] += eps
        actions[4 * k + 2 * j + 1, j] -= eps
    q, qd = from_tangent(x, q0)
    y = to_tangent(*stepper(q, qd, actions), q0)
    z = np.concatenate([y[:, :nv] @ basis, y[:, nv:] @ basis], axis=1)
    jac = ((z[0::2] - z[1::2]) / (2 * eps)).T
    return jac[:, :2 * k], jac[:, 2 * k:]


@dataclass
class BalanceWeights:
    """LQR cost weights: per-step cost z_pos² · position + z_vel² · velocity + |a - a0|² · action."""

    position: float = 1.0
    velocity: float = 10.0
    action: float = 1.0


class BalanceController:
    """LQR that holds the bar's handstand (see the module docstring), for envs of ``config`` (its dt, control
    steps, arm gear and masses) in a float64 simulation."""

    def __init__(self, config: BarConfig | None = None, weights: BalanceWeights | None = None, margin: float = 0.05):
        if runtime.ensure_init().precision != "float64":
            raise RuntimeError("BalanceController needs a float64 simulation (taichi_swim.init(precision='float64')): "
                               "in float32 the grips' drift correction turns position rounding into velocity errors of "
                               "~1e-4 m/s per step, which swamp the finite differences of the linearisation")
        config = config or BarConfig()
        self.weights = weights or BalanceWeights()
        stepper = _Stepper(config, 2 * (2 * 17 + 17))
        try:
            env = stepper.env
            self.q0, self.a0, self.residual = handstand_equilibrium(stepper, margin)
            self.basis = grip_tangent_basis(env, self.q0)
            self.A, self.B = linearise(stepper, self.q0, self.a0, self.basis, eps=1e-6)
            self.equilibrium_reward = self._reward(env, self.q0)
            self.bar_centre = env.bar_centre.numpy().astype(np.float64)
        finally:
            stepper.close()
        k = self.basis.shape[1]
        w = self.weights
        Q = np.diag(np.r_[np.full(k, w.position), np.full(k, w.velocity)])
        R = w.action * np.eye(self.B.shape[1])
        self.P = solve_discrete_are(self.A, self.B, Q, R)
        self.K = np.linalg.solve(R + self.B.T @ self.P @ self.B, self.B.T @ self.P @ self.A)

    @staticmethod
    def _reward(env: BarVectorEnv, q: np.ndarray) -> float:
        state = State.zeros(env.sim)
        state.q[:] = torch.as_tensor(q, dtype=state.q.dtype)
        place(env.sim, state)
        return float((env.body_origins(state)[0, :, 2] - BAR_HEIGHT).sum())

    def reduced(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """(N, 34) reduced coordinates of states (N, nq), (N, nv) about the equilibrium."""
        x = to_tangent(np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64), self.q0)
        n = self.basis.shape[0]
        return np.concatenate([x[:, :n] @ self.basis, x[:, n:] @ self.basis], axis=1)

    def value(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """(N,) cost-to-go z'Pz of the states under this controller (the linear model's)."""
        z = self.reduced(q, qd)
        return np.einsum("ni,ij,nj->n", z, self.P, z)

    def turning(self, rates) -> tuple[np.ndarray, np.ndarray]:
        """States (q (N, nq), qd (N, nv)) at the equilibrium with the body turning rigidly about the bar (the y axis)
        at ``rates`` (N,) [rad/s]."""
        rates = np.asarray(rates, dtype=np.float64)
        omega = np.zeros((len(rates), 3))
        omega[:, 1] = rates
        qd = np.zeros((len(rates), len(self.q0) - 1))
        qd[:, :3] = np.cross(omega, self.q0[:3] - self.bar_centre)
        qd[:, 3:6] = _rotation(self.q0[3:7]).inv().apply(omega)   # the root's angular velocity is in its own frame
        return np.repeat(self.q0[None], len(rates), 0), qd

    def unclipped(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """(N, nj) the feedback's actions a0 - K z before the motors' bounds (|a| > 1 where the motors saturate)."""
        return self.a0 - self.reduced(q, qd) @ self.K.T

    def __call__(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """(N, nj) actions a0 - K z, clipped to [-1, 1]."""
        return np.clip(self.unclipped(q, qd), -1.0, 1.0)
