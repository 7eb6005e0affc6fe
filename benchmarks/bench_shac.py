"""SHAC training windows per second on HumanoidFloat: in this process against the env workers.

Each configuration builds SHAC on ``taichi_swim/HumanoidFloat-v0`` (grid water 32, torque control, the training
defaults: 64 envs, H = 32, 64x64 tanh actor and critic, staggered episodes, exploration noise 0.1) once in this
process (one Taichi thread, as ``python -m taichi_swim.train --algo grad --env-workers 1`` runs it) and once on a
``ProcessVectorEnv`` of ``--workers`` processes (each window's rollout and backward pass run in the workers, the
parent fits the critic). Both are warmed up (the first window compiles or loads the adjoint kernels: reported),
then timed in ``--rounds`` interleaved rounds of ``--windows`` windows each (median reported), so that the
machine's load drifts alike over both. A window is H x N env steps, actor update and critic fit included.

    python benchmarks/bench_shac.py [--quick] [--envs 64] [--workers 2] [--windows 3] [--rounds 3]
"""
import argparse
import os
import statistics
import time


def build(num_envs: int, workers: int):
    from taichi_swim.envs import make_env
    from taichi_swim.train.shac import SHAC, SHACConfig

    env = make_env("taichi_swim/HumanoidFloat-v0", num_envs, {"control_mode": "torque"}, workers=workers)
    cfg = SHACConfig(num_envs=num_envs, num_env_steps=10**9, stagger_episodes=True, exploration_std=0.1, seed=1)
    return env, SHAC(env, cfg)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=64, help="environments (all workers together)")
    ap.add_argument("--workers", type=int, default=2, help="env worker processes of the second configuration")
    ap.add_argument("--windows", type=int, default=3, help="windows per timed round")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved timed rounds (median reported)")
    ap.add_argument("--quick", action="store_true", help="1 window per round, 2 rounds")
    args = ap.parse_args()
    if args.quick:
        args.windows, args.rounds = 1, 2

    import torch

    import taichi_swim

    torch.set_num_threads(1)
    taichi_swim.init(num_threads=1)
    print(f"SHAC on HumanoidFloat, {args.envs} envs, H = 32; {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}")
    configs = {}
    for name, workers in (("in-process", 1), (f"{args.workers} workers", args.workers)):
        env, trainer = build(args.envs, workers)
        start = time.perf_counter()
        trainer.train_iteration()
        print(f"{name:>12}: first window {time.perf_counter() - start:.1f} s (kernel compile or cache load)",
              flush=True)
        configs[name] = (env, trainer, [])
    for _ in range(args.rounds):
        for name, (_, trainer, rates) in configs.items():
            start = time.perf_counter()
            for _ in range(args.windows):
                trainer.train_iteration()
            rates.append(args.windows * trainer.cfg.horizon * args.envs / (time.perf_counter() - start))
    base = statistics.median(configs["in-process"][2])
    for name, (env, _, rates) in configs.items():
        rate = statistics.median(rates)
        print(f"{name:>12}: {rate:7.0f} env steps/s (median of {args.rounds} rounds of {args.windows} windows; "
              f"rounds {', '.join(f'{r:.0f}' for r in rates)}), {rate / base:.2f}x in-process")
        env.close()
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
