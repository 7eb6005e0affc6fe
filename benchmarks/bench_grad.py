"""Forward and backward time of a differentiable rollout (``DiffStepper`` + ``control_step``) and its memory.

Rollout: ``sim = pool.acquire(humanoid_spec(), SimParams(), N, 11, water, requires_grad=True)``,
``stepper = DiffStepper(sim)``, H repetitions of ``state = control_step(stepper, state, control, mass_scale,
max_torque)`` (10 simulation steps each) from the torso at z = 1.3 m in the pool, with random PD targets per
control step; loss = sum over the H steps of the torso heights ``state.body_pos[:, 0, 2]``. Every control input (tau,
targets, mass_scale, max_torque) requires a gradient.

Timed: the forward (building the autograd graph) and ``loss.backward()``, best of ``--repeats``, after a warm-up
rollout of 1 control step whose first forward / backward compile the fast / the differentiable and adjoint
kernels (reported separately; less when Taichi's offline cache has them). Memory: bytes of the tensors autograd
saves (``torch.autograd.graph.saved_tensors_hooks``, each storage counted once) per env per control step, plus
the fixed Taichi fields of the simulator (independent of H).

    python benchmarks/bench_grad.py [--quick] [--envs 64] [--horizons 16 64] [--water flat grid32]
                                    [--repeats R] [--threads N]
"""
import argparse
import os
import time
from dataclasses import replace

import numpy as np
import torch

START_Z = 1.3


def field_bytes(*objects) -> int:
    """Bytes of the Taichi fields (and their gradients) held as attributes of ``objects``."""
    import taichi as ti
    total = 0
    for obj in objects:
        for value in vars(obj).values():
            if isinstance(value, (ti.ScalarField, ti.MatrixField)):
                elems = int(np.prod(value.shape)) * (value.n * value.m if isinstance(value, ti.MatrixField) else 1)
                size = elems * (8 if value.dtype in (ti.f64, ti.i64) else 4)
                total += size * (2 if value.grad is not None else 1)
    return total


class SavedBytes:
    """Context manager summing the storage bytes of tensors saved for backward (each storage once)."""

    def __enter__(self):
        self.storages = {}

        def pack(t):
            s = t.untyped_storage()
            self.storages[s.data_ptr()] = s.nbytes()
            return t

        self.hooks = torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t)
        self.hooks.__enter__()
        return self

    def __exit__(self, *exc):
        self.hooks.__exit__(*exc)

    @property
    def total(self) -> int:
        return sum(self.storages.values())


class Rollout:
    """A differentiable rollout of one water setting."""

    def __init__(self, n: int, water: str):
        from taichi_swim.kernels import pool
        from taichi_swim.kernels.articulation import SimParams
        from taichi_swim.kernels.autodiff import DiffStepper
        from taichi_swim.kernels.water import WaterConfig
        from taichi_swim.model.urdf import humanoid_spec
        spec = humanoid_spec()
        config = None if water == "none" else (
            WaterConfig(mode="flat") if water == "flat" else WaterConfig(mode="grid", resolution=int(water[4:])))
        self.sim = pool.acquire(spec, SimParams(), n, 11, config, requires_grad=True)
        self.stepper = DiffStepper(self.sim)
        self.n, self.nj = n, spec.num_dofs
        dtype = self.stepper.dtype
        from taichi_swim.kernels.state import Control, State, place
        q = np.tile(self.sim.default_q(), (n, 1))
        q[:, 2], q[:, 3:7] = START_Z, (1.0, 0.0, 0.0, 0.0)
        self.state0 = State.from_q(self.sim, q)
        place(self.sim, self.state0)
        self.control = Control.zeros(self.sim)
        self.tau = torch.zeros(n, self.nj, dtype=dtype, requires_grad=True)
        self.mass_scale = torch.tensor(1.0, dtype=dtype, requires_grad=True)
        self.max_torque = torch.tensor(spec.joint_max_torque[1:], dtype=dtype, requires_grad=True)
        self.rng = np.random.default_rng(0)

    def forward(self, horizon: int) -> torch.Tensor:
        """Loss of an H-step rollout (graph built)."""
        from taichi_swim.kernels.autodiff import control_step
        state, loss = self.state0, 0.0
        for _ in range(horizon):
            target = torch.tensor(self.rng.uniform(-0.3, 0.3, (self.n, self.nj)), dtype=self.stepper.dtype,
                                  requires_grad=True)
            control = replace(self.control, tau=self.tau, target=target)
            state = control_step(self.stepper, state, control, self.mass_scale, self.max_torque)
            loss = loss + state.body_pos[:, 0, 2].sum()
        return loss

    def launches_per_control_step(self) -> tuple[int, int]:
        """Kernel launches of the simulation steps of one control step: (forward, backward) (forward: one for all
        its steps; backward: per step a fast recompute, which also zeroes the intermediates' gradients, and the
        adjoints)."""
        sim, steps = self.sim, self.stepper.steps
        diff = sum(len(sim.step_launches(t, adjoint=True)) for t in range(steps))
        return 1, steps + diff


