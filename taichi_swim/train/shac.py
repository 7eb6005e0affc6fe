"""Short-Horizon Actor-Critic (SHAC, Xu et al. 2022): analytic policy gradients through a differentiable env.

Each iteration rolls the policy for ``horizon`` steps in every env, keeping the autograd tape from the window's
first state. The actor loss is the negative discounted window return, optionally (``terminal_value``) plus a
discounted terminal value from a target critic, ``-(sum_t gamma^t r_t + gamma^H V(s_H)) / (H * N)`` with episode
ends inside the window splitting it into segments (terminations bootstrap 0, time-outs V(final_obs)). The critic
regresses TD(lambda) targets of the window (computed with the target critic), then the target critic is moved
towards it. ``env.detach()`` cuts the tape between windows. Actor, critic and observation normaliser are the
classes PPO uses, so hybrid training can hand them over; SHAC acts with the actor's mean (plus optional
reparameterised noise).

On a ``ProcessVectorEnv`` (an env with ``run_async``) each window runs in the env workers, one block of envs each
(``shac_window_in_worker``): every worker rolls its block through its own differentiable env with a copy of the
actor, normaliser and target critic and returns its share of the actor's gradient, and the parent sums the shares,
folds all observations into its normaliser and fits the critic. The gradient is that of the whole batch's loss;
only the normalisation inside a window differs from one process, each worker's copy being updated with its own
block's observations.
"""
from __future__ import annotations

import copy
import logging
import pickle
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
import torch

from .episodes import EpisodeStats, add_sums, episode_metrics, info_sums, merged_sums, sum_means
from .losses import lambda_returns, shac_actor_loss, shac_critic_loss
from .networks import Critic, GaussianActor
from .normalization import ObsNormalizer
from .ppo import require, require_finite
from .rollout import WORKER_SEED_STRIDE, count_blown_up
from .trainer import Trainer

log = logging.getLogger(__name__)


@runtime_checkable
class DifferentiableVectorEnv(Protocol):
    """Batched env whose steps are differentiable torch operations.

    ``diff_step`` returns ``(obs (N, obs_dim) float32, reward (N,), terminated (N,) bool, truncated (N,) bool,
    info)``; reward and obs carry autograd graphs back to the actions and, through the state, to earlier actions.
    Envs that finished are reset in the same call; ``info["final_obs"]`` (N, obs_dim) holds the pre-reset
    (differentiable) observation of those rows. ``detach()`` cuts the tape at the current state.
    ``diff_reset(options={"stagger": k})`` starts the envs' first episodes at random elapsed steps, multiples of k.
    """

    num_envs: int
    single_observation_space: gym.spaces.Box
    single_action_space: gym.spaces.Box

    def diff_reset(self, seed: int | None = None, options: dict | None = None) -> torch.Tensor: ...

    def diff_step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict]: ...

    def detach(self) -> None: ...


def as_differentiable(env) -> DifferentiableVectorEnv:
    """``env`` (or its ``unwrapped``) if it implements ``DifferentiableVectorEnv``, else a ``TypeError``."""
    for candidate in (env, getattr(env, "unwrapped", env)):
        if all(callable(getattr(candidate, name, None)) for name in ("diff_reset", "diff_step", "detach")):
            return candidate
    raise TypeError(f"env {type(env).__name__} is not differentiable: it has no diff_step/diff_reset/detach "
                    "(gradient-based training needs a DifferentiableVectorEnv)")


