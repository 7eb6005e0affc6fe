"""Soft Actor-Critic (Haarnoja et al. 2018): Stable-Baselines3's SAC, beside the thesis's DDPG.

A squashed Gaussian actor (MLP to a mean and a state-dependent log-std, tanh, scaled to the action bounds) and two
Q critics of (observation, action) with target networks moved towards them by ``tau`` per update, trained from a
replay buffer on the reward plus an entropy bonus whose weight is tuned to keep the policy's entropy near
-act_dim (``ent_coef`` "auto") or fixed. The first ``learning_starts`` env steps take uniformly random actions.
``train_freq`` vector steps between updates of ``gradient_steps`` minibatches each (-1: one per transition
collected). Hidden sizes and activation are the run-wide ``--hidden-sizes`` and ``--activation``, for actor and
critics.

SB3 is driven through ``sb3_trainer.SB3Trainer`` (iterations, checkpoints, resume). Exported networks
(``python -m taichi_swim.evaluate``): the actor's mean as a ``GaussianActor`` with ``action_bounds`` (the
deterministic action; its state-dependent std is not exported: the exported ``log_std`` is 0), the first critic
as a ``Critic`` over the concatenated (observation, action scaled to [-1, 1]), i.e. Q(s, a).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .networks import Critic, GaussianActor
from .ppo import require, require_finite
from .sb3_trainer import SB3Trainer, activation_class, copy_linears, linears, lr_schedule


@dataclass
class SACConfig:
    """SAC hyperparameters (Stable-Baselines3's SAC)."""

    lr: float = 3e-4
    """Adam learning rate of actor, critics and the entropy weight"""
    buffer_size: int = 1_000_000
    """replay buffer capacity in transitions"""
    learning_starts: int = 10_000
    """env steps of uniformly random actions before the actor acts and updates start"""
    batch_size: int = 256
    """minibatch size of each gradient step"""
    tau: float = 0.005
    """soft target update: target <- (1 - tau) * target + tau * online after each update"""
    gamma: float = 0.99
    """discount factor"""
    train_freq: int = 1
    """vector env steps between updates"""
    gradient_steps: int = 8
    """gradient steps per update (-1: as many as transitions collected since the last update)"""
    ent_coef: float = -1.0
    """weight of the entropy bonus (-1: tuned towards the target entropy -act_dim, starting at 1)"""
    iteration_steps: int = 10_000
    """env steps per iteration of the logs, checkpoints and test-round checks (at the first SB3 step past each)"""
    stagger_episodes: bool = True
    """start the envs' first episodes at random elapsed steps (env reset option 'stagger')"""
    num_envs: int = 64
    """number of parallel environments"""
    num_env_steps: int = 1_000_000
    """total environment steps (all envs together) to train for"""
    use_linear_lr_decay: bool = True
    """decay the learning rate linearly to 0 over num_env_steps"""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """hidden layer sizes of actor and critic MLPs"""
    activation: str = "tanh"
    """hidden activation: tanh, relu or elu"""
    seed: int = 1
    """seed of torch, of SB3 and of the env resets"""

    def __post_init__(self):
        require_finite(self)
        for name in ("buffer_size", "batch_size", "train_freq", "iteration_steps", "num_envs", "num_env_steps"):
            require(name, getattr(self, name), getattr(self, name) >= 1, "must be a positive integer")
        require("learning_starts", self.learning_starts, self.learning_starts >= 0, "must be >= 0")
        require("gradient_steps", self.gradient_steps, self.gradient_steps >= 1 or self.gradient_steps == -1,
                "must be a positive integer or -1")
        require("lr", self.lr, self.lr > 0, "must be > 0")
        require("tau", self.tau, 0 < self.tau <= 1, "must be in (0, 1]")
        require("gamma", self.gamma, 0 <= self.gamma <= 1, "must be in [0, 1]")
        require("ent_coef", self.ent_coef, self.ent_coef > 0 or self.ent_coef == -1, "must be > 0 or -1 (tuned)")
        activation_class(self.activation)
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)


class SAC(SB3Trainer):
    """SB3's SAC on our vector env (``SB3Trainer``: iterations, state, exported networks)."""

    algo = "sac"

    def build_model(self):
        from stable_baselines3 import SAC as SB3SAC

        cfg = self.cfg
        policy_kwargs = dict(net_arch=list(cfg.hidden_sizes), activation_fn=activation_class(cfg.activation))
        return SB3SAC("MlpPolicy", self.vec, learning_rate=lr_schedule(cfg.lr, cfg.use_linear_lr_decay),
                      buffer_size=cfg.buffer_size, learning_starts=cfg.learning_starts, batch_size=cfg.batch_size,
                      tau=cfg.tau, gamma=cfg.gamma, train_freq=cfg.train_freq, gradient_steps=cfg.gradient_steps,
                      ent_coef="auto" if cfg.ent_coef == -1 else cfg.ent_coef, policy_kwargs=policy_kwargs,
                      seed=cfg.seed, device="cpu", verbose=0)

    def export_actor(self) -> GaussianActor:
        space = self.env.single_action_space
        bounds = [np.asarray(space.low, np.float64).reshape(-1).tolist(),
                  np.asarray(space.high, np.float64).reshape(-1).tolist()]
        actor = GaussianActor(self.obs_dim, self.act_dim, self.cfg.hidden_sizes, self.cfg.activation,
                              action_bounds=bounds)
        copy_linears(linears(self.model.actor.latent_pi) + [self.model.actor.mu], actor.mean_net)
        return actor

    def export_critic(self) -> Critic:
        critic = Critic(self.obs_dim + self.act_dim, self.cfg.hidden_sizes, self.cfg.activation)
        copy_linears(linears(self.model.critic.q_networks[0]), critic.net)
        return critic
