"""Can the body hold a handstand on the bar? A linear-quadratic regulator from the simulator's own linearisation.

``taichi_swim.envs.bar_balance.BalanceController`` finds a handstand equilibrium (every joint inside its range, the
centre of mass straight above the bar), linearises one control step there by central differences on the grips'
manifold and solves the Riccati equation. This script prints the equilibrium (its reward as a fraction of the
maximum per-step reward, the torques that hold it, the residual), the linear model's stability with and without
the feedback, then plays the controller in the env for a whole episode (500 control steps, 7.5 s):

- from the handstand start pose (pose 8, at rest, with the env's joint-rate noise), ``--envs`` episodes;
- pushed: from the equilibrium with the whole body turning about the bar at each ``--pushes`` rate [rad/s], to
  find the largest swing it catches, and the cost-to-go z'Pz of those starts.

Per case: the episode's mean per-step reward as a fraction of the maximum (the bar's goal: >= 80 % over the 8
start poses), its lowest step, the largest action the feedback asks for in the first 20 steps before the motors'
bounds clip it, and whether the COM stayed above the bar. Time and a CPU calibration beside.

    python benchmarks/bench_bar_lqr.py [--envs 8] [--pushes 0.01 0.02 0.05 0.1 0.5] [--margin 0.05] [--weights 1 10 1]
        [--mass-scale 1] [--arm-gear 100]
"""
import argparse
import time

import numpy as np

from calibration import describe as describe_cpu


def play(env, controller, q, qd) -> dict:
    """One episode of the controller in ``env`` from states q (N, nq), qd (N, nv): per-step reward fractions (T, N),
    COM heights above the bar (T, N) and the largest unclipped action of the first 20 steps (N,)."""
    import torch
    from taichi_swim.kernels.state import place
    env.reset(seed=0, options={"pose": 8})
    env.state.q[:] = torch.as_tensor(q, dtype=env.state.q.dtype)
    env.state.qd[:] = torch.as_tensor(qd, dtype=env.state.qd.dtype)
    place(env.sim, env.state)
    fractions, com, blown = [], [], np.zeros(env.num_envs, dtype=bool)
    demand = np.zeros(env.num_envs)
    for t in range(env.config.episode_length):
        actions = controller.unclipped(env.state.q.numpy(), env.state.qd.numpy())
        if t < 20:
            demand = np.maximum(demand, np.abs(actions).max(1))
        _, reward, terminated, _, info = env.step(np.clip(actions, -1.0, 1.0))
        fractions.append(reward / env.max_step_reward)
        com.append(info["com_height"])
        blown |= terminated
    return {"fraction": np.array(fractions), "com": np.array(com), "blown_up": blown, "demand": demand}


def report(label: str, out: dict, value) -> None:
    f, com = out["fraction"], out["com"]
    for i in range(f.shape[1]):
        held = "held" if (com[:, i] > 0).all() and not out["blown_up"][i] else "lost"
        extra = f"   z'Pz at the start {value[i]:9.1f}" if value is not None else ""
        print(f"{label(i):>24} {100 * f[:, i].mean():8.1f}% {100 * f[:, i].min():8.1f}% {out['demand'][i]:8.2f}   "
              f"{held}{extra}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=int, default=8, help="episodes from the handstand start pose")
    ap.add_argument("--pushes", type=float, nargs="+", default=[0.01, 0.02, 0.05, 0.1, 0.5],
                    help="turning rates about the bar at the start [rad/s], each played both ways")
    ap.add_argument("--margin", type=float, default=0.05,
                    help="the equilibrium's distance inside each joint range [rad]")
    ap.add_argument("--weights", type=float, nargs=3, default=[1.0, 10.0, 1.0],
                    metavar=("POSITION", "VELOCITY", "ACTION"), help="the LQR's cost weights")
    ap.add_argument("--mass-scale", type=float, default=1.0,
                    help="the body's masses x this (< 1: relatively stronger motors)")
    ap.add_argument("--arm-gear", type=float, default=None,
                    help="gear of the shoulder and elbow motors (default: the asset's, 100)")
    args = ap.parse_args()

    import taichi_swim
    taichi_swim.init(precision="float64", num_threads=1)   # the controller's linearisation needs it
    from taichi_swim.envs.bar import BarConfig, BarVectorEnv
    from taichi_swim.envs.bar_balance import BalanceController, BalanceWeights

    print(describe_cpu())
    t0 = time.perf_counter()
    config = BarConfig(mass_scale=args.mass_scale, arm_gear=args.arm_gear)
    controller = BalanceController(config, weights=BalanceWeights(*args.weights), margin=args.margin)
    t_build = time.perf_counter() - t0
    env = BarVectorEnv(args.envs, config=config, random_start=False)
    print(f"controller built in {t_build:.1f} s (float64; compile included)")
    print(f"equilibrium: reward {controller.equilibrium_reward:.3f} per step = "
          f"{100 * controller.equilibrium_reward / env.max_step_reward:.1f} % of the maximum {env.max_step_reward:.3f}; "
          f"largest holding action {np.abs(controller.a0).max():.3f} of the motor's maximum; "
          f"residual joint rate after one step {controller.residual:.1e} rad/s")
    open_loop = np.abs(np.linalg.eigvals(controller.A)).max()
    closed = np.abs(np.linalg.eigvals(controller.A - controller.B @ controller.K)).max()
    print(f"linear model per control step: largest |eigenvalue| {open_loop:.4f} open loop (unstable), "
          f"{closed:.4f} with the feedback")
    print(f"{'start':>24} {'mean':>9} {'lowest':>9} {'demand':>8}   (per-step reward / maximum over the 500-step "
          f"episode; demand: the largest unclipped action in the first 20 steps, 1 = the motor's maximum)")

    t0 = time.perf_counter()
    env.reset(seed=0, options={"pose": 8})      # the env's own handstand starts (joint-rate noise per env)
    q, qd = env.state.q.numpy().copy(), env.state.qd.numpy().copy()
    out = play(env, controller, q, qd)
    report(lambda i: f"handstand pose, env {i}", out, None)
    means = out["fraction"].mean(0)
    print(f"{'handstand pose, all':>24} {100 * means.mean():8.1f}%")

    rates = np.concatenate([[r, -r] for r in args.pushes])
    pushed = BarVectorEnv(len(rates), config=config, random_start=False)
    q, qd = controller.turning(rates)
    out = play(pushed, controller, q, qd)
    report(lambda i: f"turning {rates[i]:+.2f} rad/s", out, controller.value(q, qd))
    print(f"episodes played in {time.perf_counter() - t0:.1f} s")
    print(describe_cpu())


if __name__ == "__main__":
    main()
