"""The README's main job timed as a new user runs it: ``python -m taichi_swim.train`` with an empty kernel cache.

Each seed's run is ``python -m taichi_swim.train --seed S --save-dir DIR`` (everything else the CLI's defaults:
the hybrid on HumanoidFloat-v0, 64 envs in one worker per core) in a subprocess whose Taichi offline cache is a
fresh directory, so the first compile is included. Printed per run: launch to the first training iteration
(start-up and compile), the training, and the whole run with its final deterministic evaluation (10 episodes,
head-up fraction), against the goal (>= 90 % head-up, the whole run <= 15 min on a machine 2x slower per core than
the fastest seen, i.e. <= 7.5 min here when this machine is the fast one). The CPU calibration (a fixed
pure-Python loop) is printed before and after; the estimate for a 2x slower machine is twice the times measured.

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

from calibration import calibration, describe

GOAL_HEAD, GOAL_MINUTES_SLOW = 0.9, 15.0


def run(seed: int, save_dir: Path, train_args: str) -> dict:
    shutil.rmtree(save_dir, ignore_errors=True)
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=cache)
        cmd = [sys.executable, "-m", "taichi_swim.train", "--seed", str(seed), "--save-dir", str(save_dir),
               "--no-progress", *shlex.split(train_args)]
        start = time.time()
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
                head=float(head.group(1)) / 100 if head else float("nan"), fps=fps)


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
              f"evaluation head up {100 * r['head']:.1f} % (10 episodes)", flush=True)
    after = calibration()
    print(describe())
    calib = min(before, after)
    slow = 2 * max(r["wall"] for r in results) / 60
    first = 2 * max(r["first"] for r in results)
    ok = slow <= GOAL_MINUTES_SLOW and all(r["head"] >= GOAL_HEAD for r in results)
    heads = ", ".join(f"{100 * r['head']:.1f} %" for r in results)
    print(f"summary (calibration {calib:.3f} s here): slowest run {slow / 2:.2f} min here, {slow:.2f} min and "
          f"{first:.0f} s to the first iteration on a machine 2x slower; head up {heads}; "
          f"goal (>= {100 * GOAL_HEAD:.0f} %, <= {GOAL_MINUTES_SLOW:.0f} min there): {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
