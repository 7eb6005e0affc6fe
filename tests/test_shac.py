"""SHAC: learning the toy task, analytic actor-loss gradient, critic warm-up, windows in env workers."""
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch

import toy_envs
from shac_reference import assert_windows_match_blocks
from taichi_swim.train.evaluation import evaluate_policy
from taichi_swim.train.networks import Critic, GaussianActor
from taichi_swim.train.normalization import ObsNormalizer
from taichi_swim.train import shac as shac_module
from taichi_swim.train.shac import SHAC, DifferentiableVectorEnv, SHACConfig, shac_rollout

torch.set_num_threads(1)


def test_toy_env_implements_protocol():
    assert isinstance(toy_envs.PointMassVecEnv(2), DifferentiableVectorEnv)
    sync = gym.make_vec(toy_envs.POINT_MASS_SYNC_ID, num_envs=2, vectorization_mode="sync")
    assert not isinstance(sync, DifferentiableVectorEnv)
    with pytest.raises(TypeError, match="not differentiable"):
        SHAC(sync, SHACConfig(num_envs=2))


def test_shac_learns_point_mass():
    env = gym.make_vec(toy_envs.POINT_MASS_ID, num_envs=32)
    cfg = SHACConfig(num_envs=32, horizon=16, num_env_steps=32 * 16 * 20, critic_iterations=8, actor_lr=5e-3, seed=0,
                     terminal_value=True, critic_warmup_iterations=0)
    shac = SHAC(env, cfg)
    before = evaluate_policy(env, shac.actor, shac.obs_normalizer, 16, deterministic=True, seed=123)["return_mean"]
    shac.learn()
    after = evaluate_policy(env, shac.actor, shac.obs_normalizer, 16, deterministic=True, seed=123)["return_mean"]
    assert before < -8.0
    assert after > -1.5  # optimum about -0.6


@pytest.mark.parametrize("decay_steps, expected", [(None, [1.0, 0.5]), (8 * 4 * 4, [1.0, 0.75]), (8 * 2, [1.0, 0.0])])
def test_learning_rate_decays_over_lr_decay_steps(decay_steps, expected):
    """Two windows of 32 env steps in a 64-step run: the rates fall to 0 over num_env_steps or lr_decay_steps,
    and stay at 0 past a schedule shorter than the run."""
    env = toy_envs.PointMassVecEnv(num_envs=8, max_episode_steps=20)
    shac = SHAC(env, SHACConfig(num_envs=8, horizon=4, num_env_steps=8 * 4 * 2, actor_lr=1e-3, critic_lr=2e-3,
                                lr_decay_steps=decay_steps))
    rates = [shac.train_iteration()["lr"] for _ in range(2)]
    np.testing.assert_allclose(rates, [1e-3 * f for f in expected])
    assert shac.critic_optimizer.param_groups[0]["lr"] == pytest.approx(2e-3 * expected[1])
    with pytest.raises(ValueError, match="lr_decay_steps"):
        SHACConfig(lr_decay_steps=0)


@pytest.mark.parametrize("stagger", [True, False])
def test_shac_staggers_first_episodes_at_multiples_of_the_horizon(stagger):
    env = toy_envs.PointMassVecEnv(num_envs=64, max_episode_steps=20)
    shac = SHAC(env, SHACConfig(num_envs=64, horizon=4, num_env_steps=64 * 4, stagger_episodes=stagger))
    start = env.t.clone()
    assert set(start.tolist()) == ({0, 4, 8, 12, 16} if stagger else {0})
    metrics = shac.train_iteration()            # the envs that started at 16 time out at the window's end
    assert (env.t[start == 16] == 0).all() and metrics["episodes"] >= int((start == 16).sum())


