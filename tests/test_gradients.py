"""Reverse-mode gradients through body, contacts and water against central finite differences (float64).

Three compiled configurations (compiling Taichi's adjoint kernels is the expensive part, ~1-3 min each): the
floating box with a two-link arm alone for one simulation step; the same with floor contact and grid water,
and in flat water, driven through ``control_step``. The 23-DoF humanoid task env is in
``test_gradients_humanoid.py`` (a file of its own so that a parallel run compiles it beside these). Known kinks (limit activation, contact onset, the submerged-fraction clamps) are
avoided by the chosen states: the body stays in contact or out of it for the whole horizon, away from joint
limits and fully submerged.
"""
from dataclasses import replace

import numpy as np
import pytest
import torch

from taichi_swim.kernels import pool
from taichi_swim.kernels.articulation import Model, SimParams
from taichi_swim.kernels.autodiff import DiffStepper, control_step
from taichi_swim.kernels.dynamics import Simulator
from taichi_swim.kernels.state import Control, State
from taichi_swim.kernels.water import WaterConfig, WaterGrid

from gradcheck import check_directional
from models import chain_spec

N = 2
SINKING_MASS_SCALE = 3.0    # the box and arm weigh 406 N against 168 N of buoyancy: they rest on the pool floor


@pytest.fixture(scope="module")
def stepper():
    spec = chain_spec([(1.0, 0.3, 0.08), (0.8, 0.25, 0.08)], floating=True, root_box=(12.0, (0.3, 0.3, 0.15)),
                      root_pos=(0, 0, 1.0), axis=(0.3, 1.0, 0.2), damping=0.5)
    spec.joint_max_torque[:] = 20.0
    params = SimParams(position_control=True, floor=True, self_collision=False)
    sim = pool.acquire(spec, params, N, 11, WaterConfig(mode="grid", resolution=16, dt=params.dt), requires_grad=True)
    return DiffStepper(sim)


@pytest.fixture(scope="module")
def flat_stepper():
    """The same floating box and arm in flat water (the assignment's plane): backward restores the window's saved
    slots instead of refilling them."""
    spec = chain_spec([(1.0, 0.3, 0.08), (0.8, 0.25, 0.08)], floating=True, root_box=(12.0, (0.3, 0.3, 0.15)),
                      root_pos=(0, 0, 1.0), axis=(0.3, 1.0, 0.2), damping=0.5)
    spec.joint_max_torque[:] = 20.0
    params = SimParams(position_control=True, floor=True, self_collision=False)
    sim = pool.acquire(spec, params, N, 11, WaterConfig(mode="flat", dt=params.dt), requires_grad=True)
    return DiffStepper(sim)


def start_state(stepper, z, rng) -> State:
    """Torso at height z [m], random joint angles and velocities, a random small wave (grid water), still
    water velocities."""
    sim = stepper.sim
    q = torch.tensor(np.tile(sim.default_q(), (N, 1)))
    q[:, 2] = z
    q[:, 7:] = torch.tensor(rng.uniform(-0.4, 0.4, (N, 2)))
    qd = torch.tensor(rng.normal(scale=0.2, size=(N, sim.model.nv)))
    state = replace(State.zeros(sim), q=q, qd=qd)
    if sim.has_grid:
        state.water_eta = torch.tensor(rng.normal(scale=0.005, size=state.water_eta.shape))
    return state


def control(sim, tau, target) -> Control:
    """Joint torques and PD targets (N, nj), no external wrench."""
    return replace(Control.zeros(sim), tau=tau, target=target)


def state_weights(stepper, state, rng) -> dict:
    """{state field: random weights} for the loss term sum(w * field) of every field a step writes."""
    return {name: torch.tensor(rng.normal(size=getattr(state, name).shape)) for name in stepper.state_names}


