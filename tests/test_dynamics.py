"""Physics of the articulated engine: analytic solutions, conservation, MuJoCo cross-check, stability."""
import numpy as np
import pytest

import taichi_swim
from taichi_swim.kernels import pool
from taichi_swim.kernels.articulation import Model, SimParams
from taichi_swim.kernels.dynamics import Simulator
from taichi_swim.kernels.state import State
from taichi_swim.model.urdf import humanoid_spec

from models import chain_spec

FREE = dict(position_control=False, floor=False, self_collision=False)


@pytest.fixture(scope="module", autouse=True)
def f64():
    taichi_swim.init(precision="float64")


def run(sim, seconds, every=None):
    """Advance sim by `seconds` in windows of T-1 steps; call every(sim) after each window."""
    n = sim.T - 1
    windows = int(round(seconds / sim.model.params.dt / n))
    out = []
    for _ in range(windows):
        sim.steps(0, n)
        if every is not None:
            out.append(every(sim))
        sim.copy_slot(n, 0)
    return out


def test_mujoco_joint_accelerations_match():
    spec = humanoid_spec()
    spec.joint_damping[:] = 0
    spec.joint_friction[:] = 0
    spec.joint_lower[:], spec.joint_upper[:] = -np.inf, np.inf
    mujoco = pytest.importorskip("mujoco")
    from taichi_swim.model.mjcf import mujoco_qpos_qvel_maps, spec_to_mujoco_model
    N, nj = 100, spec.num_dofs
    sim = Simulator(Model(spec, SimParams(**FREE)), num_envs=N, time_len=2)
    mj = spec_to_mujoco_model(spec, damping=False)
    maps = mujoco_qpos_qvel_maps(spec)
    data = mujoco.MjData(mj)
    rng = np.random.default_rng(0)
    q = np.zeros((N, 7 + nj))
    q[:, :3] = rng.normal(size=(N, 3))
    quat = rng.normal(size=(N, 4))
    q[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    q[:, 7:] = rng.uniform(-1.5, 1.5, size=(N, nj))
    qd = rng.normal(scale=2.0, size=(N, 6 + nj))
    tau = rng.uniform(-1, 1, size=(N, nj)) * spec.joint_max_torque[1:]
    sim.set_state(0, q, qd)
    sim.set_control(tau=tau)
    sim.steps(0, 1)
    qdd = sim.qdd.to_numpy()
    errors = []
    for i in range(N):
        data.qpos[:7], data.qvel[:6] = q[i, :7], qd[i, :6]
        data.qpos[maps.qpos], data.qvel[maps.qvel] = q[i, 7:], qd[i, 6:]
        data.qfrc_applied[:] = 0
        data.qfrc_applied[maps.qvel] = tau[i]
        mujoco.mj_forward(mj, data)
        ref = np.concatenate([data.qacc[:6], data.qacc[maps.qvel]])
        errors.append(np.linalg.norm(qdd[i] - ref) / np.linalg.norm(ref))
    print(f"max relative error vs MuJoCo over {N} states: {max(errors):.2e}")
    assert max(errors) < 1e-6


def test_pendulum_small_angle_period():
    L, g = 1.0, 9.81
    spec = chain_spec([(1.0, L, 0.0)])
    spec.body_inertia[1] = np.eye(3) * 1e-12
    sim = Simulator(Model(spec, SimParams(**FREE)), num_envs=1, time_len=11)
    sim.set_state(0, [[0.01]], [[0.0]])
    angle = np.array(run(sim, 10.0, lambda s: s.get_q(10)[0, 0]))
    t = (np.arange(len(angle)) + 1) * 10 * sim.model.params.dt
    i = np.nonzero(np.sign(angle[1:]) != np.sign(angle[:-1]))[0]
    crossings = t[i] + (t[i + 1] - t[i]) * angle[i] / (angle[i] - angle[i + 1])
    period = 2 * np.mean(np.diff(crossings))
    expected = 2 * np.pi * np.sqrt(L / g)
    print(f"pendulum period {period:.6f} s, analytic {expected:.6f} s")
    assert abs(period - expected) / expected < 1e-3


def double_pendulum_drift(dt):
    spec = chain_spec([(1.0, 1.0, 0.1), (1.0, 1.0, 0.1)])
    sim = Simulator(Model(spec, SimParams(dt=dt, **FREE)), num_envs=1, time_len=11)
    sim.set_state(0, [[1.0, 0.5]], [[0.0, 0.0]])
    e0 = sim.diagnostics(0)["energy"][0]
    energies = np.array(run(sim, 10.0, lambda s: s.diagnostics(10)["energy"][0]))
    return np.abs(energies - e0).max() / (2.0 * 9.81 * 1.0)     # relative to m g L


def test_double_pendulum_energy_conservation():
    coarse, fine = double_pendulum_drift(1 / 480), double_pendulum_drift(1 / 1920)
    print(f"double pendulum max energy drift over 10 s (/ m g L): dt=1/480 {coarse:.2e}, dt=1/1920 {fine:.2e}")
    assert coarse < 0.03
    assert fine < 0.006
    assert 3.0 < coarse / fine < 5.0       # first-order integrator: error shrinks 4x with dt/4


def test_free_fall_of_spinning_box_is_exact_projectile():
    spec = chain_spec([], floating=True, root_box=(3.0, (0.2, 0.3, 0.4)), root_pos=(0, 0, 5))
    sim = Simulator(Model(spec, SimParams(**FREE)), num_envs=1, time_len=11)
    v0, w0 = np.array([1.0, -2.0, 3.0]), np.array([0.5, 4.0, -1.0])
    sim.set_state(0, [sim.default_q()], [np.concatenate([v0, w0])])
    run(sim, 1.0)
    dt, t = sim.model.params.dt, 1.0
    pos = sim.get_q(0)[0, :3]
    discrete = np.array([0, 0, 5]) + v0 * t + np.array([0, 0, -9.81]) * (t * t + dt * t) / 2
    continuous = np.array([0, 0, 5]) + v0 * t + np.array([0, 0, -9.81]) * t * t / 2
    assert np.allclose(pos, discrete, atol=1e-9)
    assert np.linalg.norm(pos - continuous) < 9.81 * dt * t
    # the COM velocity changes by g·t exactly, whatever the spin
    assert np.allclose(sim.get_qd(0)[0, :3], v0 + np.array([0, 0, -9.81]) * t, atol=1e-9)


def articulated_free_body(gravity):
    spec = chain_spec([(1.0, 0.5, 0.1), (2.0, 0.4, 0.1)], floating=True, root_box=(3.0, (0.2, 0.3, 0.4)),
                      root_pos=(0, 0, 5), axis=(0.3, 1.0, 0.2))
    sim = Simulator(Model(spec, SimParams(gravity=gravity, **FREE)), num_envs=1, time_len=11)
    q0 = sim.default_q()
    q0[7:] = [0.3, -0.2]
    sim.set_state(0, [q0], [[1, 2, 3, 0.5, -0.3, 0.8, 1.0, -2.0]])
    return sim


def test_articulated_projectile_com_follows_parabola():
    sim = articulated_free_body((0.0, 0.0, -9.81))
    sim.set_control(tau=[[0.3, -0.2]])
    d0 = sim.diagnostics(0)
    run(sim, 1.0)
    d1 = sim.diagnostics(0)
    expected = d0["com"][0] + d0["momentum"][0] / d0["mass"][0] + np.array([0, 0, -9.81]) / 2
    err = np.linalg.norm(d1["com"][0] - expected)
    print(f"articulated projectile COM error after 1 s: {err:.2e} m")
    assert err < 0.03


def test_zero_gravity_internal_torques_conserve_momentum():
    sim = articulated_free_body((0.0, 0.0, 0.0))
    d0 = sim.diagnostics(0)
    for k in range(48):                       # internal torques switching sign every 0.125 s
        sign = 1.0 if (k // 6) % 2 == 0 else -1.0
        sim.set_control(tau=[[2.0 * sign, -1.5 * sign]])
        run(sim, 1 / 48)
    d1 = sim.diagnostics(0)
    dp = np.linalg.norm(d1["momentum"] - d0["momentum"]) / np.linalg.norm(d0["momentum"])
    dl = np.linalg.norm(d1["angular_momentum"] - d0["angular_momentum"]) / np.linalg.norm(d0["angular_momentum"])
    print(f"zero-g relative change over 1 s: momentum {dp:.2e}, angular momentum {dl:.2e}")
    assert dp < 1e-2       # semi-implicit Euler in joint space: O(dt) drift, not exact conservation
    assert dl < 1e-2


def humanoid_sim(num_envs=1, time_len=11, **params):
    """A pooled humanoid simulator (compiled once per configuration); give it back with pool.release."""
    return pool.acquire(humanoid_spec(), SimParams(**params), num_envs, time_len)


def test_joint_limits_hold_under_max_torque():
    sim = humanoid_sim(2, position_control=False, floor=False, gravity=(0.0, 0.0, 0.0))
    spec = sim.model.spec
    sim.set_control(tau=np.stack([spec.joint_max_torque[1:], -spec.joint_max_torque[1:]]))
    worst = []
    def excess(s):
        q = s.get_q(10)[:, 7:]
        return max((q - spec.joint_upper[1:]).max(), (spec.joint_lower[1:] - q).max())
    worst = max(run(sim, 2.0, excess))
    print(f"worst joint-limit violation under max torque: {worst:.4f} rad")
    assert worst < 0.1      # vs ~1 rad without limits; static penetration at max torque is 1e-3 rad


def test_batch_matches_single_env_and_runs_are_bit_identical():
    rng = np.random.default_rng(1)
    taus = rng.uniform(-1, 1, size=(3, 23)) * humanoid_spec().joint_max_torque[1:] * 0.5
    batch = humanoid_sim(3, position_control=False)
    batch.set_control(tau=taus)
    run(batch, 0.25)
    first_q, first_qd = batch.get_q(0), batch.get_qd(0)
    pool.release(batch)
    single = humanoid_sim(1, position_control=False)
    single.set_control(tau=taus[1:2])
    run(single, 0.25)
    assert np.array_equal(first_q[1], single.get_q(0)[0])
    pool.release(single)
    again = humanoid_sim(3, position_control=False)       # the same compiled simulator, reset
    again.set_control(tau=taus)
    run(again, 0.25)
    assert np.array_equal(first_q, again.get_q(0))
    assert np.array_equal(first_qd, again.get_qd(0))
    pool.release(again)


def test_humanoid_resting_on_floor_neither_sinks_nor_jitters():
    sim = humanoid_sim(1, position_control=True)
    q = sim.default_q()
    q[2] = 0.07                                   # lying on its back: torso half-depth 0.06 above the floor
    q[3:7] = [np.cos(np.pi / 4), 0, np.sin(-np.pi / 4), 0]
    sim.set_state(0, [q], [np.zeros(sim.model.nv)])
    run(sim, 2.0)
    heights = np.array(run(sim, 1.0, lambda s: s.get_q(10)[0, 2]))
    lowest = sim.diagnostics(0)["com"][0][2]
    print(f"resting torso height {heights.mean():.4f} m, jitter {np.ptp(heights) * 1e3:.3f} mm, COM z {lowest:.3f}")
    assert np.ptp(heights) < 0.01
    assert 0.05 < heights.mean() < 0.07


def test_sixty_seconds_of_random_max_torque_stays_finite():
    rng = np.random.default_rng(2)
    sim = humanoid_sim(3, position_control=False)
    q = np.tile(sim.default_q(), (3, 1))
    q[:, 2] = 1.3
    sim.set_state(0, q, np.zeros((3, sim.model.nv)))
    max_torque = sim.model.spec.joint_max_torque[1:]
    for _ in range(60 * 48):
        sim.set_control(tau=rng.choice([-1.0, 1.0], size=(3, 23)) * max_torque)
        sim.steps(0, 10)
        sim.copy_slot(10, 0)
    qd = sim.get_qd(0)
    print(f"after 60 s of random max torques: max |q̇| {np.abs(qd).max():.1f}, torso z {sim.get_q(0)[:, 2]}")
    assert np.all(np.isfinite(sim.get_q(0))) and np.all(np.isfinite(qd))
    assert not State.from_q(sim, sim.get_q(0), sim.get_qd(0)).blown_up(qd_limit=2000.0).any()
    assert np.all(sim.get_q(0)[:, 2] > -0.05)     # never through the floor
    pool.release(sim)


def test_self_collision_forces_match_every_pair_tested():
    """The broad phase (sphere pairs tested only where their bodies' bounding spheres overlap) gives the forces
    of testing all 304 pairs: a numpy reference over every pair, from curled random poses with joint rates."""
    n = 64
    sim = humanoid_sim(n, position_control=False, floor=False)
    m, spec, rng = sim.model, sim.model.spec, np.random.default_rng(5)
    q = np.tile(sim.default_q(), (n, 1))
    lo, hi = spec.joint_lower[1:], spec.joint_upper[1:]
    q[:, 7:] = rng.uniform(lo, hi, (n, m.nj))                  # anywhere in the joint ranges
    qd = rng.normal(0.0, 1.0, (n, m.nv))
    sim.set_state(0, q, qd)
    sim._fast_kinematics_forces(0)
    pw, Rw, w, v = (f.to_numpy() for f in (sim.pw, sim.Rw, sim.w, sim.v))
    body, centre = m.sphere_body.to_numpy(), m.sphere_pos.to_numpy()
    radius, pairs = m.sphere_radius.to_numpy(), m.pair.to_numpy()[:m.num_pairs]
    force, torque = np.zeros((n, m.nb, 3)), np.zeros((n, m.nb, 3))
    touching = 0
    for i, j in pairs:
        a, b = body[i], body[j]
        ca = pw[:, a] + np.einsum("nij,j->ni", Rw[:, a], centre[i])
        cb = pw[:, b] + np.einsum("nij,j->ni", Rw[:, b], centre[j])
        dist = np.sqrt(((cb - ca) ** 2).sum(1) + 1e-12)
        pen = radius[i] + radius[j] - dist
        normal = (cb - ca) / dist[:, None]
        vel = lambda k, p: v[:, k] + np.cross(w[:, k], p - pw[:, 0])
        vn = ((vel(b, cb) - vel(a, ca)) * normal).sum(1)
        fn = np.where(pen > 0, np.maximum(m.params.self_stiffness * pen - m.params.self_damping * vn, 0.0), 0.0)
        f = fn[:, None] * normal
        force[:, b] += f
        torque[:, b] += np.cross(cb - pw[:, b], f)
        force[:, a] -= f
        torque[:, a] -= np.cross(ca - pw[:, a], f)
        touching += int((pen > 0).sum())
    far_groups = (sim.group_touch.to_numpy()[:, :m.num_groups] == 0).mean()
    print(f"{touching} touching pairs in {n} envs; {far_groups:.0%} of the body pairs skipped by the broad phase")
    assert touching > 50 and far_groups > 0.5      # both paths exercised
    scale = np.abs(force).max()
    np.testing.assert_allclose(sim.ext_f.to_numpy(), force, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(sim.ext_t.to_numpy(), torque, rtol=0, atol=1e-10 * scale)
    pool.release(sim)
