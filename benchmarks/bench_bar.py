"""The high bar against MuJoCo on the same cores, and the grips' accuracy (taichi_swim/HumanoidBar-v0).

Prints, with the CPU calibration beside the timings:

* control steps/s of the batched bar env (``gymnasium.make_vec``'s env, all envs together, random actions,
  observation and reward included) with ``--workers`` processes of one Taichi thread, against MuJoCo's
  ``rollout`` of the same MJCF (its connect equalities and contacts, RK4 at 3 ms, 5 steps per control step) on
  ``--workers`` threads, at each ``--envs``, one run, as a ratio (the issue's goal: >= 2x);
* the hands' largest distance from their grip points over ``--seconds`` of random maximum torques (switched every
  control step) on 64 envs, and whether anything went non-finite (goal: < 2 mm, none);
* the energy drift of a passive swing over 30 s without joint damping (released at the 45 degree start pose).

    python benchmarks/bench_bar.py --envs 64 256 --workers 2
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from calibration import describe  # noqa: E402

CONTROL_STEPS = 100


def ours(num_envs: int, workers: int) -> float:
    """Control steps/s (all envs) of the bar env with random actions."""
    import taichi_swim.envs  # noqa: F401
    from taichi_swim.envs.make import make_env
    env = make_env("taichi_swim/HumanoidBar-v0", num_envs, workers=workers)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (CONTROL_STEPS, num_envs, env.single_action_space.shape[0])).astype(np.float32)
    env.reset(seed=0)
    for a in actions[:5]:          # compile and warm up
        env.step(a)
    t = time.perf_counter()
    for a in actions:
        env.step(a)
    elapsed = time.perf_counter() - t
    env.close()
    return CONTROL_STEPS * num_envs / elapsed


def mujoco_rollout(num_envs: int, threads: int) -> float:
    """Control steps/s (all envs) of MuJoCo's rollout of the same file from the start poses, random controls."""
    import mujoco
    from mujoco.rollout import Rollout

    from taichi_swim.envs.bar import MODEL_FILE, load_poses
    model = mujoco.MjModel.from_xml_path(str(MODEL_FILE))
    data = mujoco.MjData(model)
    poses = load_poses()["q"]
    size = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    start = np.empty((num_envs, size))
    for i in range(num_envs):
        data.qpos[:] = poses[i % len(poses)]      # same joint order (tests/test_bar.py checks the names)
        data.qvel[:] = 0
        mujoco.mj_forward(model, data)
        mujoco.mj_getState(model, data, start[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    rng = np.random.default_rng(0)
    ctrl = rng.uniform(-0.4, 0.4, (CONTROL_STEPS, num_envs, model.nu))
    datas = [mujoco.MjData(model) for _ in range(threads)]
    out = np.empty((num_envs, 5, size))
    with Rollout(nthread=threads if threads > 1 else 0) as pool:
        def episode(steps):
            state = start.copy()
            for c in ctrl[:steps]:
                pool.rollout(model, datas, state, np.repeat(c[:, None, :], 5, axis=1), nstep=5, state=out)
                state = np.ascontiguousarray(out[:, -1])
        episode(5)
        t = time.perf_counter()
        episode(CONTROL_STEPS)
        elapsed = time.perf_counter() - t
    return CONTROL_STEPS * num_envs / elapsed


def grip_accuracy(seconds: float, num_envs: int = 64) -> tuple[float, bool]:
    """(largest hand-to-grip distance [m], all finite) over ``seconds`` of random maximum torques."""
    from taichi_swim.envs.bar import BarConfig, bar_model, load_poses
    from taichi_swim.kernels.articulation import Model, SimParams
    from taichi_swim.kernels.dynamics import Simulator
    mj, grips = bar_model()
    skip = BarConfig().control_skip
    sim = Simulator(Model(mj.spec, SimParams(dt=BarConfig().dt, position_control=False, floor=False), grips=grips),
                    num_envs, time_len=skip + 1)
    poses = load_poses()["q"]
    sim.set_state(0, poses[np.arange(num_envs) % len(poses)], np.zeros((num_envs, sim.model.nv)))
    rng = np.random.default_rng(1)
    worst, finite = 0.0, True
    for _ in range(int(seconds / (skip * BarConfig().dt))):
        sim.set_control(tau=rng.choice([-1.0, 1.0], (num_envs, sim.model.nj)) * mj.spec.joint_max_torque[1:])
        sim.steps(0, skip)
        sim.copy_slot(skip, 0)
        sim.kinematics(0)
        pw, Rw = sim.body_poses()
        for b, c, a in zip(mj.grip_body, mj.grip_point, mj.grip_anchor):
            worst = max(worst, float(np.linalg.norm(pw[:, b] + np.einsum("nij,j->ni", Rw[:, b], c) - a, axis=1).max()))
        finite &= bool(np.isfinite(pw).all())
    return worst, finite


def energy_drift(seconds: float = 30.0) -> tuple[float, float, float]:
    """(energy at release, its largest gain, its loss after ``seconds``) [J] of a passive undamped swing."""
    from taichi_swim.envs.bar import BarConfig, bar_model, load_poses
    from taichi_swim.kernels.articulation import Model, SimParams
    from taichi_swim.kernels.dynamics import Simulator
    mj, grips = bar_model()
    spec = dataclasses.replace(mj.spec, joint_damping=np.zeros(mj.spec.num_bodies))
    skip = BarConfig().control_skip
    sim = Simulator(Model(spec, SimParams(dt=BarConfig().dt, position_control=False, floor=False), grips=grips), 1,
                    time_len=skip + 1)

    def energy():
        d = sim.diagnostics(0)
        return float(d["energy"][0] + 0.5 * (spec.joint_stiffness[1:] * sim.get_q(0)[0, 7:] ** 2).sum())
    sim.set_state(0, load_poses()["q"][1:2], np.zeros((1, sim.model.nv)))
    e0 = energy()
    trace = []
    for _ in range(int(seconds / (skip * BarConfig().dt))):
        sim.steps(0, skip)
        sim.copy_slot(skip, 0)
        trace.append(energy())
    return e0, max(trace) - e0, e0 - trace[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--workers", type=int, default=2, help="our env processes = MuJoCo's rollout threads")
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds of the grip check")
    args = parser.parse_args()
    from taichi_swim import runtime
    runtime.init(num_threads=1)
    print(describe())
    print(f"\ncontrol steps/s, all envs together ({args.workers} processes x 1 Taichi thread vs MuJoCo rollout on "
          f"{args.workers} threads; 0.015 s control steps)")
    print(f"{'envs':>6} {'taichi_swim':>12} {'MuJoCo':>10} {'ratio':>7}")
    for n in args.envs:
        a, b = ours(n, args.workers), mujoco_rollout(n, args.workers)
        print(f"{n:6d} {a:12.0f} {b:10.0f} {a / b:7.2f}")
    print(describe())
    worst, finite = grip_accuracy(args.seconds)
    print(f"\n{args.seconds:.0f} s of random maximum torques on 64 envs: largest hand-to-grip distance "
          f"{worst * 1000:.2f} mm (goal < 2 mm), all finite: {finite}")
    e0, gain, loss = energy_drift()
    print(f"passive undamped swing from 45 deg, 30 s: energy {e0:.1f} J at release, largest gain {gain:+.3f} J, "
          f"lost after 30 s {loss:.2f} J")


if __name__ == "__main__":
    main()
