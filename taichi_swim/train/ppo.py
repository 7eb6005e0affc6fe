"""Proximal Policy Optimisation for a gymnasium ``VectorEnv`` with Box observation and action spaces.

One readable file in the spirit of CleanRL's ``ppo_continuous_action.py``: clipped surrogate, GAE(lambda),
optional value clipping, running observation and return normalisation, linear learning-rate decay, minibatched
epochs, a Gaussian policy with state-independent log-std (no tanh; actions are clipped to the action space
only when sent to the env) and global gradient-norm clipping.

Autoreset: both gymnasium modes are supported, read from ``env.metadata["autoreset_mode"]`` (default NEXT_STEP).
SAME_STEP: the observation returned with ``terminated | truncated`` is already the reset one and the true last
observation is in ``info["final_obs"]``. NEXT_STEP: the returned observation is the last one and the following
``step`` only resets that env (its action is ignored, reward 0); those dummy transitions are masked out.
Time-outs (truncated and not terminated) are bootstrapped with gamma * V(final_obs); terminations are not.

On an env split over worker processes (``ProcessVectorEnv``) the workers collect whole rollouts with a copy of
the policy (``rollout.WorkerRollouts``), by default while the parent updates on the previous rollout.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from .episodes import EpisodeStats, episode_metrics, sum_means, to_numpy
from .losses import approx_kl, compute_gae, ppo_policy_loss, ppo_value_loss
from .networks import Critic, GaussianActor
from .normalization import ObsNormalizer, RewardNormalizer
from .rollout import WorkerRollouts, count_blown_up, count_nonfinite, get_autoreset_mode, successor_obs
from .trainer import Trainer

log = logging.getLogger(__name__)


@dataclass
class PPOConfig:
    """PPO hyperparameters (names follow the course assignment's flags where they exist)."""

    num_steps: int = 64
    """rollout length per environment: env steps collected by each env between updates"""
    num_envs: int = 64
    """number of parallel environments"""
    num_env_steps: int = 2_500_000
    """total environment steps (all envs together) to train for, rounded up to whole rollouts"""
    lr: float = 3e-4
    """Adam learning rate of actor and critic"""
    use_linear_lr_decay: bool = True
    """decay the learning rate linearly to 0 over num_env_steps"""
    entropy_coef: float = 0.0
    """weight of the entropy bonus"""
    value_loss_coef: float = 0.5
    """weight of the value loss"""
    ppo_epoch: int = 10
    """optimisation epochs over each rollout"""
    num_mini_batch: int = 32
    """minibatches per epoch (the rollout of num_steps * num_envs transitions is split into this many)"""
    clip_param: float = 0.2
    """PPO ratio clipping epsilon (also the value clipping range when clip_value_loss)"""
    clip_value_loss: bool = True
    """clip the value update around the old values (PPO2-style)"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    target_kl: float | None = None
    """end an update's epochs once the mean approximate KL from the update's start exceeds this (unset: never)"""
    max_grad_norm: float = 0.5
    """global gradient-norm clip of actor and critic together"""
    norm_adv: bool = True
    """normalise advantages per minibatch"""
    norm_obs: bool = True
    """normalise observations with running mean/var (statistics are saved in checkpoints)"""
    norm_reward: bool = True
    """divide rewards by the running std of the discounted return"""
    bootstrap_timeouts: bool = True
    """bootstrap truncated (time-out) steps with gamma * V(final_obs); False treats them like terminations"""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """hidden layer sizes of actor and critic MLPs"""
    activation: str = "tanh"
    """hidden activation: tanh, relu or elu"""
    log_std_init: float = -2.5
    """initial log standard deviation of the Gaussian policy (-2.5: std 0.08 of actions in [-1, 1])"""
    adam_eps: float = 1e-5
    """Adam epsilon"""
    stagger_episodes: bool = True
    """start the envs' first episodes at random elapsed steps (env reset option 'stagger')"""
    rollout_in_workers: bool = True
    """with env workers: each samples its envs' actions for a whole rollout (one message per rollout)"""
    overlap_rollout: bool = True
    """with rollout_in_workers: collect the next rollout (with the policy before the update) meanwhile"""
    seed: int = 1
    """seed of torch and of the env resets"""

    def __post_init__(self):
        require_finite(self)
        for name in ("num_steps", "num_envs", "num_env_steps", "ppo_epoch", "num_mini_batch"):
            require(name, getattr(self, name), getattr(self, name) > 0, "must be a positive integer")
        for name in ("lr", "clip_param", "max_grad_norm", "adam_eps"):
            require(name, getattr(self, name), getattr(self, name) > 0, "must be > 0")
        require("clip_param", self.clip_param, self.clip_param <= 1, "must be in (0, 1]")
        require("log_std_init", self.log_std_init, abs(self.log_std_init) <= 20, "must be in [-20, 20]")
        require("target_kl", self.target_kl, self.target_kl is None or self.target_kl > 0, "must be > 0 or unset")
        for name in ("entropy_coef", "value_loss_coef"):
            require(name, getattr(self, name), getattr(self, name) >= 0, "must be >= 0")
        for name in ("gamma", "gae_lambda"):
            require(name, getattr(self, name), 0 <= getattr(self, name) <= 1, "must be in [0, 1]")
        require("num_mini_batch", self.num_mini_batch, self.num_mini_batch <= self.num_steps * self.num_envs,
               f"must be <= num_steps * num_envs = {self.num_steps * self.num_envs}")
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)


