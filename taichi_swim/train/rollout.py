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

def to_numpy(x) -> np.ndarray:
    """numpy view of an env output (numpy array, torch tensor or scalar)."""
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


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


def info_sums(info: dict, valid: np.ndarray, keys=None, prefix: str | None = None) -> dict[str, tuple[float, int]]:
    """(sum, count) over ``valid`` rows of per-env info entries (N,), selected by name or by ``prefix``.

    Respects gymnasium's ``info["_key"]`` masks; non-numeric or differently shaped entries are skipped.
    """
    out = {}
    for key, value in info.items():
        if key.startswith("_") or not ((keys is not None and key in keys) or (prefix and key.startswith(prefix))):
            continue
        try:
            arr = to_numpy(value).astype(np.float64)
        except (TypeError, ValueError):
            continue
        if arr.shape != valid.shape:
            continue
        mask = valid & to_numpy(info.get("_" + key, np.ones_like(valid))).astype(bool)
        out[key] = (float(arr[mask].sum()), int(mask.sum()))
    return out


def add_sums(acc: dict[str, list], sums: dict[str, tuple[float, int]]) -> None:
    """Accumulate ``info_sums`` results into ``acc[key] = [sum, count]``."""
    for key, (s, n) in sums.items():
        a = acc.setdefault(key, [0.0, 0])
        a[0] += s
        a[1] += n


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
        store["ep_return"], store["ep_length"] = np.zeros(n), np.zeros(n, dtype=np.int64)
    if "obs" not in store:
        raise RuntimeError("collect_in_worker: the first job after a reset must carry the start observations")
    (actor, normalizer), obs = pickle.loads(job["policy"]), store["obs"]
    low = torch.as_tensor(env.single_action_space.low, dtype=torch.float32)
    high = torch.as_tensor(env.single_action_space.high, dtype=torch.float32)
    out = dict(obs=np.empty((T, *obs.shape), np.float32), next_obs=np.empty((T, *obs.shape), np.float32),
               actions=np.empty((T, n, low.shape[0]), np.float32), logp=np.empty((T, n), np.float32),
               rewards=np.empty((T, n)), terminations=np.empty((T, n), bool), dones=np.empty((T, n), bool))
    episodes, lengths, terms = [], [], {}
    ep_return, ep_length = store["ep_return"], store["ep_length"]
    all_valid = np.ones(n, dtype=bool)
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
        out["obs"][t], out["next_obs"][t] = obs.numpy(), successor_obs(next_obs, info, done, mode)
        out["actions"][t], out["logp"][t] = action.numpy(), logp.numpy()
        out["rewards"][t], out["terminations"][t], out["dones"][t] = reward, term, done
        ep_return += reward
        ep_length += 1
        for i in np.flatnonzero(done):
            episodes.append(float(ep_return[i]))
            lengths.append(int(ep_length[i]))
            ep_return[i], ep_length[i] = 0.0, 0
        add_sums(terms, info_sums(info, all_valid, prefix="reward_"))
        obs = torch.as_tensor(next_obs)
    store["obs"] = obs
    out.update(episode_returns=episodes, episode_lengths=lengths, reward_terms=terms)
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
                             seed=self.seed * 7919 + i, obs=start_obs))
        self.env.run_async(collect_in_worker, jobs)
        self._start_obs = None

    def wait(self) -> dict:
        parts = self.env.run_wait()
        out = {key: np.concatenate([p[key] for p in parts], axis=1) for key in ROLLOUT_KEYS}
        out["episode_returns"] = [r for p in parts for r in p["episode_returns"]]
        out["episode_lengths"] = [n for p in parts for n in p["episode_lengths"]]
        terms: dict[str, list] = {}
        for p in parts:
            add_sums(terms, {k: tuple(v) for k, v in p["reward_terms"].items()})
        out["reward_terms"] = terms
        out["behaviour_normalizer"] = self._behaviour_normalizer
        return out

    def discard(self) -> None:
        """Wait for and drop a pending rollout (before a reset, an evaluation or closing)."""
        if self.pending:
            self.env.run_wait()