@pytest.mark.parametrize("episode_steps, horizon", [(20, 1), (1, 2)])
def test_actor_loss_gradient_matches_hand_and_finite_difference(episode_steps, horizon):
    """Linear actor a = W p + b and linear critic V = w.p + c on the point mass p' = p + 0.2 a.

    With 1-step episodes every step is a time-out bootstrapped with V(final_obs) and the next state is a fresh
    reset, so loss = -(1 / (H N)) sum_t sum_i [r(p_i, a_i) + gamma V(p'_i)] with
    dloss/da_i = -(1 / (H N)) [-2 * 0.2 p'_i - 0.02 a_i + gamma * 0.2 w].
    """
    gamma, n = 0.9, 3
    env = toy_envs.PointMassVecEnv(num_envs=n, max_episode_steps=episode_steps)
    torch.manual_seed(0)
    actor, critic = GaussianActor(2, 2, hidden_sizes=()), Critic(2, hidden_sizes=())
    with torch.no_grad():
        actor.mean_net[0].weight.copy_(torch.tensor([[-0.5, 0.1], [0.2, -0.4]]))
        actor.mean_net[0].bias.copy_(torch.tensor([0.05, -0.1]))
        critic.net[0].weight.copy_(torch.tensor([[0.3, -0.7]]))
    normalizer = ObsNormalizer(2, enabled=False)

    def loss_and_states():
        obs = env.diff_reset(seed=0)
        roll = shac_rollout(env, actor, normalizer, critic, obs, horizon, gamma)
        return roll["actor_loss"], roll

    loss, roll = loss_and_states()
    actor.zero_grad()
    loss.backward()
    w = critic.net[0].weight.detach()[0].double()
    grad_w, grad_b = torch.zeros(2, 2, dtype=torch.float64), torch.zeros(2, dtype=torch.float64)
    env.diff_reset(seed=0)
    p = env.pos.double()
    W, b = actor.mean_net[0].weight.detach().double(), actor.mean_net[0].bias.detach().double()
    for _ in range(horizon):  # replay the same resets by hand (the generator is shared)
        a = p @ W.T + b
        assert a.abs().max() < 1  # no clipping
        p_next = p + 0.2 * a
        dl_da = -(-2 * 0.2 * p_next - 0.02 * a + gamma * 0.2 * w) / (horizon * n)
        grad_b += dl_da.sum(0)
        grad_w += dl_da.T @ p
        p = env._initial(n).double() if episode_steps == 1 else p_next
    torch.testing.assert_close(actor.mean_net[0].bias.grad.double(), grad_b, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(actor.mean_net[0].weight.grad.double(), grad_w, rtol=1e-4, atol=1e-6)

    eps = 1e-2  # the loss is quadratic in b: central differences are exact up to float32 rounding
    for k in range(2):
        with torch.no_grad():
            actor.mean_net[0].bias[k] += eps
            up = loss_and_states()[0].item()
            actor.mean_net[0].bias[k] -= 2 * eps
            down = loss_and_states()[0].item()
            actor.mean_net[0].bias[k] += eps
        assert (up - down) / (2 * eps) == pytest.approx(grad_b[k].item(), rel=1e-3, abs=1e-5)


def test_critic_warmup_leaves_terminal_value_out_of_actor_loss(monkeypatch):
    """Warm-up windows: the actor loss is the window's reward alone (the same whatever the critic), afterwards the
    critic's terminal value enters it (only with ``terminal_value``, off by default); the critic is trained always."""
    n, horizon = 4, 3
    env = toy_envs.PointMassVecEnv(num_envs=n, max_episode_steps=20)
    torch.manual_seed(0)
    actor = GaussianActor(2, 2, hidden_sizes=())
    normalizer = ObsNormalizer(2, enabled=False)
    losses = {}
    for bias in (0.0, 5.0):
        torch.manual_seed(1)
        critic = Critic(2, hidden_sizes=())  # the same weights for both biases
        with torch.no_grad():
            critic.net[0].bias.fill_(bias)
        for terminal_value in (False, True):
            roll = shac_rollout(env, actor, normalizer, critic, env.diff_reset(seed=0), horizon, 0.9,
                                terminal_value=terminal_value)
            losses[bias, terminal_value] = roll["actor_loss"].item()
    assert losses[0.0, False] == pytest.approx(losses[5.0, False], abs=1e-7)
    # with the critic a constant 5 larger, the loss drops by gamma^H * 5 per env, divided by H * N, summed over N
    assert losses[0.0, True] - losses[5.0, True] == pytest.approx(0.9 ** horizon * 5 / horizon, rel=1e-4)

    env = gym.make_vec(toy_envs.POINT_MASS_ID, num_envs=n)
    used = []

    def spy(*args, **kwargs):
        used.append(kwargs["terminal_value"])
        return shac_rollout(*args, **kwargs)

    monkeypatch.setattr(shac_module, "shac_rollout", spy)
    for terminal_value, expected in ((True, [False, False, True]), (False, [False, False, False])):
        used.clear()
        shac = SHAC(env, SHACConfig(num_envs=n, horizon=horizon, num_env_steps=n * horizon * 3,
                                    terminal_value=terminal_value, critic_warmup_iterations=2, seed=0))
        critic_before = [p.clone() for p in shac.critic.parameters()]
        shac.learn()
        assert used == expected
        assert any(not torch.equal(a, b) for a, b in zip(critic_before, shac.critic.parameters()))


class InProcessWorkers:
    """``ProcessVectorEnv``'s ``run_async`` interface over blocks of point-mass envs in this process; jobs and
    results go through pickle as they would through the pipes."""

    def __init__(self, sizes, **kwargs):
        self.blocks = [toy_envs.PointMassVecEnv(n, autoreset_mode="SameStep", **kwargs) for n in sizes]
        self.sizes, self.num_envs = list(sizes), sum(sizes)
        self.single_observation_space = self.blocks[0].single_observation_space
        self.single_action_space = self.blocks[0].single_action_space
        self._stores, self._results = [{} for _ in sizes], None

    def run_async(self, fn, jobs):
        self._results = [pickle.loads(pickle.dumps(fn(block, store, pickle.loads(pickle.dumps(job)))))
                         for block, store, job in zip(self.blocks, self._stores, jobs)]

    def run_wait(self):
        results, self._results = self._results, None
        return results


@pytest.mark.parametrize("stagger", [False, True])
def test_shac_windows_in_workers_give_the_whole_batch_gradient(stagger):
    """SHAC on env workers (here blocks of 3 and 2 point masses, episodes of 5 steps inside 4-step windows)
    against the same blocks rolled in this process; the real worker processes are tested in test_rollout."""
    workers = InProcessWorkers([3, 2], max_episode_steps=5)
    cfg = SHACConfig(horizon=4, num_envs=5, num_env_steps=3 * 4 * 5, hidden_sizes=(8,), seed=3,
                     stagger_episodes=stagger, exploration_std=0.0)
    trainer = SHAC(workers, cfg)
    assert trainer.in_workers
    assert_windows_match_blocks(trainer, [toy_envs.PointMassVecEnv(n, max_episode_steps=5, autoreset_mode="SameStep")
                                          for n in workers.sizes], windows=3)


def test_shac_in_workers_learns_point_mass():
    """The point-mass task of test_shac_learns_point_mass, its 32 envs split over two blocks of workers."""
    workers = InProcessWorkers([16, 16])
    cfg = SHACConfig(num_envs=32, horizon=16, num_env_steps=32 * 16 * 20, critic_iterations=8, actor_lr=5e-3, seed=0,
                     exploration_std=0.05)
    shac = SHAC(workers, cfg)
    env = gym.make_vec(toy_envs.POINT_MASS_ID, num_envs=16)
    shac.learn()
    after = evaluate_policy(env, shac.actor, shac.obs_normalizer, 16, deterministic=True, seed=123)["return_mean"]
    assert after > -1.5  # optimum about -0.6; an untrained policy scores below -8
