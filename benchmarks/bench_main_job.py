"""The README's main job timed as a new user runs it: ``python -m taichi_swim.train`` with an empty kernel cache.

Each seed's run is ``python -m taichi_swim.train --seed S --save-dir DIR`` (everything else the CLI's defaults:
the hybrid on HumanoidFloat-v0, 64 envs in one worker per core) in a subprocess whose Taichi offline cache is a
fresh directory, so the first compile is included. Printed per run: launch to the first training iteration
(start-up and compile), the training, and the whole run with its final deterministic evaluation (10 episodes,
head-up fraction), against the goal (>= 90 % head-up, the whole run <= 15 min on a machine 2x slower per core than
the fastest seen). The CPU calibration (a fixed pure-Python loop) is printed before and after, and sampled during
each run (``CalibrationSampler``: its median is the speed the run had); the estimate for the slow machine (a
calibration of ``calibration.SLOW``, 0.38 s) scales the times measured by SLOW / that median.

    python benchmarks/bench_main_job.py [--seeds 1 2] [--out-dir /tmp/bench_main_job] [--train-args "..."]
"""
import argparse
import csv
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from calibration import SLOW, CalibrationSampler, calibration, describe

GOAL_HEAD, GOAL_MINUTES_SLOW = 0.9, 15.0


def run(seed: int, save_dir: Path, train_args: str) -> dict:
    shutil.rmtree(save_dir, ignore_errors=True)
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=cache)
        cmd = [sys.executable, "-m", "taichi_swim.train", "--seed", str(seed), "--save-dir", str(save_dir),
               "--no-progress", *shlex.split(train_args)]
        start = time.time()
        with CalibrationSampler() as sampler:
            proc = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        wall = time.time() - start
    if proc.returncode != 0:
        sys.exit(f"seed {seed}: exit {proc.returncode}\n{proc.stderr[-3000:]}")
    rows = list(csv.DictReader(open(save_dir / "progress.csv")))
    first = float(rows[0]["wall_time"])       # the run's clock: from its start to the end of iteration 1
    log = (save_dir / "console_output.log").read_text()
    head = re.search(r"deterministic evaluation: .*head above water ([0-9.]+)% of steps", log)
    phases = {}
    for r in rows:
        phases.setdefault(r["algo"], []).append(r)
    fps = {name: (int(rs[-1]["env_steps"]) - int(rs[0]["env_steps"])) /
           max(float(rs[-1]["wall_time"]) - float(rs[0]["wall_time"]), 1e-9) for name, rs in phases.items()}
    return dict(seed=seed, wall=wall, first=first, steps=int(rows[-1]["env_steps"]),
                head=float(head.group(1)) / 100 if head else float("nan"), fps=fps, sampler=sampler,
                scale=SLOW / sampler.median())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--out-dir", default="/tmp/bench_main_job")
    parser.add_argument("--train-args", default="", help="more train flags (the default: none, the main job)")
    args = parser.parse_args()
    print(describe(), flush=True)
    before = calibration()
    results = []
    for seed in args.seeds:
        r = run(seed, Path(args.out_dir) / f"seed{seed}", args.train_args)
        results.append(r)
        fps = ", ".join(f"{name} {value:.0f}" for name, value in r["fps"].items())
        print(f"seed {r['seed']}: launch -> first iteration {r['first']:.0f} s (start-up and compile, empty cache); "
              f"whole run {r['wall'] / 60:.2f} min for {r['steps']:,} env steps (env steps/s: {fps}); final "
              f"evaluation head up {100 * r['head']:.1f} % (10 episodes)\n  {r['sampler'].summary()}: "
              f"{r['wall'] * r['scale'] / 60:.2f} min and {r['first'] * r['scale']:.0f} s to the first iteration "
              f"on the slow machine (calibration {SLOW:.2f} s)", flush=True)
    after = calibration()
    print(describe())
    slow = max(r["wall"] * r["scale"] for r in results) / 60
    first = max(r["first"] * r["scale"] for r in results)
    ok = slow <= GOAL_MINUTES_SLOW and all(r["head"] >= GOAL_HEAD for r in results)
    heads = ", ".join(f"{100 * r['head']:.1f} %" for r in results)
    print(f"summary (calibration {before:.3f} s before, {after:.3f} s after): slowest run "
          f"{max(r['wall'] for r in results) / 60:.2f} min here, {slow:.2f} min and {first:.0f} s to the first "
          f"iteration on the slow machine; head up {heads}; goal (>= {100 * GOAL_HEAD:.0f} %, "
          f"<= {GOAL_MINUTES_SLOW:.0f} min there): {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
