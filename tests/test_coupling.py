"""Body-water coupling through the engine: hydrostatics, rest, terminal velocity, waves, long random swims."""
import numpy as np
import pytest
import torch

from models import chain_spec, control_step
from taichi_swim.envs.swim import bilinear
from taichi_swim.kernels import pool
from taichi_swim.kernels.articulation import SimParams
from taichi_swim.kernels.state import Control, State, step
from taichi_swim.kernels.water import WaterConfig

RHO_W, G = 1010.0, 9.81
BOX = (0.4, 0.4, 0.2)
PARAMS = SimParams(position_control=False, floor=True, self_collision=False)


def box_sim(density, mode="grid", size=BOX, num_envs=2, resolution=32):
    spec = chain_spec([], floating=True, root_box=(density * np.prod(size), size), root_pos=(0, 0, 2.0))
    water = WaterConfig(mode=mode, resolution=resolution, dt=PARAMS.dt, refresh_every=5)
    sim = pool.acquire(spec, PARAMS, num_envs, 11, water)
    sim.model.reload_inertia(spec)
    return sim, spec


def place(sim, z, tilt=0.0, vz=0.0):
    q = np.tile(sim.default_q(), (sim.N, 1))
    q[:, 2] = z
    q[:, 3:7] = (np.cos(tilt / 2), np.sin(tilt / 2), 0, 0)
    qd = np.zeros((sim.N, sim.model.nv))
    qd[:, 2] = vz
    sim.set_state(0, q, qd)
    if sim.water.has_grid:
        sim.water.reset()
    sim.settle_water(np.ones(sim.N, dtype=bool))


def advance(sim, seconds, every=None):
    out = []
    for _ in range(int(round(seconds * 48))):
        sim.steps(0, 10)
        sim.copy_slot(10, 0)
        sim.water.copy_last_to_first()
        if every is not None:
            out.append(every(sim))
    return out


def test_half_density_box_floats_at_half_depth_and_is_stable():
    sim, _ = box_sim(500.0)
    place(sim, 2.05, tilt=0.15)
    advance(sim, 6.0)

    def fraction(s):
        q = s.get_q(0)[0]
        local = 2.0 + bilinear(torch.from_numpy(s.water.eta_numpy(0))[:1], torch.tensor([[q[0]]]),
                               torch.tensor([[q[1]]]), 8.0).item()       # the surface right under the box
        return (local - (q[2] - BOX[2] / 2)) / BOX[2]
    submerged = float(np.mean(advance(sim, 2.0, fraction)))            # average over the residual bobbing
    q = sim.get_q(0)[0]
    tilt = 2 * np.arccos(min(1.0, abs(q[3])))
    print(f"density-500 box: submerged fraction {submerged:.4f} (expected {500 / RHO_W:.4f}), tilt {tilt:.4f} rad")
    assert abs(submerged - 500 / RHO_W) < 0.02 * 0.5
    assert tilt < 0.05                       # from 0.15 rad: the tilted start rights itself (stable)


@pytest.mark.parametrize("resolution", [16, 32, 64])
def test_body_at_rest_in_still_water_stays_at_rest(resolution):
    # 32 and 64 cells per side: 0.25 and 0.125 m cells, smaller than the 0.4 m box (a displacement measured
    # against the surface that already holds it made this grow to ~1e3 J of waves within 10 s)
    sim, _ = box_sim(500.0, resolution=resolution)
    z_eq = 2.0 - (500 / RHO_W - 0.5) * BOX[2]
    place(sim, z_eq)
    q0 = sim.get_q(0).copy()
    e0 = sim.water.wave_energy(0)          # the settled surface, raised by the displaced volume / pool area
    heights = advance(sim, 10.0, lambda s: s.get_q(0)[0, 2])
    drift = np.abs(np.array(heights) - q0[0, 2]).max()
    horizontal = np.abs(sim.get_q(0)[:, :2] - q0[:, :2]).max()
    eta = np.abs(sim.water.eta_numpy(0)).max()
    growth = (sim.water.wave_energy(0) / e0).max()
    print(f"{resolution}^2, at rest for 10 s: vertical drift {drift * 1e3:.3f} mm, horizontal {horizontal * 1e3:.3f} mm,"
          f" max |eta| {eta:.2e} m, wave energy x{growth:.4f}")
    assert drift < 2e-3 and horizontal < 1e-4 and eta < 1e-3 and growth < 1.01


def test_sinking_box_reaches_linear_drag_terminal_velocity():
    size = (0.4, 0.4, 0.05)
    density = 1100.0
    sim, spec = box_sim(density, mode="flat", size=size)
    place(sim, 1.2)
    advance(sim, 2.0)
    vz = sim.get_qd(0)[0, 2]
    volume, area = np.prod(size), size[0] * size[1]
    terminal = -(density - RHO_W) * volume * G / (300.0 * area)
    print(f"sinking box: vz {vz:.5f} m/s, analytic terminal {terminal:.5f} m/s")
    assert abs(vz - terminal) < 0.03 * abs(terminal)


