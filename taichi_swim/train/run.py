"""The training run of ``python -m taichi_swim.train``: settings -> env -> trainer -> checkpoints, logs, evaluation.

``main(argv)`` runs the command line (hybrid, torque control on ``taichi_swim/HumanoidFloat-v0`` without
arguments; ``--help`` lists every setting). Writes to ``--save-dir``: ``ckpt_{iter:06d}.pt``, ``latest.pt``,
``final.pt``, ``console_output.log``, ``progress.csv``, ``tb/``, ``learning_curve.png``, ``returns.npz`` and
``returns.png`` (the evaluation protocol, ``eval_protocol``: training returns, and test rounds with
``--eval-every-episodes``, their videos in ``videos/`` with ``--eval-video``); ends with a deterministic evaluation
of the final policy. Ctrl-C or SIGTERM stops it at the end of the current iteration with
a checkpoint (``latest.pt``, for ``--resume``; a second one stops at once) and exit status 130 or 143. An env
worker that dies or hangs stops it with a checkpoint of the last finished iteration, a message saying how to
resume, and exit status 1. ``--resume`` refuses (exit 2, before any env worker starts) a checkpoint of another
algorithm, env, env count, network or observation size, and falls back to the newest intact ``ckpt_*.pt`` when
``latest.pt`` is damaged.
"""
from __future__ import annotations

import logging
import random
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch

from taichi_swim.envs.make import UnknownEnvError, make_env, space_sizes
from taichi_swim.envs.processes import WorkerError
from taichi_swim.train.evaluation import evaluate_policy, evaluation_env_kwargs, format_evaluation, numpy_policy

from .a2c import A2C
from .checkpoint import CheckpointError, CheckpointManager, load_networks, set_rng_state
from .config import ConfigError, TrainConfig, init_taichi, parse_args
from .ddpg import DDPG
from .eval_protocol import EvalProtocol, TestRounds
from .hybrid import Hybrid
from .logging_utils import RunLogger
from .ppo import PPO
from .shac import SHAC, as_differentiable

log = logging.getLogger(__name__)


def record_video(env_id: str, env_kwargs: dict, policy, path) -> bool:
    """Record one episode of ``policy`` (numpy obs (N, obs_dim) -> actions) to ``path`` with
    ``taichi_swim.video.record_video`` (imported here, on first use: training without videos never loads the
    renderer). A failing recording logs a warning and returns False; training goes on."""
    from taichi_swim.video import record_video as record

    try:
        record(env_id, env_kwargs, policy, path)
    except Exception as exc:  # never stop training for a video
        log.warning("video recording to %s failed: %s: %s", path, type(exc).__name__, exc)
        return False
    return True


def record_test_round(env_id: str, env_kwargs: dict):
    """``TestRounds``'s ``record``: the round's episodes one after the other in one video with
    ``taichi_swim.video.record_episode`` (imported on first use)."""
    def record(policy, path, episodes: int, seed: int) -> dict:
        from taichi_swim.video import record_episode

        return record_episode(env_id, env_kwargs, policy, path, seed=seed, episodes=episodes)
    return record


def build_trainer(cfg: TrainConfig, env):
    """``PPO``, ``SHAC``, ``Hybrid``, ``DDPG`` or ``A2C`` for ``cfg.run.algo``; ``ConfigError`` if shac/hybrid get
    a plain env, or ddpg/a2c one that Stable-Baselines3 cannot train on."""
    algo = cfg.run.algo
    if algo in ("ddpg", "a2c"):
        try:
            return (DDPG if algo == "ddpg" else A2C)(env, getattr(cfg, algo))
        except ValueError as exc:
            raise ConfigError(f"algo {algo!r} on {cfg.run.env_name!r}: {exc}") from exc
    if algo in ("shac", "hybrid") and not hasattr(env.unwrapped, "run_async"):   # env workers are differentiable
        try:
            as_differentiable(env)
        except TypeError as exc:
            raise ConfigError(f"algo {algo!r} needs a differentiable env, but {cfg.run.env_name!r} is not: "
                              f"{exc}. Use --algo ppo for this env.") from exc
    if algo == "ppo":
        return PPO(env, cfg.ppo)
    if algo == "shac":
        return SHAC(env, cfg.shac)
    run = cfg.run
    ppo_env_factory = None
    if env.num_envs != run.num_envs:
        def ppo_env_factory():
            return make_env(run.env_name, run.num_envs, run.env_kwargs, workers=run.env_workers)
    return Hybrid(env, cfg.shac, cfg.ppo, cfg.hybrid, ppo_env_factory)


