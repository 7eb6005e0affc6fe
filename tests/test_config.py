"""Settings of the training CLI (``taichi_swim.train.config``): flags, aliases, files, resumed checkpoints, help."""
import dataclasses
import os

import pytest

import toy_envs
from taichi_swim.train.checkpoint import CheckpointManager, make_payload, save_checkpoint
from taichi_swim.train.config import (DEFAULT_ENV, ConfigError, PPOSettings, RunConfig,
                                      TrainConfig, parse_args, read_config_file)

HANDOUT = ["--env-name", DEFAULT_ENV, "--num-steps", "300", "--num-processes", "64", "--lr", "3e-4",
           "--entropy-coef", "0", "--ppo-epoch", "10", "--num-mini-batch", "32", "--num-env-steps", "5000000",
           "--use-linear-lr-decay", "--clip-param", "0.2", "--save-dir", "trained-models-swim-1st-trial",
           "--seed", "12345", "--using-torque-ctrl", "1"]


def _sections(cfg):
    return [dataclasses.asdict(getattr(cfg, name)) for name in ("run", "ppo", "shac", "hybrid")]


class _Trainer:
    """The least a checkpoint needs from a trainer."""

    def __init__(self):
        from taichi_swim.train.networks import Critic, GaussianActor
        from taichi_swim.train.normalization import ObsNormalizer

        self.algo, self.global_step, self.iteration = "ppo", 0, 0
        self.actor, self.critic, self.obs_normalizer = GaussianActor(2, 2, (8,)), Critic(2, (8,)), ObsNormalizer(2)

    def state_dict(self):
        return {}


def test_the_course_assignments_command_line_works_as_typed():
    cfg = parse_args(HANDOUT)
    run, ppo = cfg.run, cfg.ppo
    assert (run.env_name, run.num_envs, run.num_env_steps, run.save_dir, run.seed) == (
        DEFAULT_ENV, 64, 5_000_000, "trained-models-swim-1st-trial", 12345)
    assert run.control_mode == "torque"
    assert run.env_kwargs == {"control_mode": "torque"}
    assert (ppo.num_steps, ppo.lr, ppo.entropy_coef, ppo.ppo_epoch, ppo.num_mini_batch, ppo.clip_param) == (
        300, 3e-4, 0.0, 10, 32, 0.2)
    # the run-wide settings reach the trainers' configs
    assert (ppo.num_envs, ppo.num_env_steps, ppo.seed, ppo.use_linear_lr_decay) == (64, 5_000_000, 12345, True)
    assert (cfg.shac.num_envs, cfg.shac.num_env_steps, cfg.shac.seed) == (64, 5_000_000, 12345)
    off = parse_args(["--no-use-linear-lr-decay"])
    assert not off.ppo.use_linear_lr_decay and not off.shac.use_linear_lr_decay
    assert parse_args(["--using-torque-ctrl", "0"]).run.env_kwargs["control_mode"] == "position"
    assert parse_args(["--control-mode", "position"]).run.control_mode == "position"
    # the namespaced names set the same fields
    assert parse_args(["--ppo.num-steps", "8", "--ppo.lr", "1e-3", "--num-envs", "4"]).ppo.num_steps == 8


def test_algo_grad_is_another_name_for_shac():
    assert parse_args(["--algo", "grad"]).run.algo == "shac"
    assert parse_args(["--algo", "shac"]).run.algo == "shac"
    assert RunConfig(algo="grad").algo == "shac"


def test_humanoid_float_trains_with_torque_control_unless_told_otherwise():
    assert parse_args([]).run.env_kwargs["control_mode"] == "torque"
    assert parse_args(["--using-torque-ctrl", "0"]).run.env_kwargs["control_mode"] == "position"
    toy = parse_args(["--env-name", toy_envs.POINT_MASS_ID])
    assert toy.run.control_mode is None and "control_mode" not in toy.run.env_kwargs
    saved = parse_args([]).sections()
    assert TrainConfig.from_saved(saved).run.env_kwargs["control_mode"] == "torque"
    flat = dict(saved["run"], water="flat")
    assert TrainConfig.from_saved({"run": flat}).run.env_kwargs == {"control_mode": "torque", "water": "flat"}
    with pytest.raises(ConfigError, match="no 'run' section"):
        TrainConfig.from_saved(flat)         # settings stored flat, not per section


def test_swim_forward_gets_the_hybrids_longer_default_budget():
    forward = ["--env-name", "taichi_swim/HumanoidSwimForward-v0"]
    cfg = parse_args(forward)
    assert cfg.run.num_env_steps == cfg.ppo.num_env_steps == cfg.shac.num_env_steps == 8_000_000
    assert parse_args(forward + ["--algo", "ppo"]).run.num_env_steps == 2_500_000
    assert parse_args(forward + ["--num-env-steps", "500000"]).run.num_env_steps == 500_000
    assert parse_args([]).run.num_env_steps == 1_800_000


