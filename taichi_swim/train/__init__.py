"""Training: PPO (``ppo``), SHAC through the differentiable simulator (``shac``), SHAC-then-PPO (``hybrid``).

Advantages, returns and losses of both are in ``losses``, the episode bookkeeping in ``episodes``.
``python -m taichi_swim.train --help`` lists the command-line settings.
"""
from .checkpoint import CheckpointError, CheckpointManager, load_checkpoint, make_payload, save_checkpoint
from .episodes import EpisodeStats
from .hybrid import Hybrid, HybridConfig
from .losses import (approx_kl, compute_gae, lambda_returns, ppo_policy_loss, ppo_value_loss, shac_actor_loss,
                     shac_critic_loss)
from .networks import Critic, GaussianActor
from .normalization import ObsNormalizer, RewardNormalizer, RunningMeanStd
from .ppo import PPO, PPOConfig
from .shac import SHAC, DifferentiableVectorEnv, SHACConfig, shac_rollout

__all__ = ["CheckpointError", "CheckpointManager", "Critic", "DifferentiableVectorEnv", "EpisodeStats",
           "GaussianActor", "Hybrid", "HybridConfig", "ObsNormalizer", "PPO", "PPOConfig", "RewardNormalizer",
           "RunningMeanStd", "SHAC", "SHACConfig", "approx_kl", "compute_gae", "lambda_returns", "load_checkpoint",
           "make_payload", "ppo_policy_loss", "ppo_value_loss", "save_checkpoint", "shac_actor_loss",
           "shac_critic_loss", "shac_rollout"]
