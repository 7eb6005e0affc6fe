"""Simulation steps per second of the humanoid: taichi_swim (1 and 2 threads) against MuJoCo, in one run.

Scenario (both engines): no water, position control (random PD targets, uniform in the joint limits, new every
control step of 10 simulation steps at dt = 1/480 s), floor on. Every episode starts with the torso at z = 1.3 m,
joints at 0, at rest, so the humanoid falls to the floor; an episode is ``--control-steps`` control steps.

taichi_swim: ``Simulator(model, N, time_len=11)`` per N, float32; per control step ``set_control(target=...)``,
``steps(0, 10)``, ``copy_slot(10, 0)``. Each thread count runs in its own subprocess (Taichi is initialised once
per process). The first control step of each N (kernel compilation, or loading from Taichi's offline cache) is
timed separately; ``--cold-cache`` gives the workers an empty cache so that it is the real compile time.

MuJoCo: ``spec_to_mjcf(humanoid_spec(), contact=True, limits=True)`` (the exporter adds no floor) plus
* a floor plane ``<geom type="plane">`` in the worldbody;
* one ``<position>`` actuator per joint with the kernels' gains: kp = 20 × max torque, kv = 0.05 × kp,
  forcerange ± max torque (a hard clip where the kernels saturate smoothly with tanh);
* ``<contact><exclude>`` for every body pair the kernels never collide (adjacent links, pairs touching in the
  reference pose), so both engines test the same body pairs (MuJoCo with box-box contacts, the kernels with
  sphere proxies; both collide every box with the floor).
Integrator: the exporter's Euler with eulerdamp disabled, at the same dt. Joint limits are MuJoCo constraints
(springs in the kernels). MuJoCo runs in the same worker, right after ours at each N (so that each ratio
compares neighbouring measurements): for the batch one ``mujoco.rollout.Rollout(nthread=k).rollout(...,
nstep=10)`` call per control step (k = 1: nthread=0, the calling thread), and a single-env ``mj_step`` loop.

    python benchmarks/bench_step.py [--quick] [--envs 1 64 256 1024] [--threads 1 2] [--processes 2]
                                    [--seconds S] [--control-steps C] [--cold-cache]

``--processes P`` (default 2) also runs P concurrent one-thread workers that share each N (N / P envs each, the
way ``ProcessVectorEnv`` splits a batch), their timing windows started together, and sums their steps/s.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET

import numpy as np

DT = 1.0 / 480.0
SKIP = 10            # simulation steps per control step
START_Z = 1.3        # torso start height (m)
SEED = 0


def target_bank(spec, num_envs: int, control_steps: int) -> np.ndarray:
    """(control_steps, num_envs, nj) random PD targets [rad], uniform in the joint limits (same in both engines)."""
    rng = np.random.default_rng(SEED)
    lo, hi = spec.joint_lower[1:], spec.joint_upper[1:]
    return rng.uniform(lo, hi, (control_steps, num_envs, spec.num_dofs))


def timed_episodes(run_episode, seconds: float) -> tuple[int, float, float]:
    """Run whole episodes until ``seconds`` have passed (at least one): (episodes, wall s, process CPU s)."""
    episodes, start, cpu = 0, time.perf_counter(), time.process_time()
    while episodes == 0 or time.perf_counter() - start < seconds:
        run_episode()
        episodes += 1
    return episodes, time.perf_counter() - start, time.process_time() - cpu


def per_call_us(fn, calls: int) -> float:
    """Mean wall time of fn() in microseconds over ``calls`` calls (after one warm-up call)."""
    import taichi as ti
    fn()
    ti.sync()
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    ti.sync()
    return 1e6 * (time.perf_counter() - start) / calls


# ---------------------------------------------------------------------------------------------- taichi_swim worker
def worker(envs, threads: int, control_steps: int, seconds: float, barrier: bool = False) -> dict:
    """Figures at one thread count (run in a subprocess): for each N our throughput and launch costs, then
    MuJoCo's rollout right after it (paired in time); plus MuJoCo's single-env loop.

    ``barrier``: one of several concurrent processes (``run_processes``): only our throughput, each timing
    window started by the parent's "go" line on stdin after every process has said it is ready."""
    import taichi as ti
    import torch

    import taichi_swim
    from taichi_swim.kernels.articulation import Model, SimParams
    from taichi_swim.kernels.dynamics import Simulator
    from taichi_swim.kernels.state import Control, State, step
    from taichi_swim.model.urdf import humanoid_spec

    os.environ.setdefault("TAICHI_SWIM_LOG", "error")   # the f64 -> f32 host copies warn on every compile
    taichi_swim.init("cpu", "float32", threads)
    spec = humanoid_spec()
    model = Model(spec, SimParams(position_control=True, floor=True))
    mj_model = mujoco_model(spec)

    @ti.kernel
    def touch(x: ti.template()):
        for e in x:
            x[e] += 1.0

    out = {}
    for n in envs:
        sim = Simulator(model, n, time_len=SKIP + 1)
        q0 = np.tile(sim.default_q(), (n, 1))
        q0[:, 2], q0[:, 3:7] = START_Z, (1.0, 0.0, 0.0, 0.0)
        qd0 = np.zeros((n, model.nv))
        bank = target_bank(spec, n, control_steps)

        def control_step(targets):
            sim.set_control(target=targets)
            sim.steps(0, SKIP)
            sim.copy_slot(SKIP, 0)

        def episode():
            sim.set_state(0, q0, qd0)
            for targets in bank:
                control_step(targets)
            ti.sync()

        sim.set_state(0, q0, qd0)
        start = time.perf_counter()
        control_step(bank[0])
        ti.sync()
        compile_s = time.perf_counter() - start
        if barrier:
            print("ready", flush=True)
            sys.stdin.readline()
        episodes, elapsed, cpu = timed_episodes(episode, seconds)
        env_steps = n * SKIP * control_steps * episodes
        z = sim.get_q(0)[:, 2]
        blown = int(State.from_q(sim, sim.get_q(0), sim.get_qd(0)).blown_up(200.0).sum())
        if barrier:
            out[n] = {"steps_per_s": env_steps / elapsed, "cpu_us": 1e6 * cpu / env_steps, "compile_s": compile_s,
                      "final_z": float(np.mean(z)), "blown_up": blown}
            continue
        calls = max(20, min(2000, 200000 // n))
        field = ti.field(ti.f32, n)
        state, control = State.from_q(sim, q0, qd0), Control.zeros(sim)
        control.target[:] = torch.from_numpy(bank[0].astype(np.float32))
        control_calls = max(5, calls // (3 * SKIP))
        out[n] = {
            "steps_per_s": env_steps / elapsed, "cpu_us": 1e6 * cpu / env_steps,
            "compile_s": compile_s,
            "empty_launch_us": per_call_us(lambda: touch(field), calls),
            "stage_us": [per_call_us(lambda k=k: k(0), calls) for k in
                         (sim._fast_kinematics_forces, sim._fast_articulated_inertia,
                          sim._fast_accelerations_integrate)],
            "set_control_us": per_call_us(lambda: sim.set_control(target=bank[0]), calls),
            "copy_slot_us": per_call_us(lambda: sim.copy_slot(SKIP, 0), calls),
            "slot_control_step_us": per_call_us(lambda: control_step(bank[0]), control_calls),
            "state_control_step_us": per_call_us(lambda: step(sim, state, control, state, SKIP), control_calls),
            "final_z": float(np.mean(z)), "blown_up": blown,
            "mujoco": mujoco_batch(mj_model, bank, threads, seconds),
        }
    if barrier:
        return {"envs": out}
    return {"envs": out, "mj_single": mujoco_single(mj_model, target_bank(spec, 1, control_steps), seconds)}


def run_processes(envs, processes: int, control_steps: int, seconds: float) -> dict:
    """{N: summed steps/s} of ``processes`` concurrent 1-thread workers with N / processes envs each, every
    timing window started together (a ready/go barrier over the workers' stdin and stdout)."""
    sizes = [n // processes for n in envs]
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--barrier", "--threads", "1",
           "--control-steps", str(control_steps), "--seconds", str(seconds), "--envs", *map(str, sizes)]
    procs = [subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) for _ in range(processes)]
    for _ in sizes:
        for p in procs:
            line = p.stdout.readline()
            while line and line.strip() != "ready":      # Taichi's banner and other chatter
                line = p.stdout.readline()
            if not line:
                for q in procs:
                    q.kill()
                sys.exit(f"a concurrent worker ended before its timing window (exit code {p.wait()})")
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
    results = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]
    return {n: sum(r["envs"][str(size)]["steps_per_s"] for r in results) for n, size in zip(envs, sizes)}


def run_workers(envs, threads, control_steps, seconds, cold_cache: bool) -> dict:
    """{threads: worker result} from one subprocess per thread count (sequential: they would share the cores)."""
    env = dict(os.environ)
    tmp = tempfile.TemporaryDirectory(prefix="bench_step_cache_") if cold_cache else None
    if tmp is not None:
        env["TI_OFFLINE_CACHE_FILE_PATH"] = tmp.name
    results = {}
    for k in threads:
        cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--threads", str(k),
               "--control-steps", str(control_steps), "--seconds", str(seconds), "--envs", *map(str, envs)]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            sys.exit(f"worker with {k} thread(s) failed:\n{proc.stderr}")
        results[k] = json.loads(proc.stdout.strip().splitlines()[-1])
    if tmp is not None:
        tmp.cleanup()
    return results