class StopRequest:
    """Context manager turning SIGINT and SIGTERM into a request to stop at the end of the current iteration.

    ``signum`` is the first signal received (None before); a second one raises ``KeyboardInterrupt`` at once, unless
    it comes within ``REPEAT_WINDOW`` seconds of the first: that is the same request delivered twice (``timeout -s
    INT`` signals the process and then its process group). Installed only in the main thread; a SIGINT that is
    ignored on entry (a shell's background job) stays ignored.
    """

    REPEAT_WINDOW = 1.0

    def __init__(self):
        self.signum = None
        self._first = 0.0
        self._previous = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                if sig == signal.SIGINT and signal.getsignal(sig) is signal.SIG_IGN:
                    continue
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, _frame):
        if self.signum is not None:
            if time.monotonic() - self._first < self.REPEAT_WINDOW:
                return
            raise KeyboardInterrupt
        self.signum, self._first = signum, time.monotonic()
        print(f"\n{signal.Signals(signum).name}: stopping at the end of this iteration with a checkpoint "
              "(send it again to stop at once)", file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}


class TrainingStopped(Exception):
    """Training stopped on a signal after saving ``latest.pt``; ``signum`` is the signal."""

    def __init__(self, signum: int, step: int, path: Path):
        super().__init__(f"{signal.Signals(signum).name} at step {step}: saved {path}; continue with --resume")
        self.signum = signum


class TrainingFailed(Exception):
    """Env workers failed (``WorkerError``) after ``latest.pt`` was saved from the last finished iteration."""

    def __init__(self, message: str, path: Path):
        super().__init__(f"{message}; saved {path}; continue with --resume")


def train(cfg: TrainConfig) -> dict:
    """Run training as configured (``cfg`` resolved, as ``parse_args`` returns it); returns the final deterministic
    evaluation (empty if ``eval_episodes`` is 0).

    Raises ``TrainingStopped`` (after saving ``latest.pt``) when SIGINT or SIGTERM asked it to stop."""
    run = cfg.run
    torch.set_num_threads(run.threads or 1)
    # SHAC's differentiable kernels run their loops on the calling thread; a thread pool only adds hand-offs
    init_taichi(run.precision, run.threads, default_threads=None if run.algo == "ppo" else 1, arch=run.arch)
    num_envs = cfg.hybrid.pretrain_num_envs if run.algo == "hybrid" else None
    # the hybrid's PPO phase gets an env of its own only if it has another number of envs (build_trainer)
    check_save_dir(run.save_dir)
    try:
        sizes = space_sizes(run.env_name, run.env_kwargs)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    resume = None
    if cfg.resume:                                  # checked before any env worker starts
        resume = CheckpointManager(run.save_dir).resumable()
        check_resumable(cfg, *resume[:2], sizes)
    seed_everything(run.seed)
    try:
        env = make_env(run.env_name, num_envs or run.num_envs, training_env_kwargs(run), workers=run.env_workers)
    except UnknownEnvError as exc:
        raise ConfigError(str(exc)) from exc
    try:
        return _train(cfg, env, resume)
    finally:
        env.close()


def training_env_kwargs(run) -> dict:
    """The env kwargs of the training env: a taichi_swim env that SHAC differentiates (shac, hybrid) is built
    ``differentiable``, its fast and differentiable steps on one simulator (one set of kernels to compile)."""
    if run.algo in ("shac", "hybrid") and run.env_name.startswith("taichi_swim/"):
        return {**run.env_kwargs, "differentiable": True}
    return run.env_kwargs


def check_save_dir(save_dir) -> None:
    """``ConfigError`` if ``save_dir`` or one of its parents is an existing file (nothing is created here)."""
    path = Path(save_dir)
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                raise ConfigError(f"save_dir: {p} is a file, not a directory (save_dir is {save_dir})")
            return


