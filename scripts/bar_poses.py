"""Make ``taichi_swim/assets/humanoid_bar_poses.npz``: the high bar's 8 start poses and its maximum per-step reward.

As the thesis made its poses (section 3.2.2, Fig. 3.4: forces applied in MuJoCo's simulate tool until the body
spun about the bar, paused at the poses, joint positions copied), in this simulator: the body starts in the
model's zero pose turned about the bar so that its centre of mass hangs below the grips and settles (pose 0,
hanging); a horizontal force on the torso then turns it about the bar, 45 degrees at a time, holding each angle
until the body is at rest, and the joint positions are saved (velocities zero). Motors are off; the joints keep
the model's passive stiffness and damping.

The maximum per-step reward (thesis eq. 3.1, the body straight in a handstand on the bar) is the largest sum of
the body origins' heights above the bar over poses within the joint ranges with both hands at their grips
(SLSQP from the top pose).

    python scripts/bar_poses.py            # writes the file (about 2 minutes)
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import minimize

from taichi_swim import runtime
from taichi_swim.envs.bar import BAR_HEIGHT, POSES_FILE, bar_model, com_angle, forward, hanging_start
from taichi_swim.kernels.articulation import Model, SimParams
from taichi_swim.kernels.dynamics import Simulator
from taichi_swim.kernels.state import Control, State, place, step
from taichi_swim.model.mjcf import _quat_mat

NUM_POSES = 8
SETTLE_S = 4.0          # seconds at each angle
HOLD_STIFFNESS = 6000.0  # N per rad of angle error, tangential at the torso
HOLD_DAMPING = 300.0    # N·s/m on the torso's velocity (brings the body to rest)


def spin_poses(mj, grips, dt: float, log=print) -> tuple[np.ndarray, np.ndarray]:
    spec = mj.spec
    model = Model(spec, SimParams(dt=dt, position_control=False, floor=False), grips=grips)
    sim = Simulator(model, 1, time_len=11)
    centre = (grips.bar_from + grips.bar_to) / 2
    state = State.from_q(sim, hanging_start(mj, centre)[None])
    place(sim, state)
    nxt = State.zeros(sim)
    control = Control.zeros(sim)
    poses, angles = [], []
    target = 0.0
    for k in range(NUM_POSES):
        target = 2 * np.pi * k / NUM_POSES
        for _ in range(int(SETTLE_S / (10 * dt))):
            q = state.q[0].numpy()
            angle, com = com_angle(spec, q, centre)
            error = (target - angle + np.pi) % (2 * np.pi) - np.pi
            rel = com - centre
            tangent = np.array([-rel[2], 0.0, rel[0]]) / max(np.hypot(rel[0], rel[2]), 1e-6)   # d(com)/d(angle)
            force = HOLD_STIFFNESS * error * tangent - HOLD_DAMPING * state.body_lin_vel[0, 0].numpy()
            control.body_force[0, 0] = torch_tensor(force)
            step(sim, state, control, nxt, 10)
            state, nxt = nxt, state
        q = state.q[0].numpy().copy()
        angle, _ = com_angle(spec, q, centre)
        speed = float(np.abs(state.qd[0].numpy()).max())
        poses.append(q)
        angles.append(angle)
        log(f"pose {k}: COM angle {np.degrees(angle):7.1f} deg (target {np.degrees(target):5.1f}), "
            f"max |qd| at save {speed:.3f}")
    return np.array(poses), np.array(angles)


def torch_tensor(x):
    import torch
    return torch.as_tensor(x)


def max_step_reward(mj, starts: np.ndarray, limits: bool = True) -> tuple[float, np.ndarray]:
    """Largest sum of body-origin heights above the bar with both grips held and the joints in range (``limits``),
    the best of SLSQP runs from each start pose."""
    spec = mj.spec
    origin_body = mj.body_origin[:, 0].astype(int)
    offset = mj.body_origin[:, 1:]

    def unpack(x):
        q = np.concatenate([x[:3], [1.0, 0, 0, 0], x[6:]])
        angle = np.linalg.norm(x[3:6])
        axis = x[3:6] / angle if angle > 1e-12 else np.array([1.0, 0, 0])
        q[3:7] = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])
        return q

    def heights(x):
        P, R = forward(spec, unpack(x))
        return np.array([P[b][2] + (R[b] @ o)[2] for b, o in zip(origin_body, offset)]) - BAR_HEIGHT

    def grip(x):
        P, R = forward(spec, unpack(x))
        return np.concatenate([P[b] + R[b] @ c - a for b, c, a in zip(mj.grip_body, mj.grip_point, mj.grip_anchor)])

    bounds = [(None, None)] * 6 + ([(lo, hi) for lo, hi in zip(spec.joint_lower[1:], spec.joint_upper[1:])]
                                   if limits else [(None, None)] * spec.num_dofs)
    best, best_q = -np.inf, None
    for start_q in starts:
        x0 = np.concatenate([start_q[:3], rotvec(_quat_mat(start_q[3:7])), start_q[7:]])
        res = minimize(lambda x: -heights(x).sum(), x0, method="SLSQP", bounds=bounds,
                       constraints=[{"type": "eq", "fun": grip}], options={"maxiter": 500, "ftol": 1e-10})
        if res.success and np.abs(grip(res.x)).max() < 1e-6 and heights(res.x).sum() > best:
            best, best_q = float(heights(res.x).sum()), unpack(res.x)
    if best_q is None:
        raise RuntimeError("the handstand optimisation failed from every start pose")
    return best, best_q


def rotvec(R):
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * np.sin(angle))
    return axis * angle


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(POSES_FILE), help="output .npz")
    args = parser.parse_args()
    runtime.init(precision="float64", num_threads=1)
    mj, grips = bar_model()
    from taichi_swim.envs.bar import BarConfig
    t0 = time.time()
    poses, angles = spin_poses(mj, grips, BarConfig().dt)
    best, handstand = max_step_reward(mj, poses)
    free, _ = max_step_reward(mj, poses, limits=False)
    print(f"max per-step reward (handstand within the joint ranges): {best:.3f}; without the ranges: {free:.3f}; "
          f"{time.time() - t0:.0f} s")
    np.savez(args.out, q=poses, angle=angles, max_step_reward=best, handstand_q=handstand)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
