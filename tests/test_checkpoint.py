"""Checkpoints (round trip, damaged files, atomic saves), --resume, and the training CLI end to end."""
import csv
import json
import os
import shutil
import signal
import sys
import types

import gymnasium as gym
import numpy as np
import pytest
import torch

import toy_envs
from taichi_swim.evaluate import main as evaluate_main
from taichi_swim.train.__main__ import StopRequest, main
from taichi_swim.train.checkpoint import (CheckpointError, CheckpointManager, load_checkpoint, make_payload,
                                          save_checkpoint, set_rng_state)
from taichi_swim.train.config import build_parser
from taichi_swim.train.logging_utils import RunLogger, record_video
from taichi_swim.train.ppo import PPO, PPOConfig

torch.set_num_threads(1)

# 128 env steps per iteration in both phases: 8 envs x 16 steps (PPO rollout and SHAC window).
TINY = ["--algo", "hybrid", "--env-name", toy_envs.POINT_MASS_ID, "--num-processes", "8", "--num-steps", "16", "--horizon", "16",
        "--num-mini-batch", "2", "--ppo-epoch", "2", "--critic-iterations", "2", "--eval-episodes", "4",
        "--no-progress", "--no-tensorboard"]


def _ppo(seed=0):
    env = gym.make_vec(toy_envs.POINT_MASS_ID, num_envs=4)
    return PPO(env, PPOConfig(num_envs=4, num_steps=8, num_mini_batch=2, ppo_epoch=1, seed=seed))


def _csv_steps(path):
    with open(path, newline="") as f:
        return [int(row["env_steps"]) for row in csv.DictReader(f)]


def test_round_trip_is_bit_identical(tmp_path):
    ppo = _ppo()
    ppo.train_iteration()
    path = CheckpointManager(tmp_path).save(ppo, {"algo": "ppo", "hidden_sizes": (64, 64)})
    assert path.name == "ckpt_000001.pt" and (tmp_path / "latest.pt").is_file()
    expected_rand = torch.rand(3)
    payload = load_checkpoint(path)
    assert payload["global_step"] == 32 and payload["config"]["hidden_sizes"] == [64, 64]

    other = _ppo(seed=1)
    other.load_state_dict(payload["trainer"])
    set_rng_state(payload["rng"])
    torch.testing.assert_close(torch.rand(3), expected_rand, rtol=0, atol=0)
    # (the reward normaliser's running returns restart with the env reset on load; its statistics do not)
    for a, b in ((ppo.actor, other.actor), (ppo.critic, other.critic), (ppo.obs_normalizer, other.obs_normalizer),
                 (ppo.reward_normalizer.rms, other.reward_normalizer.rms)):
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert other.optimizer.state_dict()["state"].keys() == ppo.optimizer.state_dict()["state"].keys()
    assert all(torch.equal(s["exp_avg"], ppo.optimizer.state_dict()["state"][k]["exp_avg"])
               for k, s in other.optimizer.state_dict()["state"].items())
    assert (other.global_step, other.iteration) == (ppo.global_step, ppo.iteration)


