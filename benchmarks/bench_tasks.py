"""The handout's tasks measured on saved policies: head above water and forward speed, per weight and water model.

For each checkpoint and each (mass scale, water model) it runs ``--episodes`` complete episodes at once (one env
each, deterministic policy, resets seeded with ``--seed``, distinct from training's seeds) and prints:

* ``head up``: the share of control steps with the head centre above the local surface, over the episode;
* ``head up last``: the same over the last ``--last-seconds`` of the episode (while swimming, for the forward task);
* ``forward``: the torso's mean x velocity over the last ``--last-seconds`` [m/s] (the forward task's speed);
* ``head min``: the lowest per-episode head-up share (the worst of the episodes);
* ``rise s``: the mean time until the head is first above water [s] (episodes whose head never comes out count the
  whole episode).

The env is the one the policy was trained on (``TrainConfig.from_saved``) without the training's per-episode weight
randomisation (``evaluation_env_kwargs``), at each ``--mass-scales`` and ``--water`` value. A CPU calibration (a
fixed pure-Python loop) and the load are printed with the wall times of the runs (from their ``progress.csv``).

    python benchmarks/bench_tasks.py --load-dir runs/forward --mass-scales 1.0 --water grid
    python benchmarks/bench_tasks.py --load-dir trained-models --mass-scales 1.0,1.05 --water grid,flat
    python benchmarks/bench_tasks.py --load-dir runs/float --all      # every ckpt_*.pt too, with its wall time
"""
import argparse
import csv
import math
from pathlib import Path

import numpy as np

from calibration import describe as describe_cpu


def wall_times(run_dir: Path) -> dict[int, tuple[int, float]]:
    """{iteration: (env steps, wall s)} from a run's progress.csv."""
    path = run_dir / "progress.csv"
    if not path.is_file():
        return {}
    rows = list(csv.DictReader(path.open()))
    return {int(r["iteration"]): (int(float(r["env_steps"])), float(r["wall_time"])) for r in rows
            if r.get("iteration") and r.get("wall_time")}


def measure(env, policy, episodes: int, seed: int, last_steps: int) -> dict:
    """One batch of ``episodes`` envs from reset to time-out; per-step head flags and torso x velocities."""
    obs, _ = env.reset(seed=seed)
    length = env.config.episode_length
    head = np.zeros((length, episodes), bool)
    vel = np.zeros((length, episodes))
    for k in range(length):
        obs, _, term, _, info = env.step(policy(obs))
        head[k], vel[k] = info["head_above_water"], info["forward_velocity"]
        if term.any():
            raise RuntimeError(f"{int(term.sum())} episodes blew up at step {k}")
    per_episode = head.mean(axis=0)
    first = np.where(head.any(axis=0), head.argmax(axis=0) + 1, length)    # control steps until the head is out
    return dict(head=float(per_episode.mean()), head_min=float(per_episode.min()),
                rise=float(first.mean() * env.model.params.dt * env.config.control_skip),
                head_last=float(head[-last_steps:].mean()), forward=float(vel[-last_steps:].mean()),
                forward_std=float(vel[-last_steps:].mean(axis=0).std()))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--load-dir", required=True, nargs="+", help="run directories (final.pt, else latest.pt)")
    ap.add_argument("--all", action="store_true", help="also every ckpt_*.pt of each run")
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--seed", type=int, default=20_000, help="seed of the resets (training uses 1, 10001)")
    ap.add_argument("--mass-scales", default="1.0", help="comma-separated weight scales")
    ap.add_argument("--water", default=None, help="comma-separated water models (default: the training's)")
    ap.add_argument("--last-seconds", type=float, default=3.0)
    args = ap.parse_args()
    print(describe_cpu(), flush=True)

    from taichi_swim import runtime
    from taichi_swim.envs import SwimVectorEnv
    from taichi_swim.train.config import TrainConfig
    from taichi_swim.train.evaluation import evaluation_env_kwargs, load_policy, numpy_policy

    runtime.init()
    scales = [float(s) for s in args.mass_scales.split(",")]
    envs = {}
    print(f"{'checkpoint':<48} {'steps':>9} {'wall s':>7} {'mass':>5} {'water':>10} {'head up':>8} "
          f"{'head min':>8} {'head up last':>12} {'forward m/s':>12} {'rise s':>6}")
    for run_dir in map(Path, args.load_dir):
        ckpts = sorted(run_dir.glob("ckpt_*.pt")) if args.all else []
        ckpts += [p for p in (run_dir / "final.pt", run_dir / "latest.pt") if p.is_file()][:1]
        times = wall_times(run_dir)
        for ckpt in ckpts:
            actor, normalizer, config = load_policy(ckpt)
            run = TrainConfig.from_saved(config).run
            waters = args.water.split(",") if args.water else [run.water or "grid"]
            for water in waters:
                for scale in scales:
                    kwargs = evaluation_env_kwargs(run.env_kwargs, {"water": water}, scale)
                    key = (run.env_name, repr(sorted(kwargs.items())))
                    if key not in envs:
                        task = "forward" if "Forward" in run.env_name else "float"
                        envs[key] = SwimVectorEnv(args.episodes, task=task, **kwargs)
                    env = envs[key]
                    policy = numpy_policy(actor, normalizer, env.single_action_space)
                    last = math.ceil(args.last_seconds / (env.model.params.dt * env.config.control_skip))
                    r = measure(env, policy, args.episodes, args.seed, last)
                    it = int(ckpt.stem.split("_")[1]) if ckpt.stem.startswith("ckpt_") else None
                    steps, wall = times.get(it, times[max(times)] if times and it is None else ("-", math.nan))
                    print(f"{str(ckpt):<48} {steps:>9} {wall:>7.0f} {scale:>5.2f} {water:>10} {r['head']:>8.1%} "
                          f"{r['head_min']:>8.1%} {r['head_last']:>12.1%} {r['forward']:>+8.3f}±{r['forward_std']:.2f} "
                          f"{r['rise']:>6.3f}",
                          flush=True)
    for env in envs.values():
        env.close()
    print(describe_cpu(), flush=True)


if __name__ == "__main__":
    main()
