"""Control steps per second of ``SwimVectorEnv`` (flat water, grid 32, grid 64) beside gymnasium's Humanoid-v5.

Each configuration runs in this process (``--threads`` Taichi threads) and, for every ``--workers`` W, as a
``ProcessVectorEnv`` of W worker processes with one Taichi thread each. torch (the observation and reward) uses
one thread, as in training.

Every configuration (N envs x water) is built and warmed up first (its first ``step`` compiles the kernels: reported
as "first step"), then all are timed in ``--rounds`` interleaved rounds of ``--seconds`` each (median reported), so
that the machine's load drifts alike over all of them. Random actions in [-1, 1], position control, 10 simulation
steps (dt = 1/480 s) per control step, episodes of 240 control steps with the env's own resets.

Columns: ctrl/s = control steps per second of the whole batch; env-ctrl/s = N x ctrl/s; physics = share of the
env step spent in ``sim.steps`` + slot copies (the rest is the host side: actions, observation, reward in torch);
x PyBullet = env-ctrl/s / 100 (the assignment's PyBullet figure: about 100 control steps/s on one core; goal
>= 100x for the batch). Water share = 1 - t(flat) / t(grid) at the same N: the part of a grid step that the
simulated water adds over the flat plane (buoyancy and drag on the flat plane are in both).

Humanoid-v5: ``gymnasium.make("Humanoid-v5")`` (MuJoCo, 5 x 0.003 s per control step, one env, one thread),
random actions, reset when an episode ends (inside the timing, as in the swim envs).

    python benchmarks/bench_env.py [--quick] [--envs 1 64 256 1024] [--grids 32 64] [--threads N] [--workers 2]
                                   [--seconds S] [--rounds R] [--skip-largest-grid]
"""
import argparse
import os
import statistics
import time

import numpy as np

PYBULLET_CTRL_PER_S = 100.0
SWIM_CONTROL_DT = 10 / 480


def rate(step, seconds: float) -> float:
    """Calls of step() per second over a window of ``seconds`` (at least one call)."""
    calls, start = 0, time.perf_counter()
    while calls == 0 or time.perf_counter() - start < seconds:
        step()
        calls += 1
    return calls / (time.perf_counter() - start)


class SwimCase:
    """One SwimVectorEnv configuration: built, reset and stepped once (compile) at construction."""

    def __init__(self, n: int, water: str, resolution: int, workers: int = 1):
        from taichi_swim.envs import make_vector_env
        self.n, self.workers = n, workers
        self.label = ("flat" if water == "flat" else f"grid{resolution}") + (f"x{workers}p" if workers > 1 else "")
        start = time.perf_counter()
        self.env = make_vector_env(n, workers=workers, water=water, grid_resolution=resolution)
        self.env.reset(seed=0)
        rng = np.random.default_rng(0)
        nj = self.env.single_action_space.shape[0]
        self.actions = rng.uniform(-1.0, 1.0, (16, n, nj)).astype(np.float32)
        self.k = 0
        self.step()
        self.first_step_s = time.perf_counter() - start
        self.env_rates, self.physics_rates = [], []

    def step(self):
        self.env.step(self.actions[self.k % len(self.actions)])
        self.k += 1

    def physics(self):
        """The simulation part of ``SwimVectorEnv.step``."""
        from taichi_swim.kernels.state import step
        env = self.env
        step(env.sim, env.state, env.control, env._next, env.config.control_skip)

    def measure(self, seconds: float):
        import taichi as ti
        self.env_rates.append(rate(self.step, seconds))
        if self.workers == 1:       # the workers' simulators are in their own processes
            self.physics_rates.append(rate(self.physics, seconds / 2))
            ti.sync()

    @property
    def ctrl_per_s(self) -> float:
        return statistics.median(self.env_rates)

    @property
    def physics_per_s(self) -> float:
        return statistics.median(self.physics_rates)

    @property
    def physics_share(self) -> float:
        return self.ctrl_per_s / self.physics_per_s