@dataclass
class SHACConfig:
    """SHAC hyperparameters (defaults follow the paper's locomotion settings, scaled to small networks)."""

    horizon: int = 32
    """short horizon H: differentiable env steps per window before the gradient tape is cut"""
    num_envs: int = 64
    """number of parallel environments"""
    num_env_steps: int = 1_000_000
    """total environment steps (all envs together), rounded up to whole windows"""
    actor_lr: float = 2e-3
    """Adam learning rate of the actor"""
    critic_lr: float = 2e-3
    """Adam learning rate of the critic"""
    use_linear_lr_decay: bool = True
    """decay both learning rates linearly to 0 over num_env_steps (or lr_decay_steps)"""
    lr_decay_steps: int | None = None
    """env steps over which the linear decay reaches 0 (unset: num_env_steps; hybrid: pretrain_steps / fraction)"""
    adam_betas: tuple[float, ...] = (0.7, 0.95)
    """Adam betas of actor and critic"""
    critic_iterations: int = 16
    """critic epochs over each window's data"""
    critic_num_mini_batch: int = 4
    """critic minibatches per epoch"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """lambda of the critic's TD(lambda) targets"""
    terminal_value: bool = False
    """add the target critic's discounted value of each window's last state to the actor loss"""
    critic_warmup_iterations: int = 15
    """with terminal_value: first windows whose actor loss leaves the terminal value out"""
    target_tau: float = 0.8
    """soft target update target <- (1 - tau) * target + tau * critic per iteration (SHAC's alpha = 1 - tau)"""
    actor_max_grad_norm: float = 1.0
    """gradient-norm clip of the actor"""
    critic_max_grad_norm: float = 1.0
    """gradient-norm clip of the critic"""
    stagger_episodes: bool = True
    """start the envs' first episodes at random elapsed steps, multiples of the horizon"""
    exploration_std: float = 0.1
    """std of reparameterised Gaussian noise added to the mean action in rollouts (0: none)"""
    norm_obs: bool = True
    """normalise observations with running mean/var (statistics are saved in checkpoints)"""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """hidden layer sizes of actor and critic MLPs"""
    activation: str = "tanh"
    """hidden activation: tanh, relu or elu"""
    seed: int = 1
    """seed of torch and of the env resets"""

    def __post_init__(self):
        require_finite(self)
        for name in ("horizon", "num_envs", "num_env_steps", "critic_iterations", "critic_num_mini_batch"):
            require(name, getattr(self, name), getattr(self, name) > 0, "must be a positive integer")
        require("critic_warmup_iterations", self.critic_warmup_iterations, self.critic_warmup_iterations >= 0,
                "must be >= 0")
        for name in ("actor_lr", "critic_lr", "actor_max_grad_norm", "critic_max_grad_norm"):
            require(name, getattr(self, name), getattr(self, name) > 0, "must be > 0")
        for name in ("gamma", "gae_lambda"):
            require(name, getattr(self, name), 0 <= getattr(self, name) <= 1, "must be in [0, 1]")
        require("target_tau", self.target_tau, 0 < self.target_tau <= 1, "must be in (0, 1]")
        require("exploration_std", self.exploration_std, self.exploration_std >= 0, "must be >= 0")
        require("lr_decay_steps", self.lr_decay_steps, self.lr_decay_steps is None or self.lr_decay_steps >= 1,
                "must be a positive integer or unset")
        require("adam_betas", self.adam_betas, len(self.adam_betas) == 2 and all(0 <= b < 1 for b in self.adam_betas),
               "must be two numbers in [0, 1)")
        self.adam_betas = tuple(float(b) for b in self.adam_betas)
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)


