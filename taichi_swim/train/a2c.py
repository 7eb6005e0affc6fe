"""Advantage Actor-Critic (synchronous A3C, Mnih et al. 2016), the thesis's second trainer: Stable-Baselines3's A2C.

Every iteration of SB3's loop collects ``n_steps`` steps in each env, then takes one gradient step of the policy
gradient with n-step (GAE with ``gae_lambda``) advantages, the value loss (``vf_coef``) and the entropy bonus
(``ent_coef``), with RMSprop as in OpenAI Baselines (the thesis ran Baselines' A2C) or Adam. The policy is a
Gaussian with a state-independent log-std; actions are clipped to the action space when sent to the env, and time
-outs are bootstrapped with the value of the final observation. Hidden sizes and activation are the run-wide
``--hidden-sizes`` and ``--activation`` (separate actor and critic MLPs). ``--preset thesis`` runs it on 8 envs.

SB3 is driven through ``sb3_trainer.SB3Trainer`` (iterations, checkpoints, resume); the policy and value networks
are exported into our ``GaussianActor`` and ``Critic`` (same layers), so ``python -m taichi_swim.evaluate`` runs
them like PPO's.
"""
from __future__ import annotations

from dataclasses import dataclass

from .networks import Critic, GaussianActor
from .ppo import require, require_finite
from .sb3_trainer import SB3Trainer, activation_class, copy_linears, linears, lr_schedule


@dataclass
class A2CConfig:
    """A2C hyperparameters (Stable-Baselines3's A2C; its defaults are OpenAI Baselines')."""

    n_steps: int = 5
    """rollout length per environment between updates"""
    lr: float = 7e-4
    """learning rate of the one optimiser of actor and critic"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 1.0
    """GAE lambda (1: plain n-step returns, as in Baselines' A2C)"""
    ent_coef: float = 0.0
    """weight of the entropy bonus"""
    vf_coef: float = 0.5
    """weight of the value loss"""
    max_grad_norm: float = 0.5
    """global gradient-norm clip"""
    use_rms_prop: bool = True
    """RMSprop (alpha 0.99, as Baselines) instead of Adam"""
    rms_prop_eps: float = 1e-5
    """RMSprop epsilon"""
    normalize_advantage: bool = False
    """normalise the advantages of each rollout"""
    log_std_init: float = 0.0
    """initial log standard deviation of the Gaussian policy (0: std 1, SB3's and Baselines' default)"""
    iteration_steps: int = 10_000
    """env steps per iteration of the logs, checkpoints and test-round checks (at the first SB3 step past each)"""
    stagger_episodes: bool = True
    """start the envs' first episodes at random elapsed steps (env reset option 'stagger')"""
    num_envs: int = 8
    """number of parallel environments"""
    num_env_steps: int = 2_500_000
    """total environment steps (all envs together) to train for, rounded up to whole rollouts"""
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
        for name in ("n_steps", "iteration_steps", "num_envs", "num_env_steps"):
            require(name, getattr(self, name), getattr(self, name) >= 1, "must be a positive integer")
        for name in ("lr", "max_grad_norm", "rms_prop_eps"):
            require(name, getattr(self, name), getattr(self, name) > 0, "must be > 0")
        for name in ("ent_coef", "vf_coef"):
            require(name, getattr(self, name), getattr(self, name) >= 0, "must be >= 0")
        for name in ("gamma", "gae_lambda"):
            require(name, getattr(self, name), 0 <= getattr(self, name) <= 1, "must be in [0, 1]")
        require("log_std_init", self.log_std_init, abs(self.log_std_init) <= 20, "must be in [-20, 20]")
        activation_class(self.activation)
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)


class A2C(SB3Trainer):
    """SB3's A2C on our vector env (``SB3Trainer``: iterations, state, exported networks)."""

    algo = "a2c"

    def build_model(self):
        from stable_baselines3 import A2C as SB3A2C

        cfg = self.cfg
        arch = list(cfg.hidden_sizes)
        policy_kwargs = dict(net_arch=dict(pi=arch, vf=arch), activation_fn=activation_class(cfg.activation),
                             log_std_init=cfg.log_std_init)
        return SB3A2C("MlpPolicy", self.vec, learning_rate=lr_schedule(cfg.lr, cfg.use_linear_lr_decay),
                      n_steps=cfg.n_steps, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, ent_coef=cfg.ent_coef,
                      vf_coef=cfg.vf_coef, max_grad_norm=cfg.max_grad_norm, rms_prop_eps=cfg.rms_prop_eps,
                      use_rms_prop=cfg.use_rms_prop, normalize_advantage=cfg.normalize_advantage,
                      policy_kwargs=policy_kwargs, seed=cfg.seed, device="cpu", verbose=0)

    def export_actor(self) -> GaussianActor:
        policy = self.model.policy
        actor = GaussianActor(self.obs_dim, self.act_dim, self.cfg.hidden_sizes, self.cfg.activation)
        copy_linears(linears(policy.mlp_extractor.policy_net) + [policy.action_net], actor.mean_net)
        actor.log_std.data.copy_(policy.log_std.detach())
        return actor

    def export_critic(self) -> Critic:
        policy = self.model.policy
        critic = Critic(self.obs_dim, self.cfg.hidden_sizes, self.cfg.activation)
        copy_linears(linears(policy.mlp_extractor.value_net) + [policy.value_net], critic.net)
        return critic
