"""Collecting transitions from vector envs: helpers shared by PPO, SHAC and evaluation, and PPO rollouts
collected inside the env worker processes of a ``ProcessVectorEnv``.

``WorkerRollouts`` sends each worker a copy of the policy and its observation normaliser; the worker then steps
its own block of envs ``num_steps`` times, sampling actions itself, and returns the whole block's rollout in one
message. The parent thus pays one round trip per rollout instead of one per step, and is free to update the
policy while the workers collect (``PPOConfig.overlap_rollout``).
"""
from __future__ import annotations

import copy
import pickle

import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from .episodes import EpisodeStats, merged_sums, to_numpy

WORKER_SEED_STRIDE = 7919  # worker i of a run seeded s seeds torch with s * 7919 + i: no two (s, i) share a seed


def get_autoreset_mode(env) -> AutoresetMode:
    """The env's ``metadata["autoreset_mode"]`` (gymnasium's default NEXT_STEP when absent); DISABLED is rejected."""
    mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    mode = mode if isinstance(mode, AutoresetMode) else AutoresetMode(mode)
    if mode == AutoresetMode.DISABLED:
        raise ValueError("vector env has autoreset_mode DISABLED; training needs NEXT_STEP or SAME_STEP autoreset")
    return mode


def successor_obs(next_obs: np.ndarray, info: dict, dones: np.ndarray, mode: AutoresetMode) -> np.ndarray:
    """True next observations (N, obs_dim): ``info["final_obs"]`` rows replace reset ones in SAME_STEP mode."""
    if mode != AutoresetMode.SAME_STEP or not dones.any():
        return next_obs
    if "final_obs" not in info:
        raise KeyError("SAME_STEP autoreset env ended an episode without info['final_obs']")
    final = info["final_obs"]
    out = next_obs.copy()
    idx = np.flatnonzero(dones)
    if isinstance(final, np.ndarray) and final.dtype == object:  # SyncVectorEnv: one array per env, None elsewhere
        out[idx] = np.stack([np.asarray(final[i], dtype=out.dtype) for i in idx])
    else:
        out[idx] = to_numpy(final)[idx]
    return out


def count_nonfinite(obs: np.ndarray, next_obs: np.ndarray, reward: np.ndarray) -> int:
    """Transitions (envs) of one vector step with a NaN or inf in the observation, successor or reward; those
    entries are zeroed in place (a policy never sees them; the rollout holding them is refused by the update)."""
    bad = ~np.isfinite(obs).all(axis=1) | ~np.isfinite(next_obs).all(axis=1) | ~np.isfinite(reward)
    if bad.any():
        for x in (obs, next_obs, reward):
            x[bad] = 0.0
    return int(bad.sum())


def count_blown_up(info: dict) -> int:
    """Envs that the env reset for a blown-up simulation in this step (``info["blown_up"]``)."""
    flags = info.get("blown_up")
    return 0 if flags is None else int(np.asarray(to_numpy(flags), dtype=bool).sum())


# ------------------------------------------------------------------------------------ rollouts inside workers
ROLLOUT_KEYS = ("obs", "next_obs", "actions", "logp", "rewards", "terminations", "dones")


