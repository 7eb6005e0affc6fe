"""Training checkpoints: atomic ``.pt`` files that load with ``torch.load(..., weights_only=True)``.

A checkpoint is a dict of tensors, dicts, lists, numbers and strings::

    format, version, algo, global_step, iteration,
    actor, actor_kwargs, critic, critic_kwargs, obs_normalizer   # what evaluation needs
    trainer                                                      # trainer.state_dict(): optimisers, normalisers ...
    config                                                       # the run's settings per section (below)
    rng                                                          # torch, numpy and python RNG states

``config`` is ``TrainConfig.sections()`` of ``taichi_swim.train.config``: ``{"run": {...}, "ppo": {...}, "shac":
{...}, "hybrid": {...}}``, each the ``dataclasses.asdict`` of its section (tuples stored as lists). Version 1 files
hold the settings in one flat dict; this code reads version 2 only.

Files are written to a temporary file in the same directory and moved into place with ``os.replace``, so an
interrupted save never leaves a partial file under a checkpoint name. ``CheckpointManager`` writes periodic
``ckpt_{iteration:06d}.pt`` plus ``latest.pt``, and ``final.pt`` at the end; the temporary files of a write that
was killed (``.{name}.*.tmp``) are removed by the next save and by ``resumable``, which falls back to the newest
intact ``ckpt_*.pt`` when ``latest.pt`` is damaged. ``load_networks`` builds the actor and critic a checkpoint
describes and refuses weights that do not fit them.
"""
from __future__ import annotations

import io
import os
import random
import tempfile
from pathlib import Path

import numpy as np
import torch

FORMAT = "taichi_swim.train.checkpoint"
VERSION = 2          # 1: settings in one flat dict; 2: settings per section
REQUIRED_KEYS = ("format", "version", "algo", "global_step", "iteration", "actor", "actor_kwargs", "critic",
                 "critic_kwargs", "obs_normalizer", "trainer", "config", "rng")


class CheckpointError(RuntimeError):
    """A checkpoint file is missing, unreadable (truncated/corrupt) or not in this module's format."""


def rng_state() -> dict:
    """torch, numpy and python global RNG states as tensors, numbers and lists."""
    np_state = np.random.get_state()
    py_version, py_internal, py_gauss = random.getstate()
    return dict(torch=torch.get_rng_state(),
                numpy=dict(name=np_state[0], keys=torch.from_numpy(np_state[1].astype(np.int64)), pos=int(np_state[2]),
                           has_gauss=int(np_state[3]), cached_gaussian=float(np_state[4])),
                python=dict(version=py_version, internal=list(py_internal), gauss=py_gauss))


def set_rng_state(state: dict) -> None:
    """Restore the states saved by ``rng_state``."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["internal"]), p["gauss"]))


def make_payload(trainer, config: dict) -> dict:
    """Checkpoint dict of a trainer (``PPO``, ``SHAC`` or ``Hybrid``) and the run's ``config`` (settings per
    section)."""
    return dict(format=FORMAT, version=VERSION, algo=trainer.algo, global_step=int(trainer.global_step),
                iteration=int(trainer.iteration), actor=trainer.actor.state_dict(),
                actor_kwargs=dict(trainer.actor.init_kwargs), critic=trainer.critic.state_dict(),
                critic_kwargs=dict(trainer.critic.init_kwargs), obs_normalizer=trainer.obs_normalizer.state_dict(),
                trainer=trainer.state_dict(), config=_plain(config), rng=rng_state())


def _plain(value):
    """Tuples to lists, recursively, so the config reads back as JSON-like data."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


TMP_GLOB = ".*.pt.*.tmp"        # _atomic_write's temporary files


def _atomic_write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_checkpoint(path, payload: dict) -> Path:
    """Write ``payload`` (see ``make_payload``) atomically to ``path``; returns the path."""
    path = Path(path)
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    _atomic_write(path, buffer.getvalue())
    return path


