"""Head above water against wall clock and env steps on ``taichi_swim/HumanoidFloat-v0`` (PPO alone by default).

Each (seed, algo) run is a subprocess ``python -m taichi_swim.train --algo A --seed S ...`` with the CLI's own
defaults (control mode, water, number of envs, PPO hyperparameters) unless flags here or ``--train-args`` override
them; runs go one after the other. The budget clock starts when the run's ``progress.csv`` gets its first
iteration's row (after env construction and kernel compilation, including the kernels a run compiles in its first
iteration: SHAC's adjoints), and the wall times below count from there. When ``--minutes`` are up the run gets
SIGINT (the CLI then stops at the end of its iteration with a checkpoint), then SIGTERM, then SIGKILL. A run that is
still going ``--minutes`` + 30 min after its launch is killed as a time-out. The step budget
(``--num-env-steps``, which also sets the length of the linear learning-rate decay) is the CLI's default unless
given; a run that gets through it before the wall clock ends by itself and writes
``final.pt``. ``--checkpoint-every`` is sized from
``--est-fps`` to give about ``--evaluations`` periodic checkpoints. After each run every ``ckpt_*.pt`` (and
``final.pt`` if the run ended by itself) is evaluated deterministically in this process with ``evaluate_policy``
on the env the run trained on (built from the checkpoint's settings). The table has the env steps and wall time of
each checkpoint (from ``progress.csv``), its mean return and the fraction of steps with the head above water; the
summary gives the training FPS and whether the goal (head above water >= 90 % within 15 min) was met. With
``--algos ppo hybrid`` it also compares env steps to PPO's final mean return and head-up fraction. A run that
fails, or writes no checkpoint, is reported as ``<algo>: not available (reason)``.

    python benchmarks/bench_train.py [--quick] [--minutes 15] [--algos ppo hybrid] [--seeds 1] [--num-processes N]
                                     [--water grid|flat] [--train-args "--using-torque-ctrl 0"]
                                     [--out-dir /tmp/bench_train]
"""
import argparse
import csv
import json
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from calibration import describe as describe_cpu
from taichi_swim.train.hybrid import HybridConfig
from taichi_swim.train.ppo import PPOConfig

ENV = "taichi_swim/HumanoidFloat-v0"     # --train-args "--env-name ..." overrides it
STARTUP_SLACK = 1800.0  # s past the budget before a run counts as timed out (a first compile on a busy machine)
GOAL_HEAD, GOAL_MINUTES, GOAL_SPEEDUP = 0.9, 15.0, 5.0


