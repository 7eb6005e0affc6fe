"""The State / Control API: zero-copy memory, the same physics as the time-slot API, conventions, bad input."""
import numpy as np
import pytest
import torch

import taichi_swim
from taichi_swim.kernels import pool
from taichi_swim.kernels.articulation import Model, SimParams
from taichi_swim.kernels.dynamics import Simulator
from taichi_swim.kernels.state import Control, State, step, update_bodies
from taichi_swim.model.spec import mat_to_quat
from taichi_swim.model.urdf import humanoid_spec

from models import box_inertia, chain_spec

FREE = dict(position_control=False, floor=False, self_collision=False)


@pytest.fixture(scope="module", autouse=True)
def f64():
    taichi_swim.init(precision="float64")


def random_control(sim, rng):
    control = Control.zeros(sim)
    spec = sim.model.spec
    control.tau[:] = torch.from_numpy(rng.uniform(-0.5, 0.5, control.tau.shape) * spec.joint_max_torque[1:])
    control.target[:] = torch.from_numpy(rng.uniform(spec.joint_lower[1:], spec.joint_upper[1:], control.target.shape))
    control.body_force[:] = torch.from_numpy(rng.normal(0, 20, control.body_force.shape))
    control.body_torque[:] = torch.from_numpy(rng.normal(0, 2, control.body_torque.shape))
    return control


def test_state_steps_equal_time_slot_steps_bit_for_bit_and_write_in_place():
    rng = np.random.default_rng(3)
    sim = pool.acquire(humanoid_spec(), SimParams(), 3, 11)
    a, b = State.reference(sim), State.zeros(sim)
    b_view, b_ptr = b.numpy()["q"], b.q.data_ptr()
    controls = [random_control(sim, rng) for _ in range(3)]
    step(sim, a, controls[0], b, steps=10)
    step(sim, b, controls[1], a, steps=10)
    step(sim, a, controls[2], b, steps=10)
    # the same through the time-slot API, with the external wrench written into the fields directly
    sim.reset_all()
    for control in controls:
        sim.set_control(tau=control.tau.numpy(), target=control.target.numpy())
        sim.user_f.from_numpy(control.body_force.numpy())
        sim.user_t.from_numpy(control.body_torque.numpy())
        sim.steps(0, 10)
        sim.copy_slot(10, 0)
    assert np.array_equal(b.q.numpy(), sim.get_q(0))
    assert np.array_equal(b.qd.numpy(), sim.get_qd(0))
    sim.kinematics(0)
    pos, rot = sim.body_poses()
    assert np.array_equal(b.body_pos.numpy(), pos)
    assert np.array_equal(b.body_rot.numpy(), rot)
    # the kernels wrote into b's own memory: same pointer, and the numpy view taken before sees the result
    assert b.q.data_ptr() == b_ptr and np.shares_memory(b_view, b.q.numpy())
    assert np.array_equal(b_view, sim.get_q(0))
    pool.release(sim)


def test_numpy_views_share_memory_and_edits_reach_the_simulation():
    sim = pool.acquire(humanoid_spec(), SimParams(**FREE), 2, 11)
    state = State.reference(sim)
    views = state.numpy()
    for name, view in views.items():
        assert np.shares_memory(view, getattr(state, name).numpy()), name
    views["q"][1, 2] += 0.5                           # lift env 1 by 0.5 m through the numpy view
    update_bodies(sim, state)
    assert np.allclose(state.body_pos[1, :, 2] - state.body_pos[0, :, 2], 0.5)
    out = step(sim, state, Control.zeros(sim), state, steps=1)    # in place
    assert out is state and state.q.data_ptr() == views["q"].ctypes.data
    assert np.isclose(views["q"][1, 2] - views["q"][0, 2], 0.5)
    pool.release(sim)


def quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def displaced_q(q, qd, h):
    """q moved along qd by h: root origin by h·v (world), root rotation by exp(h·w) in the body frame, joints
    by h·rate."""
    out = q.copy()
    out[:3] += h * qd[:3]
    w = qd[3:6]
    angle = np.linalg.norm(w) * h
    axis = w / np.linalg.norm(w)
    out[3:7] = quat_mul(q[3:7], np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis]))
    out[7:] += h * qd[6:]
    return out