def load_checkpoint(path) -> dict:
    """Load and validate a checkpoint; raises ``CheckpointError`` naming the file and the problem."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, UnpicklingError, EOFError, ... for damaged files
        raise CheckpointError(f"checkpoint {path}: unreadable (truncated or corrupt file?): "
                              f"{type(exc).__name__}: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(f"checkpoint {path}: wrong format (found {found!r}, expected {FORMAT!r})")
    if payload.get("version") != VERSION:
        found = payload.get("version")
        detail = " (its settings are stored flat, not per section)" if found == 1 else ""
        raise CheckpointError(f"checkpoint {path}: unsupported version {found!r}{detail} "
                              f"(this code reads version {VERSION})")
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise CheckpointError(f"checkpoint {path}: missing entries {missing}")
    return payload


def load_networks(payload: dict, where: str = "checkpoint"):
    """(actor, critic) built from a checkpoint's ``actor_kwargs``/``critic_kwargs`` with its weights loaded;
    ``CheckpointError`` if the kwargs are invalid or the weights do not fit them."""
    from .networks import Critic, GaussianActor

    try:
        actor = GaussianActor(**payload["actor_kwargs"])
        actor.load_state_dict(payload["actor"])
        critic = Critic(**payload["critic_kwargs"])
        critic.load_state_dict(payload["critic"])
    except (TypeError, ValueError, RuntimeError, KeyError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{where}: its networks do not match its own actor_kwargs/critic_kwargs: "
                              f"{type(exc).__name__}: {first}") from None
    return actor, critic


class CheckpointManager:
    """Periodic ``ckpt_{iteration:06d}.pt``, ``latest.pt`` and ``final.pt`` in ``save_dir``."""

    def __init__(self, save_dir):
        self.save_dir = Path(save_dir)

    def remove_temporaries(self) -> list[Path]:
        """Delete the temporary files that a killed write left in ``save_dir``; returns them."""
        found = sorted(self.save_dir.glob(TMP_GLOB)) if self.save_dir.is_dir() else []
        for path in found:
            path.unlink(missing_ok=True)
        return found

    def periodic(self) -> list[Path]:
        """The ``ckpt_*.pt`` files, newest (highest iteration) first."""
        return sorted(self.save_dir.glob("ckpt_[0-9]*.pt"), reverse=True)

    def resumable(self) -> tuple[Path, dict, str | None]:
        """(path, payload, note) of the checkpoint to resume from: ``latest.pt`` if it loads, else the newest
        ``ckpt_*.pt`` that does (``note`` then says why); leftover temporary files are removed first.
        ``CheckpointError`` (about ``latest.pt``) when none loads."""
        self.remove_temporaries()
        try:
            return self.latest, load_checkpoint(self.latest), None
        except CheckpointError as exc:
            problem = exc
        for path in self.periodic():
            try:
                payload = load_checkpoint(path)
            except CheckpointError:
                continue
            return path, payload, f"{problem}; resuming from {path.name}, the newest intact checkpoint"
        raise problem

    @property
    def latest(self) -> Path:
        return self.save_dir / "latest.pt"

    @property
    def final(self) -> Path:
        return self.save_dir / "final.pt"

    def path(self, iteration: int) -> Path:
        return self.save_dir / f"ckpt_{iteration:06d}.pt"

    def _write(self, trainer, config: dict, *names: Path) -> None:
        self.remove_temporaries()
        buffer = io.BytesIO()
        torch.save(make_payload(trainer, config), buffer)
        for name in names:
            _atomic_write(name, buffer.getvalue())

    def save(self, trainer, config: dict) -> Path:
        """Periodic checkpoint of the trainer's current iteration, also written as ``latest.pt``."""
        path = self.path(trainer.iteration)
        self._write(trainer, config, path, self.latest)
        return path

    def save_final(self, trainer, config: dict) -> Path:
        """``final.pt`` (and ``latest.pt``) at the end of training."""
        self._write(trainer, config, self.final, self.latest)
        return self.final
