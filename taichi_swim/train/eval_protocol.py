"""The thesis's evaluation protocol, for every trainer: test rounds during training, ``returns.npz`` and the curves.

Every ``every_episodes`` finished training episodes (``--eval-every-episodes``) a test round runs
``episodes_per_round`` deterministic episodes (``--eval-episodes-per-round``) of the current policy from the env's
random start poses (the round's own reset seed), in an env of its own (training's envs are not touched). Training
envs finish episodes in batches: a round runs after the iteration in which the count of training episodes reached
the next multiple of ``every_episodes`` and is labelled with that multiple (one round, the highest multiple
reached, when an iteration crosses several); ``due_round`` is the rule. With ``--eval-video`` the round's episodes
are played one after the other in a one-env env and recorded to ``videos/test_ep{label:07d}.mp4``; the recorded
episodes are the test episodes.

``returns.npz`` (``numpy.savez``; rewritten after every iteration that adds to it) holds, per training episode,
``train_episode`` (1, 2, ...), ``train_return``, ``train_length``, ``train_env_steps`` (env steps of the run when it
ended; PPO and SHAC report them per iteration, DDPG and A2C per step) and ``train_wall_time`` (s); per test
episode ``test_episode`` (its round's label), ``test_return``, ``test_length``, ``test_env_steps`` and
``test_wall_time``; per round ``round_episode``, ``round_return_mean`` and ``round_head_above_water`` (fraction of
steps, NaN when the env does not report it). ``returns.png`` plots training returns (and their moving mean) and
the test rounds against the training episode index, as the thesis's Figs. 4.5-4.15. On ``--resume`` the entries up
to the resumed step are kept.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

RETURNS_NPZ, RETURNS_PNG = "returns.npz", "returns.png"
TRAIN_KEYS = ("train_episode", "train_return", "train_length", "train_env_steps", "train_wall_time")
TEST_KEYS = ("test_episode", "test_return", "test_length", "test_env_steps", "test_wall_time")
ROUND_KEYS = ("round_episode", "round_return_mean", "round_head_above_water")


def due_round(done_before: int, done_after: int, every: int) -> int | None:
    """Label of the test round due after training episodes went from ``done_before`` to ``done_after``: the highest
    multiple of ``every`` in (done_before, done_after], or None (also for ``every`` 0)."""
    if every <= 0 or done_after // every == done_before // every:
        return None
    return done_after // every * every


class EvalProtocol:
    """Training and test returns of one run, and its test rounds.

    ``run_round(label, seed) -> dict`` plays one round (``returns``, ``lengths`` and, if the env reports it,
    ``head_above_water``) with the trainer's current policy; the caller builds it (evaluation env or video).
    ``every_episodes`` 0: no test rounds (the training returns are still saved). ``start_step`` > 0 (resume):
    the saved entries up to that step are kept and counting goes on from them."""

    def __init__(self, save_dir, every_episodes: int, run_round: Callable[[int, int], dict] | None = None,
                 seed: int = 0, start_step: int = 0):
        self.path = Path(save_dir) / RETURNS_NPZ
        self.every, self.run_round, self.seed = int(every_episodes), run_round, int(seed)
        self.data: dict[str, list] = {k: [] for k in TRAIN_KEYS + TEST_KEYS + ROUND_KEYS}
        if start_step > 0 and self.path.is_file():
            self._load(start_step)

    @property
    def train_episodes(self) -> int:
        return len(self.data["train_episode"])

    @property
    def rounds(self) -> int:
        return len(self.data["round_episode"])

    def _load(self, start_step: int) -> None:
        with np.load(self.path) as saved:
            keep = {"train": saved["train_env_steps"] <= start_step, "test": saved["test_env_steps"] <= start_step}
            for key in TRAIN_KEYS + TEST_KEYS:
                self.data[key] = saved[key][keep[key.split("_")[0]]].tolist()
            labels = set(self.data["test_episode"])
            rounds = np.isin(saved["round_episode"], list(labels))
            for key in ROUND_KEYS:
                self.data[key] = saved[key][rounds].tolist()

    def add_training_episodes(self, returns, lengths, env_steps, wall_time: float) -> None:
        """Record finished training episodes; ``env_steps`` one number for all, or one per episode."""
        steps = np.broadcast_to(np.asarray(env_steps, dtype=np.int64), (len(returns),))
        for r, n, s in zip(returns, lengths, steps):
            self.data["train_episode"].append(self.train_episodes + 1)
            self.data["train_return"].append(float(r))
            self.data["train_length"].append(int(n))
            self.data["train_env_steps"].append(int(s))
            self.data["train_wall_time"].append(float(wall_time))

    def after_iteration(self, returns, lengths, env_steps, step: int, wall_time: Callable[[], float]) -> dict:
        """Record the iteration's training episodes, run the test round if one is due, save ``returns.npz``.

        ``step``: env steps of the run now; ``wall_time()``: the run's clock. Returns the round's metrics for the
        iteration's log row (``test_episode``, ``test_return``, ``test_return_std``, ``test_length`` and
        ``test_head_above_water`` where reported), empty when no round ran."""
        before = self.train_episodes
        self.add_training_episodes(returns, lengths, env_steps, wall_time())
        label = due_round(before, self.train_episodes, self.every) if self.run_round is not None else None
        out = {}
        if label is not None:
            result = self.run_round(label, self.seed + self.rounds)
            wall = wall_time()
            rets, lens = list(result["returns"]), list(result["lengths"])
            for r, n in zip(rets, lens):
                for key, value in zip(TEST_KEYS, (label, float(r), int(n), int(step), wall)):
                    self.data[key].append(value)
            head = result.get("head_above_water")
            head = float("nan") if head is None else float(head)
            for key, value in zip(ROUND_KEYS, (label, float(np.mean(rets)), head)):
                self.data[key].append(value)
            out = dict(test_episode=label, test_return=float(np.mean(rets)), test_return_std=float(np.std(rets)),
                       test_length=float(np.mean(lens)))
            if not math.isnan(head):
                out["test_head_above_water"] = head
        if len(returns) or label is not None:
            self.save()
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        ints = {"train_episode", "train_length", "train_env_steps", "test_episode", "test_length", "test_env_steps",
                "round_episode"}
        return {k: np.asarray(v, dtype=np.int64 if k in ints else np.float64) for k, v in self.data.items()}

    def save(self) -> Path:
        """Write ``returns.npz`` (atomically: a killed write leaves the previous file)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{RETURNS_NPZ}.tmp.npz")
        np.savez(tmp, **self.arrays())
        tmp.replace(self.path)
        return self.path

    def plot(self) -> Path:
        """Write ``returns.png``: training returns and test rounds against the training episode index."""
        return plot_returns(self.arrays(), self.path.with_name(RETURNS_PNG), self.every)


