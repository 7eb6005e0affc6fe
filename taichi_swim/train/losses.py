"""Advantages, returns and losses of PPO and SHAC: pure functions of (T, N) tensors, shared by both trainers.

Conventions (step ``t`` is the transition s_t --a_t--> s_{t+1} with reward r_t, all tensors (T, N)):
  - ``values[t]`` = V(s_t); ``next_values[t]`` = V(s_{t+1}) where s_{t+1} is the true successor, i.e. the final
    observation (pre-reset) when the episode ended at step t;
  - ``terminations[t]``: s_{t+1} is terminal, so it is not bootstrapped;
  - ``dones[t]`` = terminated | truncated: the episode ended at t, so the trace stops there.
A time-out (truncated, not terminated) is thus bootstrapped with gamma * V(final_obs), a termination is not.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch


# ------------------------------------------------------------------------------------- advantages and returns
def compute_gae(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor,
                terminations: torch.Tensor, dones: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """Generalised advantage estimates (T, N) (conventions of the module docstring).

    ``delta_t = r_t + gamma * (1 - terminations_t) * next_values_t - values_t`` and
    ``A_t = delta_t + gamma * lam * (1 - dones_t) * A_{t+1}`` with ``A_T = 0`` (the last step is bootstrapped
    through ``next_values``). A time-out is thus bootstrapped with gamma * V(final_obs), exactly as if that term
    were added to its reward and the step treated as terminal. Returns are ``A + values``.
    """
    not_term = 1.0 - terminations.to(rewards.dtype)
    not_done = 1.0 - dones.to(rewards.dtype)
    deltas = rewards + gamma * not_term * next_values - values
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(rewards.shape[0])):
        last = deltas[t] + gamma * lam * not_done[t] * last
        adv[t] = last
    return adv


def lambda_returns(rewards: torch.Tensor, next_values: torch.Tensor, terminations: torch.Tensor,
                   dones: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """TD(lambda) targets (T, N) from rewards and successor values only (SHAC's critic targets).

    ``G_t = r_t + gamma * [(1 - lam) V'_t + lam * G_{t+1}]`` with ``V'_t = (1 - term_t) * next_values_t``, and
    ``G_t = r_t + gamma * V'_t`` when the episode ended at t or t is the window's last step.
    """
    values = torch.cat([torch.zeros_like(next_values[:1]), next_values[:-1]])  # V(s_t) = V'(s_{t-1}) where it matters
    return compute_gae(rewards, values, next_values, terminations, dones, gamma, lam) + values


# ------------------------------------------------------------------------------------------------------- PPO
def ppo_policy_loss(new_logp: torch.Tensor, old_logp: torch.Tensor, adv: torch.Tensor, clip: float) -> torch.Tensor:
    """Clipped surrogate ``-mean(min(ratio * adv, clip(ratio, 1 - clip, 1 + clip) * adv))``, ratio = exp(new - old)."""
    ratio = torch.exp(new_logp - old_logp)
    return -torch.min(ratio * adv, torch.clamp(ratio, 1.0 - clip, 1.0 + clip) * adv).mean()


def ppo_value_loss(new_v: torch.Tensor, old_v: torch.Tensor, returns: torch.Tensor, clip: float | None) -> torch.Tensor:
    """``0.5 * mean((new_v - returns)^2)``; with ``clip``, the elementwise max of that error and the error of
    ``old_v + clamp(new_v - old_v, -clip, clip)`` (PPO2 value clipping)."""
    err = (new_v - returns).square()
    if clip is not None:
        clipped = old_v + torch.clamp(new_v - old_v, -clip, clip)
        err = torch.max(err, (clipped - returns).square())
    return 0.5 * err.mean()


def approx_kl(log_ratio: torch.Tensor) -> torch.Tensor:
    """Approximate KL divergence ``mean((ratio - 1) - log ratio)`` of the new policy from the old, from the log
    ratios ``new_logp - old_logp`` of actions sampled by the old policy (low-variance, non-negative estimator)."""
    return (log_ratio.exp() - 1 - log_ratio).mean()


# ------------------------------------------------------------------------------------------------------ SHAC
def shac_actor_loss(rewards: Sequence[torch.Tensor], next_values: Sequence[torch.Tensor],
                    dones: Sequence[torch.Tensor], gamma: float, terminal_value: bool = True) -> torch.Tensor:
    """SHAC's actor loss of one window from its H steps of (N,) ``rewards`` and ``next_values`` (with graph) and
    ``dones``: ``-(sum over segments of sum_k gamma^k r_k + gamma^K V(s_K)) / (H * N)``.

    Episode ends inside the window split it into segments, each discounted from its own start; a segment ends at
    an episode's end or at the window's last step. ``next_values`` are 0 after terminations (no bootstrap) and
    V(final_obs) after time-outs; ``terminal_value=False`` leaves them out (the window's reward alone).
    """
    horizon, n = len(rewards), rewards[0].shape[0]
    discount = torch.ones(n)        # gamma^k since the start of the current segment
    segment_return = torch.zeros(n)  # discounted reward since the start of the current segment (with graph)
    loss = torch.zeros(())
    for t, (reward, next_value, done) in enumerate(zip(rewards, next_values, dones)):
        segment_return = segment_return + discount * reward
        ends = done if t < horizon - 1 else torch.ones_like(done)
        tail = gamma * discount * next_value if terminal_value else torch.zeros(())
        loss = loss - torch.where(ends, segment_return + tail, torch.zeros(())).sum()
        discount = torch.where(done, torch.ones(()), discount * gamma)
        segment_return = torch.where(done, torch.zeros(()), segment_return)
    return loss / (horizon * n)


def shac_critic_loss(values: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean squared error of the critic's ``values`` against the TD(lambda) ``targets`` (``lambda_returns``)."""
    return (values - targets).square().mean()