def test_damaged_files_raise_and_good_checkpoint_survives(tmp_path, monkeypatch):
    ppo = _ppo()
    manager = CheckpointManager(tmp_path)
    good = manager.save(ppo, {})
    good_bytes = good.read_bytes()

    damaged = {"truncated.pt": good_bytes[: len(good_bytes) // 2], "garbage.pt": b"not a checkpoint at all"}
    for name, data in damaged.items():
        (tmp_path / name).write_bytes(data)
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    save_checkpoint(tmp_path / "future.pt", make_payload(ppo, {}) | {"version": 99})
    torch.save({"format": "x", "obj": torch.nn.Linear(1, 1)}, tmp_path / "pickled.pt")  # not weights_only-safe
    for name, what in [("truncated.pt", "unreadable"), ("garbage.pt", "unreadable"), ("foreign.pt", "wrong format"),
                       ("future.pt", "unsupported version"), ("pickled.pt", "unreadable"), ("missing.pt", "no such")]:
        with pytest.raises(CheckpointError, match=what) as info:
            load_checkpoint(tmp_path / name)
        assert str(tmp_path / name) in str(info.value)

    ppo.train_iteration()

    def failing_fsync(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    with pytest.raises(OSError, match="disk full"):
        manager.save(ppo, {})
    monkeypatch.undo()
    assert good.read_bytes() == good_bytes and manager.latest.read_bytes() == good_bytes
    assert not list(tmp_path.glob(".*.tmp")) and not manager.path(1).exists()
    assert load_checkpoint(manager.latest)["global_step"] == 0


def test_cli_defaults_write_all_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    # hybrid (SHAC then PPO) on the differentiable toy env
    assert main(TINY + ["--save-dir", str(out), "--num-env-steps", "512", "--pretrain-steps", "256",
                        "--checkpoint-every", "2", "--tensorboard"]) == 0
    for name in ("console_output.log", "progress.csv", "learning_curve.png", "final.pt", "latest.pt",
                 "ckpt_000004.pt"):
        assert (out / name).is_file(), name
    assert list((out / "tb").iterdir())
    log = (out / "console_output.log").read_text()
    assert "[shac] it 1" in log and "[ppo] it 4" in log and "deterministic evaluation: return" in log
    assert "deterministic evaluation" in capsys.readouterr().out
    with open(out / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["algo"] for r in rows] == ["shac", "shac", "ppo", "ppo"]
    assert [int(r["env_steps"]) for r in rows] == [128, 256, 384, 512]
    assert {"fps", "lr", "wall_time", "reward_dist", "reward_ctrl", "episode_return", "policy_loss",
            "actor_grad_norm"} <= set(rows[0]) | set(rows[-1])
    payload = load_checkpoint(out / "final.pt")
    assert payload["algo"] == "hybrid" and payload["global_step"] == 512
    assert payload["config"]["num_envs"] == 8 and payload["config"]["algo"] == "hybrid"

    assert evaluate_main(["--load-dir", str(out), "--iter", "2", "--num-trajs", "3", "--non-det"]) == 0
    printed = capsys.readouterr().out
    assert "ckpt_000002.pt (stochastic)" in printed and "over 3 episodes" in printed and "head above water" in printed
    assert evaluate_main(["--load-dir", str(out), "--iter", "3"]) == 2
    assert "ckpt_000003.pt: no such file" in capsys.readouterr().err


@pytest.mark.parametrize("interrupted_at", [1, 3])  # during SHAC pretraining / during PPO fine-tuning
def test_resume_continues_from_latest_checkpoint(tmp_path, capsys, interrupted_at):
    out = tmp_path / "run"
    args = TINY + ["--save-dir", str(out), "--pretrain-steps", "256", "--checkpoint-every", "1"]
    assert main(args + ["--num-env-steps", "512"]) == 0
    # simulate a crash right after iteration `interrupted_at`: its checkpoint is the latest one
    shutil.copyfile(out / f"ckpt_{interrupted_at:06d}.pt", out / "latest.pt")
    (out / "final.pt").unlink()
    saved = load_checkpoint(out / "latest.pt")
    assert saved["global_step"] == 128 * interrupted_at
    capsys.readouterr()
    # only the budget is given again: everything else comes from the checkpoint's config
    assert main(["--resume", "--save-dir", str(out), "--num-env-steps", "768", "--no-progress"]) == 0
    assert f"resumed from {out / 'latest.pt'} at step {128 * interrupted_at}" in capsys.readouterr().out
    assert _csv_steps(out / "progress.csv") == [128, 256, 384, 512, 640, 768]
    final = load_checkpoint(out / "final.pt")
    assert final["global_step"] == 768 and final["iteration"] == 6 and final["config"]["num_envs"] == 8
    assert final["trainer"]["phase"] == "ppo"

    before = {k: v.clone() for k, v in final["actor"].items()}
    assert main(["--resume", "--save-dir", str(out), "--no-progress"]) == 0  # budget reached: nothing to do
    again = load_checkpoint(out / "final.pt")
    assert again["global_step"] == 768 and all(torch.equal(before[k], again["actor"][k]) for k in before)


def test_sigterm_stops_at_the_iteration_end_with_a_checkpoint_and_resume_continues(tmp_path, monkeypatch):
    out = tmp_path / "run"
    log = RunLogger.log

    def log_then_signal(self, metrics):
        log(self, metrics)
        if metrics["env_steps"] == 384:         # during PPO fine-tuning (SHAC: 256 steps)
            os.kill(os.getpid(), signal.SIGTERM)
    monkeypatch.setattr(RunLogger, "log", log_then_signal)
    args = TINY + ["--save-dir", str(out), "--pretrain-steps", "256", "--checkpoint-every", "0",
                   "--num-env-steps", "768"]
    assert main(args) == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL        # the handler is removed again
    assert load_checkpoint(out / "latest.pt")["global_step"] == 384 and not (out / "final.pt").exists()
    assert f"SIGTERM at step 384: saved {out / 'latest.pt'}" in (out / "console_output.log").read_text()
    monkeypatch.setattr(RunLogger, "log", log)
    assert main(["--resume", "--save-dir", str(out), "--no-progress"]) == 0
    assert _csv_steps(out / "progress.csv") == [128, 256, 384, 512, 640, 768]
    assert load_checkpoint(out / "final.pt")["global_step"] == 768


def test_a_second_signal_stops_at_once_and_an_ignored_sigint_stays_ignored():
    # Python's own SIGINT handler first: a test process started as a shell's background job inherits SIGINT ignored
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with StopRequest() as stop:
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.signum == signal.SIGINT
            with pytest.raises(KeyboardInterrupt):
                os.kill(os.getpid(), signal.SIGINT)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with StopRequest():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_bad_settings_fail_before_running(tmp_path, capsys):
    out = tmp_path / "run"

    def error(argv):
        assert main(argv + ["--save-dir", str(out)]) == 2
        return capsys.readouterr().err

    assert "num_env_steps must be a positive integer, got -5" in error(TINY + ["--num-env-steps", "-5"])
    assert "pretrain_steps" in error(TINY + ["--num-env-steps", "100", "--pretrain-steps", "200"])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"num_steps": 8, "learning_rate": 1e-3}))
    assert "unknown key 'learning_rate'" in error(["--config", str(bad)])
    bad.write_text(json.dumps({"algo": "sac"}))
    assert "algo must be one of ['ppo', 'grad', 'hybrid'], got 'sac'" in error(["--config", str(bad)])
    toml = tmp_path / "bad.toml"
    toml.write_text('num-steps = "many"\n')
    assert "key 'num_steps' expects int" in error(["--config", str(toml)])
    assert "latest.pt: no such file" in error(["--resume"])
    assert not out.exists()
    err = error(TINY + ["--algo", "grad", "--env-name", toy_envs.POINT_MASS_SYNC_ID])
    assert "algo 'grad' needs a differentiable env" in err and "diff_step" in err
    assert not (out / "console_output.log").exists()
    with pytest.raises(SystemExit):
        main(["--algo", "sac"])
    assert "invalid choice: 'sac'" in capsys.readouterr().err


