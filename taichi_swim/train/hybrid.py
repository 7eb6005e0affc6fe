"""Hybrid training: SHAC pretraining through the differentiable env, then PPO fine-tuning.

SHAC runs for ``pretrain_steps`` env steps (rounded up to whole windows); PPO then trains for the rest of
``ppo_cfg.num_env_steps`` (the total budget) starting from SHAC's actor (its mean network; the log-std is set to
``handover_log_std``) and its observation normaliser, with a fresh critic (or SHAC's: ``handover_critic``). Steps
and iterations count on across the phases. Both phases run on ``env`` (in-process and differentiable, or a
``ProcessVectorEnv`` whose workers are) unless ``ppo_env_factory`` builds another env for PPO (at the hand-over;
closed by ``close``), e.g. one with another number of envs.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from .ppo import PPO, PPOConfig, require, require_finite
from .shac import SHAC, SHACConfig


@dataclass
class HybridConfig:
    """Hand-over settings of hybrid SHAC -> PPO training."""

    pretrain_steps: int = 358_400
    """env steps of SHAC before PPO takes over (part of num_env_steps), rounded up to whole windows"""
    pretrain_lr_decay_fraction: float = 0.7
    """share of SHAC's linear lr decay done at the hand-over if --shac.lr-decay-steps is unset (1: all)"""
    pretrain_num_envs: int | None = None
    """environments of the SHAC phase (unset: num_envs); the PPO phase then steps num_envs envs"""
    handover_log_std: float = -2.5
    """log-std of PPO's Gaussian policy at the hand-over (SHAC's mean network is kept)"""
    handover_freeze_normalizer: bool = False
    """keep the observation normaliser SHAC hands over fixed during PPO (else PPO updates it)"""
    handover_critic: bool = False
    """start PPO from SHAC's critic (PPO's reward normalisation is then off)"""

    def __post_init__(self):
        require_finite(self)
        require("handover_log_std", self.handover_log_std, abs(self.handover_log_std) <= 20, "must be in [-20, 20]")
        require("pretrain_steps", self.pretrain_steps, self.pretrain_steps >= 0, "must be >= 0")
        require("pretrain_lr_decay_fraction", self.pretrain_lr_decay_fraction,
                0 < self.pretrain_lr_decay_fraction <= 1, "must be in (0, 1]")
        require("pretrain_num_envs", self.pretrain_num_envs,
                self.pretrain_num_envs is None or self.pretrain_num_envs >= 1, "must be a positive integer")


class Hybrid:
    """Two-phase trainer with the same interface as ``PPO``/``SHAC`` (``learn``, ``state_dict``, ``actor`` ...)."""

    algo = "hybrid"

    def __init__(self, env, shac_cfg: SHACConfig, ppo_cfg: PPOConfig, cfg: HybridConfig,
                 ppo_env_factory: Callable[[], object] | None = None):
        self.env, self.ppo_cfg, self.cfg = env, ppo_cfg, cfg
        self._ppo_env_factory = ppo_env_factory
        self._ppo_phase_env = None   # built by the factory at the hand-over
        self.total_steps = ppo_cfg.num_env_steps
        pretrain_steps = max(cfg.pretrain_steps, 1)
        decay_steps = shac_cfg.lr_decay_steps or math.ceil(pretrain_steps / cfg.pretrain_lr_decay_fraction)
        self.shac = SHAC(env, dataclasses.replace(shac_cfg, num_env_steps=pretrain_steps, lr_decay_steps=decay_steps))
        self.ppo: PPO | None = None
        self.phase = "shac" if cfg.pretrain_steps > 0 else "ppo"
        if self.phase == "ppo":
            self.handover()

    @property
    def current(self):
        return self.ppo if self.phase == "ppo" else self.shac

    @property
    def actor(self):
        return self.current.actor

    @property
    def critic(self):
        return self.current.critic

    @property
    def obs_normalizer(self):
        return self.current.obs_normalizer

    @property
    def global_step(self) -> int:
        return self.current.global_step

    @property
    def iteration(self) -> int:
        return self.current.iteration

    def _ppo_env(self):
        """The env of the PPO phase: ``env`` itself, or the factory's env (built once)."""
        if self._ppo_env_factory is None:
            return self.env
        if self._ppo_phase_env is None:
            self._ppo_phase_env = self._ppo_env_factory()
        return self._ppo_phase_env

    def close(self) -> None:
        """Close the PPO phase's own env (``env`` belongs to the caller)."""
        if self._ppo_phase_env is not None:
            self._ppo_phase_env.close()
            self._ppo_phase_env = None

    def _build_ppo(self, start_step: int, start_iteration: int = 0) -> PPO:
        """PPO for the rest of the budget from ``start_step``, on SHAC's actor and normaliser (and critic)."""
        shac, cfg = self.shac, self.cfg
        ppo_cfg = dataclasses.replace(self.ppo_cfg, num_env_steps=max(self.total_steps - start_step, 1),
                                      norm_reward=self.ppo_cfg.norm_reward and not cfg.handover_critic)
        return PPO(self._ppo_env(), ppo_cfg, actor=shac.actor, critic=shac.critic if cfg.handover_critic else None,
                   obs_normalizer=shac.obs_normalizer, start_step=start_step, start_iteration=start_iteration,
                   update_obs_normalizer=not cfg.handover_freeze_normalizer)

    def handover(self) -> None:
        """Start the PPO phase from SHAC's actor (log-std reset) and normaliser (and critic if ``handover_critic``)."""
        with torch.no_grad():
            self.shac.actor.log_std.fill_(self.cfg.handover_log_std)
        self.ppo = self._build_ppo(self.shac.global_step, self.shac.iteration)
        self.phase = "ppo"

    def learn(self, callback=None) -> None:
        """SHAC until ``pretrain_steps``, hand-over, then PPO until the total budget."""
        if self.phase == "shac":
            self.shac.learn(callback)
            self.handover()
        if self.ppo.global_step < self.total_steps:
            self.ppo.learn(callback)

    def state_dict(self) -> dict:
        return dict(algo=self.algo, phase=self.phase, global_step=self.global_step, iteration=self.iteration,
                    trainer=self.current.state_dict())

    def load_state_dict(self, state: dict) -> None:
        """Restore either phase; a PPO-phase state rebuilds the PPO trainer with its saved start step."""
        if state["phase"] == "shac":
            self.phase, self.ppo = "shac", None
            self.shac.load_state_dict(state["trainer"])
            return
        self.ppo = self._build_ppo(int(state["trainer"]["start_step"]))
        self.ppo.load_state_dict(state["trainer"])
        self.phase = "ppo"
