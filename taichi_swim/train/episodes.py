"""Episode statistics of vector envs: running returns and lengths, finished episodes, sums of per-step info metrics.

``EpisodeStats`` is the one bookkeeping loop of PPO's and SHAC's rollouts, the env workers' rollouts, evaluation
and video recording. ``info_sums``/``add_sums`` keep ``{key: [sum, count]}`` of per-env info entries (reward terms,
task metrics); ``sum_means`` turns them into means.
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch


def to_numpy(x) -> np.ndarray:
    """numpy view of an env output (numpy array, torch tensor or scalar)."""
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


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
    """Accumulate ``info_sums`` results (or other ``{key: (sum, count)}``) into ``acc[key] = [sum, count]``."""
    for key, (s, n) in sums.items():
        a = acc.setdefault(key, [0.0, 0])
        a[0] += s
        a[1] += n


def merged_sums(parts: Iterable[dict]) -> dict[str, list]:
    """``{key: [sum, count]}`` of several such dicts (the env workers' shares), added in order."""
    acc: dict[str, list] = {}
    for sums in parts:
        add_sums(acc, {k: tuple(v) for k, v in sums.items()})
    return acc


def sum_means(sums: dict[str, list]) -> dict[str, float]:
    """``{key: sum / count}`` of the keys with a count."""
    return {k: s / n for k, (s, n) in sums.items() if n > 0}


def episode_metrics(returns: list, lengths: list) -> dict:
    """``episode_return``, ``episode_length`` (means, NaN without episodes) and ``episodes`` (count) of a rollout."""
    return dict(episode_return=float(np.mean(returns)) if returns else float("nan"),
                episode_length=float(np.mean(lengths)) if returns else float("nan"), episodes=len(returns))


class EpisodeStats:
    """Running return and length of each of ``num_envs`` envs and the episodes finished since the last ``pop``.

    ``update`` folds in one vector step: the reward of every counted env is added to its return and its length
    grows by one; each counted env whose episode ended (terminated or truncated) is recorded in ``returns`` /
    ``lengths`` and starts again from 0 (same-step autoreset: the next step is the next episode's first). Rows
    outside ``valid`` are not counted at all (next-step autoreset's dummy reset steps, envs past a quota). With
    ``keys`` or ``prefix``, ``sums`` accumulates ``info_sums`` of the counted rows of every step's info.
    """

    def __init__(self, num_envs: int, keys=None, prefix: str | None = None):
        self.num_envs, self.keys, self.prefix = int(num_envs), keys, prefix
        self.running_return = np.zeros(self.num_envs)
        self.running_length = np.zeros(self.num_envs, dtype=np.int64)
        self.returns: list[float] = []
        self.lengths: list[int] = []
        self.sums: dict[str, list] = {}

    def update(self, reward, terminated, truncated=None, info: dict | None = None, valid=None) -> np.ndarray:
        """Fold in one step: ``reward``, ``terminated``, ``truncated`` (N,) (numpy or torch; ``truncated`` None:
        no time-outs), the step's ``info`` and the counted rows ``valid`` (N,) bool (None: all). Returns the
        (N,) bool mask of the counted envs whose episode ended at this step."""
        n = self.num_envs
        reward = to_numpy(reward).astype(np.float64).reshape(n)
        done = to_numpy(terminated).astype(bool).reshape(n)
        if truncated is not None:
            done = done | to_numpy(truncated).astype(bool).reshape(n)
        if valid is None:
            valid = np.ones(n, dtype=bool)
        done = done & valid
        self.running_return[valid] += reward[valid]
        self.running_length[valid] += 1
        if info is not None and (self.keys is not None or self.prefix):
            add_sums(self.sums, info_sums(info, valid, self.keys, self.prefix))
        for i in np.flatnonzero(done):
            self.end_episode(i)
        return done

    def end_episode(self, i: int) -> None:
        """Record env ``i``'s running episode as finished (also one the caller cuts short) and restart its count."""
        self.returns.append(float(self.running_return[i]))
        self.lengths.append(int(self.running_length[i]))
        self.running_return[i], self.running_length[i] = 0.0, 0

    def pop(self) -> tuple[list[float], list[int], dict[str, list]]:
        """The finished episodes' returns and lengths and the info sums since the last ``pop``; they are cleared
        (the running episodes go on)."""
        out = self.returns, self.lengths, self.sums
        self.returns, self.lengths, self.sums = [], [], {}
        return out