def test_config_file_video_hook_and_help(tmp_path, caplog, monkeypatch):
    calls = []
    fake = types.ModuleType("taichi_swim.video")
    fake.record_video = lambda env_id, env_kwargs, policy, path: calls.append((env_id, env_kwargs, policy, path))
    monkeypatch.setitem(sys.modules, "taichi_swim.video", fake)
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('algo = "ppo"\nnum_processes = 4\nnum-steps = 8\nnum_env_steps = 128\nhidden_sizes = [16]\n')
    out = tmp_path / "run"
    assert main(["--config", str(cfg), "--num-steps", "16", "--save-dir", str(out), "--env-name",
                 toy_envs.POINT_MASS_ID, "--no-progress", "--no-tensorboard", "--eval-episodes", "0",
                 "--video-every", "2", "--using-torque-ctrl", "1"]) == 0
    payload = load_checkpoint(out / "final.pt")
    assert payload["config"]["num_steps"] == 16 and payload["config"]["num_envs"] == 4  # flag beats file
    assert payload["actor_kwargs"]["hidden_sizes"] == [16] and payload["global_step"] == 128
    [(env_id, env_kwargs, policy, path)] = calls
    assert env_id == toy_envs.POINT_MASS_ID and env_kwargs == {"control_mode": "torque"}
    assert path == out / "videos" / "iter_000002.mp4"
    action = policy(np.full((3, 2), 100.0, np.float32))
    assert action.shape == (3, 2) and np.abs(action).max() <= 1.0

    for module in ("taichi_swim.video", "taichi_swim.render.encoder"):
        monkeypatch.setitem(sys.modules, module, None)  # makes the import fail
    assert not record_video(toy_envs.POINT_MASS_ID, {}, policy, tmp_path / "v.mp4")
    assert "video recording skipped" in caplog.text
    text = build_parser().format_help()
    assert "rollout length per environment" in text and "--num-processes" in text and "--using-torque-ctrl" in text