def lowest_corner(stepper, q) -> np.ndarray:
    """Lowest box-corner height of each env's body at generalised positions q (N, nq) [m]."""
    sim, m = stepper.sim, stepper.sim.model
    sim.set_state(0, q.numpy(), np.zeros((N, m.nv)))
    sim.kinematics(0)
    pw, Rw = sim.body_poses()
    body, pos, rot, half = (f.to_numpy() for f in (m.geom_body, m.geom_pos, m.geom_rot, m.geom_half))
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, 8).T
    low = np.full(N, np.inf)
    for g in range(m.ng):
        local = pos[g] + (signs * half[g]) @ rot[g].T                           # (8, 3) in the body frame
        world = pw[:, body[g], None, :] + np.einsum("nij,kj->nki", Rw[:, body[g]], local)
        low = np.minimum(low, world[..., 2].min(axis=1))
    return low


def on_the_floor(stepper, state, depth=0.003):
    """``state`` with the arm raised (first joint + pi) and each env's body lowered so that its lowest corner is
    ``depth`` [m] in the floor: the box lies on the floor, the arm above it."""
    q = state.q.clone()
    q[:, 7] += np.pi
    q[:, 2] -= torch.from_numpy(lowest_corner(stepper, q) + depth)
    return replace(state, q=q)


def assert_stays_on_the_floor(stepper, state, targets, mass_scale, max_torque):
    """Every env's body rests on the floor at every control step: its lowest corner stays within 5 contact
    widths (5 mm, the softplus contact's force there is ~0.1 N and rising steeply) of the floor, so the rollout
    tests contact, not a body thrown off the floor."""
    tau = torch.zeros(N, 2, dtype=torch.float64)
    width = stepper.sim.model.params.contact_width
    with torch.no_grad():
        for target in targets:
            state = control_step(stepper, state, control(stepper.sim, tau, target), mass_scale, max_torque)
            low = lowest_corner(stepper, state.q)
            assert (low < 5 * width).all(), f"the body left the floor: lowest corners {low} m"


def rollout_loss(stepper, state, targets, mass_scale, max_torque, weights, drag=None):
    """Weighted sum of head-height-like, displacement and state terms after len(targets) control steps."""
    tau = torch.zeros(N, 2, dtype=torch.float64)
    start_x = state.q[:, 0]
    loss = 0.0
    for target in targets:
        state = control_step(stepper, state, control(stepper.sim, tau, target), mass_scale, max_torque, drag)
        loss = loss + state.body_pos[:, 2, 2].sum() + state.body_rot[:, 1, 0, 2].sum()   # link height, link tilt
        loss = loss + state.body_lin_vel[:, 2, 0].sum() + state.body_ang_vel[:, 1, 1].sum()
    loss = loss + (state.q[:, 0] - start_x).sum()                       # forward displacement
    return loss + sum((w * getattr(state, name)).sum() for name, w in weights.items())


def test_one_simulation_step_of_the_body_alone():
    """One 1/480 s step of the floating three-body chain, torque control, no floor and no water."""
    spec = chain_spec([(1.0, 0.3, 0.08), (0.8, 0.25, 0.08)], floating=True, root_box=(12.0, (0.3, 0.3, 0.15)),
                      root_pos=(0, 0, 1.0), axis=(0.3, 1.0, 0.2), damping=0.5)
    sim = pool.acquire(spec, SimParams(position_control=False, floor=False, self_collision=False), N, 2,
                       requires_grad=True)
    body = DiffStepper(sim)
    rng = np.random.default_rng(5)
    q = torch.tensor(np.tile(sim.default_q(), (N, 1)))
    q[:, 3:7] += torch.tensor(rng.normal(scale=0.1, size=(N, 4)))       # unnormalised: the step normalises
    q[:, 7:] = torch.tensor(rng.uniform(-0.4, 0.4, (N, 2)))
    qd = torch.tensor(rng.normal(scale=0.5, size=(N, sim.model.nv)))
    tau = torch.tensor(rng.normal(scale=3.0, size=(N, 2)))
    wq, wqd = torch.tensor(rng.normal(size=q.shape)), torch.tensor(rng.normal(size=qd.shape))
    wv, ww = (torch.tensor(rng.normal(size=(N, sim.model.nb, 3))) for _ in range(2))
    ms, mt = torch.tensor(1.0, dtype=torch.float64), torch.full((2,), 1e3, dtype=torch.float64)

    def f(q, qd, tau, ms):
        start = replace(State.zeros(sim), q=q, qd=qd)
        s = control_step(body, start, control(sim, tau, torch.zeros_like(tau)), ms, mt)
        return ((wq * s.q).sum() + (wqd * s.qd).sum() + s.body_pos[:, 2].sum() + (wv * s.body_lin_vel).sum()
                + (ww * s.body_ang_vel).sum())
    check_directional(f, [q, qd, tau, ms], ["q", "qd", "tau", "mass_scale"], rng)
    pool.release(sim)


