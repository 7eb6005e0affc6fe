"""Where a first run's Taichi compilation goes: every kernel the main job compiles, timed, with an empty cache.

Runs ``python -m taichi_swim.train`` in this process with one env worker (the envs of one of the main job's
workers: ``--num-envs 32``) on a tiny budget that goes through every phase of the default hybrid run (a SHAC
window, the hand-over, a PPO iteration, the final evaluation), with Taichi's offline cache in a fresh directory.
Each kernel launch that compiles a new variant is timed (Python AST transform, LLVM compile, first launch), and
the table lists the kernels by compile time: forward and adjoint (``.grad``) separately, with the number of
variants (one per simulator instance and template argument). A second, cached run in a new process shows what
the cache saves.

    python benchmarks/bench_compile.py [--env-name taichi_swim/HumanoidFloat-v0] [--top 25] [--cache DIR]
                                       [--train-args "--algo ppo"]
"""
import argparse
import collections
import os
import shlex
import subprocess
import sys
import tempfile
import time

from calibration import describe as describe_cpu


def profile_compiles():
    """Patch Taichi's kernel launch to time launches that compile a new variant; returns the record list
    [(name, mode, seconds)]."""
    from taichi.lang import kernel_impl

    records = []
    launch = kernel_impl.Kernel.__call__

    def timed(self, *args, **kwargs):
        before = len(self.compiled_kernels)
        start = time.perf_counter()
        out = launch(self, *args, **kwargs)
        if len(self.compiled_kernels) > before:
            mode = "adjoint" if "REVERSE" in str(self.autodiff_mode) else "forward"
            records.append((self.func.__qualname__, mode, time.perf_counter() - start))
        return out

    kernel_impl.Kernel.__call__ = timed
    return records


def train_argv(args, save_dir: str) -> list[str]:
    return ["--env-name", args.env_name, "--env-workers", "1", "--num-envs", "32", "--num-env-steps", "4096",
            "--hybrid.pretrain-steps", "1024", "--num-steps", "64", "--eval-episodes", "1",
            "--save-dir", save_dir, "--no-progress", *shlex.split(args.train_args)]


def child(args) -> None:
    """One training run in this process, with the compile profile printed as ``RECORD name|mode|seconds``."""
    records = profile_compiles()
    from taichi_swim.train.run import main

    with tempfile.TemporaryDirectory() as save_dir:
        start = time.perf_counter()
        code = main(train_argv(args, save_dir))
        wall = time.perf_counter() - start
    for name, mode, seconds in records:
        print(f"RECORD {name}|{mode}|{seconds:.4f}")
    print(f"WALL {wall:.2f} {code}")


def run_child(args, cache: str) -> tuple[list[tuple[str, str, float]], float]:
    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=cache)
    cmd = [sys.executable, __file__, "--child", "--env-name", args.env_name, "--train-args", args.train_args]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=os.path.dirname(__file__) or ".")
    records, wall = [], float("nan")
    for line in out.stdout.splitlines():
        if line.startswith("RECORD "):
            name, mode, seconds = line[7:].split("|")
            records.append((name, mode, float(seconds)))
        elif line.startswith("WALL "):
            wall = float(line.split()[1])
    if out.returncode != 0 or wall != wall:
        sys.exit(f"training run failed (exit {out.returncode}):\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}")
    return records, wall


def report(records, wall: float, top: int, title: str) -> None:
    total = sum(s for _, _, s in records)
    by_mode = collections.Counter()
    per_kernel = collections.defaultdict(lambda: [0, 0.0])
    for name, mode, seconds in records:
        by_mode[mode] += seconds
        entry = per_kernel[(name, mode)]
        entry[0] += 1
        entry[1] += seconds
    print(f"\n{title}: run {wall:.1f} s, of which compiling {total:.1f} s in {len(records)} kernel variants "
          f"(forward {by_mode['forward']:.1f} s, adjoint {by_mode['adjoint']:.1f} s)")
    print(f"  {'kernel':58s} {'mode':8s} {'variants':>8s} {'seconds':>8s}")
    for (name, mode), (count, seconds) in sorted(per_kernel.items(), key=lambda kv: -kv[1][1])[:top]:
        print(f"  {name:58s} {mode:8s} {count:8d} {seconds:8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env-name", default="taichi_swim/HumanoidFloat-v0")
    parser.add_argument("--train-args", default="", help="more train flags, e.g. '--algo ppo'")
    parser.add_argument("--top", type=int, default=25, help="kernels listed")
    parser.add_argument("--cache", help="offline cache directory to use (default: a fresh temporary one)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args)
        return
    print(describe_cpu(), flush=True)
    with tempfile.TemporaryDirectory() as fresh:
        cache = args.cache or fresh
        records, wall = run_child(args, cache)
        report(records, wall, args.top, "empty cache")
        records, wall = run_child(args, cache)
        report(records, wall, 5, "the same run again, from the cache")
    print(describe_cpu())


if __name__ == "__main__":
    main()
