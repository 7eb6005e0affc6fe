"""Evaluation of a trained policy: episodes of a deterministic (or sampled) actor in a vector env, the numpy
policy of an actor and its normaliser, and loading both from a checkpoint.

``info["head_above_water"]`` (mean = fraction of steps), ``info["head_height"]`` (head centre above the local
surface, m; negative under water), ``info["forward_velocity"]`` (m/s) and the high bar's
``info["step_reward_fraction"]`` (the step's reward / the maximum per-step reward) are averaged when the env
reports them.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from .checkpoint import CheckpointError, load_checkpoint, load_networks
from .episodes import EpisodeStats, sum_means, to_numpy
from .networks import GaussianActor
from .normalization import ObsNormalizer
from .rollout import get_autoreset_mode

METRICS = ("head_above_water", "head_height", "forward_velocity", "step_reward_fraction")


@torch.no_grad()
def evaluate_policy(env, actor: GaussianActor, normalizer: ObsNormalizer, num_trajs: int, deterministic: bool = True,
                    seed: int | None = None, max_steps: int = 1_000_000, options: dict | None = None) -> dict:
    """Run ``num_trajs`` complete episodes in the vector ``env`` (spread evenly over its envs).

    Returns ``return_mean``, ``return_std``, ``length_mean``, ``returns`` and ``lengths`` (lists) and, when the env's
    info has them,
    the per-step means of ``METRICS``. The normaliser is not updated. ``max_steps`` (vector steps) guards against
    envs that never end an episode. ``options`` go to the first reset (the bar's ``{"pose": k}``: with
    ``num_trajs`` = the env's ``num_envs`` every episode starts from pose k).
    """
    n = env.num_envs
    mode = get_autoreset_mode(env)
    quota = np.array([num_trajs // n + (i < num_trajs % n) for i in range(n)])
    finished = np.zeros(n, dtype=np.int64)
    pending = np.zeros(n, dtype=bool)
    episodes = EpisodeStats(n, keys=METRICS)
    policy = numpy_policy(actor, normalizer, env.single_action_space, deterministic, seed)
    obs, _ = env.reset(seed=seed, options=options)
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
                  length_mean=float(np.mean(lengths)), returns=returns, lengths=lengths)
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
    if "step_reward_fraction" in result:
        text += f", mean step reward {100 * result['step_reward_fraction']:.1f}% of the maximum"
    return text


def load_policy(path) -> tuple[GaussianActor, ObsNormalizer, dict]:
    """Actor, observation normaliser and the run's config from a checkpoint file."""
    payload = load_checkpoint(path)
    actor, _ = load_networks(payload, f"checkpoint {path}")
    normalizer = ObsNormalizer(actor.init_kwargs["obs_dim"])
    try:
        normalizer.load_state_dict(payload["obs_normalizer"])
    except (TypeError, ValueError, RuntimeError, KeyError) as exc:
        raise CheckpointError(f"checkpoint {path}: its observation normaliser does not fit the actor's "
                              f"observation size {actor.init_kwargs['obs_dim']}: {type(exc).__name__}") from None
    return actor, normalizer, payload["config"]


#: env options that randomise training (per-episode weight, the bar's handstand starts) and are off when a trained
#: policy is evaluated
TRAINING_ONLY_OPTIONS = ("mass_scale_range", "top_start_fraction")
#: the last part of the course handout's load dirs (``--load-dir trained_models/ppo``)
HANDOUT_ALGO_DIRS = ("ppo", "a2c", "acktr", "shac", "hybrid", "grad")


def evaluation_env_kwargs(train_kwargs: dict, env_options=None, mass_scale: float | None = None) -> dict:
    """Env kwargs for running a policy trained with ``train_kwargs``: the training env's without its per-episode
    randomisation (``TRAINING_ONLY_OPTIONS``), then ``env_options`` (a dict, or a JSON object as a string), then
    ``mass_scale``. ``ValueError`` for options that are not a JSON object."""
    kwargs = {k: v for k, v in train_kwargs.items() if k not in TRAINING_ONLY_OPTIONS}
    if isinstance(env_options, str):
        try:
            env_options = json.loads(env_options)
        except json.JSONDecodeError as exc:
            raise ValueError(f"--env-options: not valid JSON ({exc})") from None
    if env_options is not None and not isinstance(env_options, dict):
        raise ValueError(f"--env-options must be a JSON object, got {env_options!r}")
    kwargs.update(env_options or {})
    if mass_scale is not None:
        kwargs["mass_scale"] = float(mass_scale)
    return kwargs


def resolve_load_dir(load_dir) -> Path:
    """The run directory a ``--load-dir`` names: itself, or, in the course handout's layout ``<save-dir>/<algo>``
    (``trained_models/ppo``) when that holds no checkpoint, ``<save-dir>``, where ``python -m taichi_swim.train
    --save-dir <save-dir>`` writes them."""
    path = Path(load_dir)

    def has_checkpoints(d: Path) -> bool:
        return d.is_dir() and any(d.glob("*.pt"))
    if not has_checkpoints(path) and path.name in HANDOUT_ALGO_DIRS and has_checkpoints(path.parent):
        return path.parent
    return path
