"""``python -m taichi_swim.evaluate``: run a trained policy (the course assignment's ``test_policy``).

Loads ``final.pt`` (or ``ckpt_{N:06d}.pt`` with ``--iter N``) from ``--load-dir`` and prints the mean/std episode
return plus task metrics when the env reports them per step: ``info["head_above_water"]`` (mean = fraction of
steps), ``info["head_height"]`` (head centre above the local surface, m; negative under water) and
``info["forward_velocity"]`` (m/s).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from taichi_swim.envs.make import UnknownEnvError, make_env
from taichi_swim.train.checkpoint import CheckpointError, CheckpointManager, load_checkpoint
from taichi_swim.train.config import CONTROL_MODES, ConfigError, TrainConfig, init_taichi
from taichi_swim.train.episodes import EpisodeStats, sum_means, to_numpy
from taichi_swim.train.networks import GaussianActor
from taichi_swim.train.normalization import ObsNormalizer
from taichi_swim.train.rollout import get_autoreset_mode

METRICS = ("head_above_water", "head_height", "forward_velocity")


@torch.no_grad()
def evaluate_policy(env, actor: GaussianActor, normalizer: ObsNormalizer, num_trajs: int, deterministic: bool = True,
                    seed: int | None = None, max_steps: int = 1_000_000) -> dict:
    """Run ``num_trajs`` complete episodes in the vector ``env`` (spread evenly over its envs).

    Returns ``return_mean``, ``return_std``, ``length_mean``, ``returns`` (list) and, when the env's info has them,
    the per-step means of ``METRICS``. The normaliser is not updated. ``max_steps`` (vector steps) guards against
    envs that never end an episode.
    """
    n = env.num_envs
    mode = get_autoreset_mode(env)
    quota = np.array([num_trajs // n + (i < num_trajs % n) for i in range(n)])
    finished = np.zeros(n, dtype=np.int64)
    pending = np.zeros(n, dtype=bool)
    episodes = EpisodeStats(n, keys=METRICS)
    policy = numpy_policy(actor, normalizer, env.single_action_space, deterministic, seed)
    obs, _ = env.reset(seed=seed)
    for _ in range(max_steps):
        if len(episodes.returns) >= num_trajs:
            break
        obs, reward, term, trunc, info = env.step(policy(to_numpy(obs)))
        done = episodes.update(reward, term, trunc, info, valid=~pending & (finished < quota))
        finished += done
        pending = done if mode == AutoresetMode.NEXT_STEP else np.zeros(n, dtype=bool)
    else:
        raise RuntimeError(f"evaluation did not finish {num_trajs} episodes within {max_steps} steps")
    returns, lengths, sums = episodes.pop()
    result = dict(num_trajs=len(returns), return_mean=float(np.mean(returns)), return_std=float(np.std(returns)),
                  length_mean=float(np.mean(lengths)), returns=returns)
    result.update(sum_means(sums))
    return result


def numpy_policy(actor: GaussianActor, normalizer: ObsNormalizer, action_space=None, deterministic: bool = True,
                 seed: int | None = 0):
    """Numpy policy ``obs (N, obs_dim) -> actions (N, act_dim)`` of a trained actor and its observation normaliser:
    the mean action, or (``deterministic=False``) a sample drawn with a private torch generator seeded by ``seed``;
    clipped to ``action_space`` (a single or batched Box) when given. The normaliser is not updated."""
    generator = torch.Generator()
    if seed is not None:
        generator.manual_seed(int(seed))
    obs_dim, act_dim = actor.init_kwargs["obs_dim"], actor.init_kwargs["act_dim"]
    if action_space is not None:
        low = np.asarray(action_space.low, np.float32).reshape(-1, act_dim)[0]
        high = np.asarray(action_space.high, np.float32).reshape(-1, act_dim)[0]

    @torch.no_grad()
    def policy(obs):
        mean = actor(normalizer(torch.as_tensor(np.asarray(obs), dtype=torch.float32).reshape(-1, obs_dim)))
        if not deterministic:
            mean = mean + actor.log_std.exp() * torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        action = mean.numpy()
        return action if action_space is None else np.clip(action, low, high)
    return policy


def format_evaluation(result: dict) -> str:
    """One line: return mean ± std over the episodes, mean length and task metrics."""
    text = (f"return {result['return_mean']:.3f} ± {result['return_std']:.3f} over {result['num_trajs']} episodes, "
            f"length {result['length_mean']:.1f}")
    if "head_above_water" in result:
        text += f", head above water {100 * result['head_above_water']:.1f}% of steps"
    if "head_height" in result:
        text += f", mean head height {result['head_height']:+.3f} m above the surface"
    if "forward_velocity" in result:
        text += f", forward velocity {result['forward_velocity']:.3f} m/s"
    return text


def load_policy(path) -> tuple[GaussianActor, ObsNormalizer, dict]:
    """Actor, observation normaliser and the run's config from a checkpoint file."""
    payload = load_checkpoint(path)
    actor = GaussianActor(**payload["actor_kwargs"])
    actor.load_state_dict(payload["actor"])
    normalizer = ObsNormalizer(payload["actor_kwargs"]["obs_dim"])
    normalizer.load_state_dict(payload["obs_normalizer"])
    return actor, normalizer, payload["config"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m taichi_swim.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--load-dir", default="trained-models", help="directory with the run's checkpoints")
    parser.add_argument("--iter", type=int, default=None, help="evaluate ckpt_{N:06d}.pt instead of final.pt")
    parser.add_argument("--non-det", action="store_true", help="sample actions instead of using the mean")
    parser.add_argument("--num-trajs", type=int, default=10, help="episodes to run")
    parser.add_argument("--num-envs", type=int, default=None, help="parallel envs (default: min(num-trajs, 16))")
    parser.add_argument("--env-name", default=None, help="gymnasium id (default: the one the policy was trained on)")
    parser.add_argument("--using-torque-ctrl", type=int, choices=(0, 1), default=None,
                        help="1: control_mode torque, 0: position (default: as in training; the water model "
                             "and env options are always those of training)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the env resets")
    args = parser.parse_args(argv)
    if args.num_trajs < 1:
        parser.error(f"--num-trajs must be >= 1, got {args.num_trajs}")
    ckpts = CheckpointManager(args.load_dir)
    path = ckpts.final if args.iter is None else ckpts.path(args.iter)
    try:
        actor, normalizer, config = load_policy(path)
        run = TrainConfig.from_saved(config).run    # env, control mode, water, env options and precision of training
        run = dataclasses.replace(run, env_name=args.env_name or run.env_name,
                                  control_mode=CONTROL_MODES.get(args.using_torque_ctrl, run.control_mode))
        init_taichi(run.precision)
        env = make_env(run.env_name, args.num_envs or min(args.num_trajs, 16), run.env_kwargs)
    except (CheckpointError, ConfigError, UnknownEnvError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    result = evaluate_policy(env, actor, normalizer, args.num_trajs, deterministic=not args.non_det, seed=args.seed)
    env.close()
    print(f"{path} ({'stochastic' if args.non_det else 'deterministic'}) on {run.env_name}: "
          f"{format_evaluation(result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
