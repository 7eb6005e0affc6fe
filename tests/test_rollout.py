"""PPO rollouts collected inside env worker processes (``taichi_swim.train.rollout``), and the policy's log-density."""
import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch.distributions import Normal

import taichi_swim
import taichi_swim.envs  # noqa: F401  (registers the ids)
from taichi_swim.envs import SwimVectorEnv
from taichi_swim.train.networks import GaussianActor
from taichi_swim.train.normalization import ObsNormalizer
from taichi_swim.train.ppo import PPO, PPOConfig
from taichi_swim.train.rollout import WORKER_SEED_STRIDE, WorkerRollouts, collect_in_worker
from taichi_swim.train.hybrid import Hybrid, HybridConfig
from taichi_swim.train.shac import SHAC, SHACConfig
from shac_reference import assert_windows_match_blocks

ENV_KW = dict(water="flat", episode_length=3)
SIZES = [3, 2]


@pytest.fixture(scope="module")
def process_env():
    taichi_swim.init(precision="float64")
    env = gym.make_vec("taichi_swim/HumanoidFloat-v0", num_envs=sum(SIZES), vectorization_mode="vector_entry_point",
                       workers=len(SIZES), **ENV_KW)
    yield env
    env.close()


def policy(obs_dim: int, seed: int = 0):
    """A small actor and a normaliser with non-trivial statistics."""
    torch.manual_seed(seed)
    actor = GaussianActor(obs_dim, 23, (16,), "tanh", log_std_init=-1.0)
    normalizer = ObsNormalizer(obs_dim)
    normalizer.update(torch.randn(50, obs_dim, dtype=torch.float64) * 3 + 1)
    return actor, normalizer


