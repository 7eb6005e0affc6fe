"""``python -m taichi_swim.evaluate``: run a trained policy (the course assignment's ``test_policy``).

Loads ``final.pt`` (or ``ckpt_{N:06d}.pt`` with ``--iter N``) from ``--load-dir`` and prints the mean/std episode
return plus the task metrics the env reports (``taichi_swim.train.evaluation``).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys

from taichi_swim.envs.make import UnknownEnvError, make_env, require_registered
from taichi_swim.train.checkpoint import CheckpointError, CheckpointManager
from taichi_swim.train.config import CONTROL_MODES, ConfigError, TrainConfig, init_taichi
from taichi_swim.train.evaluation import (evaluate_policy, evaluation_env_kwargs, format_evaluation, load_policy,
                                          numpy_policy, resolve_load_dir)

def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m taichi_swim.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--load-dir", default="trained-models",
                        help="directory with the run's checkpoints (the handout's <save-dir>/ppo finds <save-dir>)")
    parser.add_argument("--iter", type=int, default=None, help="evaluate ckpt_{N:06d}.pt instead of final.pt")
    parser.add_argument("--non-det", type=int, choices=(0, 1), nargs="?", const=1, default=0,
                        help="1 (or bare flag): sample actions; 0: use the mean (deterministic) [default: 0]")
    parser.add_argument("--num-trajs", type=int, default=10, help="episodes to run")
    parser.add_argument("--num-envs", type=int, default=None, help="parallel envs (default: min(num-trajs, 16))")
    parser.add_argument("--env-name", default=None, help="gymnasium id (default: the one the policy was trained on)")
    parser.add_argument("--using-torque-ctrl", type=int, choices=(0, 1), default=None,
                        help="1: control_mode torque, 0: position (default: as in training)")
    parser.add_argument("--water", choices=("grid", "flat", "assignment"), default=None,
                        help="water model (default: as in training)")
    parser.add_argument("--env-options", default=None,
                        help='env kwargs over the training ones, a JSON object, e.g. \'{"mass_scale": 1.05}\' '
                             "(the training's per-episode weight randomisation is always off)")
    parser.add_argument("--mass-scale", type=float, default=None,
                        help="body weight scale (1.05: the handout's +5 %% weight; default: as in training)")
    parser.add_argument("--render", type=int, choices=(0, 1), nargs="?", const=1, default=0,
                        help="1: play the episodes one by one in a window (where no display exists: write them "
                             "to <load-dir>/render.mp4 and say so)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the env resets")
    args = parser.parse_args(argv)
    if args.num_trajs < 1:
        parser.error(f"--num-trajs must be >= 1, got {args.num_trajs}")
    if args.num_envs is not None and args.num_envs < 1:
        parser.error(f"--num-envs must be >= 1, got {args.num_envs}")
    load_dir = resolve_load_dir(args.load_dir)
    ckpts = CheckpointManager(load_dir)
    path = ckpts.final if args.iter is None else ckpts.path(args.iter)
    try:
        actor, normalizer, config = load_policy(path)
        run = TrainConfig.from_saved(config).run    # env, control mode, water, env options and precision of training
        if args.env_name is None:                   # an id read from the file is data: only registered ones
            require_registered(run.env_name, f"checkpoint {path}")
        run = dataclasses.replace(run, env_name=args.env_name or run.env_name,
                                  control_mode=CONTROL_MODES.get(args.using_torque_ctrl, run.control_mode),
                                  water=args.water or run.water)
        init_taichi(run.precision)
        kwargs = evaluation_env_kwargs(run.env_kwargs, args.env_options, args.mass_scale)
        if args.render:
            return _render(args, run.env_name, kwargs, actor, normalizer, load_dir / "render.mp4")
        env = make_env(run.env_name, args.num_envs or min(args.num_trajs, 16), kwargs)
    except (CheckpointError, ConfigError, UnknownEnvError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    result = evaluate_policy(env, actor, normalizer, args.num_trajs, deterministic=not args.non_det, seed=args.seed)
    env.close()
    print(f"{path} ({'stochastic' if args.non_det else 'deterministic'}) on {run.env_name} {kwargs}: "
          f"{format_evaluation(result)}")
    return 0


def _render(args, env_id: str, kwargs: dict, actor, normalizer, fallback) -> int:
    """``--render 1``: the episodes one after the other in a live window, or in the video file ``fallback``."""
    from taichi_swim.video import make_video_env, show_episodes

    probe = make_video_env(env_id, kwargs)          # the policy's action bounds (and a check of the env options)
    policy = numpy_policy(actor, normalizer, probe.single_action_space, deterministic=not args.non_det,
                          seed=args.seed)
    probe.close()
    result = show_episodes(env_id, kwargs, policy, args.num_trajs, fallback,
                           seed=0 if args.seed is None else args.seed)
    head = result["head_above_water"]
    where = "in the window" if result["path"] is None else f"to {result['path']}"
    print(f"rendered {len(result['returns'])} episodes ({result['frames']} frames) {where}: return "
          f"{result['return']:.3f}" + ("" if head is None else f", head above water {100 * head:.1f}% of steps"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
