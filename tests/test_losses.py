"""Advantages, returns and losses of PPO and SHAC (``taichi_swim.train.losses``) against hand-computed values."""
import numpy as np
import pytest
import torch

from taichi_swim.train.losses import (approx_kl, compute_gae, lambda_returns, ppo_policy_loss, ppo_value_loss,
                                      shac_actor_loss, shac_critic_loss)


def test_gae_hand_computed_with_termination_and_truncation():
    # env 0: step 1 is a time-out (next_values[1] = V(final_obs) = 4), step 2 is the rollout's last step.
    # env 1: step 0 terminates (its next value 9 must be ignored).
    rewards = torch.tensor([[1.0, 1.0], [2.0, 0.0], [3.0, 2.0]])
    values = torch.tensor([[0.5, 0.2], [1.0, 0.3], [1.5, 0.4]])
    next_values = torch.tensor([[1.0, 9.0], [4.0, 0.4], [2.0, 1.0]])
    terminations = torch.tensor([[False, True], [False, False], [False, False]])
    dones = torch.tensor([[False, True], [True, False], [False, False]])
    adv = compute_gae(rewards, values, next_values, terminations, dones, gamma=0.9, lam=0.8)
    # env 0: d2 = 3 + .9*2 - 1.5 = 3.3; d1 = 2 + .9*4 - 1 = 4.6 (trace cut); d0 = 1 + .9*1 - .5 = 1.4 -> 1.4 + .72*4.6
    # env 1: d2 = 2 + .9*1 - .4 = 2.5; d1 = .9*.4 - .3 = .06 -> .06 + .72*2.5; d0 = 1 - .2 = .8 (no bootstrap, cut)
    expected = torch.tensor([[4.712, 0.8], [4.6, 1.86], [3.3, 2.5]])
    torch.testing.assert_close(adv, expected)


def test_policy_loss_hand_values():
    ratio = torch.tensor([1.5, 0.5, 1.1, 0.5])
    adv = torch.tensor([1.0, 1.0, -2.0, -1.0])
    # min(r*A, clip(r)*A): 1.2, 0.5, -2.2, -0.8 -> loss = -mean = 0.325
    loss = ppo_policy_loss(torch.log(ratio), torch.zeros(4), adv, clip=0.2)
    assert loss.item() == pytest.approx(0.325)
    new_logp = torch.log(ratio).requires_grad_()
    ppo_policy_loss(new_logp, torch.zeros(4), adv, clip=0.2).backward()
    # gradient only where the unclipped term is the minimum: samples 1 and 2; d/dlogp (r*A) = r*A
    torch.testing.assert_close(new_logp.grad, -torch.tensor([0.0, 0.5, -2.2, 0.0]) / 4)