def require(name: str, value, ok: bool, what: str) -> None:
    if not ok:
        raise ValueError(f"{name} {what}, got {value!r}")


def require_finite(cfg) -> None:
    """ValueError naming the first float setting of the dataclass ``cfg`` (or entry of a tuple of floats) that is
    NaN or infinite."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        values = value if isinstance(value, (tuple, list)) else (value,)
        for v in values:
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"{f.name} must be finite, got {value!r}")


# ------------------------------------------------------------------------------------------------------ agent
MINIBATCH_KEYS = ("obs", "actions", "logp", "start_logp", "advantages", "returns", "values")
UPDATE_STATS = ("policy_loss", "value_loss", "entropy", "approx_kl", "update_kl", "clipfrac", "grad_norm")
"""Per-minibatch statistics of ``PPO.update``, averaged over the update."""


class PPO(Trainer):
    """PPO trainer holding the actor, critic, normalisers, optimiser and the env's current observation.

    ``actor``/``critic``/``obs_normalizer`` may be passed in (hybrid hand-over); otherwise they are built from
    ``cfg``. Steps and iterations count on from ``start_step``/``start_iteration``. ``update_obs_normalizer=False``
    keeps the observation normaliser's statistics as they are.
    """

    algo = "ppo"
    STATE_MODULES = ("reward_normalizer", "optimizer")

    def __init__(self, env, cfg: PPOConfig, actor: GaussianActor | None = None, critic: Critic | None = None,
                 obs_normalizer: ObsNormalizer | None = None, start_step: int = 0, start_iteration: int = 0,
                 update_obs_normalizer: bool = True):
        self.env, self.cfg = env, cfg
        self.update_obs_normalizer = update_obs_normalizer
        torch.manual_seed(cfg.seed)
        obs_dim = int(np.prod(env.single_observation_space.shape))
        act_dim = int(np.prod(env.single_action_space.shape))
        self.num_envs = env.num_envs
        if actor is None:
            actor = GaussianActor(obs_dim, act_dim, cfg.hidden_sizes, cfg.activation, cfg.log_std_init)
        self.actor = actor
        self.critic = Critic(obs_dim, cfg.hidden_sizes, cfg.activation) if critic is None else critic
        self.obs_normalizer = ObsNormalizer(obs_dim, cfg.norm_obs) if obs_normalizer is None else obs_normalizer
        self.reward_normalizer = RewardNormalizer(self.num_envs, cfg.gamma, cfg.norm_reward)
        self.optimizer = torch.optim.Adam([*self.actor.parameters(), *self.critic.parameters()],
                                          lr=cfg.lr, eps=cfg.adam_eps, fused=True)
        self.act_low = torch.as_tensor(env.single_action_space.low, dtype=torch.float32)
        self.act_high = torch.as_tensor(env.single_action_space.high, dtype=torch.float32)
        self.mode = get_autoreset_mode(env)
        in_workers = cfg.rollout_in_workers and hasattr(env.unwrapped, "run_async")
        self.rollouts = WorkerRollouts(env.unwrapped, cfg.num_steps, cfg.seed) if in_workers else None
        self.start_step = self.global_step = int(start_step)
        self.iteration = int(start_iteration)
        self.skipped_batches = self.skipped_minibatches = 0     # refused for NaN/inf (metrics skipped_*)
        self.reset_env(cfg.seed)

    def reset_env(self, seed: int | None) -> None:
        """Reset all envs and the per-episode bookkeeping (a rollout in flight in the workers is dropped)."""
        if self.rollouts is not None:
            self.rollouts.discard()
        obs, _ = self.env.reset(seed=seed, options={"stagger": True} if self.cfg.stagger_episodes else None)
        self._obs = torch.as_tensor(to_numpy(obs), dtype=torch.float32).reshape(self.num_envs, -1)
        if self.rollouts is not None:
            self.rollouts.restart(self._obs.numpy())
        self._pending_reset = np.zeros(self.num_envs, dtype=bool)  # NEXT_STEP: next step of these envs only resets
        self._episodes = EpisodeStats(self.num_envs, prefix="reward_")
        self.reward_normalizer.returns.zero_()

    def collect_rollout(self) -> dict:
        """Run ``num_steps`` steps in every env; returns (T, N, ...) tensors plus episode statistics."""
        raw = self._collect_in_workers() if self.rollouts is not None else self._collect_here()
        T = self.cfg.num_steps
        rewards = torch.zeros(T, self.num_envs)
        for t in range(T):
            rewards[t] = self.reward_normalizer(raw["rewards"][t], raw["dones"][t], raw["valid"][t])
        buf = dict(raw, rewards=rewards)
        with torch.no_grad():
            buf["values"] = self.critic(buf["obs"])
            buf["next_values"] = self.critic(buf["next_obs"])
        terminal = buf["terminations"] if self.cfg.bootstrap_timeouts else buf["dones"]
        buf["advantages"] = compute_gae(buf["rewards"], buf["values"], buf["next_values"], terminal, buf["dones"],
                                        self.cfg.gamma, self.cfg.gae_lambda)
        buf["returns"] = buf["advantages"] + buf["values"]
        buf["reward_terms"] = sum_means(raw["reward_terms"])
        return buf

    def _collect_here(self) -> dict:
        """Step the env from this process: normalised ``obs``/``next_obs`` (T, N, obs_dim), ``actions``, ``logp``,
        raw ``rewards`` (T, N) float64, ``terminations``/``dones``/``valid`` (T, N) bool, episode statistics."""
        T, N = self.cfg.num_steps, self.num_envs
        obs_dim, act_dim = self._obs.shape[1], self.act_low.shape[0]
        buf = dict(obs=torch.zeros(T, N, obs_dim), next_obs=torch.zeros(T, N, obs_dim),
                   actions=torch.zeros(T, N, act_dim), logp=torch.zeros(T, N),
                   rewards=torch.zeros(T, N, dtype=torch.float64),
                   terminations=torch.zeros(T, N, dtype=torch.bool), dones=torch.zeros(T, N, dtype=torch.bool),
                   valid=torch.ones(T, N, dtype=torch.bool))
        nonfinite = blown_up = 0
        for t in range(T):
            if self.update_obs_normalizer:
                self.obs_normalizer.update(self._obs)
            obs_n = self.obs_normalizer(self._obs)
            with torch.no_grad():
                dist = self.actor.distribution(obs_n)
                action = dist.sample()
                logp = dist.log_prob(action).sum(-1)
            env_action = torch.clamp(action, self.act_low, self.act_high).numpy()
            next_obs, reward, term, trunc, info = self.env.step(env_action)
            next_obs = to_numpy(next_obs).astype(np.float32).reshape(N, -1)
            reward = to_numpy(reward).astype(np.float64).reshape(N)
            term, trunc = to_numpy(term).astype(bool).reshape(N), to_numpy(trunc).astype(bool).reshape(N)
            valid = ~self._pending_reset
            succ = successor_obs(next_obs, info, term | trunc, self.mode)
            nonfinite += count_nonfinite(next_obs, succ, reward)
            blown_up += count_blown_up(info)
            done = self._episodes.update(reward, term, trunc, info, valid)
            succ = torch.as_tensor(succ)
            buf["obs"][t], buf["next_obs"][t] = obs_n, self.obs_normalizer(succ)
            buf["actions"][t], buf["logp"][t], buf["rewards"][t] = action, logp, torch.as_tensor(reward)
            buf["terminations"][t], buf["dones"][t] = torch.as_tensor(term & valid), torch.as_tensor(done)
            buf["valid"][t] = torch.as_tensor(valid)
            if self.mode == AutoresetMode.NEXT_STEP:
                self._pending_reset = done
            self._obs = torch.as_tensor(next_obs)
        returns, lengths, terms = self._episodes.pop()
        return dict(buf, episode_returns=returns, episode_lengths=lengths, reward_terms=terms, nonfinite=nonfinite,
                    blown_up=blown_up)

    def _collect_in_workers(self) -> dict:
        """``_collect_here``'s output from a rollout the env workers collected (``WorkerRollouts``).

        Observations are normalised with the statistics the actions were sampled with, and then folded into the
        running statistics. With ``overlap_rollout`` the next rollout is started before this one is returned."""
        if not self.rollouts.pending:
            self.rollouts.start(self.actor, self.obs_normalizer)
        raw = self.rollouts.wait()
        behaviour = raw.pop("behaviour_normalizer")
        obs, next_obs = torch.as_tensor(raw["obs"]), torch.as_tensor(raw["next_obs"])
        if self.update_obs_normalizer and not raw["nonfinite"]:
            self.obs_normalizer.update(obs.reshape(-1, obs.shape[-1]))
        if self.cfg.overlap_rollout and self.global_step + obs.shape[0] * obs.shape[1] < self.end_step:
            self.rollouts.start(self.actor, self.obs_normalizer)
        out = {k: torch.as_tensor(v) for k, v in raw.items() if isinstance(v, np.ndarray)}
        out.update(obs=behaviour(obs), next_obs=behaviour(next_obs), valid=torch.ones_like(out["dones"]),
                   episode_returns=raw["episode_returns"], episode_lengths=raw["episode_lengths"],
                   reward_terms=raw["reward_terms"], nonfinite=raw["nonfinite"], blown_up=raw["blown_up"])
        return out

    def update(self, buf: dict) -> dict:
        """``ppo_epoch`` epochs of minibatch updates on the valid transitions of a rollout; returns mean losses."""
        cfg = self.cfg
        valid = buf["valid"].reshape(-1)
        b = {k: buf[k].reshape(-1, *buf[k].shape[2:])[valid] for k in MINIBATCH_KEYS if k != "start_logp"}
        with torch.no_grad():   # this update's starting policy, which may differ from the one that collected the data
            b["start_logp"] = self.actor.log_prob(b["obs"], b["actions"])[0]
        n = b["obs"].shape[0]
        params = [*self.actor.parameters(), *self.critic.parameters()]
        batches = min(cfg.num_mini_batch, n)
        stats = torch.zeros(cfg.ppo_epoch * batches, len(UPDATE_STATS))   # read at most once per epoch: no sync per step
        kl_column = UPDATE_STATS.index("update_kl")
        epochs = 0
        for epoch in range(cfg.ppo_epoch):
            epochs += 1
            perm = torch.randperm(n)       # shuffled once per epoch: minibatches are then contiguous views
            minibatches = zip(*(b[key][perm].tensor_split(batches) for key in MINIBATCH_KEYS))
            for k, (obs, actions, old_logp, start_logp, adv, returns, old_values) in enumerate(minibatches):
                new_logp, entropy = self.actor.log_prob(obs, actions)
                if cfg.norm_adv and adv.numel() > 1:
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                pg_loss = ppo_policy_loss(new_logp, old_logp, adv, cfg.clip_param)
                v_loss = ppo_value_loss(self.critic(obs), old_values, returns,
                                        cfg.clip_param if cfg.clip_value_loss else None)
                loss = pg_loss - cfg.entropy_coef * entropy + cfg.value_loss_coef * v_loss
                self.optimizer.zero_grad()
                loss.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
                if torch.isfinite(grad_norm) and torch.isfinite(loss):
                    self.optimizer.step()
                else:               # a NaN or inf never reaches the weights (nor Adam's moments)
                    self.skipped_minibatches += 1
                with torch.no_grad():
                    log_ratio = new_logp - old_logp
                    ratio = log_ratio.exp()
                    stats[epoch * batches + k] = torch.stack([
                        pg_loss, v_loss, entropy, approx_kl(log_ratio),
                        approx_kl(new_logp - start_logp), ((ratio - 1).abs() > cfg.clip_param).float().mean(),
                        grad_norm])
            if cfg.target_kl is not None and stats[epoch * batches:epochs * batches, kl_column].mean() > cfg.target_kl:
                break
        out = dict(zip(UPDATE_STATS, stats[:epochs * batches].mean(0).tolist()), epochs=epochs)
        var_ret = b["returns"].var().item()
        out["explained_variance"] = float("nan") if var_ret == 0 else 1 - (b["returns"] - b["values"]).var().item() / var_ret
        return out

    def train_iteration(self) -> dict:
        """Collect one rollout and update; returns the iteration's metrics (see ``learn``)."""
        t0 = time.perf_counter()
        lr = self.cfg.lr
        if self.cfg.use_linear_lr_decay:
            lr *= 1.0 - (self.global_step - self.start_step) / self.cfg.num_env_steps
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        buf = self.collect_rollout()
        skipped = self.skipped_minibatches
        if buf["nonfinite"] or not all(bool(torch.isfinite(buf[k]).all()) for k in ("obs", "next_obs", "rewards")):
            self.skipped_batches += 1           # refused: nothing of it reaches the weights
            stats = {}
        else:
            stats = self.update(buf)
        steps = self.cfg.num_steps * self.num_envs
        self.global_step += steps
        self.iteration += 1
        metrics = dict(algo=self.algo, iteration=self.iteration, env_steps=self.global_step,
                       fps=steps / (time.perf_counter() - t0), lr=lr,
                       **episode_metrics(buf["episode_returns"], buf["episode_lengths"]),
                       action_std=self.actor.log_std.exp().mean().item(), **stats,
                       blown_up_resets=buf["blown_up"], nonfinite_transitions=buf["nonfinite"],
                       skipped_batches=self.skipped_batches,
                       skipped_minibatches=self.skipped_minibatches - skipped,
                       episode_returns=buf["episode_returns"], episode_lengths=buf["episode_lengths"])
        if buf["nonfinite"]:
            log.warning("ppo iteration %d: refused the rollout: %d transitions with NaN or inf (skipped batches: %d)",
                        self.iteration, buf["nonfinite"], self.skipped_batches)
        metrics.update(buf["reward_terms"])
        return metrics

    def learn(self, callback=None) -> None:
        """Train until ``end_step`` (see ``Trainer.learn``); no rollout is left in flight in the env workers."""
        super().learn(callback)
        if self.rollouts is not None:
            self.rollouts.discard()
