"""Env steps/s of the training loop, the figure of the progress bar: ours against gymnasium's Humanoid-v5.

Four trainers, each built once and then timed in ``--rounds`` interleaved rounds (median reported), so that the
machine's load drifts alike over all of them:

* **ours, PPO phase**: ``PPO`` with the CLI's settings (``TrainConfig().resolved()``: 64 envs, 64 steps per
  rollout, 10 epochs of 32 minibatches, 64x64 networks, rollouts collected in the env workers while the parent
  updates) on ``taichi_swim/HumanoidFloat-v0`` (torque control, grid water) over one worker process per core;
* **ours, SHAC phase**: ``SHAC`` with the CLI's settings on the same env built ``differentiable``;
* **Humanoid-v5, sync** / **async**: the same ``PPO`` (same settings) on ``gymnasium.make_vec("Humanoid-v5", 64)``,
  ``vectorization_mode="sync"`` (one process) and ``"async"`` (one process per env), MuJoCo's humanoid with
  gymnasium's defaults (5 x 0.003 s per control step). Its observation has 348 entries against our 107.

A round runs ``--iterations`` training iterations of each (PPO: one rollout of 64 x 64 env steps and its update;
SHAC: one window of 32 x 64 env steps, actor and critic updates), after ``--warmup`` untimed ones (compile).
For our PPO it also splits the parent's time into waiting for the workers' rollout and the rest (the update), to
show which side bounds the loop. The goal: ours >= 2x the faster Humanoid-v5 loop.

    python benchmarks/bench_train_loop.py [--rounds 3] [--iterations 4] [--warmup 2] [--skip-async]
"""
import argparse
import dataclasses
import statistics
import time

import torch

from calibration import describe


class Timed:
    """A trainer and its env; ``run(k)`` times k iterations (env steps/s); for ours, the parent's wait share."""

    def __init__(self, name: str, trainer, env):
        self.name, self.trainer, self.env = name, trainer, env
        self.rates, self.waits = [], []
        self.wait = 0.0
        rollouts = getattr(trainer, "rollouts", None)
        if rollouts is not None:
            inner = rollouts.wait

            def timed_wait(*a, **k):
                t = time.perf_counter()
                out = inner(*a, **k)
                self.wait += time.perf_counter() - t
                return out
            rollouts.wait = timed_wait

    def run(self, iterations: int, record: bool = True) -> None:
        self.wait = 0.0
        steps0, t = self.trainer.global_step, time.perf_counter()
        for _ in range(iterations):
            self.trainer.train_iteration()
        elapsed = time.perf_counter() - t
        if record:
            self.rates.append((self.trainer.global_step - steps0) / elapsed)
            self.waits.append(self.wait / elapsed)


def build(skip_async: bool) -> list[Timed]:
    import gymnasium as gym

    from taichi_swim.envs import make_env
    from taichi_swim.train.config import TrainConfig
    from taichi_swim.train.ppo import PPO
    from taichi_swim.train.run import init_taichi
    from taichi_swim.train.shac import SHAC

    cfg = TrainConfig().resolved()
    run = cfg.run
    init_taichi(None, None, default_threads=1)
    torch.set_num_threads(1)
    ppo_cfg = dataclasses.replace(cfg.ppo, num_env_steps=10**9)
    shac_cfg = dataclasses.replace(cfg.shac, num_env_steps=10**9)
    trainers = []
    env = make_env(run.env_name, run.num_envs, run.env_kwargs, workers=run.env_workers)
    trainers.append(Timed(f"ours PPO ({run.env_workers} workers)", PPO(env, ppo_cfg), env))
    env = make_env(run.env_name, run.num_envs, {**run.env_kwargs, "differentiable": True}, workers=run.env_workers)
    trainers.append(Timed(f"ours SHAC ({run.env_workers} workers)", SHAC(env, shac_cfg), env))
    for mode in ("sync",) + (() if skip_async else ("async",)):
        env = gym.make_vec("Humanoid-v5", run.num_envs, vectorization_mode=mode)
        trainers.append(Timed(f"Humanoid-v5 PPO ({mode})", PPO(env, ppo_cfg), env))
    return trainers


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=4, help="timed training iterations per round")
    parser.add_argument("--warmup", type=int, default=2, help="untimed iterations first (kernel compile)")
    parser.add_argument("--skip-async", action="store_true", help="no Humanoid-v5 async (64 processes) loop")
    args = parser.parse_args()
    print(describe(), flush=True)
    trainers = build(args.skip_async)
    for t in trainers:
        t.run(args.warmup, record=False)
    for _ in range(args.rounds):
        for t in trainers:
            t.run(args.iterations)
    print(f"{'loop':28s} {'env steps/s':>12s}  rounds")
    for t in trainers:
        rounds = ", ".join(f"{r:.0f}" for r in t.rates)
        wait = (f"; the parent waits for the workers {100 * statistics.median(t.waits):.0f} % of the time"
                if getattr(t.trainer, "rollouts", None) is not None else "")
        print(f"{t.name:28s} {statistics.median(t.rates):12.0f}  ({rounds}){wait}")
    ours = statistics.median(trainers[0].rates)
    mujoco = max(statistics.median(t.rates) for t in trainers[2:])
    print(f"ours PPO / the faster Humanoid-v5 loop: {ours / mujoco:.2f}x (goal >= 2x); ours SHAC "
          f"{statistics.median(trainers[1].rates):.0f} env steps/s (goal >= 1500 on the fast machine)")
    print(describe())
    for t in trainers:
        t.env.close()


if __name__ == "__main__":
    main()