def test_approx_kl_hand_values_and_against_the_exact_kl():
    # (r - 1) - log r for r = 1 and 2: 0 and 1 - log 2
    assert approx_kl(torch.log(torch.tensor([1.0, 2.0]))).item() == pytest.approx((1 - np.log(2)) / 2)
    # sampled from the old policy N(0, 1), the estimator is unbiased for KL(old || new), new = N(0.3, 1): 0.045
    x = torch.randn(400_000, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    old, new = torch.distributions.Normal(0.0, 1.0), torch.distributions.Normal(0.3, 1.0)
    assert approx_kl(new.log_prob(x) - old.log_prob(x)).item() == pytest.approx(0.045, rel=0.02)


def test_value_loss_hand_values():
    new_v, old_v, ret = torch.tensor([1.0, 2.0, 0.0]), torch.tensor([0.5, 1.0, 0.0]), torch.tensor([1.2, 0.0, 1.0])
    # clipped predictions 0.7, 1.2, 0.0 -> squared errors max(0.04, 0.25), max(4, 1.44), max(1, 1)
    assert ppo_value_loss(new_v, old_v, ret, 0.2).item() == pytest.approx(0.5 * (0.25 + 4 + 1) / 3)
    assert ppo_value_loss(new_v, old_v, ret, None).item() == pytest.approx(0.5 * (0.04 + 4 + 1) / 3)


def test_lambda_returns_limits():
    r = torch.tensor([[1.0], [2.0], [3.0]])
    nv = torch.tensor([[10.0], [20.0], [30.0]])
    term = torch.zeros(3, 1, dtype=torch.bool)
    done = torch.tensor([[False], [True], [False]])  # time-out after step 1
    g = 0.5
    td0 = lambda_returns(r, nv, term, done, g, 0.0)
    torch.testing.assert_close(td0, r + g * nv)
    mc = lambda_returns(r, nv, term, done, g, 1.0)
    torch.testing.assert_close(mc, torch.tensor([[1 + g * (2 + g * 20)], [2 + g * 20], [3 + g * 30]]))
    terminated = lambda_returns(r, nv, done, done, g, 1.0)  # same step as a termination: no bootstrap
    torch.testing.assert_close(terminated[:2], torch.tensor([[1 + g * 2], [2.0]]))


@pytest.mark.parametrize("lam", [0.0, 0.8, 1.0])
def test_gae_bootstraps_a_time_out_and_not_a_termination(lam):
    """Both envs' episodes end at step 0 with the successor's value 7: env 0 by a time-out (bootstrapped,
    1 + gamma * 7), env 1 by a termination (not bootstrapped, 1); step 1 (reward 100) belongs to the next episode
    and must not leak into step 0 (the trace stops at the episode's end) whatever lambda."""
    rewards = torch.tensor([[1.0, 1.0], [100.0, 100.0]])
    values = torch.zeros(2, 2)
    next_values = torch.tensor([[7.0, 7.0], [0.0, 0.0]])
    terminations = torch.tensor([[False, True], [False, False]])
    dones = torch.tensor([[True, True], [False, False]])
    adv = compute_gae(rewards, values, next_values, terminations, dones, gamma=0.5, lam=lam)
    torch.testing.assert_close(adv, torch.tensor([[1.0 + 0.5 * 7.0, 1.0], [100.0, 100.0]]))
    returns = lambda_returns(rewards, next_values, terminations, dones, 0.5, lam)
    torch.testing.assert_close(returns[0], torch.tensor([1.0 + 0.5 * 7.0, 1.0]))


def test_shac_actor_loss_hand_values_and_gradient():
    """Two envs, a window of 3 steps; env 0's episode ends after step 0 (a time-out with V(final_obs) = 10), so
    its window splits into the segments [0] and [1, 2], each discounted from its own start.

    gamma = 0.5, with terminal values: env 0: (1 + .5 * 10) + (3 + .5 * 5 + .5 * .5 * 50) = 6 + 18, env 1:
    2 + .5 * 4 + .25 * 6 + .5 * .25 * 60 = 13; loss = -(24 + 13) / (3 * 2). Without: -((1 + 5.5) + 5.5) / 6."""
    rewards = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]], requires_grad=True)
    next_values = torch.tensor([[10.0, 20.0], [30.0, 40.0], [50.0, 60.0]], requires_grad=True)
    dones = torch.tensor([[True, False], [False, False], [False, False]])
    loss = shac_actor_loss(list(rewards), list(next_values), list(dones), 0.5, terminal_value=True)
    assert loss.item() == pytest.approx(-37 / 6)
    loss.backward()
    # d loss / d r_t = -gamma^k / (H N), k the step's index in its segment; the tail's only at each segment's end
    torch.testing.assert_close(rewards.grad, -torch.tensor([[1.0, 1.0], [1.0, 0.5], [0.5, 0.25]]) / 6)
    torch.testing.assert_close(next_values.grad, -torch.tensor([[0.5, 0.0], [0.0, 0.0], [0.25, 0.125]]) / 6)
    without = shac_actor_loss(list(rewards), list(next_values), list(dones), 0.5, terminal_value=False)
    assert without.item() == pytest.approx(-2.0)


def test_shac_critic_loss_is_the_mean_squared_error():
    loss = shac_critic_loss(torch.tensor([1.0, 2.0, 4.0]), torch.tensor([0.0, 2.0, 1.0]))
    assert loss.item() == pytest.approx((1 + 0 + 9) / 3)