def stop(proc: subprocess.Popen) -> None:
    """SIGINT, then SIGTERM, then SIGKILL, with 30 s for each to take effect."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            return
        proc.send_signal(sig)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            pass


def has_rows(path: Path) -> bool:
    """Whether a progress.csv has its first iteration's row (the kernels a run compiles lazily, SHAC's adjoints in
    its first iteration, are then compiled: the budget clock starts here)."""
    try:
        with open(path) as f:
            return sum(1 for line in f if line.strip()) >= 2
    except OSError:
        return False


def last_line(path: Path) -> str:
    """Last non-empty line of a log file (the exception of a traceback)."""
    lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    return lines[-1] if lines else "no output"


def train(algo: str, seed: int, args, run_dir: Path) -> str:
    """Run one training subprocess to its budget; returns what ended it."""
    budget = args.minutes * 60
    iter_steps = args.num_processes * args.num_steps
    steps = math.ceil(args.num_env_steps / iter_steps) * iter_steps
    ckpt_every = max(1, round(budget * args.est_fps / iter_steps / args.evaluations))
    cmd = [sys.executable, "-m", "taichi_swim.train", "--algo", algo, "--env-name", ENV,
           "--num-processes", str(args.num_processes), "--num-steps", str(args.num_steps),
           "--num-env-steps", str(steps), "--seed", str(seed), "--checkpoint-every", str(ckpt_every),
           "--eval-episodes", "0", "--save-dir", str(run_dir), "--no-progress", "--no-tensorboard"]
    if args.water is not None:
        cmd += ["--water", args.water]
    cmd += shlex.split(args.train_args)
    if algo in ("ddpg", "a2c"):     # Stable-Baselines3's: iterations (checkpoints) of the PPO iteration's env steps
        cmd += [f"--{algo}.iteration-steps", str(iter_steps)]
    if algo == "hybrid":
        pretrain = min(HybridConfig.pretrain_steps, steps // 3) if args.pretrain_steps is None else args.pretrain_steps
        cmd += ["--hybrid.pretrain-steps", str(pretrain)]
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    print(f"\n[{algo} seed {seed}] load average (1 min) {os.getloadavg()[0]:.1f}; {' '.join(cmd[1:])}", flush=True)
    csv_path = run_dir / "progress.csv"
    launch, started, ended = time.monotonic(), None, None
    with open(run_dir / "stdout.log", "w") as out, open(run_dir / "stderr.log", "w") as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        try:
            while proc.poll() is None:
                now = time.monotonic()
                if started is None and has_rows(csv_path):
                    started = now
                if started is not None and now - started >= budget:
                    ended = "the wall-clock budget"
                elif now - launch >= budget + STARTUP_SLACK:
                    ended = f"a time-out ({(budget + STARTUP_SLACK) / 60:g} min after launch)"
                if ended:
                    stop(proc)
                    break
                time.sleep(1.0)
        finally:
            stop(proc)
    startup = None if started is None else started - launch
    if ended is None and proc.returncode == 0:
        ended = "itself (step budget reached before the wall-clock budget)"
    elif ended is None:
        ended = f"a crash (exit code {proc.returncode}: {last_line(run_dir / 'stderr.log')})"
    else:
        ended += f", last console line: {last_line(run_dir / 'stdout.log')}"
    print(f"[{algo} seed {seed}] ended by {ended}; {time.monotonic() - launch:.0f} s after launch, startup "
          f"{'-' if startup is None else f'{startup:.0f} s'} (launch -> first iteration); logs in {run_dir}", flush=True)
    return ended


class EvalEnvs:
    """Evaluation vector envs, one per distinct env configuration, built on first use and kept."""

    def __init__(self, num_envs: int):
        self.num_envs, self.envs = num_envs, {}

    def get(self, env_name: str, kwargs: dict):
        from taichi_swim.envs import make_env

        key = (env_name, json.dumps(kwargs, sort_keys=True, default=str))    # kwargs may hold dicts
        if key not in self.envs:
            self.envs[key] = make_env(env_name, self.num_envs, kwargs)
        return self.envs[key]

    def close(self):
        for env in self.envs.values():
            env.close()


def read_progress(run_dir: Path) -> list[dict]:
    """Rows of a run's ``progress.csv`` (empty if there is none)."""
    if not (run_dir / "progress.csv").exists():
        return []
    with open(run_dir / "progress.csv", newline="") as f:
        return list(csv.DictReader(f))


def evaluate_run(run_dir: Path, envs: EvalEnvs, num_trajs: int, seed: int, budget: float) -> list[dict]:
    """Deterministic evaluation of every periodic checkpoint (and ``final.pt``) of one run that was written within
    ``budget`` seconds of the run's wall clock, on the env configuration the run trained with."""
    from taichi_swim.train.evaluation import evaluate_policy, evaluation_env_kwargs, load_policy
    from taichi_swim.train.checkpoint import load_checkpoint
    from taichi_swim.train.config import TrainConfig

    rows = read_progress(run_dir)
    start = float(rows[0]["wall_time"]) if rows else 0.0        # the clock starts after the first iteration
    wall = {int(r["iteration"]): float(r["wall_time"]) - start for r in rows}
    rows = []
    for path in sorted(run_dir.glob("ckpt_*.pt")) + [p for p in [run_dir / "final.pt"] if p.exists()]:
        payload = load_checkpoint(path)
        if wall.get(payload["iteration"], 0.0) > budget or (
                path.stem == "final" and rows and rows[-1]["iteration"] == payload["iteration"]):
            continue
        actor, normalizer, config = load_policy(path)
        run = TrainConfig.from_saved(config).run
        env = envs.get(run.env_name, evaluation_env_kwargs(run.env_kwargs))     # at the nominal weight
        result = evaluate_policy(env, actor, normalizer, num_trajs, deterministic=True, seed=seed + 10_000)
        phase = payload["trainer"].get("phase")
        rows.append(dict(checkpoint=path.stem + (f" [{phase}]" if phase else ""), iteration=payload["iteration"],
                         steps=payload["global_step"], wall=wall.get(payload["iteration"], math.nan),
                         ret=result["return_mean"], head=result.get("head_above_water", math.nan),
                         height=result.get("head_height", math.nan)))
    return rows


