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
from taichi_swim.train.evaluation import evaluate_policy, format_evaluation, load_policy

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
    if args.num_envs is not None and args.num_envs < 1:
        parser.error(f"--num-envs must be >= 1, got {args.num_envs}")
    ckpts = CheckpointManager(args.load_dir)
    path = ckpts.final if args.iter is None else ckpts.path(args.iter)
    try:
        actor, normalizer, config = load_policy(path)
        run = TrainConfig.from_saved(config).run    # env, control mode, water, env options and precision of training
        if args.env_name is None:                   # an id read from the file is data: only registered ones
            require_registered(run.env_name, f"checkpoint {path}")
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