class GymCase:
    """gymnasium's MuJoCo Humanoid-v5 with random actions."""

    def __init__(self):
        import gymnasium as gym
        self.env = gym.make("Humanoid-v5")
        self.env.reset(seed=0)
        self.env.action_space.seed(0)
        self.actions = [self.env.action_space.sample() for _ in range(64)]
        self.control_dt = self.env.unwrapped.dt
        self.k, self.rates = 0, []

    def step(self):
        _, _, terminated, truncated, _ = self.env.step(self.actions[self.k % len(self.actions)])
        self.k += 1
        if terminated or truncated:
            self.env.reset()

    def measure(self, seconds: float):
        self.rates.append(rate(self.step, seconds))

    @property
    def ctrl_per_s(self) -> float:
        return statistics.median(self.rates)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 64, 256, 1024])
    ap.add_argument("--grids", type=int, nargs="*", default=[32, 64], help="grid resolutions (besides flat)")
    ap.add_argument("--threads", type=int, default=None, help="Taichi CPU threads (default: all cores)")
    ap.add_argument("--workers", type=int, nargs="*", default=[2],
                    help="also time ProcessVectorEnv with this many worker processes (one Taichi thread each; "
                         "label 'x<W>p')")
    ap.add_argument("--seconds", type=float, default=2.0, help="timing window per configuration and round")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds (median reported)")
    ap.add_argument("--skip-largest-grid", action="store_true",
                    help="leave out the largest N with the finest grid (memory and time)")
    ap.add_argument("--quick", action="store_true", help="N = 1, 64; flat and grid 32; 1 round of 0.5 s")
    args = ap.parse_args()
    if args.quick:
        args.envs, args.grids, args.seconds, args.rounds = [1, 64], [32], 0.5, 1
    os.environ.setdefault("TAICHI_SWIM_LOG", "error")   # the f64 -> f32 host copies warn on every compile
    import taichi_swim
    import torch
    torch.set_num_threads(1)
    taichi_swim.init("cpu", "float32", args.threads)

    waters = [("flat", 32)] + [("grid", r) for r in args.grids]
    skipped = (max(args.envs), f"grid{max(args.grids)}") if args.skip_largest_grid and args.grids else None
    cases = []
    for n in args.envs:
        for water, res in waters:
            if skipped == (n, "flat" if water == "flat" else f"grid{res}"):
                continue
            for workers in [1] + [w for w in args.workers if 1 < w <= n]:
                cases.append(SwimCase(n, water, res, workers))
                print(f"built N={n:5d} {cases[-1].label:8s}: first step {cases[-1].first_step_s:6.1f} s", flush=True)
    gym_case = GymCase()
    load = [os.getloadavg()[0]]
    for _ in range(args.rounds):
        gym_case.measure(args.seconds)
        for case in cases:
            case.measure(args.seconds)
    load.append(os.getloadavg()[0])

    print(f"\nSwimVectorEnv: float32, {args.threads or os.cpu_count()} Taichi threads, position control, "
          f"10 sim steps per control step; median of {args.rounds} round(s) of {args.seconds} s; "
          f"load average (1 min) {load[0]:.1f} / {load[1]:.1f} on {os.cpu_count()} cores")
    print(f"{'water':>8} {'N':>5} | {'ctrl/s':>9} {'env-ctrl/s':>11} {'sim s/s':>8} {'physics':>8} "
          f"{'x PyBullet':>10} | {'first step s':>12}")
    for case in cases:
        env_rate = case.ctrl_per_s * case.n
        print(f"{case.label:>8} {case.n:5d} | {case.ctrl_per_s:9.1f} {env_rate:11.0f} "
              f"{env_rate * SWIM_CONTROL_DT:8.1f} {format(case.physics_share, '8.0%') if case.physics_rates else '–':>8} "
              f"{env_rate / PYBULLET_CTRL_PER_S:9.1f}x | "
              f"{case.first_step_s:12.1f}")
    if skipped:
        print(f"{skipped[1]:>6} {skipped[0]:5d} | skipped (--skip-largest-grid)")
    g = gym_case
    print(f"{'Humanoid-v5':>12} | {g.ctrl_per_s:9.1f} {g.ctrl_per_s:11.0f} {g.ctrl_per_s * g.control_dt:8.1f}"
          f" {'':>8} {g.ctrl_per_s / PYBULLET_CTRL_PER_S:9.1f}x |  (1 env, control step {g.control_dt * 1000:.0f} ms)")
    print("(sim s/s: simulated seconds per wall second over all envs; a swim control step is 20.8 ms; "
          "x<W>p: W worker processes with one Taichi thread each, physics share not measured)")

    by = {(c.n, c.label): c for c in cases}
    grids = [f"grid{r}" for r in args.grids]
    if grids:
        print("\nwater share of the step, 1 - t(flat)/t(grid): whole env step / physics only")
        print(f"{'N':>5} | " + " | ".join(f"{label:>15}" for label in grids))
        for n in args.envs:
            flat = by[(n, "flat")]
            cells = []
            for label in grids:
                c = by.get((n, label))
                if c is None:
                    cells.append(f"{'skipped':>15}")
                else:
                    whole, physics = 1 - c.ctrl_per_s / flat.ctrl_per_s, 1 - c.physics_per_s / flat.physics_per_s
                    cells.append(f"{whole:6.0%} / {physics:6.0%}")
            print(f"{n:5d} | " + " | ".join(cells))

    best = max(cases, key=lambda c: c.ctrl_per_s * c.n)
    ratio = best.ctrl_per_s * best.n / PYBULLET_CTRL_PER_S
    print("\nours / Humanoid-v5 (env-control-steps/s): " + ", ".join(
        f"{c.label} N={c.n} {c.ctrl_per_s * c.n / g.ctrl_per_s:.1f}x" for c in cases))
    print(f"goal: >= 100x the PyBullet figure (100 control steps/s on one core) for the batch. Best: {best.label} "
          f"N={best.n} at {ratio:.0f}x -> {'met' if ratio >= 100 else 'NOT met'}; per water mode: " + ", ".join(
              f"{label} {max(c.ctrl_per_s * c.n for c in cases if c.label == label) / PYBULLET_CTRL_PER_S:.0f}x"
              for label in dict.fromkeys(c.label for c in cases)))


if __name__ == "__main__":
    main()
