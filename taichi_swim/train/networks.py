"""Actor and critic MLPs shared by PPO, SHAC and the hybrid hand-over (and the exported DDPG and A2C networks).

Inputs are normalised observations (B, obs_dim) float32. The actor is a Gaussian with a state-independent
log-std and no tanh squashing; callers clip actions to the action space when sending them to an env. With
``action_bounds`` (DDPG's deterministic actor) the mean is squashed: ``low + (tanh(x) + 1) / 2 * (high - low)``.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
from torch.distributions import Normal

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


def mlp(in_dim: int, out_dim: int, hidden_sizes: Sequence[int], activation: str, out_gain: float) -> nn.Sequential:
    """Orthogonally initialised MLP (gain sqrt(2) on hidden layers, ``out_gain`` on the last), zero biases."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    layers: list[nn.Module] = []
    sizes = [in_dim, *hidden_sizes]
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [_init(nn.Linear(a, b), math.sqrt(2.0)), ACTIVATIONS[activation]()]
    layers.append(_init(nn.Linear(sizes[-1], out_dim), out_gain))
    return nn.Sequential(*layers)


def _init(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class GaussianActor(nn.Module):
    """``a ~ N(mean(obs), exp(log_std))``; ``forward`` returns the mean (B, act_dim).

    ``action_bounds`` (low, high), each act_dim numbers: the mean is the MLP's output squashed by tanh and scaled to
    the bounds (unset: the MLP's output as it is)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (64, 64),
                 activation: str = "tanh", log_std_init: float = 0.0,
                 action_bounds: Sequence[Sequence[float]] | None = None):
        super().__init__()
        self.init_kwargs = dict(obs_dim=int(obs_dim), act_dim=int(act_dim), hidden_sizes=[int(h) for h in hidden_sizes],
                                activation=activation, log_std_init=float(log_std_init))
        self.mean_net = mlp(obs_dim, act_dim, hidden_sizes, activation, out_gain=0.01)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))
        self.bounds = None
        if action_bounds is not None:
            low, high = (torch.as_tensor([float(x) for x in b], dtype=torch.float32) for b in action_bounds)
            if low.shape != (act_dim,) or high.shape != (act_dim,) or not bool((low < high).all()):
                raise ValueError(f"action_bounds must be (low, high) of {act_dim} numbers each with low < high")
            self.init_kwargs["action_bounds"] = [low.tolist(), high.tolist()]
            self.bounds = (low, high)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self._mean(obs)

    def _mean(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.mean_net(obs)
        if self.bounds is None:
            return x
        low, high = self.bounds
        return low + (torch.tanh(x) + 1) * (0.5 * (high - low))

    def distribution(self, obs: torch.Tensor) -> Normal:
        """Diagonal Gaussian over actions; use ``.log_prob(a).sum(-1)`` for the joint log-density."""
        mean = self._mean(obs)
        return Normal(mean, self.log_std.exp().expand_as(mean))

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint log-density (B,) of ``actions`` (B, act_dim) at ``obs`` and the entropy () of the policy: the
        values of ``distribution(obs).log_prob(actions).sum(-1)`` and ``.entropy().sum(-1)``, with fewer ops."""
        mean = self._mean(obs)
        z = (actions - mean) * torch.exp(-self.log_std)
        log_norm = self.log_std.sum() + 0.5 * math.log(2 * math.pi) * mean.shape[-1]
        return -0.5 * z.square().sum(-1) - log_norm, log_norm + 0.5 * mean.shape[-1]


class Critic(nn.Module):
    """State value ``V(obs)``, shape (B,)."""

    def __init__(self, obs_dim: int, hidden_sizes: Sequence[int] = (64, 64), activation: str = "tanh"):
        super().__init__()
        self.init_kwargs = dict(obs_dim=int(obs_dim), hidden_sizes=[int(h) for h in hidden_sizes], activation=activation)
        self.net = mlp(obs_dim, 1, hidden_sizes, activation, out_gain=1.0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).squeeze(-1)
