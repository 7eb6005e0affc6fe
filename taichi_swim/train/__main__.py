"""``python -m taichi_swim.train``: train a policy with PPO, SHAC (``--algo grad``) or SHAC-then-PPO (hybrid).

Runs with no arguments (hybrid: SHAC, then PPO; torque control; on ``taichi_swim/HumanoidFloat-v0``); ``--help``
lists every setting. Writes to ``--save-dir``: ``ckpt_{iter:06d}.pt``, ``latest.pt``, ``final.pt``,
``console_output.log``, ``progress.csv``, ``tb/`` and ``learning_curve.png``; ends with a deterministic evaluation
of the final policy.
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch

from taichi_swim.evaluate import evaluate_policy, format_evaluation

from .checkpoint import CheckpointError, CheckpointManager, load_checkpoint, set_rng_state
from .config import ConfigError, Settings, make_env, parse_args
from .hybrid import Hybrid
from .logging_utils import RunLogger, record_video
from .ppo import PPO
from .shac import SHAC, as_differentiable


def build_trainer(settings: Settings, env):
    """``PPO``, ``SHAC`` or ``Hybrid`` for ``settings.run.algo``; ``ConfigError`` if grad/hybrid get a plain env."""
    algo = settings.run.algo
    if algo in ("grad", "hybrid"):
        try:
            as_differentiable(env)
        except TypeError as exc:
            raise ConfigError(f"algo {algo!r} needs a differentiable env, but {settings.run.env_name!r} is not: "
                              f"{exc}. Use --algo ppo for this env.") from exc
    if algo == "ppo":
        return PPO(env, settings.ppo)
    if algo == "grad":
        return SHAC(env, settings.shac)
    run = settings.run
    ppo_env_factory = None
    if run.env_workers > 1 or env.num_envs != settings.ppo.num_envs:
        def ppo_env_factory():
            return make_env(run.env_name, settings.ppo.num_envs, settings.env_kwargs, workers=run.env_workers)
    return Hybrid(env, settings.shac, settings.ppo, settings.hybrid, ppo_env_factory)


def make_policy(actor, obs_normalizer, action_space):
    """Deterministic numpy policy ``obs (N, obs_dim) -> actions (N, act_dim)`` clipped to ``action_space``."""
    def policy(obs):
        obs = torch.as_tensor(np.asarray(obs), dtype=torch.float32).reshape(-1, actor.init_kwargs["obs_dim"])
        action = actor.act(obs_normalizer(obs), deterministic=True).numpy()
        return np.clip(action, action_space.low, action_space.high)
    return policy


def init_taichi(precision: str | None, threads: int | None, default_threads: int | None = None) -> None:
    """Initialise Taichi through ``taichi_swim.runtime``; an existing set-up is only changed by explicit settings.

    ``default_threads`` is the thread count of a new set-up when ``threads`` is unset (None: all cores)."""
    from taichi_swim import runtime

    current = runtime.current()
    if current is not None and precision is None and threads is None:
        return
    base = current or runtime.RuntimeConfig(**({} if default_threads is None else {"num_threads": default_threads}))
    wanted = dataclasses.replace(base, precision=precision or base.precision,
                                 num_threads=base.num_threads if threads is None else threads)
    runtime.init(**dataclasses.asdict(wanted))


def train(settings: Settings) -> dict:
    """Run training as configured; returns the final deterministic evaluation (empty if ``eval_episodes`` is 0)."""
    run = settings.run
    torch.set_num_threads(run.threads or 1)
    # SHAC's differentiable kernels run their loops on the calling thread; a thread pool only adds hand-offs
    init_taichi(run.precision, run.threads, default_threads=None if run.algo == "ppo" else 1)
    if run.algo == "ppo":
        env = make_env(run.env_name, settings.ppo.num_envs, settings.env_kwargs, workers=run.env_workers)
    else:   # SHAC steps the differentiable env in this process; the hybrid's PPO phase may get its own env
        num_envs = settings.hybrid.pretrain_num_envs if run.algo == "hybrid" else None
        env = make_env(run.env_name, num_envs or settings.ppo.num_envs, settings.env_kwargs)
    trainer = build_trainer(settings, env)
    ckpts = CheckpointManager(run.save_dir)
    resumed_from = None
    if settings.resume:
        payload = load_checkpoint(ckpts.latest)
        trainer.load_state_dict(payload["trainer"])
        set_rng_state(payload["rng"])
        resumed_from = trainer.global_step
    with RunLogger(run.save_dir, settings.num_env_steps, start_step=resumed_from or 0, log_interval=run.log_interval,
                   progress=run.progress, tensorboard=run.tensorboard) as logger:
        shac_envs = f", SHAC phase {env.num_envs} in-process" if env.num_envs != settings.ppo.num_envs else ""
        logger.print(f"algo {run.algo} | env {run.env_name} {settings.env_kwargs} | num_envs {settings.ppo.num_envs}"
                     f"{shac_envs} "
                     f"({run.env_workers} env worker{'s' if run.env_workers > 1 else ''}) | "
                     f"num_env_steps {settings.num_env_steps} | save_dir {run.save_dir}")
        if resumed_from is not None:
            logger.print(f"resumed from {ckpts.latest} at step {trainer.global_step}, iteration {trainer.iteration}")

        def callback(_phase_trainer, metrics):
            logger.log(metrics)
            it = trainer.iteration
            if run.checkpoint_every and it % run.checkpoint_every == 0:
                ckpts.save(trainer, settings.flat)
            if run.video_every and it % run.video_every == 0:
                record_video(run.env_name, settings.env_kwargs,
                             make_policy(trainer.actor, trainer.obs_normalizer, env.single_action_space),
                             Path(run.save_dir) / "videos" / f"iter_{it:06d}.mp4")

        try:
            trainer.learn(callback)
        finally:
            if isinstance(trainer, Hybrid):
                trainer.close()
        logger.print(f"saved {ckpts.save_final(trainer, settings.flat)} at step {trainer.global_step}")
        result = {}
        if run.eval_episodes > 0:
            result = evaluate_policy(env, trainer.actor, trainer.obs_normalizer, run.eval_episodes,
                                     deterministic=True, seed=settings.ppo.seed + 10_000)
            logger.print("deterministic evaluation: " + format_evaluation(result))
        logger.print(f"learning curve: {logger.plot()}")
    env.close()
    return result


def main(argv=None) -> int:
    """CLI entry point; returns the exit status (2 with ``error: ...`` on stderr for invalid settings)."""
    try:
        train(parse_args(argv))
    except (ConfigError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