def test_dropped_box_makes_waves_that_reach_the_walls_and_waves_move_a_floating_box():
    sim, _ = box_sim(500.0)
    place(sim, 2.4)
    wall = advance(sim, 2.0, lambda s: np.abs(s.water.eta_numpy(0)[0, :2, :]).max())
    print(f"max |eta| next to the wall after the drop: {max(wall):.2e} m")
    assert wall[0] < 1e-6 < 1e-4 < max(wall)
    # a wave passing a floating box moves it: env 1 gets a bump 2 m away, env 0 stays still
    z_eq = 2.0 - (500 / RHO_W - 0.5) * BOX[2]
    place(sim, z_eq)
    eta = sim.water.eta_numpy(0)
    x = -4 + (np.arange(sim.water.R) + 0.5) * sim.water.dx
    eta[1] = 0.05 * np.exp(-((x[:, None] + 2.0) ** 2 + x[None, :] ** 2) / 0.3)
    di = np.zeros_like(eta)
    di[:] = sim.water.disp_in.to_numpy()[0]
    sim.water.set_state(0, eta, disp_in=di)
    paths = np.array(advance(sim, 1.5, lambda s: s.get_q(0)[:, :3].copy()))
    moved = np.abs(paths[:, 1] - paths[:, 0]).max(axis=0)
    print(f"wave-induced displacement of the floating box (x, y, z): {moved}")
    assert moved[0] > 3e-4 and moved[2] > 1e-3      # the box in still water (env 0) does not move at all


def test_sixty_seconds_of_random_max_torque_swimming_stays_finite():
    from taichi_swim.envs.swim import SwimVectorEnv
    env = SwimVectorEnv(2, water="grid", control_mode="torque", episode_length=60 * 48)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    blown = 0
    for _ in range(60 * 48):
        obs, reward, term, trunc, info = env.step(rng.choice([-1.0, 1.0], size=(2, 23)))
        blown += int(info["blown_up"].sum())
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))
    assert np.all(np.isfinite(env.state.water_eta.numpy()))
    assert blown == 0
    env.close()


def water_state(sim, t):
    w = sim.water
    return [w.eta_numpy(t), *w.velocity_numpy(t), w.disp_in.to_numpy()[t]]


def test_fused_steps_match_the_stage_kernels_in_grid_water():
    """``steps`` (one launch, each env's steps in one thread) against the stage kernels launched step by step,
    float64: the bodies, the final water state, and the water of the refresh step in between (which the
    differentiable path's reverse pass reads) agree to round-off, over 12 control steps of random torques on a
    splashing chain."""
    spec = chain_spec([(3.0, 0.4, 0.15), (2.0, 0.3, 0.12)], floating=True, root_box=(8.0, (0.4, 0.3, 0.2)),
                      root_pos=(0, 0, 2.1))
    water = WaterConfig(mode="grid", resolution=16, dt=PARAMS.dt, refresh_every=5)
    sim = pool.acquire(spec, PARAMS, 3, 11, water)
    try:
        rng = np.random.default_rng(3)
        taus = rng.uniform(-30.0, 30.0, (12, sim.N, sim.model.nj))
        results = []
        for fused in (True, False):
            place(sim, 2.15, tilt=0.3, vz=-1.0)
            for tau in taus:
                sim.set_control(tau=tau)
                control_step(sim, fused)
                refresh = water_state(sim, 5)
                sim.copy_slot(10, 0)
                sim.water.copy_last_to_first()
            results.append([sim.get_q(0), sim.get_qd(0), *water_state(sim, 0), *refresh])
        assert np.abs(results[1][2]).max() > 1e-4          # the chain made waves
        for a, b in zip(*results):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    finally:
        pool.release(sim)


def test_grid_water_refuses_steps_that_end_inside_a_refresh_interval():
    """The water advances once per refresh interval: a run of steps must start and end on its boundaries."""
    sim, _ = box_sim(1000.0)
    place(sim, 1.9)
    state = State.zeros(sim)
    for bad in (3, 7):
        with pytest.raises(ValueError, match="refresh"):
            step(sim, state, Control.zeros(sim), state, steps=bad)
    with pytest.raises(ValueError, match="refresh"):
        sim.steps(0, 3)
    with pytest.raises(ValueError, match="refresh"):
        sim.steps(2, 3)
    sim.steps(0, 5)          # one interval, then the rest of the window
    sim.steps(5, 5)
    assert np.isfinite(sim.water.eta_numpy(10)).all()