def test_body_velocities_are_world_frame_rates_of_the_body_poses():
    spec = chain_spec([(1.0, 0.5, 0.1), (2.0, 0.4, 0.1)], floating=True, root_box=(3.0, (0.2, 0.3, 0.4)),
                      root_pos=(0, 0, 5), axis=(0.3, 1.0, 0.2))
    sim = Simulator(Model(spec, SimParams(**FREE)), num_envs=1, time_len=11)
    q = sim.default_q()
    q[3:7] = mat_to_quat(np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]) @ np.diag([1, -1, -1.0]))
    q[7:] = [0.3, -0.2]
    qd = np.array([1, 2, 3, 0.5, -0.3, 0.8, 1.0, -2.0])
    state = State.from_q(sim, q[None], qd[None])
    h = 1e-5
    plus, minus = State.from_q(sim, displaced_q(q, qd, h)[None]), State.from_q(sim, displaced_q(q, qd, -h)[None])
    lin = (plus.body_pos - minus.body_pos).numpy()[0] / (2 * h)
    rot_rate = (plus.body_rot - minus.body_rot).numpy()[0] / (2 * h)
    R = state.body_rot.numpy()[0]
    skew = np.einsum("bij,bkj->bik", rot_rate, R)                     # dR/dt R^T = [omega]x
    ang = np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=1)
    assert np.allclose(state.body_lin_vel.numpy()[0], lin, atol=1e-8)
    assert np.allclose(state.body_ang_vel.numpy()[0], ang, atol=1e-8)
    assert np.allclose(state.body_lin_vel.numpy()[0, 0], qd[:3])       # the root's is qd[:3] itself


def test_external_wrench_on_a_free_box_gives_the_analytic_first_step():
    size, mass = (0.2, 0.3, 0.4), 3.0
    spec = chain_spec([], floating=True, root_box=(mass, size), root_pos=(0, 0, 5))
    sim = Simulator(Model(spec, SimParams(gravity=(0.0, 0.0, 0.0), **FREE)), num_envs=1, time_len=11)
    R = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0.0]])
    q = sim.default_q()
    q[3:7] = mat_to_quat(R)
    state = State.from_q(sim, q[None])
    control = Control.zeros(sim)
    force, torque = np.array([3.0, -6.0, 9.0]), np.array([0.4, 0.1, -0.2])
    control.body_force[0, 0] = torch.from_numpy(force)
    control.body_torque[0, 0] = torch.from_numpy(torque)
    out = step(sim, state, control, State.zeros(sim), steps=1)
    dt = sim.model.params.dt
    assert np.allclose(out.qd.numpy()[0, :3], dt * force / mass, rtol=1e-12)
    omega_body = dt * np.linalg.solve(box_inertia(mass, size), R.T @ torque)     # from rest: no gyroscopic term
    assert np.allclose(out.qd.numpy()[0, 3:6], omega_body, rtol=1e-12)
    assert np.allclose(out.body_ang_vel.numpy()[0, 0], R @ omega_body, rtol=1e-9)


def test_bad_tensors_and_controls_are_refused_by_name():
    sim = pool.acquire(humanoid_spec(), SimParams(**FREE), 2, 11)
    state, control = State.reference(sim), Control.zeros(sim)
    before = state.q.clone()
    with pytest.raises(ValueError, match=r"Control.tau has shape \(2, 5\)"):
        step(sim, state, Control(torch.zeros(2, 5, dtype=torch.float64), *[getattr(control, k) for k in
                                                                           ("target", "body_force", "body_torque")]),
             state)
    bad = state.clone()
    bad.qd = bad.qd.float()
    with pytest.raises(ValueError, match="State.qd is torch.float32"):
        step(sim, bad, control, state)
    bad = state.clone()
    bad.q = torch.zeros(sim.model.nq, 2, dtype=torch.float64).T
    with pytest.raises(ValueError, match="State.q is not contiguous"):
        step(sim, bad, control, state)
    bad = state.clone()
    bad.body_pos = bad.body_pos.numpy()
    with pytest.raises(ValueError, match="State.body_pos must be a torch.Tensor"):
        step(sim, state, control, bad)
    control.body_force[1, 4, 2] = float("nan")
    with pytest.raises(ValueError, match="Control.body_force contains NaN or inf"):
        step(sim, state, control, state)
    with pytest.raises(ValueError, match=r"steps must be an integer in 1..10"):
        step(sim, state, Control.zeros(sim), state, steps=11)
    assert torch.equal(state.q, before)                 # nothing was written by a refused step
    pool.release(sim)