def test_one_control_step_with_water(stepper):
    rng = np.random.default_rng(0)
    state = start_state(stepper, 1.0, rng)
    weights = state_weights(stepper, state, rng)
    target = torch.tensor(rng.uniform(-0.3, 0.3, (N, 2)))
    ms, mt = torch.tensor(1.0, dtype=torch.float64), torch.full((2,), 20.0, dtype=torch.float64)

    drag = stepper.default_drag()

    def f(q, qd, eta, target, ms, mt, drag):
        return rollout_loss(stepper, replace(state, q=q, qd=qd, water_eta=eta), [target], ms, mt, weights, drag)
    check_directional(f, [state.q, state.qd, state.water_eta, target, ms, mt, drag],
                      ["q", "qd", "eta", "target", "mass_scale", "max_torque", "drag_coef"], rng)


def floor_rollout(stepper, rng):
    """Loss f(targets, ms) of 16 control steps of the box lying on the floor under 2 m of water (PD targets about
    the start pose, checked to keep it on the floor), with its inputs (targets (16, N, 2), mass scale)."""
    state = on_the_floor(stepper, start_state(stepper, 0.0, rng))
    weights = {}
    targets = state.q[:, 7:] + torch.tensor(rng.uniform(-0.3, 0.3, (16, N, 2)))
    ms, mt = torch.tensor(SINKING_MASS_SCALE, dtype=torch.float64), torch.full((2,), 20.0, dtype=torch.float64)
    assert_stays_on_the_floor(stepper, state, targets, ms, mt)

    def f(targets, ms):
        return rollout_loss(stepper, state, list(targets), ms, mt, weights)
    return f, targets, ms


def test_sixteen_control_steps_with_floor_contact_and_water(stepper):
    rng = np.random.default_rng(1)
    f, targets, ms = floor_rollout(stepper, rng)
    check_directional(f, [targets, ms], ["actions", "mass_scale"], rng)


def test_flat_water_backward_from_saved_window_matches_refill_and_finite_differences(flat_stepper, monkeypatch):
    """Flat water: 16 control steps with floor contact, the backward restoring each window's saved slots. Its
    gradient equals the one of refilling the slots with the fast kernels, and matches finite differences."""
    rng = np.random.default_rng(5)
    f, targets, ms = floor_rollout(flat_stepper, rng)

    def gradient():
        x = targets.clone().requires_grad_(True)
        f(x, ms).backward()
        return x.grad
    saved = gradient()
    assert flat_stepper.capture_window(), "flat water should save the window's slots"
    monkeypatch.setattr(flat_stepper, "capture_window", lambda: [])
    refilled = gradient()
    monkeypatch.undo()
    assert saved.abs().max() > 0
    assert torch.allclose(saved, refilled, rtol=1e-12, atol=0), (saved - refilled).abs().max()
    check_directional(f, [targets, ms], ["actions", "mass_scale"], rng)


def test_thread_pool_loops_give_the_serial_loops_gradients(flat_stepper):
    """Above ``SERIAL_LEVEL_MAX_ENVS`` envs the differentiable kernels' loops run in Taichi's thread pool (the
    adjoints then accumulate with atomics): a simulator built that way gives the serial loops' gradient of 16
    control steps with floor contact in flat water (the other tests run with 2 envs, serially)."""
    sim = flat_stepper.sim
    assert sim.serial_levels
    params = sim.model.params
    pooled = Simulator(Model(sim.model.spec, params, requires_grad=True), N, sim.T, requires_grad=True,
                       water=WaterGrid(WaterConfig(mode="flat", dt=params.dt), N, sim.T, requires_grad=True),
                       serial_levels=False)
    gradients = []
    for stepper in (flat_stepper, DiffStepper(pooled)):
        f, targets, ms = floor_rollout(stepper, np.random.default_rng(5))
        xs = [targets.clone().requires_grad_(True), ms.clone().requires_grad_(True)]
        f(*xs).backward()
        gradients.append([x.grad for x in xs])
    for name, a, b in zip(["actions", "mass_scale"], *gradients):
        assert a.abs().max() > 0, name
        assert torch.allclose(a, b, rtol=1e-9, atol=1e-12), (name, (a - b).abs().max())


