"""Throughput of the pool water: the grid solver alone (fast and differentiable paths) and box_wrench.

    python benchmarks/bench_water.py [--precision float32|float64] [--threads N] [--seconds S]

Grid: steps/s of all envs together (multiply by envs for env-steps/s) for 64 and 256 envs at resolutions 32 and 64,
  fast-1: one ``step_all_fast`` launch per step; fast-10: one launch for the 10 steps of a control step (how the
  engine's fused kernel calls ``step_env``); diff: the differentiable kernels (``step``); grad: ``step_grad``.
box_wrench: one launch over (env, box) for 16 boxes per env, with and without deposits, flat and grid (the default
  resolution, 32).
"""
import argparse
import time

import numpy as np
import taichi as ti

from taichi_swim import runtime

STEPS = 10          # simulation steps per control step (time_len = STEPS + 1)
DT = 1.0 / 480.0


def rate(fn, seconds):
    """Calls of fn per second (after one warm-up call that also compiles)."""
    t0 = time.perf_counter()
    fn()
    ti.sync()
    compile_s = time.perf_counter() - t0
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        calls += 1
    ti.sync()
    return calls / (time.perf_counter() - t0), compile_s


def bench_grid(envs, res, seconds):
    from taichi_swim.kernels.water import WaterConfig, WaterGrid

    @ti.kernel
    def fused(w: ti.template()):
        for e in range(w.E):
            for t in range(STEPS):
                w.step_env(t, e, DT)

    cfg = WaterConfig(resolution=res)
    fast = WaterGrid(cfg, envs, STEPS + 1)
    fast.set_state(0, 0.01 * np.random.default_rng(0).normal(size=(envs, res, res)))

    def fast_1():
        for t in range(STEPS):
            fast.step_all_fast(t, DT)
        fast.copy_last_to_first()

    def fast_10():
        fused(fast)
        fast.copy_last_to_first()

    diff = WaterGrid(cfg, envs, STEPS + 1, requires_grad=True)
    diff.set_state(0, 0.01 * np.random.default_rng(0).normal(size=(envs, res, res)))

    def diff_fwd():
        for t in range(STEPS):
            diff.step(t, DT)

    def diff_bwd():
        for t in reversed(range(STEPS)):
            diff.step_grad(t, DT)

    out = {}
    for name, fn in (("fast-1", fast_1), ("fast-10", fast_10), ("diff", diff_fwd), ("grad", diff_bwd)):
        r, c = rate(fn, seconds)
        out[name] = (r * STEPS, c)
    return out


def bench_wrench(envs, mode, seconds):
    from taichi_swim.kernels.water import WaterConfig, WaterGrid
    nb = 16
    w = WaterGrid(WaterConfig(mode=mode), envs, STEPS + 1)
    c = ti.Vector.field(3, float, (envs, nb))
    f = ti.Vector.field(3, float, (envs, nb))
    rng = np.random.default_rng(1)
    dtype = np.float64 if runtime.real() == ti.f64 else np.float32
    c.from_numpy(np.concatenate([rng.uniform(-1, 1, (envs, nb, 2)), rng.uniform(1.6, 2.2, (envs, nb, 1))],
                                axis=2).astype(dtype))

    @ti.kernel
    def run(deposit: ti.template()):
        for e, b in c:
            rot = ti.Matrix([[0.8, -0.6, 0.0], [0.6, 0.8, 0.0], [0.0, 0.0, 1.0]])
            half = ti.Vector([0.05, 0.06, 0.15])
            v = ti.Vector([0.3, -0.2, 0.1])
            om = ti.Vector([1.0, 0.5, -0.3])
            if ti.static(deposit):
                fo, to = w.box_wrench(0, e, c[e, b], rot, half, v, om, c[e, b])
                f[e, b] = fo + to
            else:
                fo, to = w.box_wrench_no_deposit(0, e, c[e, b], rot, half, v, om, c[e, b])
                f[e, b] = fo + to

    out = {}
    for dep in ((False, True) if mode == "grid" else (False,)):
        r, comp = rate(lambda: run(dep), seconds)
        out["deposit" if dep else "no deposit"] = (1e6 / r, 1e9 / (r * envs * nb), comp)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--precision", default="float32", choices=["float32", "float64"])
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--seconds", type=float, default=1.0, help="timing window per measurement")
    args = ap.parse_args()
    runtime.init(precision=args.precision, num_threads=args.threads)
    print(f"precision {args.precision}, threads {args.threads or 'all'}; steps/s of all envs (compile s)")
    print(f"{'envs':>5} {'res':>4} | {'fast-1':>16} {'fast-10':>16} {'diff':>16} {'grad':>16}")
    for envs in (64, 256):
        for res in (32, 64):
            r = bench_grid(envs, res, args.seconds)
            cells = " ".join(f"{r[k][0]:9.0f} ({r[k][1]:4.1f})" for k in ("fast-1", "fast-10", "diff", "grad"))
            print(f"{envs:5d} {res:4d} | {cells}")
    from taichi_swim.kernels.water import WaterConfig
    print(f"box_wrench, 16 boxes per env, grid {WaterConfig().resolution}: us per launch, ns per box (compile s)")
    for mode in ("flat", "grid"):
        for envs in (64, 256):
            for name, (us, ns, comp) in bench_wrench(envs, mode, args.seconds).items():
                print(f"  {mode:4s} {envs:4d} envs {name:10s}: {us:8.1f} us  {ns:6.1f} ns/box  ({comp:.1f})")


if __name__ == "__main__":
    main()
