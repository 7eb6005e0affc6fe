"""How hard is HumanoidFloat? Passive rise of the uncontrolled humanoid and the force budget of keeping the head up.

Prints (1) the static force budget from the model: weight, buoyancy when fully submerged, the buoyancy surplus, the
vertical drag coefficient of the upright body (300 N·s/m³ × the boxes' horizontal face areas) and the terminal
rise speed it implies, how far the head centre floats below the surface at equilibrium and the extra upward force
needed to hold the head centre at the surface; (2) a simulated passive episode (zero action, 5 s; position control
with zero targets, torque control with zero torque): torso height, rise speed and head height against time and the
fraction of steps with the head above water; (3) what the 90 % goal demands: the head above water from 0.5 s on,
i.e. a 0.5 m rise in 0.5 s, against position control's target rate limit (action_scale per control step).

    python benchmarks/bench_float_physics.py [--water grid|flat] [--envs 4]
"""
import argparse
import os

import numpy as np

G, RHO_WATER, DRAG = 9.81, 1010.0, 300.0


def force_budget(env) -> dict:
    spec = env.model_spec
    mass = float(spec.body_mass.sum())
    volume = float(spec.geom_volume.sum())
    weight, buoyancy = mass * G, RHO_WATER * volume * G
    surplus = buoyancy - weight
    # upright, every box axis-aligned: vertical motion meets the x-y faces
    horizontal_area = float(sum(4 * h[0] * h[1] for h in spec.geom_half))
    drag_per_speed = DRAG * horizontal_area
    head = spec.geom_names.index("head") if "head" in spec.geom_names else None
    out = dict(mass=mass, volume=volume, weight=weight, buoyancy=buoyancy, surplus=surplus,
               horizontal_area=horizontal_area, drag_per_speed=drag_per_speed,
               terminal_speed=surplus / drag_per_speed, time_constant=mass / drag_per_speed)
    if head is not None:
        hx, hy, hz = spec.geom_half[head]
        area = 4 * hx * hy
        above = (volume - mass / RHO_WATER) / area            # head height out of the water at equilibrium
        out["head_centre_depth_at_equilibrium"] = hz - above
        out["force_to_hold_head_centre_at_surface"] = RHO_WATER * G * area * hz - surplus
    return out


def passive_episode(env, steps: int):
    env.reset(seed=0)
    n = env.num_envs
    zero = np.zeros((n, env.nj))
    z, vz, head, up = [], [], [], []
    for _ in range(steps):
        _, _, _, truncated, info = env.step(zero)
        if truncated.any():
            break
        z.append(env.state.q[:, 2].mean().item())
        vz.append(env.state.qd[:, 2].mean().item())
        head.append(info["head_height"].mean())
        up.append(np.mean(info["head_above_water"]))
    return np.array(z), np.array(vz), np.array(head), np.array(up)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--water", choices=("grid", "flat"), default="grid")
    ap.add_argument("--envs", type=int, default=4)
    args = ap.parse_args()
    from taichi_swim import runtime
    from taichi_swim.envs.swim import SwimVectorEnv

    runtime.init()
    print(f"HumanoidFloat, water {args.water}, {args.envs} envs; load average (1 min) {os.getloadavg()[0]:.1f}")
    env = SwimVectorEnv(args.envs, water=args.water)
    b = force_budget(env)
    print(f"mass {b['mass']:.2f} kg, volume {1000 * b['volume']:.2f} L: weight {b['weight']:.1f} N, buoyancy "
          f"submerged {b['buoyancy']:.1f} N, surplus {b['surplus']:.2f} N")
    print(f"vertical drag of the upright body: {DRAG:g} N·s/m³ × {b['horizontal_area']:.3f} m² = "
          f"{b['drag_per_speed']:.1f} N per m/s; terminal rise speed {b['terminal_speed']:.3f} m/s, "
          f"time constant m/c = {b['time_constant']:.2f} s (added mass ignored)")
    if "head_centre_depth_at_equilibrium" in b:
        print(f"floating at rest with only the head out: head centre {100 * b['head_centre_depth_at_equilibrium']:.1f} "
              f"cm below the surface; holding it at the surface needs {b['force_to_hold_head_centre_at_surface']:.1f} "
              f"N of extra upward force, sustained")
    cfg = env.config
    steps = cfg.episode_length
    hz = 1.0 / (env.model.params.dt * cfg.control_skip)
    z, vz, head, up = passive_episode(env, steps)
    print("\npassive episode (zero action, position control):")
    print(f"{'t s':>6} {'torso z m':>10} {'rise m/s':>9} {'head height m':>14}")
    for t in (0.5, 1, 2, 3, 4, (len(z) - 1) / hz):
        i = min(int(round(t * hz)), len(z) - 1)
        print(f"{i / hz:>6.2f} {z[i]:>10.3f} {vz[i]:>9.3f} {head[i]:>+14.3f}")
    print(f"head above water {up.mean():.1%} of the steps; mean head height {head.mean():+.3f} m")
    rise = -head[0]
    allowed = 0.1 * steps / hz
    print(f"\nthe 90 % goal: head above water by t = {allowed:.2f} s, a rise of {rise:.2f} m in {allowed:.2f} s "
          f"(mean {rise / allowed:.2f} m/s; the body's own drag alone then takes {b['drag_per_speed'] * rise:.0f} N·s, "
          f"i.e. {b['drag_per_speed'] * rise / allowed:.0f} N on average, {b['drag_per_speed'] * rise / allowed / b['surplus']:.0f}"
          f"× the buoyancy surplus)")
    rate = cfg.action_scale * hz
    print(f"position control: targets move at most {cfg.action_scale} rad per control step = {rate:.2f} rad/s, so "
          f"in {allowed:.2f} s a joint turns at most {rate * allowed:.2f} rad; a hand 0.7 m from the shoulder moves at "
          f"most {0.7 * rate:.2f} m/s. Torque control has no such limit.")
    env.close()


if __name__ == "__main__":
    main()
