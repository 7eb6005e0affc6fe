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

from .ppo import PPO, PPOConfig, require
from .shac import SHAC, SHACConfig


@dataclass
class HybridConfig:
    """Hand-over settings of hybrid SHAC -> PPO training."""

    pretrain_steps: int = 358_400
    """env steps of SHAC pretraining before PPO takes over (part of num_env_steps), rounded up to whole windows;
    on HumanoidFloat (64 envs, H = 32, staggered, noise 0.1, rates at 30 % at the hand-over) SHAC had the head up
    80.7-90.9 % of the time at 358k env steps in four runs, and the hybrid passed 90 % at 307k and 563k env steps
    (seeds 1 and 2; PPO alone at 1.84M and 1.95M; README)"""
    pretrain_lr_decay_fraction: float = 0.7
    """share of SHAC's linear learning-rate decay done at the hand-over when --lr-decay-steps is unset: the
    schedule spans pretrain_steps / fraction env steps, so the rates are at 30 % of their initial values when PPO
    takes over (1: they reach 0 at the hand-over). SHAC kept improving up to 358k env steps on a 512k schedule
    (0.7; README)"""
    pretrain_num_envs: int | None = None
    """environments of the SHAC phase (unset: num_envs); the PPO phase then steps its own num_envs envs. Fewer
    envs give more actor updates per env step: on HumanoidFloat 16 envs were ahead of 64 at 100k env steps and
    behind from 200k on (one run each; README)"""
    handover_log_std: float = -2.5
    """log-std of PPO's Gaussian policy at hand-over (the SHAC actor's mean is kept as is; PPO's own initial
    log-std is also -2.5: larger exploration noise makes the humanoid tumble and undoes the pretraining)"""
    handover_freeze_normalizer: bool = False
    """keep the observation normaliser SHAC hands over as it is during PPO (PPO otherwise goes on updating it, which
    changes the handed-over policy even before PPO's first update); on HumanoidFloat (seed 2) ahead early (81 %
    against 59 % head up at ~470k env steps), behind later (88.7 % best against 89.1 %): off by default (README)"""
    handover_critic: bool = False
    """start PPO from SHAC's critic (PPO's reward normalisation is then off so the critic's scale stays valid);
    off by default: on HumanoidFloat (seed 1) PPO's own fresh critic with reward normalisation reached 68.5 % head
    up at 1.08M env steps against 33.2 % with SHAC's critic (README)"""

    def __post_init__(self):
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

    def _ppo_config(self, start_step: int) -> PPOConfig:
        return dataclasses.replace(self.ppo_cfg, num_env_steps=max(self.total_steps - start_step, 1),
                                   norm_reward=self.ppo_cfg.norm_reward and not self.cfg.handover_critic)

    def handover(self) -> None:
        """Start the PPO phase from SHAC's actor (log-std reset) and normaliser (and critic if ``handover_critic``)."""
        shac = self.shac
        with torch.no_grad():
            shac.actor.log_std.fill_(self.cfg.handover_log_std)
        self.ppo = PPO(self._ppo_env(), self._ppo_config(shac.global_step), actor=shac.actor,
                       critic=shac.critic if self.cfg.handover_critic else None, obs_normalizer=shac.obs_normalizer,
                       start_step=shac.global_step, start_iteration=shac.iteration,
                       update_obs_normalizer=not self.cfg.handover_freeze_normalizer)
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
        inner = state["trainer"]
        start = int(inner["start_step"])
        self.ppo = PPO(self._ppo_env(), self._ppo_config(start), actor=self.shac.actor,
                       critic=self.shac.critic if self.cfg.handover_critic else None,
                       obs_normalizer=self.shac.obs_normalizer, start_step=start,
                       update_obs_normalizer=not self.cfg.handover_freeze_normalizer)
        self.ppo.load_state_dict(inner)
        self.phase = "ppo"