def test_grid_water_backward_from_saved_window_matches_refill(stepper, monkeypatch):
    """Grid water: the backward restoring each window's body slots and the water of its water-refresh steps gives
    the gradient of refilling every slot with the fast kernels (the water adjoints read no other slot), for the
    start state, the water and the targets of three control steps."""
    rng = np.random.default_rng(6)
    state = start_state(stepper, 1.0, rng)
    weights = state_weights(stepper, state, rng)
    targets = torch.tensor(rng.uniform(-0.3, 0.3, (3, N, 2)))
    ms, mt = torch.tensor(1.0, dtype=torch.float64), torch.full((2,), 20.0, dtype=torch.float64)

    def gradients():
        xs = [x.clone().requires_grad_(True) for x in (state.q, state.qd, state.water_eta, targets)]
        rollout_loss(stepper, replace(state, q=xs[0], qd=xs[1], water_eta=xs[2]), list(xs[3]), ms, mt,
                     weights).backward()
        return [x.grad for x in xs]
    saved = gradients()
    assert len(stepper.capture_window()) > 2, "grid water should save the window's slots"
    monkeypatch.setattr(stepper, "capture_window", lambda: [])
    refilled = gradients()
    monkeypatch.undo()
    for name, a, b in zip(["q", "qd", "eta", "targets"], saved, refilled):
        assert a.abs().max() > 0, name
        assert torch.allclose(a, b, rtol=1e-12, atol=0), (name, (a - b).abs().max())


def test_torch_bridge_passes_gradcheck(stepper):
    rng = np.random.default_rng(2)
    state = start_state(stepper, 1.0, rng)
    ms, mt = torch.tensor(1.0, dtype=torch.float64), torch.full((2,), 20.0, dtype=torch.float64)
    tau = torch.zeros(N, 2, dtype=torch.float64)

    def f(target):
        new = control_step(stepper, state, control(stepper.sim, tau, target), ms, mt)
        return new.q[:, 7:], new.body_pos[:, 2]
    target = torch.tensor(rng.uniform(-0.3, 0.3, (N, 2)), requires_grad=True)
    assert torch.autograd.gradcheck(f, (target,), eps=1e-6, atol=1e-6, rtol=1e-4)


LONG_HORIZON = 48
"""Control steps of the long-horizon test, the longest that stays smooth: the box and arm rise about 0.4 m
through the grid water, clear of the floor and the surface. Longer rollouts reach kinks of the body-water model
within finite differences' reach (at 56 and 64 steps the differences at eps 1e-5 are 2 % and 46 % off autodiff);
at 8 to 48 steps they agree with autodiff to 1e-7 for eps 1e-5 to 1e-6."""


def test_gradient_through_48_control_steps_matches_finite_differences(stepper):
    """The root-height loss of the longest smooth horizon against finite differences, along a random direction of
    the PD targets (uniform in +-1 rad); the gradient's norm per step is printed."""
    rng = np.random.default_rng(3)
    state = start_state(stepper, 1.0, rng)
    ms, mt = torch.tensor(1.0, dtype=torch.float64), torch.full((2,), 20.0, dtype=torch.float64)
    tau = torch.zeros(N, 2, dtype=torch.float64)
    targets = torch.tensor(rng.uniform(-1, 1, (LONG_HORIZON, N, 2)))

    def f(targets):
        s, loss = state, 0.0
        for target in targets:
            s = control_step(stepper, s, control(stepper.sim, tau, target), ms, mt)
            loss = loss + s.body_pos[:, 0, 2].sum()
        return loss
    x = targets.clone().requires_grad_(True)
    f(x).backward()
    norms = x.grad.norm(dim=(1, 2))
    print("gradient norm of the targets of step t (t = 0, 16, 32, last):", norms[[0, 16, 32, -1]].tolist())
    check_directional(f, [targets], ["targets"], rng, tol=1e-5)
