"""``python -m taichi_swim.train`` end to end on the toy envs: outputs, --resume, signals, the video hook, evaluate."""
import csv
import os
import shutil
import signal
import time

import numpy as np
import pytest
import torch

import toy_envs
from taichi_swim.evaluate import main as evaluate_main
from taichi_swim.train.checkpoint import load_checkpoint
from taichi_swim.train.logging_utils import RunLogger
from taichi_swim.train.run import record_video
from taichi_swim.train.run import StopRequest, main

torch.set_num_threads(1)

# 128 env steps per iteration in both phases: 8 envs x 16 steps (PPO rollout and SHAC window).
TINY = ["--algo", "hybrid", "--env-name", toy_envs.POINT_MASS_ID, "--num-processes", "8", "--num-steps", "16",
        "--shac.horizon", "16", "--num-mini-batch", "2", "--ppo-epoch", "2", "--shac.critic-iterations", "2",
        "--eval-episodes", "4", "--no-progress", "--no-tensorboard"]


def _csv_steps(path):
    with open(path, newline="") as f:
        return [int(row["env_steps"]) for row in csv.DictReader(f)]


def test_cli_defaults_write_all_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    # hybrid (SHAC then PPO) on the differentiable toy env
    assert main(TINY + ["--save-dir", str(out), "--num-env-steps", "512", "--hybrid.pretrain-steps", "256",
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
    config = payload["config"]
    assert config["run"]["num_envs"] == 8 and config["run"]["algo"] == "hybrid"
    assert set(config) == {"run", "ppo", "shac", "hybrid", "ddpg", "a2c"} and config["hybrid"]["pretrain_steps"] == 256
    assert config["ppo"]["num_envs"] == config["shac"]["num_envs"] == 8      # the run-wide setting, copied

    assert evaluate_main(["--load-dir", str(out), "--iter", "2", "--num-trajs", "3", "--non-det"]) == 0
    printed = capsys.readouterr().out
    assert "ckpt_000002.pt (stochastic)" in printed and "over 3 episodes" in printed and "head above water" in printed
    assert evaluate_main(["--load-dir", str(out), "--iter", "3"]) == 2
    assert "ckpt_000003.pt: no such file" in capsys.readouterr().err


def test_algo_grad_is_shac(tmp_path):
    out = tmp_path / "run"
    args = TINY + ["--algo", "grad", "--save-dir", str(out), "--num-env-steps", "128", "--eval-episodes", "0"]
    assert main(args) == 0
    payload = load_checkpoint(out / "final.pt")
    assert payload["algo"] == "shac" and payload["config"]["run"]["algo"] == "shac"
    with open(out / "progress.csv", newline="") as f:
        assert [r["algo"] for r in csv.DictReader(f)] == ["shac"]


@pytest.mark.parametrize("interrupted_at", [1, 3])  # during SHAC pretraining / during PPO fine-tuning
def test_resume_continues_from_latest_checkpoint(tmp_path, capsys, interrupted_at):
    out = tmp_path / "run"
    args = TINY + ["--save-dir", str(out), "--hybrid.pretrain-steps", "256", "--checkpoint-every", "1"]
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
    assert final["global_step"] == 768 and final["iteration"] == 6 and final["config"]["run"]["num_envs"] == 8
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
    args = TINY + ["--save-dir", str(out), "--hybrid.pretrain-steps", "256", "--checkpoint-every", "0",
                   "--num-env-steps", "768"]
    assert main(args) == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL        # the handler is removed again
    assert load_checkpoint(out / "latest.pt")["global_step"] == 384 and not (out / "final.pt").exists()
    assert f"SIGTERM at step 384: saved {out / 'latest.pt'}" in (out / "console_output.log").read_text()
    monkeypatch.setattr(RunLogger, "log", log)
    assert main(["--resume", "--save-dir", str(out), "--no-progress"]) == 0
    assert _csv_steps(out / "progress.csv") == [128, 256, 384, 512, 640, 768]
    assert load_checkpoint(out / "final.pt")["global_step"] == 768


def test_a_second_signal_stops_at_once_and_an_ignored_sigint_stays_ignored(monkeypatch):
    # Python's own SIGINT handler first: a test process started as a shell's background job inherits SIGINT ignored
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    monkeypatch.setattr(StopRequest, "REPEAT_WINDOW", 0.2)
    try:
        with StopRequest() as stop:
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.signum == signal.SIGINT
            os.kill(os.getpid(), signal.SIGINT)      # the same request again at once (timeout -s INT's echo): ignored
            time.sleep(0.3)
            with pytest.raises(KeyboardInterrupt):
                os.kill(os.getpid(), signal.SIGINT)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with StopRequest():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_config_file_and_video_hook(tmp_path, caplog, monkeypatch):
    import taichi_swim.video

    calls = []
    monkeypatch.setattr(taichi_swim.video, "record_video",
                        lambda env_id, env_kwargs, policy, path: calls.append((env_id, env_kwargs, policy, path)))
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('algo = "ppo"\nnum_envs = 4\nnum_env_steps = 128\nhidden_sizes = [16]\n'
                   '[ppo]\nnum-steps = 8\n')
    out = tmp_path / "run"
    assert main(["--config", str(cfg), "--num-steps", "16", "--save-dir", str(out), "--env-name",
                 toy_envs.POINT_MASS_ID, "--no-progress", "--no-tensorboard", "--eval-episodes", "0",
                 "--video-every", "2", "--using-torque-ctrl", "1"]) == 0
    payload = load_checkpoint(out / "final.pt")
    assert payload["config"]["ppo"]["num_steps"] == 16 and payload["config"]["run"]["num_envs"] == 4  # flag beats file
    assert payload["actor_kwargs"]["hidden_sizes"] == [16] and payload["global_step"] == 128
    [(env_id, env_kwargs, policy, path)] = calls
    assert env_id == toy_envs.POINT_MASS_ID and env_kwargs == {"control_mode": "torque"}
    assert path == out / "videos" / "iter_000002.mp4"
    action = policy(np.full((3, 2), 100.0, np.float32))
    assert action.shape == (3, 2) and np.abs(action).max() <= 1.0

    def failing(*args):
        raise RuntimeError("no encoder")
    monkeypatch.setattr(taichi_swim.video, "record_video", failing)
    assert not record_video(toy_envs.POINT_MASS_ID, {}, policy, tmp_path / "v.mp4")
    assert "video recording to" in caplog.text and "RuntimeError: no encoder" in caplog.text


def test_bad_settings_fail_before_running(tmp_path, capsys):
    out = tmp_path / "run"

    def error(argv):
        assert main(argv + ["--save-dir", str(out)]) == 2
        return capsys.readouterr().err

    assert "num_env_steps must be a positive integer, got -5" in error(TINY + ["--num-env-steps", "-5"])
    err = error(TINY + ["--num-env-steps", "100", "--hybrid.pretrain-steps", "200"])
    assert err.startswith("error: ") and "pretrain_steps" in err
    bad = tmp_path / "bad.json"
    bad.write_text('{"ppo": {"num_steps": 8, "learning_rate": 1e-3}}')
    assert "error: config file" in (err := error(["--config", str(bad)])) and "unknown key 'ppo.learning_rate'" in err
    bad.write_text('{"algo": "sac"}')
    assert ("key 'algo' expects one of ['ppo', 'shac', 'hybrid', 'grad', 'ddpg', 'a2c'], got 'sac'"
            in error(["--config", str(bad)]))
    toml = tmp_path / "bad.toml"
    toml.write_text('[ppo]\nnum-steps = "many"\n')
    assert "key 'ppo.num_steps' expects int" in error(["--config", str(toml)])
    assert "latest.pt: no such file" in error(["--resume"])
    assert not out.exists()
    err = error(TINY + ["--algo", "shac", "--env-name", toy_envs.POINT_MASS_SYNC_ID])
    assert "algo 'shac' needs a differentiable env" in err and "diff_step" in err
    assert "unknown environment id 'NoSuchEnv-v9'" in error(["--env-name", "NoSuchEnv-v9", "--env-workers", "1"])
    assert not (out / "console_output.log").exists()
    assert main(["--algo", "sac"]) == 2                   # tyro's own message for a flag it cannot parse
    assert "invalid choice 'sac'" in capsys.readouterr().err