def test_humanoid_float_trains_with_torque_control_unless_told_otherwise():
    from taichi_swim.train.config import DEFAULT_ENV, parse_args, settings_from_saved

    assert parse_args([]).env_kwargs["control_mode"] == "torque"
    assert parse_args(["--using-torque-ctrl", "0"]).env_kwargs["control_mode"] == "position"
    toy = parse_args(["--env-name", toy_envs.POINT_MASS_ID])
    assert toy.run.using_torque_ctrl is None and "control_mode" not in toy.env_kwargs
    saved = parse_args([]).flat
    assert saved["using_torque_ctrl"] == 1 and settings_from_saved(saved).env_kwargs["control_mode"] == "torque"
    # a run saved before the torque default stored None: it trained on the env's default (position) control
    old = dict(saved, using_torque_ctrl=None, water="flat", env_name=DEFAULT_ENV)
    assert settings_from_saved(old).env_kwargs == {"water": "flat"}


@pytest.mark.parametrize("algo", ["ppo", "grad", "hybrid"])
def test_resume_restores_every_sections_settings_and_flags_override_them(tmp_path, algo):
    """num_env_steps has different defaults in PPO and SHAC: a resumed run gets both back; a flag on resume sets
    a shared key in every section."""
    import dataclasses
    from taichi_swim.train.config import parse_args, settings_from_saved

    first = parse_args(["--algo", algo, "--save-dir", str(tmp_path)])
    sections = lambda s: [dataclasses.asdict(getattr(s, name)) for name in ("run", "ppo", "shac", "hybrid")]
    assert (first.ppo.num_env_steps, first.shac.num_env_steps) == (2_500_000, 1_000_000)
    assert sections(settings_from_saved(first.flat)) == sections(first)
    payload = make_payload(_ppo(), first.flat)
    save_checkpoint(CheckpointManager(tmp_path).latest, payload)
    assert sections(parse_args(["--resume", "--save-dir", str(tmp_path)])) == sections(first)
    given = parse_args(["--resume", "--save-dir", str(tmp_path), "--num-env-steps", "500000",
                        "--no-stagger-episodes"])
    assert (given.ppo.num_env_steps, given.shac.num_env_steps) == (500_000, 500_000)
    assert not given.ppo.stagger_episodes and not given.shac.stagger_episodes


def test_env_workers_default_to_the_cores_for_taichi_swim_envs_and_are_refused_for_others():
    import os

    from taichi_swim.train.config import ConfigError, parse_args

    for algo in ("ppo", "grad", "hybrid"):      # SHAC runs its windows in the workers too
        assert parse_args(["--algo", algo]).run.env_workers == (os.cpu_count() or 1)
    assert parse_args(["--algo", "grad", "--env-workers", "1"]).run.env_workers == 1
    assert parse_args(["--env-name", toy_envs.POINT_MASS_ID]).run.env_workers == 1
    with pytest.raises(ConfigError, match="env_workers.*not a taichi_swim env"):
        parse_args(["--env-name", toy_envs.POINT_MASS_ID, "--env-workers", "2"])
