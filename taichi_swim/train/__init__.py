"""Training: PPO (``ppo``), SHAC through the differentiable simulator (``shac``), SHAC-then-PPO (``hybrid``).

``python -m taichi_swim.train --help`` lists the command-line settings.
"""
from .checkpoint import CheckpointError, CheckpointManager, load_checkpoint, make_payload, save_checkpoint
from .hybrid import Hybrid, HybridConfig
from .networks import Critic, GaussianActor
from .normalization import ObsNormalizer, RewardNormalizer, RunningMeanStd
from .ppo import PPO, PPOConfig, compute_gae, ppo_policy_loss, ppo_value_loss
from .shac import SHAC, DifferentiableVectorEnv, SHACConfig, lambda_returns, shac_rollout

__all__ = ["CheckpointError", "CheckpointManager", "Critic", "DifferentiableVectorEnv", "GaussianActor", "Hybrid",
           "HybridConfig", "ObsNormalizer", "PPO", "PPOConfig", "RewardNormalizer", "RunningMeanStd", "SHAC",
           "SHACConfig", "compute_gae", "lambda_returns", "load_checkpoint", "make_payload", "ppo_policy_loss",
           "ppo_value_loss", "save_checkpoint", "shac_rollout"]