def shac_rollout(env: DifferentiableVectorEnv, actor: GaussianActor, obs_normalizer: ObsNormalizer,
                 target_critic: Critic, obs: torch.Tensor, horizon: int, gamma: float,
                 exploration_std: float = 0.0, terminal_value: bool = True) -> dict:
    """Roll ``horizon`` differentiable steps from ``obs`` (N, obs_dim), folding every step's observations into
    ``obs_normalizer``, and build the SHAC actor loss (``losses.shac_actor_loss``).

    Returns ``actor_loss`` (scalar, with graph into the actor), detached (H, N) ``rewards``, ``next_values``
    (target-critic value of each successor, 0 after terminations), ``terminations``, ``dones``, the normalised
    and raw observations ``obs`` and ``raw_obs`` (H, N, obs_dim), the last observation ``last_obs`` (with graph)
    and the per-step infos.
    ``terminal_value=False`` leaves the critic's values out of the actor loss (``next_values`` are still returned).
    """
    space = env.single_action_space
    low = torch.as_tensor(space.low, dtype=torch.float32)
    high = torch.as_tensor(space.high, dtype=torch.float32)
    rewards, next_values, dones = [], [], []     # with graph, for the loss
    out = {k: [] for k in ("obs", "raw_obs", "rewards", "next_values", "terminations", "dones", "infos")}
    for _ in range(horizon):
        obs_normalizer.update(obs)
        obs_n = obs_normalizer(obs)
        action = actor(obs_n)
        if exploration_std > 0:
            action = action + exploration_std * torch.randn_like(action)
        next_obs, reward, term, trunc, info = env.diff_step(torch.clamp(action, low, high))
        term, trunc = torch.as_tensor(term, dtype=torch.bool), torch.as_tensor(trunc, dtype=torch.bool)
        done = term | trunc
        successor = torch.where(done[:, None], info["final_obs"], next_obs) if bool(done.any()) else next_obs
        next_value = torch.where(term, torch.zeros(()), target_critic(obs_normalizer(successor)))
        rewards.append(reward)
        next_values.append(next_value)
        dones.append(done)
        for key, value in (("obs", obs_n), ("raw_obs", obs), ("rewards", reward), ("next_values", next_value),
                           ("terminations", term), ("dones", done)):
            out[key].append(value.detach())
        out["infos"].append(info)
        obs = next_obs
    result = {k: torch.stack(v) for k, v in out.items() if k != "infos"}
    loss = shac_actor_loss(rewards, next_values, dones, gamma, terminal_value)
    result.update(actor_loss=loss, last_obs=obs, infos=out["infos"])
    return result


WINDOW_KEYS = ("obs", "raw_obs", "rewards", "next_values", "terminations", "dones")


def window_reward_terms(infos: list[dict], num_envs: int) -> dict[str, list]:
    """``{key: [sum, count]}`` of the ``reward_*`` info entries over a window's per-step infos."""
    terms: dict[str, list] = {}
    valid = np.ones(num_envs, dtype=bool)
    for info in infos:
        add_sums(terms, info_sums(info, valid, prefix="reward_"))
    return terms


def shac_window_in_worker(env, store: dict, job: dict) -> dict:
    """Worker side of SHAC on a ``ProcessVectorEnv``: one window of ``shac_rollout`` on this worker's envs.

    ``job``: ``models``, the pickled bytes of (actor, obs_normalizer, target_critic) (the normaliser copy is updated
    with this block's observations during the window); ``horizon``, ``gamma``, ``exploration_std``,
    ``terminal_value``; ``loss_scale`` n / N, this block's share of the batch-mean loss; ``reset``, None to go on
    from the last window or ``diff_reset``'s kwargs plus ``noise_seed`` (seeds the exploration noise). Returns
    ``grads``, the gradient of the scaled loss per actor parameter (float32 arrays, zeros where unused),
    ``actor_loss`` (the scaled loss), ``WINDOW_KEYS`` as numpy arrays (H, n, ...) and ``reward_terms``.
    """
    env = as_differentiable(env)
    if job["reset"] is not None:
        reset = dict(job["reset"])
        torch.manual_seed(reset.pop("noise_seed"))
        store["shac_obs"] = env.diff_reset(**reset).detach()
    if "shac_obs" not in store:
        raise RuntimeError("shac_window_in_worker: the first window after the env workers started must reset")
    actor, normalizer, target_critic = pickle.loads(job["models"])
    roll = shac_rollout(env, actor, normalizer, target_critic, store["shac_obs"], job["horizon"], job["gamma"],
                        job["exploration_std"], terminal_value=job["terminal_value"])
    loss = roll["actor_loss"] * job["loss_scale"]
    params = list(actor.parameters())
    grads = torch.autograd.grad(loss, params, allow_unused=True)
    env.detach()
    store["shac_obs"] = roll["last_obs"].detach()
    out = {k: roll[k].numpy() for k in WINDOW_KEYS}
    out.update(grads=[(torch.zeros_like(p) if g is None else g).numpy() for p, g in zip(params, grads)],
               actor_loss=loss.item(), reward_terms=window_reward_terms(roll["infos"], env.num_envs),
               blown_up=sum(count_blown_up(info) for info in roll["infos"]))
    return out