# ---------------------------------------------------------------------------------------------- MuJoCo
def mujoco_model(spec):
    """The humanoid in MuJoCo with floor, position actuators and the kernels' collision pairs (module doc)."""
    import mujoco

    from taichi_swim.kernels.articulation import SimParams, reference_body_poses, self_collision_pairs, sphere_proxies
    from taichi_swim.model.mjcf import spec_to_mjcf

    params = SimParams()
    root = ET.fromstring(spec_to_mjcf(spec, timestep=DT, contact=True, limits=True))
    ET.SubElement(root.find("worldbody"), "geom", name="floor", type="plane", size="0 0 1")
    bodies, centres, radii = sphere_proxies(spec)
    pos, rot = reference_body_poses(spec)
    world_centres = np.array([pos[b] + rot[b] @ c for b, c in zip(bodies, centres)])
    pairs = self_collision_pairs(spec, bodies, radii, world_centres)
    colliding = {tuple(sorted((int(bodies[i]), int(bodies[j])))) for i, j in pairs}
    with_geoms = sorted(set(int(b) for b in spec.geom_body))
    contact = ET.SubElement(root, "contact")
    for a in with_geoms:
        for b in with_geoms:
            if a < b and (a, b) not in colliding:
                ET.SubElement(contact, "exclude", body1=spec.body_names[a], body2=spec.body_names[b])
    actuator = ET.SubElement(root, "actuator")
    for i in range(1, spec.num_bodies):
        tmax = float(spec.joint_max_torque[i])
        kp = params.kp_per_max_torque * tmax
        ET.SubElement(actuator, "position", joint=spec.joint_names[i], kp=repr(kp), kv=repr(params.kd_per_kp * kp),
                      ctrllimited="false", forcelimited="true", forcerange=f"{-tmax!r} {tmax!r}")
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def mujoco_start(model):
    """(MjData at the start pose, its full physics state vector)."""
    import mujoco
    data = mujoco.MjData(model)
    data.qpos[2] = START_Z
    mujoco.mj_forward(model, data)
    state = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return data, state


