"""PPO: time-out bootstrapping in rollouts, autoreset handling, early stopping on the KL, learning the toy task."""
import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

import toy_envs
from taichi_swim.train.evaluation import evaluate_policy
from taichi_swim.train.ppo import PPO, PPOConfig
from taichi_swim.train.rollout import successor_obs

torch.set_num_threads(1)


def _constant_critic(ppo: PPO, value: float) -> None:
    last = ppo.critic.net[-1]
    with torch.no_grad():
        for layer in ppo.critic.net:
            if isinstance(layer, torch.nn.Linear):
                layer.weight.zero_()
        last.bias.fill_(value)


def _episode_start_returns(buf) -> torch.Tensor:
    """Returns at the first valid step of every episode that also ends inside the rollout (env 0)."""
    valid, dones, returns = buf["valid"][:, 0], buf["dones"][:, 0], buf["returns"][:, 0]
    out, start = [], None
    for t in range(len(valid)):
        if valid[t] and start is None:
            start = t
        if dones[t]:
            out.append(returns[start])
            start = None
    return torch.stack(out)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_timeouts_bootstrapped_value_is_infinite_horizon(mode):
    gamma, T = 0.9, 10
    finite = (1 - gamma**T) / (1 - gamma)   # 6.513: return of one episode if time-outs were terminal
    infinite = 1 / (1 - gamma)              # 10: value of the never-ending task
    results = {}
    for bootstrap in (True, False):
        env = toy_envs.ConstantRewardVecEnv(num_envs=3, max_episode_steps=T, autoreset_mode=mode)
        cfg = PPOConfig(num_envs=3, num_steps=3 * T, num_mini_batch=1, gamma=gamma, gae_lambda=1.0,
                        norm_obs=False, norm_reward=False, bootstrap_timeouts=bootstrap)
        ppo = PPO(env, cfg)
        value = 0.0
        for _ in range(15):  # policy evaluation: fixed point of V <- mean TD(1) target
            _constant_critic(ppo, value)
            buf = ppo.collect_rollout()
            value = buf["returns"][buf["valid"]].mean().item()
        _constant_critic(ppo, value)
        ppo.reset_env(seed=0)
        starts = _episode_start_returns(ppo.collect_rollout())
        assert len(starts) >= 2
        results[bootstrap] = value, starts
    value, starts = results[True]
    assert value == pytest.approx(infinite, rel=1e-3)
    torch.testing.assert_close(starts, torch.full_like(starts, finite + gamma**T * value))
    value, starts = results[False]
    torch.testing.assert_close(starts, torch.full_like(starts, finite))  # exact finite sum, whatever V is
    assert value < finite


def test_successor_obs_uses_final_obs_only_in_same_step_mode():
    next_obs = np.zeros((3, 2), np.float32)
    dones = np.array([False, True, False])
    final = np.array([None, np.array([5.0, 6.0]), None], dtype=object)  # SyncVectorEnv layout
    out = successor_obs(next_obs, {"final_obs": final}, dones, AutoresetMode.SAME_STEP)
    np.testing.assert_array_equal(out, [[0, 0], [5, 6], [0, 0]])
    np.testing.assert_array_equal(successor_obs(next_obs, {}, dones, AutoresetMode.NEXT_STEP), next_obs)
    dense = successor_obs(next_obs, {"final_obs": np.full((3, 2), 7.0)}, dones, AutoresetMode.SAME_STEP)
    np.testing.assert_array_equal(dense, [[0, 0], [7, 7], [0, 0]])


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_sync_vector_env_rollout_masks_reset_steps(mode):
    env = gym.make_vec(toy_envs.POINT_MASS_SYNC_ID, num_envs=2, vectorization_mode="sync",
                       vector_kwargs={"autoreset_mode": mode}, bound=100.0)  # no terminations: 20-step episodes
    ppo = PPO(env, PPOConfig(num_envs=2, num_steps=45, num_mini_batch=2))
    buf = ppo.collect_rollout()
    invalid = int((~buf["valid"]).sum())
    assert invalid == (2 * 2 if mode == "NextStep" else 0)  # one dummy reset step after each episode end
    assert buf["episode_lengths"] == [20, 20, 20, 20]
    assert set(buf["reward_terms"]) == {"reward_dist", "reward_ctrl"}


def test_ppo_learns_point_mass():
    env = gym.make_vec(toy_envs.POINT_MASS_ID, num_envs=16)
    # log-std 0 (std 1): the point mass needs exploration; the default -2.5 is tuned for HumanoidFloat
    cfg = PPOConfig(num_envs=16, num_steps=64, num_env_steps=16 * 64 * 10, num_mini_batch=4, lr=3e-3, seed=0,
                    log_std_init=0.0)
    ppo = PPO(env, cfg)
    before = evaluate_policy(env, ppo.actor, ppo.obs_normalizer, 16, deterministic=True, seed=123)["return_mean"]
    ppo.learn()
    after = evaluate_policy(env, ppo.actor, ppo.obs_normalizer, 16, deterministic=True, seed=123)
    assert before < -8.0
    assert after["return_mean"] > -1.5, after  # optimum about -0.6
    assert 0 <= after["head_above_water"] <= 1 and "forward_velocity" in after


def test_target_kl_stops_the_epochs_early():
    env = gym.make_vec(toy_envs.POINT_MASS_ID, num_envs=8)
    cfg = dict(num_envs=8, num_steps=16, num_env_steps=8 * 16, num_mini_batch=2, ppo_epoch=10, seed=0, log_std_init=0.0)
    full = PPO(env, PPOConfig(**cfg)).train_iteration()
    assert full["epochs"] == 10 and full["update_kl"] > 0
    early = PPO(env, PPOConfig(**cfg, target_kl=full["update_kl"] / 4)).train_iteration()
    assert 1 <= early["epochs"] < 10 and early["update_kl"] < full["update_kl"]
    with pytest.raises(ValueError, match="target_kl"):
        PPOConfig(target_kl=0.0)