def empty_launch_us() -> float:
    """Wall time of launching a trivial kernel (us)."""
    import taichi as ti
    x = ti.field(ti.f32, 64)

    @ti.kernel
    def touch():
        for e in x:
            x[e] += 1.0

    touch()
    ti.sync()
    start = time.perf_counter()
    for _ in range(2000):
        touch()
    ti.sync()
    return 1e6 * (time.perf_counter() - start) / 2000


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--horizons", type=int, nargs="+", default=[16, 64])
    ap.add_argument("--water", nargs="+", default=["flat", "grid32"], help="flat, gridR (R cells per side) or none")
    ap.add_argument("--repeats", type=int, default=2, help="timed rollouts per horizon (best reported)")
    ap.add_argument("--threads", type=int, default=None, help="Taichi CPU threads (default: all cores)")
    ap.add_argument("--quick", action="store_true", help="horizons 2 and 4, one repeat")
    args = ap.parse_args()
    if args.quick:
        args.horizons, args.repeats = [2, 4], 1
    os.environ.setdefault("TAICHI_SWIM_LOG", "error")   # the f64 -> f32 host copies warn on every compile
    import taichi_swim
    taichi_swim.init("cpu", "float32", args.threads)

    print(f"differentiable rollout: {args.envs} envs, 10 sim steps per control step, float32, "
          f"{args.threads or os.cpu_count()} Taichi threads; load average (1 min) {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores", flush=True)
    launch_us = empty_launch_us()
    results = []
    for water in args.water:
        r = Rollout(args.envs, water)
        start = time.perf_counter()
        loss = r.forward(1)
        first_fwd = time.perf_counter() - start
        start = time.perf_counter()
        loss.backward()
        first_bwd = time.perf_counter() - start
        print(f"{water}: first forward {first_fwd:.1f} s, first backward {first_bwd:.1f} s (kernel compilation; less "
              "when Taichi's offline cache has the kernels)", flush=True)
        fwd_launches, bwd_launches = r.launches_per_control_step()
        fixed_mb = field_bytes(r.sim, r.sim.model, *([r.sim.water] if r.sim.water is not None else [])) / 2 ** 20
        for h in args.horizons:
            best_f = best_b = float("inf")
            for _ in range(args.repeats):
                with SavedBytes() as saved:
                    start = time.perf_counter()
                    loss = r.forward(h)
                    best_f = min(best_f, time.perf_counter() - start)
                start = time.perf_counter()
                loss.backward()
                best_b = min(best_b, time.perf_counter() - start)
            results.append((water, h, best_f, best_b, saved.total / (args.envs * h), fixed_mb,
                            fwd_launches, bwd_launches))

    print(f"\n{'water':>7} {'H':>4} | {'forward s':>9} {'backward s':>10} {'bwd/fwd':>7} | {'fwd ms/step':>11} "
          f"{'bwd ms/step':>11} | {'saved B/env/step':>16} {'fixed fields MB':>15}")
    for water, h, f, b, per, fixed, _, _ in results:
        print(f"{water:>7} {h:4d} | {f:9.2f} {b:10.2f} {b / f:6.1f}x | {1e3 * f / h:11.1f} {1e3 * b / h:11.1f} | "
              f"{per:16.0f} {fixed:15.1f}")
    print("(saved B/env/step: tensors autograd keeps for backward, per env per control step; fixed fields: the "
          "simulator's Taichi fields with gradients, independent of H)")

    print(f"\nwhat the backward does per control step: restore the 10-step window's body states saved by the "
          f"forward (with a water grid also its water at the water-refresh steps), then per simulation step "
          f"recompute its intermediates (one fast kernel) and run the adjoints of its differentiable launches (one "
          f"kernel per stage, one loop per tree level, serial up to 256 envs on the CPU). Empty kernel launch here: {launch_us:.0f} us.")
    longest = {water: (h, f, b, nf, nb) for water, h, f, b, _, _, nf, nb in results}   # the largest H of each
    for water, (h, f, b, nf, nb) in longest.items():
        print(f"  {water}: {nf} launches forward, ~{nb} backward per control step -> launch cost alone "
              f"~{nf * launch_us / 1e3:.1f} of {1e3 * f / h:.1f} ms forward, ~{nb * launch_us / 1e3:.1f} of "
              f"{1e3 * b / h:.1f} ms backward (H={h})")
    worst = max(results, key=lambda x: x[3] / x[2])
    print(f"\ngoal: backward <= 3x forward. Worst: {worst[0]} H={worst[1]} at {worst[3] / worst[2]:.1f}x -> "
          + ("met." if worst[3] / worst[2] <= 3 else "NOT met."))


if __name__ == "__main__":
    main()