def test_log_prob_equals_torch_normal_in_float64():
    torch.manual_seed(0)
    actor = GaussianActor(5, 3, (8,), "tanh", log_std_init=-0.7).double()
    with torch.no_grad():
        actor.log_std.copy_(torch.tensor([-0.7, 0.3, -2.0], dtype=torch.float64))
    obs, actions = torch.randn(11, 5, dtype=torch.float64), torch.randn(11, 3, dtype=torch.float64)
    logp, entropy = actor.log_prob(obs, actions)
    dist = actor.distribution(obs)
    torch.testing.assert_close(logp, dist.log_prob(actions).sum(-1), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(entropy, dist.entropy().sum(-1).mean(), rtol=1e-12, atol=1e-12)
    ref = Normal(actor(obs), actor.log_std.exp()).log_prob(actions).sum()
    g, = torch.autograd.grad(logp.sum(), actor.log_std)
    g_ref, = torch.autograd.grad(ref, actor.log_std)
    torch.testing.assert_close(g, g_ref, rtol=1e-12, atol=1e-12)


def test_worker_rollouts_equal_in_process_collection_with_episode_bookkeeping(process_env):
    """Two workers collect, over two rollouts of 4 steps, exactly what ``collect_in_worker`` collects on
    in-process blocks with the same seeds; the log-densities are the sent policy's; time-outs every 3 steps
    come back as dones (not terminations) with their episodes; the reward terms sum to the rewards."""
    env = process_env
    obs_dim = env.single_observation_space.shape[0]
    actor, normalizer = policy(obs_dim)
    rollouts = WorkerRollouts(env, num_steps=4, seed=3)
    obs, _ = env.reset(seed=7)
    rollouts.restart(obs)
    rollouts.start(actor, normalizer)
    assert rollouts.pending
    with pytest.raises(RuntimeError, match="in flight"):
        env.step(np.zeros((5, 23)))
    first = rollouts.wait()
    rollouts.start(actor, normalizer)
    second = rollouts.wait()
    assert not rollouts.pending

    for i, n in enumerate(SIZES):
        block = SwimVectorEnv(n, **ENV_KW)
        store, start = {}, block.reset(seed=7 + i)[0]
        job = dict(policy=pickle.dumps((actor, normalizer)), num_steps=4, seed=3 * WORKER_SEED_STRIDE + i)
        refs = [collect_in_worker(block, store, dict(job, obs=start)), collect_in_worker(block, store, job)]
        block.close()
        lo = sum(SIZES[:i])
        for got, ref in zip((first, second), refs):
            for key in ("obs", "next_obs", "actions", "logp", "terminations", "dones"):
                np.testing.assert_array_equal(got[key][:, lo:lo + n], ref[key], err_msg=key)
            np.testing.assert_allclose(got["rewards"][:, lo:lo + n], ref["rewards"], rtol=1e-13, atol=1e-15)

    for got, done_step in ((first, 2), (second, 1)):
        assert got["obs"].shape == (4, 5, obs_dim) and got["actions"].shape == (4, 5, 23)
        assert got["dones"][done_step].all() and got["dones"].sum() == 5 and not got["terminations"].any()
        assert got["episode_lengths"] == [3] * 5
        behaviour = got["behaviour_normalizer"]
        logp, _ = actor.log_prob(behaviour(torch.as_tensor(got["obs"])), torch.as_tensor(got["actions"]))
        torch.testing.assert_close(logp.detach(), torch.as_tensor(got["logp"]), rtol=1e-5, atol=1e-5)
        term_total = sum(s for s, _ in got["reward_terms"].values())
        np.testing.assert_allclose(term_total, got["rewards"].sum(), rtol=1e-9)
    first_returns = first["rewards"][:3].sum(0)
    np.testing.assert_allclose(sorted(first["episode_returns"]), sorted(first_returns), rtol=1e-12)
    # next_obs is the successor: the final observation at the time-out, else the next step's observation,
    # also across the two rollouts
    assert not np.array_equal(first["next_obs"][2], first["obs"][3])
    np.testing.assert_array_equal(first["next_obs"][1], first["obs"][2])
    np.testing.assert_array_equal(first["next_obs"][3], second["obs"][0])


def test_ppo_overlaps_the_next_rollout_with_the_update_one_policy_behind(process_env):
    """With ``overlap_rollout`` the next rollout is in flight during the update and was sampled by the policy
    before it; ``learn`` leaves nothing in flight (the env can be stepped), and without overlap nothing is."""
    env = process_env
    cfg = PPOConfig(num_steps=4, num_env_steps=60, ppo_epoch=2, num_mini_batch=2, hidden_sizes=(16,), seed=2)
    ppo = PPO(env, cfg)
    assert ppo.rollouts is not None
    before = copy.deepcopy(ppo.actor)
    metrics = ppo.train_iteration()
    assert np.isfinite(metrics["policy_loss"]) and metrics["env_steps"] == 20
    assert ppo.rollouts.pending
    buf = ppo.collect_rollout()
    logp_before, _ = before.log_prob(buf["obs"], buf["actions"])
    logp_after, _ = ppo.actor.log_prob(buf["obs"], buf["actions"])
    torch.testing.assert_close(logp_before.detach(), buf["logp"], rtol=1e-5, atol=1e-5)
    assert (logp_after - buf["logp"]).abs().max() > 1e-3
    ppo.learn()
    assert ppo.global_step == 60 and not ppo.rollouts.pending
    assert np.isfinite(env.step(np.zeros((5, 23)))[0]).all()
    ppo.train_iteration()
    ppo.reset_env(seed=5)                    # drops the rollout in flight
    assert not ppo.rollouts.pending

    sync = PPO(env, PPOConfig(num_steps=4, num_env_steps=40, ppo_epoch=1, num_mini_batch=2, hidden_sizes=(16,),
                              overlap_rollout=False))
    sync.train_iteration()
    assert not sync.rollouts.pending
    in_parent = PPO(env, PPOConfig(num_steps=4, num_env_steps=40, hidden_sizes=(16,), rollout_in_workers=False))
    assert in_parent.rollouts is None
    in_parent.train_iteration()


def test_shac_windows_in_the_env_workers_give_the_whole_batch_gradient(process_env):
    """Two SHAC windows on the workers (episodes of 3 steps end inside the 4-step windows) against the same blocks
    of envs rolled forward in this process (``shac_reference``; the gradient shares are checked on toy envs in
    test_shac: the humanoid's adjoint kernels would compile here for minutes, besides the workers' own)."""
    cfg = SHACConfig(horizon=4, num_envs=sum(SIZES), num_env_steps=2 * 4 * sum(SIZES), hidden_sizes=(16,), seed=5,
                     stagger_episodes=True, exploration_std=0.0)
    trainer = SHAC(process_env, cfg)
    assert trainer.in_workers
    assert_windows_match_blocks(trainer, [SwimVectorEnv(n, **ENV_KW) for n in SIZES], windows=2, gradient=False)


def test_hybrid_runs_both_phases_on_the_env_workers_and_resumes_its_shac_phase(process_env):
    """The CLI's hybrid with env workers: SHAC's windows and then PPO's rollouts on the same ProcessVectorEnv;
    a SHAC-phase state resumes in the workers (their envs reset) and continues to the same step count."""
    shac_cfg = SHACConfig(horizon=4, num_envs=sum(SIZES), hidden_sizes=(16,), seed=2)
    ppo_cfg = PPOConfig(num_envs=sum(SIZES), num_steps=4, num_mini_batch=2, ppo_epoch=1, hidden_sizes=(16,),
                        num_env_steps=6 * 4 * sum(SIZES), seed=2)
    hybrid = Hybrid(process_env, shac_cfg, ppo_cfg, HybridConfig(pretrain_steps=2 * 4 * sum(SIZES)))
    phases = []
    hybrid.shac.train_iteration()
    state = hybrid.state_dict()
    hybrid.learn(lambda trainer, metrics: phases.append((metrics["algo"], metrics["env_steps"])))
    assert [a for a, _ in phases] == ["shac"] + ["ppo"] * 4 and phases[-1][1] == 6 * 4 * sum(SIZES)
    assert hybrid.ppo.env is process_env and hybrid.ppo.rollouts is not None     # PPO collects in the workers
    assert all(np.isfinite(p.detach().numpy()).all() for p in hybrid.actor.parameters())

    resumed = Hybrid(process_env, shac_cfg, ppo_cfg, HybridConfig(pretrain_steps=2 * 4 * sum(SIZES)))
    resumed.load_state_dict(state)
    assert resumed.phase == "shac" and resumed.shac._worker_resets is not None
    steps = []
    resumed.learn(lambda trainer, metrics: steps.append(metrics["env_steps"]))
    assert steps[0] == 2 * 4 * sum(SIZES) and steps[-1] == 6 * 4 * sum(SIZES)
