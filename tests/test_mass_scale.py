"""Per-episode weight randomisation (``SwimConfig.mass_scale_range``): the extra weight is a force at each body's
centre of mass, it makes the body sink like the heavier model does, and each episode draws its own weight."""
import numpy as np
import pytest

from taichi_swim.envs import SwimVectorEnv

STEPS = 48          # 1 s of zero torque


def sink(env, scales=None):
    env.reset(seed=3)
    if scales is not None:
        env.episode_mass_scale[:] = scales
    start = env.state.q[:, 2].numpy().copy()
    for _ in range(STEPS):
        env.step(np.zeros((env.num_envs, env.nj)))
    return env.state.q[:, 2].numpy() - start


@pytest.fixture(scope="module")
def ranged():
    env = SwimVectorEnv(2, water="flat", control_mode="torque", reset_noise_q=0.0, reset_noise_qd=0.0,
                        mass_scale_range=(1.0, 1.05))
    yield env
    env.close()


def test_extra_weight_is_a_force_at_each_centre_of_mass(ranged):
    env = ranged
    env.reset(seed=0)
    env.episode_mass_scale[:] = (1.0, 1.05)
    env.step(np.zeros((2, env.nj)))           # the forces of the step just taken
    force, torque = env.control.body_force.numpy(), env.control.body_torque.numpy()
    mass = env.model_spec.body_mass
    assert np.abs(force[0]).max() == 0 and np.abs(torque[0]).max() == 0
    np.testing.assert_allclose(force[1, :, 2], -0.05 * mass * 9.81, rtol=1e-12)
    assert np.abs(force[1, :, :2]).max() == 0
    # the torque about the body origin is that of the force at the centre of mass (the state before the step)
    assert np.abs(torque[1]).max() > 0


def test_randomised_weight_sinks_like_the_heavier_body(ranged):
    dz = sink(ranged, (1.0, 1.05))
    heavy = SwimVectorEnv(1, water="flat", control_mode="torque", reset_noise_q=0.0, reset_noise_qd=0.0,
                          mass_scale=1.05)
    try:
        dz_heavy = sink(heavy)[0]
    finally:
        heavy.close()
    assert dz[0] - dz[1] > 0.03                          # 22 N more weight: the heavier env is lower after 1 s
    # the same weight, only the inertia differs (it stays the nominal body's)
    assert abs((dz[1] - dz[0]) / (dz_heavy - dz[0]) - 1) < 0.25


def test_each_episode_draws_its_weight(ranged):
    draws = []
    for seed in range(20):
        ranged.reset(seed=seed)
        draws.append(ranged.episode_mass_scale.copy())
    draws = np.concatenate(draws)
    assert draws.min() >= 1.0 and draws.max() <= 1.05 and draws.std() > 0.01 and len(np.unique(draws)) == 40
    with pytest.raises(ValueError, match="mass_scale_range"):
        SwimVectorEnv(1, mass_scale_range=(1.1, 1.0))