def seed_everything(seed: int) -> None:
    """Seed torch's, numpy's and python's global generators (a run's checkpoints then repeat bit for bit)."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def check_resumable(cfg: TrainConfig, path: Path, payload: dict, sizes: tuple[int, int] | None) -> None:
    """``ConfigError`` if the checkpoint at ``path`` cannot continue this run: another algorithm, env, env count,
    network shape or (``sizes``, when known without building the env) observation or action size;
    ``CheckpointError`` if its weights do not fit its own network kwargs."""
    run = cfg.run
    saved = payload["config"].get("run", {}) if isinstance(payload["config"], dict) else {}
    saved_hybrid = payload["config"].get("hybrid", {}) if isinstance(payload["config"], dict) else {}
    problems = []
    if payload["algo"] != run.algo:
        problems.append(f"it is of algo {payload['algo']!r}, this run is {run.algo!r}")
    for key, now in (("env_name", run.env_name), ("num_envs", run.num_envs)):
        if saved.get(key) != now:
            problems.append(f"its {key} is {saved.get(key)!r}, this run's is {now!r}")
    if run.algo == "hybrid" and saved_hybrid.get("pretrain_num_envs") != cfg.hybrid.pretrain_num_envs:
        problems.append(f"its hybrid.pretrain_num_envs is {saved_hybrid.get('pretrain_num_envs')!r}, this run's "
                        f"is {cfg.hybrid.pretrain_num_envs!r}")
    actor, _ = load_networks(payload, f"checkpoint {path}")
    kwargs = actor.init_kwargs
    if list(kwargs["hidden_sizes"]) != list(run.hidden_sizes) or kwargs["activation"] != run.activation:
        problems.append(f"its networks are {kwargs['hidden_sizes']} {kwargs['activation']}, this run's are "
                        f"{list(run.hidden_sizes)} {run.activation}")
    if sizes is not None and (kwargs["obs_dim"], kwargs["act_dim"]) != tuple(sizes):
        problems.append(f"its observation/action sizes are {kwargs['obs_dim']}/{kwargs['act_dim']}, this run's env "
                        f"has {sizes[0]}/{sizes[1]}")
    if problems:
        raise ConfigError(f"--resume: checkpoint {path} does not fit this run: {'; '.join(problems)}")


def _train(cfg: TrainConfig, env, resume=None) -> dict:
    run = cfg.run
    trainer = build_trainer(cfg, env)
    ckpts = CheckpointManager(run.save_dir)
    saved_config = cfg.sections()
    resumed_from = None
    if resume is not None:
        path, payload, note = resume
        obs_dim = int(np.prod(env.single_observation_space.shape))
        act_dim = int(np.prod(env.single_action_space.shape))
        if (payload["actor_kwargs"]["obs_dim"], payload["actor_kwargs"]["act_dim"]) != (obs_dim, act_dim):
            raise ConfigError(f"--resume: checkpoint {path} does not fit this run: its observation/action sizes are "
                              f"{payload['actor_kwargs']['obs_dim']}/{payload['actor_kwargs']['act_dim']}, the env "
                              f"has {obs_dim}/{act_dim}")
        try:
            trainer.load_state_dict(payload["trainer"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"checkpoint {path}: its trainer state does not load into this run's "
                                  f"{run.algo} trainer: {type(exc).__name__}: {str(exc).splitlines()[0]}") from None
        set_rng_state(payload["rng"])
        resumed_from = trainer.global_step
    with RunLogger(run.save_dir, run.num_env_steps, start_step=resumed_from or 0, log_interval=run.log_interval,
                   progress=run.progress, tensorboard=run.tensorboard) as logger:
        shac_envs = f", SHAC phase {env.num_envs} envs" if env.num_envs != run.num_envs else ""
        logger.print(f"algo {run.algo} | env {run.env_name} {run.env_kwargs} | num_envs {run.num_envs}"
                     f"{shac_envs} "
                     f"({run.env_workers} env worker{'s' if run.env_workers > 1 else ''}) | "
                     f"num_env_steps {run.num_env_steps} | save_dir {run.save_dir}")
        if resumed_from is not None:
            if resume[2]:
                logger.print(f"warning: {resume[2]}")
            logger.print(f"resumed from {resume[0]} at step {trainer.global_step}, iteration {trainer.iteration}")

        eval_kwargs = evaluation_env_kwargs(run.env_kwargs)
        rounds = None
        if run.eval_every_episodes:
            rounds = TestRounds(trainer, run.env_name, eval_kwargs, run.eval_episodes_per_round,
                                record_test_round(run.env_name, eval_kwargs) if run.eval_video else None,
                                Path(run.save_dir) / "videos")
        protocol = EvalProtocol(run.save_dir, run.eval_every_episodes, rounds, seed=run.seed + 20_000,
                                start_step=resumed_from or 0)

        def callback(_phase_trainer, metrics):
            returns, lengths = metrics.pop("episode_returns", []), metrics.pop("episode_lengths", [])
            test = protocol.after_iteration(returns, lengths, metrics.pop("episode_env_steps", metrics["env_steps"]),
                                            metrics["env_steps"], lambda: logger.wall_time)
            if test:
                logger.print(f"test round at training episode {test['test_episode']}: return "
                             f"{test['test_return']:.3f} ± {test['test_return_std']:.3f} over "
                             f"{run.eval_episodes_per_round} episodes" + (
                                 f", head above water {100 * test['test_head_above_water']:.1f}% of steps"
                                 if "test_head_above_water" in test else ""))
            metrics.update(test)
            logger.log(metrics)
            it = trainer.iteration
            if (run.checkpoint_every and it % run.checkpoint_every == 0) or stop.signum is not None:
                ckpts.save(trainer, saved_config)
                if stop.signum is not None:
                    raise TrainingStopped(stop.signum, trainer.global_step, ckpts.latest)
            if run.video_every and it % run.video_every == 0:
                record_video(run.env_name, run.env_kwargs,
                             numpy_policy(trainer.actor, trainer.obs_normalizer, env.single_action_space),
                             Path(run.save_dir) / "videos" / f"iter_{it:06d}.mp4")

        try:
            with StopRequest() as stop:
                trainer.learn(callback)
        except TrainingStopped as exc:
            logger.print(str(exc))
            logger.print(f"learning curve: {logger.plot()}, returns: {protocol.plot()}")
            raise
        except WorkerError as exc:      # the trainer holds the last finished iteration: keep it
            path = ckpts.save(trainer, saved_config)
            logger.print(f"error: {exc}")
            logger.print(f"saved {path} and {ckpts.latest.name} at step {trainer.global_step} (iteration "
                         f"{trainer.iteration}); continue with: python -m taichi_swim.train --resume --save-dir "
                         f"{run.save_dir}")
            raise TrainingFailed(str(exc), ckpts.latest) from exc
        finally:
            if isinstance(trainer, Hybrid):
                trainer.close()
            if rounds is not None:
                rounds.close()
        logger.print(f"saved {ckpts.save_final(trainer, saved_config)} at step {trainer.global_step}")
        result = {}
        if run.eval_episodes > 0:
            result = evaluate_policy(env, trainer.actor, trainer.obs_normalizer, run.eval_episodes,
                                     deterministic=True, seed=run.seed + 10_000)
            logger.print("deterministic evaluation: " + format_evaluation(result))
        logger.print(f"learning curve: {logger.plot()}, returns: {protocol.save()} {protocol.plot()}")
    return result


def main(argv=None) -> int:
    """CLI entry point; returns the exit status: 2 with ``error: ...`` on stderr for invalid settings (tyro prints
    its own message for a flag it cannot parse), 128 + signal after a stop request."""
    try:
        train(parse_args(argv))
    except SystemExit as exc:      # --help, or a flag tyro could not parse (it printed why)
        return exc.code if isinstance(exc.code, int) else 2
    except (ConfigError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except TrainingStopped as exc:
        return 128 + exc.signum
    except (TrainingFailed, WorkerError) as exc:    # WorkerError: before the first iteration, nothing to save
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0