def collect_in_worker(env, store: dict, job: dict) -> dict:
    """Worker side of ``WorkerRollouts``: ``job["num_steps"]`` steps of ``job["actor"]`` on this worker's envs.

    ``job``: ``policy``, the pickled bytes of (actor, obs_normalizer) (a GaussianActor and an ObsNormalizer whose
    statistics are used, not updated; bytes, since torch sends tensors themselves through shared memory, where
    the parent's later updates would reach a rollout in flight), ``num_steps``
    T, ``seed`` (seeds torch's sampling on the first job), ``obs`` (n, obs_dim) raw observations to start from
    after a reset, or None to go on from where the last rollout stopped. Returns raw observations ``obs`` and
    true successors ``next_obs`` (T, n, obs_dim) float32, ``actions`` (T, n, act_dim) float32 (unclipped
    samples), ``logp`` (T, n) float32, ``rewards`` (T, n) float64, ``terminations`` and ``dones`` (T, n) bool,
    finished ``episode_returns`` / ``episode_lengths`` and ``reward_terms`` {key: [sum, count]}.
    """
    if "seeded" not in store:
        torch.manual_seed(job["seed"])
        store["seeded"] = True
    mode = get_autoreset_mode(env)
    if mode != AutoresetMode.SAME_STEP:
        raise ValueError(f"collect_in_worker needs a SAME_STEP autoreset env, got {mode}")
    n, T = env.num_envs, int(job["num_steps"])
    if job.get("obs") is not None:
        store["obs"] = torch.as_tensor(np.asarray(job["obs"], dtype=np.float32))
        store["episodes"] = EpisodeStats(n, prefix="reward_")
    if "obs" not in store:
        raise RuntimeError("collect_in_worker: the first job after a reset must carry the start observations")
    (actor, normalizer), obs = pickle.loads(job["policy"]), store["obs"]
    low = torch.as_tensor(env.single_action_space.low, dtype=torch.float32)
    high = torch.as_tensor(env.single_action_space.high, dtype=torch.float32)
    out = dict(obs=np.empty((T, *obs.shape), np.float32), next_obs=np.empty((T, *obs.shape), np.float32),
               actions=np.empty((T, n, low.shape[0]), np.float32), logp=np.empty((T, n), np.float32),
               rewards=np.empty((T, n)), terminations=np.empty((T, n), bool), dones=np.empty((T, n), bool))
    episodes = store["episodes"]
    nonfinite = blown_up = 0
    for t in range(T):
        with torch.no_grad():
            dist = actor.distribution(normalizer(obs))
            action = dist.sample()
            logp = dist.log_prob(action).sum(-1)
        next_obs, reward, term, trunc, info = env.step(torch.clamp(action, low, high).numpy())
        next_obs = to_numpy(next_obs).astype(np.float32).reshape(n, -1)
        reward = to_numpy(reward).astype(np.float64).reshape(n)
        term, trunc = to_numpy(term).astype(bool).reshape(n), to_numpy(trunc).astype(bool).reshape(n)
        done = term | trunc
        succ = successor_obs(next_obs, info, done, mode)
        nonfinite += count_nonfinite(next_obs, succ, reward)
        blown_up += count_blown_up(info)
        out["obs"][t], out["next_obs"][t] = obs.numpy(), succ
        out["actions"][t], out["logp"][t] = action.numpy(), logp.numpy()
        out["rewards"][t], out["terminations"][t], out["dones"][t] = reward, term, done
        episodes.update(reward, term, trunc, info)
        obs = torch.as_tensor(next_obs)
    store["obs"] = obs
    returns, lengths, terms = episodes.pop()
    out.update(episode_returns=returns, episode_lengths=lengths, reward_terms=terms, nonfinite=nonfinite,
               blown_up=blown_up)
    return out


class WorkerRollouts:
    """Parent side: rollouts of ``num_steps`` steps collected by the workers of ``env`` (a ``ProcessVectorEnv``).

    ``start(actor, obs_normalizer)`` sends the policy and returns at once; ``wait()`` returns the rollout of all
    envs in env order (``collect_in_worker``'s arrays with the env axis 1 joined, episodes and reward sums
    merged) and the normaliser copy the actions were sampled with, ``behaviour_normalizer``.
    """

    def __init__(self, env, num_steps: int, seed: int):
        self.env, self.num_steps, self.seed = env, int(num_steps), int(seed)
        self._start_obs: np.ndarray | None = None
        self._behaviour_normalizer = None

    @property
    def pending(self) -> bool:
        """Whether a rollout was started and not yet waited for."""
        return self.env.running

    def restart(self, obs: np.ndarray) -> None:
        """The envs were reset (nothing pending): the next rollout starts from ``obs`` (N, obs_dim)."""
        self._start_obs = np.asarray(obs, dtype=np.float32)

    def start(self, actor, obs_normalizer) -> None:
        """Start a rollout with ``actor`` and the current statistics of ``obs_normalizer`` (both copied)."""
        self._behaviour_normalizer = copy.deepcopy(obs_normalizer)
        policy = pickle.dumps((actor, obs_normalizer))
        offsets = np.cumsum([0] + list(self.env.sizes))
        jobs = []
        for i, (lo, hi) in enumerate(zip(offsets[:-1], offsets[1:])):
            start_obs = None if self._start_obs is None else self._start_obs[lo:hi]
            jobs.append(dict(policy=policy, num_steps=self.num_steps,
                             seed=self.seed * WORKER_SEED_STRIDE + i, obs=start_obs))
        self.env.run_async(collect_in_worker, jobs)
        self._start_obs = None

    def wait(self) -> dict:
        parts = self.env.run_wait()
        out = {key: np.concatenate([p[key] for p in parts], axis=1) for key in ROLLOUT_KEYS}
        out["episode_returns"] = [r for p in parts for r in p["episode_returns"]]
        out["episode_lengths"] = [n for p in parts for n in p["episode_lengths"]]
        out["reward_terms"] = merged_sums(p["reward_terms"] for p in parts)
        out["nonfinite"] = sum(p["nonfinite"] for p in parts)
        out["blown_up"] = sum(p["blown_up"] for p in parts)
        out["behaviour_normalizer"] = self._behaviour_normalizer
        return out

    def discard(self) -> None:
        """Wait for and drop a pending rollout (before a reset, an evaluation or closing)."""
        if self.pending:
            self.env.run_wait()
