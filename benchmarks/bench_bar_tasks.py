"""The high bar's learning goal measured on saved policies: the mean per-step reward from each start pose.

For each run directory (final.pt, else latest.pt) it plays ``--episodes`` deterministic test episodes from each of
the 8 start poses (one env each, all started from that pose, resets seeded with ``--seed``) and prints, per pose
and over all, the mean per-step reward as a fraction of the maximum per-step reward (the goal: >= 80 % from every
pose over all; the thesis's DDPG reached about 67 %), the share of steps with the centre of mass above the bar, and
the largest hand-to-grip distance seen in any of the episodes (the grips' goal: < 2 mm). The run's wall time and
env steps come from its progress.csv; a CPU calibration is printed beside them.

    python benchmarks/bench_bar_tasks.py --load-dir runs/bar/ppo-seed1
"""
import argparse
import csv
from pathlib import Path

import numpy as np

from calibration import describe as describe_cpu


def play(env, policy, pose: int, args) -> float:
    """Play ``args.episodes`` deterministic episodes from start pose ``pose`` (8: the handstand), print their row and
    return the mean per-step reward as a fraction of the maximum."""
    unwrapped = env.unwrapped
    obs, _ = env.reset(seed=args.seed + pose, options={"pose": pose})
    reward_sum, above, worst = np.zeros(args.episodes), np.zeros(args.episodes), 0.0
    for _ in range(unwrapped.config.episode_length):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        reward_sum += reward
        above += info["com_height"] > 0
        worst = max(worst, float(np.max(info["grip_error"])))
        if terminated.any():
            print(f"     pose {pose}: {int(terminated.sum())} episode(s) blew up")
    steps = unwrapped.config.episode_length
    fraction = reward_sum.mean() / steps / unwrapped.max_step_reward
    angle = np.degrees(unwrapped.start_angles[pose]) if pose < len(unwrapped.start_angles) else 180.0
    print(f"{pose:4d} {angle:8.0f}° {100 * fraction:17.1f}% {100 * above.mean() / steps:13.1f}% {1000 * worst:14.2f}")
    return fraction


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--load-dir", required=True, nargs="+", help="run directories (final.pt, else latest.pt)")
    ap.add_argument("--episodes", type=int, default=5, help="test episodes per start pose (the thesis: 5)")
    ap.add_argument("--handstand", action="store_true",
                    help="also play episodes from the handstand on top (pose 8; not part of the goal)")
    ap.add_argument("--seed", type=int, default=20_000, help="seed of the resets (training uses 1, 10001)")
    args = ap.parse_args()

    from taichi_swim.envs.make import make_env
    from taichi_swim.train.config import TrainConfig, init_taichi
    from taichi_swim.train.evaluation import evaluation_env_kwargs, load_policy, numpy_policy

    print(describe_cpu())
    for run_dir in map(Path, args.load_dir):
        path = run_dir / "final.pt" if (run_dir / "final.pt").is_file() else run_dir / "latest.pt"
        actor, normalizer, config = load_policy(path)
        run = TrainConfig.from_saved(config).run
        init_taichi(run.precision)
        env = make_env(run.env_name, args.episodes, evaluation_env_kwargs(run.env_kwargs))
        policy = numpy_policy(actor, normalizer, env.single_action_space, deterministic=True)
        rows = list(csv.DictReader((run_dir / "progress.csv").open())) if (run_dir / "progress.csv").is_file() else []
        trained = f"{int(float(rows[-1]['env_steps']))} env steps, {float(rows[-1]['wall_time']) / 60:.1f} min" \
            if rows else "no progress.csv"
        print(f"\n{path} ({trained})")
        print(f"{'pose':>4} {'COM angle':>9} {'step reward / max':>18} {'COM above bar':>14} {'worst grip mm':>14}")
        fractions = [play(env, policy, pose, args) for pose in range(len(env.unwrapped.start_poses))]
        print(f" all {'':9} {100 * np.mean(fractions):17.1f}%  (goal >= 80 %; max per-step reward "
              f"{env.unwrapped.max_step_reward:.2f})")
        if args.handstand:
            play(env, policy, len(env.unwrapped.start_poses), args)
        env.close()
    print(describe_cpu())


if __name__ == "__main__":
    main()
