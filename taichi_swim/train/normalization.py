"""Running observation and reward normalisers shared by PPO and SHAC (state lives in tensor buffers).

Both are ``nn.Module``s so their state travels in ``state_dict()`` (tensors only, safe for ``weights_only`` loading).
Statistics are float64; normalised outputs are float32.
"""
from __future__ import annotations

import torch
from torch import nn

PRIOR_COUNT = 1e-4   # weight of the initial statistics (mean 0, variance 1) of a RunningMeanStd, as in gymnasium's
CLIP = 10.0          # normalised observations and scaled rewards are clipped to [-CLIP, CLIP]
EPS = 1e-8           # added to the variance before dividing by its square root


class RunningMeanStd(nn.Module):
    """Mean and variance of a stream of batches (parallel Welford / Chan et al.)."""

    def __init__(self, shape: tuple[int, ...] = ()):
        super().__init__()
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(PRIOR_COUNT, dtype=torch.float64))

    def update(self, x: torch.Tensor) -> None:
        """Fold in a batch ``x`` of shape (B, *shape)."""
        x = x.detach().to(torch.float64).reshape(-1, *self.mean.shape)
        if x.shape[0] == 0:
            return
        batch_mean = x.mean(0)
        batch_var = x.var(0, unbiased=False)
        batch_count = x.shape[0]
        delta = batch_mean - self.mean
        total = self.count + batch_count
        new_mean = self.mean + delta * batch_count / total
        m2 = self.var * self.count + batch_var * batch_count + delta.square() * self.count * batch_count / total
        self.mean.copy_(new_mean)
        self.var.copy_(m2 / total)
        self.count.copy_(total)


class ObsNormalizer(nn.Module):
    """``clip((obs - mean) / sqrt(var + EPS), -CLIP, CLIP)``; differentiable in ``obs`` (statistics are constants).

    ``enabled=False`` makes it the identity (it still saves and loads). Statistics change only through ``update``.
    """

    def __init__(self, obs_dim: int, enabled: bool = True):
        super().__init__()
        self.rms = RunningMeanStd((obs_dim,))
        self.register_buffer("enabled", torch.tensor(bool(enabled)))

    def update(self, obs: torch.Tensor) -> None:
        """Fold raw observations (B, obs_dim) into the statistics."""
        if bool(self.enabled):
            self.rms.update(obs)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Normalised float32 observations, same shape as ``obs`` (..., obs_dim)."""
        obs = obs.to(torch.float32)
        if not bool(self.enabled):
            return obs
        mean = self.rms.mean.to(torch.float32)
        std = torch.sqrt(self.rms.var + EPS).to(torch.float32)
        return torch.clamp((obs - mean) / std, -CLIP, CLIP)


class RewardNormalizer(nn.Module):
    """Divides rewards by the running std of the discounted return (as in SB3's VecNormalize, clipped to
    [-CLIP, CLIP]); no mean shift."""

    def __init__(self, num_envs: int, gamma: float, enabled: bool = True):
        super().__init__()
        self.rms = RunningMeanStd(())
        self.register_buffer("returns", torch.zeros(num_envs, dtype=torch.float64))
        self.register_buffer("enabled", torch.tensor(bool(enabled)))
        self.gamma = gamma

    def forward(self, rewards: torch.Tensor, dones: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """Normalise one step of rewards (N,); ``dones`` (N,) bool end the running returns after this step.

        ``valid`` (N,) bool marks rows that are real transitions (False for the dummy reset steps of
        next-step autoreset); invalid rows neither update the statistics nor the running returns.
        """
        if not bool(self.enabled):
            return rewards.to(torch.float32)
        rewards = rewards.detach()
        valid = torch.ones_like(dones) if valid is None else valid
        self.returns[valid] = self.returns[valid] * self.gamma + rewards[valid].to(torch.float64)
        self.rms.update(self.returns[valid])
        self.returns[dones & valid] = 0.0
        scaled = rewards.to(torch.float64) / torch.sqrt(self.rms.var + EPS)
        return torch.clamp(scaled, -CLIP, CLIP).to(torch.float32)