@pytest.mark.parametrize("algo", ["ppo", "shac", "hybrid"])
def test_resume_restores_every_sections_settings_and_flags_override_them(tmp_path, algo):
    """The checkpoint stores each section; a resumed run gets all of them back, a flag on resume overrides one."""
    first = parse_args(["--algo", algo, "--save-dir", str(tmp_path), "--ppo.no-stagger-episodes",
                        "--shac.horizon", "8", "--hybrid.pretrain-steps", "1024"])
    default_steps = {"ppo": 2_500_000, "shac": 1_000_000, "hybrid": 1_800_000}[algo]
    assert first.run.num_env_steps == first.ppo.num_env_steps == first.shac.num_env_steps == default_steps
    assert _sections(TrainConfig.from_saved(first.sections())) == _sections(first)
    save_checkpoint(CheckpointManager(tmp_path).latest, make_payload(_Trainer(), first.sections()))
    assert _sections(parse_args(["--resume", "--save-dir", str(tmp_path)])) == _sections(first)
    given = parse_args(["--resume", "--save-dir", str(tmp_path), "--num-env-steps", "500000",
                        "--shac.no-stagger-episodes"])
    assert (given.ppo.num_env_steps, given.shac.num_env_steps) == (500_000, 500_000)
    assert not given.ppo.stagger_episodes and not given.shac.stagger_episodes      # ppo's from the checkpoint
    assert given.shac.horizon == 8 and given.hybrid.pretrain_steps == 1024
    # precedence: defaults < resumed checkpoint < file < flags
    cfg = tmp_path / "cfg.json"
    cfg.write_text('{"seed": 7, "shac": {"horizon": 4}}')
    layered = parse_args(["--resume", "--save-dir", str(tmp_path), "--config", str(cfg), "--seed", "9"])
    assert (layered.run.seed, layered.shac.horizon, layered.hybrid.pretrain_steps) == (9, 4, 1024)


def test_config_files_are_namespaced_and_checked(tmp_path):
    path = tmp_path / "cfg.toml"
    path.write_text('algo = "ppo"\nnum-envs = 4\n[ppo]\nnum_steps = 8\nhidden_sizes = [16]\n')
    with pytest.raises(ConfigError, match="key 'ppo.hidden_sizes' is a run-wide setting"):
        parse_args(["--config", str(path)])
    path.write_text('algo = "ppo"\nnum_steps = 8\n')
    with pytest.raises(ConfigError, match="key 'num_steps' belongs in the 'ppo' table"):
        read_config_file(path)
    path.write_text('[run]\nalgo = "ppo"\nhidden_sizes = [16, 16]\n[ppo]\nnum_steps = 8\n'
                    '[hybrid]\npretrain_steps = 0\n')
    cfg = parse_args(["--config", str(path)])
    assert cfg.run.hidden_sizes == cfg.ppo.hidden_sizes == (16, 16) and cfg.ppo.num_steps == 8
    path.write_text('[ppo]\nnum_steps = -1\n')
    with pytest.raises(ConfigError, match="num_steps must be a positive integer, got -1"):
        parse_args(["--config", str(path)])


def test_env_workers_default_to_the_cores_for_taichi_swim_envs_and_are_refused_for_others():
    for algo in ("ppo", "shac", "hybrid"):      # SHAC runs its windows in the workers too
        assert parse_args(["--algo", algo]).run.env_workers == (os.cpu_count() or 1)
    assert parse_args(["--algo", "shac", "--env-workers", "1"]).run.env_workers == 1
    assert parse_args(["--env-name", toy_envs.POINT_MASS_ID]).run.env_workers == 1
    with pytest.raises(ConfigError, match="env_workers.*not a taichi_swim env"):
        parse_args(["--env-name", toy_envs.POINT_MASS_ID, "--env-workers", "2"])


def test_help_lists_every_flag_with_its_docstring(capsys):
    with pytest.raises(SystemExit) as info:
        parse_args(["--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    assert "rollout length per environment" in text and "--num-processes" in text and "--using-torque-ctrl" in text
    for flag in ("--env-name", "--num-env-steps", "--num-steps", "--lr", "--entropy-coef", "--ppo-epoch",
                 "--num-mini-batch", "--clip-param", "--use-linear-lr-decay", "--save-dir", "--seed",
                 "--shac.horizon", "--hybrid.pretrain-steps", "--config", "--resume"):
        assert flag in text, flag
    assert "README" not in text
    # the run-wide settings are not repeated in the sections
    assert "--ppo.seed" not in text and "--shac.num-envs" not in text
    assert {f.name for f in dataclasses.fields(PPOSettings)} >= {"seed", "num_envs"}