class SHAC(Trainer):
    """SHAC trainer holding actor, critic, target critic, normaliser, optimisers and the env's current obs."""

    algo = "shac"
    STATE_MODULES = ("target_critic", "actor_optimizer", "critic_optimizer")

    def __init__(self, env, cfg: SHACConfig):
        workers = getattr(env, "unwrapped", env)
        self.in_workers = callable(getattr(workers, "run_async", None))  # a ProcessVectorEnv: windows in its workers
        self.env, self.cfg = (workers if self.in_workers else as_differentiable(env)), cfg
        torch.manual_seed(cfg.seed)
        obs_dim = int(np.prod(self.env.single_observation_space.shape))
        act_dim = int(np.prod(self.env.single_action_space.shape))
        self.num_envs = self.env.num_envs
        self.actor = GaussianActor(obs_dim, act_dim, cfg.hidden_sizes, cfg.activation)
        self.critic = Critic(obs_dim, cfg.hidden_sizes, cfg.activation)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.obs_normalizer = ObsNormalizer(obs_dim, cfg.norm_obs)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, betas=cfg.adam_betas,
                                                fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, betas=cfg.adam_betas,
                                                 fused=True)
        self.start_step = self.global_step = 0
        self.iteration = 0
        self.skipped_batches = 0        # windows refused for NaN/inf (metric skipped_batches)
        self.reset_env(cfg.seed)

    def reset_env(self, seed: int | None) -> None:
        """Reset all envs and the per-episode bookkeeping (in the workers: with their next window, worker i with
        ``seed + i``)."""
        options = {"stagger": self.cfg.horizon} if self.cfg.stagger_episodes else None
        if self.in_workers:
            self._obs = None
            self._worker_resets = [dict(seed=None if seed is None else seed + i, options=options,
                                        noise_seed=(seed or 0) * WORKER_SEED_STRIDE + i)
                                   for i in range(len(self.env.sizes))]
        else:
            self._obs = self.env.diff_reset(seed=seed, options=options).detach()
        self._episodes = EpisodeStats(self.num_envs)

    def _train_critic(self, obs: torch.Tensor, targets: torch.Tensor) -> float:
        cfg = self.cfg
        obs, targets = obs.reshape(-1, obs.shape[-1]), targets.reshape(-1)
        losses = []
        for _ in range(cfg.critic_iterations):
            for idx in torch.randperm(obs.shape[0]).tensor_split(min(cfg.critic_num_mini_batch, obs.shape[0])):
                loss = shac_critic_loss(self.critic(obs[idx]), targets[idx])
                self.critic_optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.critic_max_grad_norm)
                self.critic_optimizer.step()
                losses.append(loss.item())
        with torch.no_grad():
            for p_target, p in zip(self.target_critic.parameters(), self.critic.parameters()):
                p_target.lerp_(p, cfg.target_tau)
        return float(np.mean(losses[-cfg.critic_num_mini_batch:]))

    def train_iteration(self) -> dict:
        """One window: actor step on the analytic gradient, critic fit, target update, ``env.detach()``."""
        cfg = self.cfg
        t0 = time.perf_counter()
        decay_steps = cfg.lr_decay_steps or cfg.num_env_steps
        frac = max(1.0 - (self.global_step - self.start_step) / decay_steps, 0.0) if cfg.use_linear_lr_decay else 1.0
        for opt, lr in ((self.actor_optimizer, cfg.actor_lr), (self.critic_optimizer, cfg.critic_lr)):
            for group in opt.param_groups:
                group["lr"] = lr * frac
        terminal_value = cfg.terminal_value and self.iteration >= cfg.critic_warmup_iterations
        self.actor_optimizer.zero_grad()
        normalizer_before = copy.deepcopy(self.obs_normalizer.state_dict())
        roll = self._window_in_workers(terminal_value) if self.in_workers else self._window(terminal_value)
        grad_norm = float(torch.nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.actor_max_grad_norm))
        targets = lambda_returns(roll["rewards"], roll["next_values"], roll["terminations"], roll["dones"],
                                 cfg.gamma, cfg.gae_lambda)
        finite = np.isfinite(grad_norm) and np.isfinite(roll["actor_loss"]) and all(
            bool(torch.isfinite(x).all()) for x in (roll["raw_obs"], roll["rewards"], targets))
        if finite:
            self.actor_optimizer.step()
            critic_loss = self._train_critic(roll["obs"], targets)
        else:   # refused: the window's NaN/inf reaches neither the networks nor the normaliser; envs start afresh
            self.skipped_batches += 1
            self.actor_optimizer.zero_grad()
            self.obs_normalizer.load_state_dict(normalizer_before)
            critic_loss = float("nan")
            log.warning("shac iteration %d: refused the window: NaN or inf in its observations, rewards or "
                        "gradient (skipped batches: %d)", self.iteration + 1, self.skipped_batches)
            roll = dict(roll, rewards=torch.nan_to_num(roll["rewards"], nan=0.0, posinf=0.0, neginf=0.0))
            self.reset_env(cfg.seed + self.global_step)

        for reward, done in zip(roll["rewards"], roll["dones"]):
            self._episodes.update(reward, done)
        returns, lengths, _ = self._episodes.pop()
        steps = cfg.horizon * self.num_envs
        self.global_step += steps
        self.iteration += 1
        metrics = dict(algo=self.algo, iteration=self.iteration, env_steps=self.global_step,
                       fps=steps / (time.perf_counter() - t0), lr=cfg.actor_lr * frac,
                       **episode_metrics(returns, lengths), actor_loss=roll["actor_loss"], critic_loss=critic_loss,
                       actor_grad_norm=grad_norm, target_value_mean=targets.mean().item(),
                       blown_up_resets=roll["blown_up"], skipped_batches=self.skipped_batches,
                       episode_returns=returns, episode_lengths=lengths)
        metrics.update(sum_means(roll["reward_terms"]))
        return metrics

    def _window(self, terminal_value: bool) -> dict:
        """One window in this process: ``shac_rollout``, the actor's gradient into ``.grad``, the tape cut."""
        cfg = self.cfg
        roll = shac_rollout(self.env, self.actor, self.obs_normalizer, self.target_critic, self._obs, cfg.horizon,
                            cfg.gamma, cfg.exploration_std, terminal_value=terminal_value)
        roll["actor_loss"].backward()
        self.env.detach()
        self._obs = roll["last_obs"].detach()
        return dict({k: roll[k] for k in WINDOW_KEYS}, actor_loss=roll["actor_loss"].item(),
                    reward_terms=window_reward_terms(roll["infos"], self.num_envs),
                    blown_up=sum(count_blown_up(info) for info in roll["infos"]))

    def _window_in_workers(self, terminal_value: bool) -> dict:
        """One window in the env workers (``shac_window_in_worker``): their gradient shares summed into ``.grad``,
        every step's observations of all envs folded into the normaliser."""
        cfg = self.cfg
        models = pickle.dumps((self.actor, self.obs_normalizer, self.target_critic))
        resets = self._worker_resets or [None] * len(self.env.sizes)
        self._worker_resets = None
        self.env.run_async(shac_window_in_worker, [
            dict(models=models, horizon=cfg.horizon, gamma=cfg.gamma, exploration_std=cfg.exploration_std,
                 terminal_value=terminal_value, loss_scale=n / self.num_envs, reset=reset)
            for n, reset in zip(self.env.sizes, resets)])
        parts = self.env.run_wait()
        roll = {k: torch.from_numpy(np.concatenate([p[k] for p in parts], axis=1)) for k in WINDOW_KEYS}
        for raw_obs in roll["raw_obs"]:
            self.obs_normalizer.update(raw_obs)
        for i, param in enumerate(self.actor.parameters()):
            param.grad = torch.from_numpy(np.sum([p["grads"][i] for p in parts], axis=0))
        return dict(roll, actor_loss=sum(p["actor_loss"] for p in parts),
                    reward_terms=merged_sums(p["reward_terms"] for p in parts),
                    blown_up=sum(p["blown_up"] for p in parts))