def plot_returns(data: dict[str, np.ndarray], path, every: int = 0) -> Path:
    """Matplotlib (Agg, no pyplot) figure of ``returns.npz``'s arrays: training episode returns and their moving
    mean (over ``every`` episodes, at least 10) on the left, test returns (each episode and the round means) on the
    right, both against the training episode index."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    fig = Figure(figsize=(10, 4))
    FigureCanvasAgg(fig)
    ax_train, ax_test = fig.subplots(1, 2, sharey=True)
    x, y = data["train_episode"], data["train_return"]
    if len(x):
        ax_train.plot(x, y, color="tab:blue", alpha=0.35, linewidth=0.8, label="episode return")
        w = min(len(y), max(every, 10))
        ax_train.plot(x[w - 1:], np.convolve(y, np.ones(w) / w, mode="valid"), color="tab:blue",
                      label=f"mean of {w}")
    if len(data["test_episode"]):
        ax_test.scatter(data["test_episode"], data["test_return"], s=8, color="tab:orange", alpha=0.5,
                        label="test episode")
        ax_test.plot(data["round_episode"], data["round_return_mean"], color="tab:orange", marker="o",
                     markersize=3, label="round mean")
    else:
        ax_test.text(0.5, 0.5, "no test rounds (--eval-every-episodes 0)", ha="center", va="center",
                     transform=ax_test.transAxes)
    for ax, title in ((ax_train, "training episodes"), (ax_test, "test episodes (deterministic)")):
        ax.set_xlabel("training episode")
        ax.set_title(title)
        if ax.lines or ax.collections:
            ax.legend(fontsize="small")
    ax_train.set_ylabel("return")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


class TestRounds:
    """``run_round`` of ``EvalProtocol`` for a trainer: deterministic episodes of its current policy (``actor`` and
    ``obs_normalizer``, read at each round) on ``env_id`` with ``env_kwargs`` (the evaluation kwargs: no training
    randomisation), ``episodes`` per round.

    Without ``record``: in a vector env of ``episodes`` envs of its own, built at the first round (``close``
    closes it). With ``record(policy, path, episodes, seed) -> dict`` (``returns``, ``lengths``,
    ``head_above_water``; the CLI passes ``taichi_swim.video.record_episode``'s): the episodes are played in a
    one-env env and recorded to ``video_dir/test_ep{label:07d}.mp4``; a failing recording logs a warning and the
    round runs without video."""

    def __init__(self, trainer, env_id: str, env_kwargs: dict, episodes: int, record=None, video_dir=None):
        self.trainer, self.env_id, self.env_kwargs = trainer, env_id, dict(env_kwargs)
        self.episodes, self.record = int(episodes), record
        self.video_dir = None if video_dir is None else Path(video_dir)
        self.env = None

    def video_path(self, label: int) -> Path:
        return self.video_dir / f"test_ep{label:07d}.mp4"

    def __call__(self, label: int, seed: int) -> dict:
        from .evaluation import evaluate_policy, numpy_policy

        actor, normalizer = self.trainer.actor, self.trainer.obs_normalizer
        if self.record is not None:
            policy = numpy_policy(actor, normalizer, self.trainer.env.single_action_space, deterministic=True)
            try:
                result = self.record(policy, self.video_path(label), self.episodes, seed)
                return {k: result[k] for k in ("returns", "lengths", "head_above_water")}
            except Exception as exc:  # never stop training for a video
                log.warning("test round video %s failed: %s: %s", self.video_path(label), type(exc).__name__, exc)
        if self.env is None:
            from ..envs.make import make_env
            self.env = make_env(self.env_id, self.episodes, self.env_kwargs)
        result = evaluate_policy(self.env, actor, normalizer, self.episodes, deterministic=True, seed=seed)
        return {"returns": result["returns"], "lengths": result["lengths"],
                "head_above_water": result.get("head_above_water")}

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
