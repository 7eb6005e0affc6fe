"""What the high bar's reward allows, found by the simulator's gradient: model-predictive control of the torques.

No policy and no learning: from each start pose (one env per pose, all planned together), the torque sequence of
the next ``--window`` control steps, ``actions = tanh(theta)`` (window, poses, 17), takes ``--iterations`` Adam
steps on minus the window's summed reward (thesis eq. 3.1) through ``env.diff_step`` (float32, each env's gradient
clipped to norm 10); the first ``--commit`` steps of it are then played, the window shifts by that much
(warm-started from the rest of the old one) and the loop goes on until the episode's 500 control steps are played.
The played episode's mean per-step reward as a fraction of the maximum is the goal's measure
(``bench_bar_tasks.py``): what one deterministic start reaches with the model known and a planner free to think
between steps, against what the trained policies reach. Per pose it prints that fraction, the share of steps with
the centre of mass above the bar and the first step with the COM above the bar; the total time and a CPU
calibration are printed beside them.

    python benchmarks/bench_bar_mpc.py [--poses 0 4 8] [--window 80] [--commit 10] [--iterations 20] [--lr 0.1]
"""
import argparse
import time

import numpy as np
import torch

from calibration import describe as describe_cpu


def start_states(env, poses):
    """One state of the differentiable rollout with env i at start pose ``poses[i]`` (detached)."""
    combined = None
    for i, pose in enumerate(poses):
        env.diff_reset(seed=1000 * pose + 1, options={"pose": pose})
        state = env.diff_state.detach()
        mask = torch.arange(env.num_envs) == i
        combined = state if combined is None else combined.where(mask, state)
    return combined


def plan_episodes(env, poses, args) -> dict:
    """Play one episode from each pose (env i from ``poses[i]``) by receding-horizon optimisation; their per-step
    rewards and COM heights, (500, len(poses)) each."""
    steps, n = env.config.episode_length, env.num_envs
    start = start_states(env, poses)
    theta = torch.zeros(args.window, n, env.nj)
    rewards, com = [], []
    t = 0
    while t < steps:
        horizon = min(args.window, steps - t)
        theta = theta[:horizon].clone().requires_grad_(True)
        optimizer = torch.optim.Adam([theta], lr=args.lr)
        for _ in range(args.iterations):
            env.diff_state, env.elapsed[:] = start.clone(), t      # the episode's step count: no time-out inside
            total = 0.0
            for k in range(horizon):
                _, reward, _, _, _ = env.diff_step(torch.tanh(theta[k]))
                total = total + reward.sum()
            optimizer.zero_grad()
            (-total).backward()
            with torch.no_grad():                                   # each env's plan clipped to norm 10 alone
                norm = theta.grad.norm(dim=(0, 2))
                theta.grad *= (10.0 / norm.clamp(min=10.0))[None, :, None]
            optimizer.step()
        env.diff_state, env.elapsed[:] = start.clone(), t
        played = min(args.commit, horizon)
        with torch.no_grad():
            for k in range(played):
                _, reward, terminated, _, info = env.diff_step(torch.tanh(theta[k]))
                if terminated.any():
                    raise RuntimeError(f"poses {np.asarray(poses)[terminated.numpy()]}: blew up at step {t + k}")
                rewards.append(reward.numpy().copy())
                com.append(info["com_height"].numpy().copy())
        start = env.diff_state.detach()
        theta = torch.cat([theta.detach()[played:], torch.zeros(played, n, env.nj)])
        t += played
        if args.verbose:
            print(f"  step {t:3d}: mean step reward so far / max "
                  + " ".join(f"{100 * x:5.1f}%" for x in np.mean(rewards, 0) / env.max_step_reward), flush=True)
    return {"rewards": np.array(rewards), "com": np.array(com)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=int, nargs="+", default=list(range(9)),
                    help="start poses (0..7 the thesis's, 0 hanging; 8 the handstand)")
    ap.add_argument("--window", type=int, default=80, help="control steps optimised ahead (80 = 1.2 s)")
    ap.add_argument("--commit", type=int, default=10, help="control steps played from each plan")
    ap.add_argument("--iterations", type=int, default=20, help="Adam steps per plan")
    ap.add_argument("--lr", type=float, default=0.1, help="Adam learning rate on theta")
    ap.add_argument("--verbose", action="store_true", help="print each plan's running means")
    args = ap.parse_args()

    torch.set_num_threads(1)
    import taichi_swim
    taichi_swim.init(num_threads=1)
    from taichi_swim.envs.bar import BarVectorEnv

    env = BarVectorEnv(len(args.poses), differentiable=True)
    print(describe_cpu())
    print(f"window {args.window} steps, {args.commit} played per plan, {args.iterations} Adam steps at lr {args.lr}; "
          f"poses {args.poses} planned together, one env each")
    t0 = time.perf_counter()
    out = plan_episodes(env, args.poses, args)
    print(f"{time.perf_counter() - t0:.0f} s")
    print(f"{'pose':>4} {'step reward / max':>18} {'COM above bar':>14} {'first above':>12}")
    fractions = out["rewards"].mean(0) / env.max_step_reward
    for i, pose in enumerate(args.poses):
        above = out["com"][:, i] > 0
        first = f"{int(above.argmax())}" if above.any() else "-"
        print(f"{pose:4d} {100 * fractions[i]:17.1f}% {100 * above.mean():13.1f}% {first:>12}")
    fractions = [f for f, pose in zip(fractions, args.poses) if pose < 8]
    if fractions:
        print(f" all {100 * np.mean(fractions):17.1f}%  (poses 0..7; the trained policies' goal: >= 80 %)")
    print(describe_cpu())
    env.close()


if __name__ == "__main__":
    main()