def mujoco_single(model, bank, seconds: float) -> tuple[float, float]:
    """(steps/s, CPU us per step) of a Python loop of ``mj_step`` on one env."""
    import mujoco
    data, start_state = mujoco_start(model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS

    def episode():
        mujoco.mj_setState(model, data, start_state, spec)
        for targets in bank[:, 0]:
            data.ctrl[:] = targets
            for _ in range(SKIP):
                mujoco.mj_step(model, data)

    episodes, elapsed, cpu = timed_episodes(episode, seconds)
    steps = SKIP * len(bank) * episodes
    return steps / elapsed, 1e6 * cpu / steps


def mujoco_batch(model, bank, threads: int, seconds: float) -> tuple[float, float, float]:
    """(env-steps/s, CPU us per env-step, mean final torso z) of ``Rollout(nthread).rollout`` called once per
    control step."""
    import mujoco
    from mujoco.rollout import Rollout
    n = bank.shape[1]
    _, start_state = mujoco_start(model)
    datas = [mujoco.MjData(model) for _ in range(threads)]
    out = np.empty((n, SKIP, start_state.size))
    final = np.empty((n, start_state.size))
    with Rollout(nthread=threads if threads > 1 else 0) as pool:
        def episode():
            state = np.tile(start_state, (n, 1))
            for targets in bank:
                pool.rollout(model, datas, state, targets[:, None, :], nstep=SKIP, state=out)
                state = np.ascontiguousarray(out[:, -1])
            final[:] = state

        episode()
        episodes, elapsed, cpu = timed_episodes(episode, seconds)
    env_steps = n * SKIP * len(bank) * episodes
    return env_steps / elapsed, 1e6 * cpu / env_steps, float(np.mean(final[:, 1 + 2]))   # state[0] is time


# ---------------------------------------------------------------------------------------------- report
def report(ours: dict, mj_single, mj_batch: dict, envs, threads, args, load, procs: dict) -> None:
    """Print the tables, the analysis of where the time goes and the goal check."""
    print(f"humanoid (23 DoF, 16 boxes), no water, floor on, position control, dt = 1/480 s, float32 kernels; "
          f"episodes of {args.control_steps} control steps x {SKIP} steps from torso z = {START_Z} m")
    print(f"load average (1 min) at start / end: {load[0]:.1f} / {load[1]:.1f} on {os.cpu_count()} cores")
    cols = [f"ours {k}T" for k in threads] + [f"MJ {k}T" for k in threads]
    print("\nenv-steps/s (all envs together); ratio = ours / MuJoCo rollout at the same thread count")
    print(" | ".join(f"{h:>10}" for h in ["N", *cols, *(f"ratio {k}T" for k in threads)]))
    for n in envs:
        print(" | ".join([f"{n:>10d}"] + [f"{ours[k][n]['steps_per_s']:>10.0f}" for k in threads] +
                         [f"{mj_batch[k][n][0]:>10.0f}" for k in threads] +
                         [f"{ours[k][n]['steps_per_s'] / mj_batch[k][n][0]:>9.2f}x" for k in threads]))
    line = f"MuJoCo single-env mj_step loop: {mj_single[0]:.0f} steps/s, {mj_single[1]:.1f} CPU us/step"
    if 1 in envs:
        line += "; ours at N=1: " + ", ".join(f"{k}T {ours[k][1]['steps_per_s'] / mj_single[0]:.2f}x" for k in threads)
    print(line)

    print("\nCPU us per env-step (process CPU time of all threads / env-steps) and cores busy (CPU / wall time)")
    print(" | ".join(f"{h:>13}" for h in ["N", *cols, *(f"cores {c}" for c in cols)]))
    for n in envs:
        cpu = [ours[k][n]["cpu_us"] for k in threads] + [mj_batch[k][n][1] for k in threads]
        rate = [ours[k][n]["steps_per_s"] for k in threads] + [mj_batch[k][n][0] for k in threads]
        print(" | ".join([f"{n:>13d}"] + [f"{c:>13.1f}" for c in cpu] + [f"{c * r / 1e6:>13.2f}" for c, r in
                                                                         zip(cpu, rate)]))
    print("sanity, mean final torso z (m) [blown-up envs]: " + "; ".join(
        f"N={n} ours " + ", ".join(f"{ours[k][n]['final_z']:.2f} [{ours[k][n]['blown_up']}]" for k in threads)
        + f", MJ {mj_batch[threads[0]][n][2]:.2f}" for n in envs))

    print("\nfirst control step (kernel compilation" +
          (", empty offline cache" if args.cold_cache else "; less when Taichi's offline cache has the kernels") +
          "), s: " + "; ".join(f"{k}T " + ", ".join(f"N={n} {ours[k][n]['compile_s']:.1f}" for n in envs)
                               for k in threads))

    print("\nwhere the time goes, us per call of each stage run as a kernel of its own (``steps`` runs the three "
          "fused, one launch for a control step's 10 steps; set_control and copy_slot once per control step; "
          "kernel/env = (step - 3 empty launches) / N)")
    print(f"{'T':>2} {'N':>5} | {'empty':>7} {'kin+forces':>10} {'art.inert':>9} {'acc+integ':>9} {'step':>8} "
          f"{'kernel/env':>10} | {'set_ctrl':>8} {'copy':>6}")
    for k in threads:
        for n in envs:
            r = ours[k][n]
            step = sum(r["stage_us"])
            print(f"{k:>2} {n:>5} | {r['empty_launch_us']:7.1f} {r['stage_us'][0]:10.1f} {r['stage_us'][1]:9.1f} "
                  f"{r['stage_us'][2]:9.1f} {step:8.1f} {(step - 3 * r['empty_launch_us']) / n:10.2f} | "
                  f"{r['set_control_us']:8.1f} {r['copy_slot_us']:6.1f}")

    print("\none control step (10 simulation steps), us per call: through the time-slot API (set_control, steps, "
          "copy_slot) and through State / Control (kernels/state.py: the kernels read and write the user's tensors, "
          "body poses included)")
    for k in threads:
        print(f"  {k}T: " + "; ".join(f"N={n} {ours[k][n]['slot_control_step_us']:.0f} / "
                                      f"{ours[k][n]['state_control_step_us']:.0f} "
                                      f"({ours[k][n]['state_control_step_us'] / ours[k][n]['slot_control_step_us']:.2f}x)"
                                      for n in envs))

    lo, hi, top = envs[0], envs[-1], threads[-1]
    small, large = ours[top][lo], ours[top][hi]
    small_step, large_step = sum(small["stage_us"]), sum(large["stage_us"])
    fixed = (small["empty_launch_us"] + small["set_control_us"] + small["copy_slot_us"]) / SKIP
    stage = int(np.argmax(large["stage_us"]))
    stage_name = ("kinematics+forces", "articulated inertia", "accelerations+integration")[stage]
    print("\nwhat limits our throughput:")
    print(f"  - fixed cost per step, independent of N: an empty kernel launch takes {small['empty_launch_us']:.0f} us "
          f"(Taichi's Python-side launch path and waking the thread pool); one launch per control step plus "
          f"set_control and copy_slot make ~{fixed:.0f} us per step, i.e. at most ~{1e6 / fixed:.0f} steps/s per "
          f"batch. At N={lo} the three stages as kernels of their own take {small_step:.0f} us, "
          f"{min(3 * small['empty_launch_us'] / small_step, 1):.0%} of it launch cost (which the fused launch "
          f"saves), and one env is one thread's serial work.")
    print(f"  - per-env compute at N={hi} ({top}T): launches are {3 * large['empty_launch_us'] / large_step:.1%} "
          f"of the step; the work is {large['cpu_us']:.1f} CPU us per env-step against MuJoCo's "
          f"{mj_batch[threads[0]][hi][1]:.1f} (1-thread rollout); the largest stage is {stage_name} "
          f"({large['stage_us'][stage] / large_step:.0%} of the step).")
    if len(threads) > 1:
        a = threads[0]
        print(f"  - threads: {top}T/{a}T throughput at N={hi}: ours "
              f"{large['steps_per_s'] / ours[a][hi]['steps_per_s']:.2f}x, MuJoCo "
              f"{mj_batch[top][hi][0] / mj_batch[a][hi][0]:.2f}x; cores busy (process CPU / wall time): ours "
              f"{large['cpu_us'] * large['steps_per_s'] / 1e6:.2f}, MuJoCo "
              f"{mj_batch[top][hi][1] * mj_batch[top][hi][0] / 1e6:.2f} of {top}.")
    best_label, best = f"{top}T", large["steps_per_s"]
    if procs:
        print(f"\n{args.processes} concurrent processes, 1 thread and N/{args.processes} envs each (serial env loops, "
              f"no thread pool), env-steps/s summed, against MuJoCo's {top}-thread rollout measured above:")
        for n in procs:
            print(f"  N={n}: {procs[n]:.0f} ({procs[n] / mj_batch[top][n][0]:.2f}x MuJoCo {top}T, "
                  f"{procs[n] / ours[top][n]['steps_per_s']:.2f}x ours {top}T in one process)")
        if hi in procs and procs[hi] > best:
            best_label, best = f"{args.processes} processes", procs[hi]
    ratio = best / mj_batch[top][hi][0]
    print(f"\nbest of ours at N={hi} ({best_label}) / MuJoCo {top}T rollout = {ratio:.2f}x")
    checked = [n for n in ours[top] if n >= 64]
    if checked:
        need = {n: 3.0 if n == 1024 else 2.0 for n in checked}
        got = {n: max(procs.get(n, 0.0), ours[top][n]["steps_per_s"]) / mj_batch[top][n][0] for n in checked}
        print(f"goal: >= 2x MuJoCo's {top}-thread batched throughput at every N >= 64, >= 3x at N = 1024: "
              + ", ".join(f"N={n} {got[n]:.2f}x" for n in checked) + " -> "
              + ("met." if all(got[n] >= need[n] for n in checked) else "NOT met."))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 64, 256, 1024])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--seconds", type=float, default=3.0, help="minimum timing window per measurement")
    ap.add_argument("--control-steps", type=int, default=48, help="control steps per episode")
    ap.add_argument("--cold-cache", action="store_true", help="workers compile into an empty offline cache")
    ap.add_argument("--quick", action="store_true", help="N = 1, 64; 0.5 s windows; 24 control steps")
    ap.add_argument("--processes", type=int, default=2,
                    help="also time this many concurrent 1-thread processes sharing each N (0 = skip)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--barrier", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.quick:
        args.envs, args.seconds, args.control_steps = [1, 64], 0.5, 24
    if args.worker:
        print(json.dumps(worker(args.envs, args.threads[0], args.control_steps, args.seconds, args.barrier)))
        return
    load = [os.getloadavg()[0]]
    results = run_workers(args.envs, args.threads, args.control_steps, args.seconds, args.cold_cache)
    big = [n for n in args.envs if args.processes > 1 and n >= args.processes]
    procs = run_processes(big, args.processes, args.control_steps, args.seconds) if big else {}
    load.append(os.getloadavg()[0])
    ours = {k: {int(n): r for n, r in res["envs"].items()} for k, res in results.items()}
    mj_batch = {k: {n: r["mujoco"] for n, r in ours[k].items()} for k in ours}
    mj_single = results[args.threads[0]]["mj_single"]
    report(ours, mj_single, mj_batch, args.envs, args.threads, args, load, procs)


if __name__ == "__main__":
    main()