def throughput(run_dir: Path, budget: float) -> str:
    """Training env steps per wall-clock second within the budget (rollouts and updates together)."""
    rows = read_progress(run_dir)
    start = float(rows[0]["wall_time"]) if rows else 0.0
    rows = [dict(r, wall_time=float(r["wall_time"]) - start) for r in rows if float(r["wall_time"]) - start <= budget]
    if not rows:
        return "no progress rows"
    steps, wall = int(rows[-1]["env_steps"]) - int(rows[0]["env_steps"]), float(rows[-1]["wall_time"])
    first = float(rows[0]["wall_time"])
    fps = sorted(float(r["fps"]) for r in rows)
    return (f"{int(rows[-1]['env_steps'])} env steps in {wall:.0f} s; {steps / max(wall - first, 1e-9):.0f} env "
            f"steps/s overall (per-iteration fps median {fps[len(fps) // 2]:.0f}, range {fps[0]:.0f}-{fps[-1]:.0f})")


def first_reaching(rows: list[dict], key: str, score: float) -> dict | None:
    """First checkpoint whose ``key`` (``ret``: mean return, ``head``: head-up fraction) is at least ``score``."""
    return next((r for r in rows if r[key] >= score), None)


def report_goals(seed: int, results: dict, failures: dict, speeds: dict) -> None:
    """Print the throughput, the head-above-water goal and (with ppo and hybrid) the 5x-fewer-steps goal."""
    print(f"\nseed {seed}, training throughput")
    for algo, speed in speeds.items():
        print(f"  {algo}: {speed}")
    print(f"seed {seed}, goal: head above water >= {GOAL_HEAD:.0%} of the episode within {GOAL_MINUTES:.0f} min")
    for algo, rows in results.items():
        hit = next((r for r in rows if r["head"] >= GOAL_HEAD and r["wall"] <= GOAL_MINUTES * 60), None)
        best = max(rows, key=lambda r: r["head"])
        print(f"  {algo}: " + (f"yes, {hit['head']:.1%} at {hit['wall']:.0f} s ({hit['steps']} steps, "
                               f"{hit['checkpoint']})" if hit else
                               f"no, best {best['head']:.1%} at {best['wall']:.0f} s ({best['checkpoint']})"))
    for algo, reason in failures.items():
        print(f"  {algo}: not available ({reason})")
    if len(results) + len(failures) < 2:
        return
    print(f"seed {seed}, goal: hybrid reaches PPO's final score with >= {GOAL_SPEEDUP:.0f}x fewer env steps")
    if "ppo" not in results:
        print("  not evaluated: " + (f"ppo: not available ({failures['ppo']})" if "ppo" in failures
                                     else "ppo was not run"))
        return
    if "hybrid" not in results:
        print("  hybrid: " + (f"not available ({failures['hybrid']})" if "hybrid" in failures else "not run"))
        return
    for key, name, fmt in (("ret", "mean return", "{:.3f}"), ("head", "head-up fraction", "{:.1%}")):
        score = results["ppo"][-1][key]
        ppo_hit = first_reaching(results["ppo"], key, score)
        line = f"  by {name}: ppo final {fmt.format(score)}, first reached at {ppo_hit['steps']} steps; hybrid "
        hyb_hit = first_reaching(results["hybrid"], key, score)
        if hyb_hit is None:
            best = max(results["hybrid"], key=lambda r: r[key])
            print(line + f"never reached it (best {fmt.format(best[key])} at {best['steps']} steps) -> no")
            continue
        ratio = ppo_hit["steps"] / hyb_hit["steps"]
        print(line + f"at {hyb_hit['steps']} steps ({hyb_hit['checkpoint']}): {ratio:.2f}x fewer "
              f"-> {'yes' if ratio >= GOAL_SPEEDUP else 'no'}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=15.0, help="wall-clock training budget per run [min]")
    ap.add_argument("--algos", nargs="+", default=["ppo"],
                    help="from ppo, grad, hybrid, ddpg, a2c, run in this order (space- or comma-separated: ppo "
                         "hybrid)")
    ap.add_argument("--seeds", default="1", help="comma-separated seeds; every algo runs with each")
    ap.add_argument("--num-processes", type=int, default=PPOConfig.num_envs,
                    help="parallel envs of the training runs (default: the CLI's)")
    ap.add_argument("--num-steps", type=int, default=PPOConfig.num_steps,
                    help="rollout length per env (default: the CLI's)")
    ap.add_argument("--water", choices=("flat", "grid"), default=None, help="water model (default: the CLI's)")
    ap.add_argument("--train-args", default="", help="further flags for python -m taichi_swim.train, one string")
    ap.add_argument("--out-dir", default="/tmp/bench_train", help="runs go to <out-dir>/<algo>-seed<S>")
    ap.add_argument("--eval-trajs", type=int, default=10, help="episodes per checkpoint evaluation")
    ap.add_argument("--evaluations", type=int, default=12, help="about this many checkpoints are evaluated per run")
    ap.add_argument("--num-env-steps", type=int, default=PPOConfig.num_env_steps,
                    help="step budget of each run, which the learning rate decays over (default: the CLI's)")
    ap.add_argument("--est-fps", type=float, default=2800.0,
                    help="expected training env steps/s, sizes --checkpoint-every (PPO with the CLI defaults on "
                         "2 shared cores with 2 env workers, rollouts overlapped with the update: 2700-3200)")
    ap.add_argument("--pretrain-steps", type=int, default=None,
                    help=f"hybrid SHAC steps (default: the CLI's {HybridConfig.pretrain_steps}, 5-8 min of SHAC on "
                         "the grid water; at most a third of the step budget)")
    ap.add_argument("--quick", action="store_true", help="1-minute budget, 2 evaluation episodes")
    args = ap.parse_args()
    # A shell's background job ignores SIGINT and its children inherit that; the runs must stop on SIGINT.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if args.quick:
        args.minutes, args.eval_trajs = 1.0, 2
    algos = [a for arg in args.algos for a in arg.split(",") if a]
    unknown = sorted(set(algos) - {"ppo", "grad", "hybrid", "ddpg", "a2c"})
    if unknown:
        ap.error(f"--algos: unknown {unknown}; choose from ppo, grad, hybrid, ddpg, a2c")
    seeds = [int(s) for s in args.seeds.split(",")]
    print(f"{ENV}, water {args.water or 'CLI default'}, {args.num_processes} envs x {args.num_steps} steps, "
          f"train args '{args.train_args}', {args.minutes:g} min or {args.num_env_steps} env steps per run, "
          f"algos {algos}, seeds {seeds}, "
          f"{args.eval_trajs} deterministic evaluation episodes per checkpoint; {os.cpu_count()} cores")

    print(describe_cpu(), flush=True)
    from taichi_swim import runtime

    runtime.init()
    envs = EvalEnvs(min(args.eval_trajs, 16))
    table, per_seed = [], {}
    for seed in seeds:
        results, failures, speeds = {}, {}, {}
        for algo in algos:
            run_dir = Path(args.out_dir) / f"{algo}-seed{seed}"
            ended = train(algo, seed, args, run_dir)
            print(f"[{algo} seed {seed}] load average (1 min) after the run {os.getloadavg()[0]:.1f}", flush=True)
            speeds[algo] = throughput(run_dir, args.minutes * 60)
            rows = evaluate_run(run_dir, envs, args.eval_trajs, seed, args.minutes * 60)
            if rows:
                results[algo] = rows
                table += [dict(r, algo=algo, seed=seed) for r in rows]
            else:
                failures[algo] = f"no checkpoint within the budget; the run was ended by {ended}"
        per_seed[seed] = results, failures, speeds
    envs.close()
    print(describe_cpu(), flush=True)

    print(f"\n{'algo':<7} {'seed':>4}  {'checkpoint':<20} {'env steps':>10} {'wall s':>8} {'mean return':>12} "
          f"{'head up':>8} {'head height m':>14}")
    for r in table:
        print(f"{r['algo']:<7} {r['seed']:>4}  {r['checkpoint']:<20} {r['steps']:>10} {r['wall']:>8.0f} "
              f"{r['ret']:>12.3f} {r['head']:>8.1%} {r['height']:>+14.3f}")
    for seed, (results, failures, speeds) in per_seed.items():
        report_goals(seed, results, failures, speeds)


if __name__ == "__main__":
    main()
