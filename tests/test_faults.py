"""Faults, bad input and untrusted files on the toy envs: nothing crashes, nothing poisons the learner, nothing
from a file runs. (Humanoid blow-ups and env workers: test_fault_envs.py; URDF files: test_urdf.py.)"""
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import toy_envs
from taichi_swim.envs.processes import WorkerError
from taichi_swim.evaluate import main as evaluate_main
from taichi_swim.train import run as run_module
from taichi_swim.train.checkpoint import load_checkpoint, save_checkpoint
from taichi_swim.train.ppo import PPO, PPOConfig
from taichi_swim.train.run import main
from taichi_swim.train.shac import SHAC, SHACConfig
from taichi_swim.video import main as video_main

torch.set_num_threads(1)

TESTS = Path(__file__).resolve().parent
# 128 env steps per iteration: 8 envs x 16 steps
TINY = ["--env-name", toy_envs.POINT_MASS_ID, "--num-processes", "8", "--num-steps", "16", "--shac.horizon", "16",
        "--num-mini-batch", "2", "--ppo-epoch", "2", "--shac.critic-iterations", "2", "--eval-episodes", "0",
        "--no-progress", "--no-tensorboard"]


def _csv_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _params_finite(module) -> bool:
    return all(bool(torch.isfinite(p).all()) for p in module.parameters())


# ------------------------------------------------------------------------------------------ input validation


@pytest.mark.parametrize("flags, key", [
    (["--lr", "inf"], "lr"), (["--clip-param", "inf"], "clip_param"), (["--ppo.max-grad-norm", "inf"], "max_grad_norm"),
    (["--ppo.adam-eps", "inf"], "adam_eps"), (["--entropy-coef", "inf"], "entropy_coef"),
    (["--ppo.log-std-init", "nan"], "log_std_init"), (["--shac.actor-lr", "inf"], "actor_lr"),
    (["--hybrid.handover-log-std", "inf"], "handover_log_std"), (["--clip-param", "5"], "clip_param")])
def test_non_finite_or_out_of_range_trainer_settings_exit_2_naming_the_key(tmp_path, capsys, flags, key):
    assert main(TINY + flags + ["--save-dir", str(tmp_path / "run"), "--num-env-steps", "128",
                                "--hybrid.pretrain-steps", "64"]) == 2
    assert key in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("options, message", [
    ({"start_height": float("nan")}, "start_height"), ({"start_height": -50}, "start_height"),
    ({"start_height": 1e9}, "start_height"), ({"reward_weights": {"upright": float("inf")}}, "reward_weights"),
    ({"reward_weights": {"upright": float("nan")}}, "reward_weights"), ({"reset_noise_q": 1e6}, "reset_noise_q"),
    ({"reset_noise_qd": 1e6}, "reset_noise_qd"), ({"no_such_option": 1}, "unknown option 'no_such_option'"),
    ({"water": "lava"}, "water")])
def test_bad_env_options_exit_2_before_any_env_worker_starts(tmp_path, capsys, monkeypatch, options, message):
    def no_env(*args, **kwargs):
        raise AssertionError("an env (and its workers) was built")
    monkeypatch.setattr(run_module, "make_env", no_env)
    argv = ["--algo", "ppo", "--env-workers", "2", "--env-options", json.dumps(options), "--save-dir",
            str(tmp_path / "run"), "--no-progress", "--no-tensorboard"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: env_options") and message in err


def test_save_dir_naming_a_file_and_evaluate_with_no_envs_are_errors(tmp_path, capsys):
    (tmp_path / "file").write_text("not a directory")
    for save_dir in (tmp_path / "file", tmp_path / "file" / "below"):
        assert main(TINY + ["--algo", "ppo", "--save-dir", str(save_dir), "--num-env-steps", "128"]) == 2
        assert "is a file, not a directory" in capsys.readouterr().err
    for n in ("0", "-1"):
        with pytest.raises(SystemExit) as info:
            evaluate_main(["--load-dir", str(tmp_path), "--num-envs", n])
        assert info.value.code == 2 and "--num-envs must be >= 1" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------ checkpoints are data


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny PPO run on the toy env: 4 iterations, a checkpoint after each."""
    out = tmp_path_factory.mktemp("trained") / "run"
    assert main(TINY + ["--algo", "ppo", "--save-dir", str(out), "--num-env-steps", "512",
                        "--checkpoint-every", "1"]) == 0
    return out


def _copy_run(src, dst):
    shutil.copytree(src, dst)
    return dst


def _rewrite(path, edit):
    payload = load_checkpoint(path)
    edit(payload)
    save_checkpoint(path, payload)


def test_env_ids_in_checkpoints_are_never_imported(trained, tmp_path, capsys, monkeypatch):
    marker = tmp_path / "planted_ran"
    (tmp_path / "planted.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    run = _copy_run(trained, tmp_path / "run")
    for name in ("final.pt", "latest.pt"):
        _rewrite(run / name, lambda p: p["config"]["run"].update(env_name=f"planted:{toy_envs.POINT_MASS_ID}"))
    assert evaluate_main(["--load-dir", str(run), "--num-trajs", "1"]) == 2
    assert "is not a registered environment id" in capsys.readouterr().err
    assert video_main(["--load-dir", str(run), "--out", str(tmp_path / "v.mp4"), "--steps", "2"]) == 2
    assert "is not a registered environment id" in capsys.readouterr().err
    assert main(["--resume", "--save-dir", str(run), "--no-progress"]) == 2
    assert "is not a registered environment id" in capsys.readouterr().err
    assert not marker.exists()
    # an id given on the command line is the user's own choice
    assert evaluate_main(["--load-dir", str(run), "--num-trajs", "1", "--env-name", toy_envs.POINT_MASS_ID]) == 0


def test_resume_writes_where_it_read_not_where_the_checkpoint_was_written(trained, tmp_path, monkeypatch):
    before = (trained / "progress.csv").read_text()
    monkeypatch.chdir(tmp_path)
    _copy_run(trained, tmp_path / "trained-models")          # the default --save-dir
    assert main(["--resume", "--num-env-steps", "640", "--no-progress"]) == 0
    assert load_checkpoint(tmp_path / "trained-models" / "final.pt")["global_step"] == 640
    assert load_checkpoint(trained / "final.pt")["global_step"] == 512 and (trained / "progress.csv").read_text() == before


@pytest.mark.parametrize("flags, edit, message", [
    (["--algo", "shac"], None, "algo 'ppo', this run is 'shac'"),
    (["--num-envs", "4"], None, "num_envs is 8, this run's is 4"),
    (["--hidden-sizes", "16"], None, "networks are [64, 64] tanh"),
    (["--env-options", '{"dim": 3}'], None, "observation/action sizes are 2/2, the env has 3/3"),
    ([], lambda p: p["actor_kwargs"].update(hidden_sizes=[32]), "do not match its own actor_kwargs"),
    (["--env-name", toy_envs.POINT_MASS_SYNC_ID], None, f"env_name is '{toy_envs.POINT_MASS_ID}'"),
])
def test_resume_refuses_a_checkpoint_that_does_not_fit_with_exit_2(trained, tmp_path, capsys, flags, edit, message):
    run = _copy_run(trained, tmp_path / "run")
    if edit is not None:
        _rewrite(run / "latest.pt", edit)
    assert main(["--resume", "--save-dir", str(run), "--no-progress"] + flags) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err


def test_resume_of_another_humanoid_observation_size_fails_before_any_env_worker_starts(tmp_path, capsys,
                                                                                         monkeypatch):
    run = tmp_path / "run"
    assert main(TINY + ["--algo", "ppo", "--save-dir", str(run), "--num-env-steps", "128"]) == 0
    _rewrite(run / "latest.pt", lambda p: p["config"]["run"].update(env_name="taichi_swim/HumanoidFloat-v0",
                                                                    env_workers=2, control_mode="torque"))

    def no_env(*args, **kwargs):
        raise AssertionError("an env (and its workers) was built")
    monkeypatch.setattr(run_module, "make_env", no_env)
    assert main(["--resume", "--save-dir", str(run), "--no-progress"]) == 2
    assert "observation/action sizes are 2/2, this run's env has 88/23" in capsys.readouterr().err


def test_resume_falls_back_to_the_newest_intact_checkpoint_and_removes_temporaries(trained, tmp_path, capsys):
    run = _copy_run(trained, tmp_path / "run")
    (run / "final.pt").unlink()
    data = (run / "latest.pt").read_bytes()
    (run / "latest.pt").write_bytes(data[: len(data) // 3])          # damaged
    (run / "ckpt_000004.pt").write_bytes(b"garbage")                  # damaged too: ckpt_000003 is the newest intact
    leftover = run / ".latest.pt.abc123.tmp"
    leftover.write_bytes(data[:100])
    assert main(["--resume", "--save-dir", str(run), "--no-progress"]) == 0
    log = (run / "console_output.log").read_text()
    assert "resuming from ckpt_000003.pt, the newest intact checkpoint" in log
    assert f"resumed from {run / 'ckpt_000003.pt'} at step 384" in log
    assert not leftover.exists() and not list(run.glob(".*.tmp"))
    assert [int(r["env_steps"]) for r in _csv_rows(run / "progress.csv")] == [128, 256, 384, 512]
    assert load_checkpoint(run / "final.pt")["global_step"] == 512


# ------------------------------------------------------------------------------------------ determinism


def _payload_without_paths(path):
    payload = load_checkpoint(path)
    payload["config"]["run"].pop("save_dir")
    return payload


def _assert_identical(a, b, where="payload"):
    assert type(a) is type(b), where
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _assert_identical(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_identical(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), where
    elif isinstance(a, float) and np.isnan(a):
        assert np.isnan(b), where
    else:
        assert a == b, where


@pytest.mark.parametrize("algo", ["ppo", "shac", "hybrid"])
def test_two_seeded_runs_of_each_trainer_give_bit_identical_checkpoints(tmp_path, algo):
    for name in ("a", "b"):
        assert main(TINY + ["--algo", algo, "--save-dir", str(tmp_path / name), "--num-env-steps", "256",
                            "--hybrid.pretrain-steps", "128", "--seed", "3"]) == 0
    _assert_identical(_payload_without_paths(tmp_path / "a" / "final.pt"),
                      _payload_without_paths(tmp_path / "b" / "final.pt"))


# ------------------------------------------------------------------------------------------ non-finite batches


class PoisonedPointMass(toy_envs.PointMassVecEnv):
    """PointMass whose reward (and, every other time, observation) of env 1 is NaN at the listed calls of
    ``step``/``diff_step``."""

    def __init__(self, poison_at=(3,), **kwargs):
        super().__init__(**kwargs)
        self.poison_at, self.calls = set(poison_at), 0

    def _poison(self, obs, reward):
        self.calls += 1
        if self.calls in self.poison_at:
            reward = reward.clone() if isinstance(reward, torch.Tensor) else reward.copy()
            reward[1] = float("nan")
            if self.calls % 2 == 0:
                obs = obs.clone() if isinstance(obs, torch.Tensor) else obs.copy()
                obs[1, 0] = float("inf")
        return obs, reward

    def step(self, actions):
        obs, reward, term, trunc, info = super().step(actions)
        obs, reward = self._poison(obs, reward)
        return obs, reward, term, trunc, info

    def diff_step(self, actions):
        obs, reward, term, trunc, info = super().diff_step(actions)
        obs, reward = self._poison(obs, reward)
        return obs, reward, term, trunc, info


def test_ppo_refuses_a_rollout_with_nan_or_inf_counts_it_and_keeps_finite_weights():
    env = PoisonedPointMass(num_envs=4, poison_at=(3, 20), autoreset_mode="SameStep")
    ppo = PPO(env, PPOConfig(num_envs=4, num_steps=8, num_mini_batch=2, ppo_epoch=2, num_env_steps=4 * 8 * 4))
    metrics = []
    ppo.learn(lambda _t, m: metrics.append(m))
    assert [m["nonfinite_transitions"] for m in metrics] == [1, 0, 1, 0]
    assert [m["skipped_batches"] for m in metrics] == [1, 1, 2, 2]
    assert "policy_loss" not in metrics[0] and "policy_loss" in metrics[1]
    assert all(_params_finite(m) for m in (ppo.actor, ppo.critic, ppo.obs_normalizer))
    assert all(np.isfinite(m["episode_return"]) for m in metrics if m["episodes"])
    assert sum(m["episodes"] for m in metrics) > 0


def test_ppo_skips_a_minibatch_whose_gradient_is_not_finite(monkeypatch):
    env = toy_envs.PointMassVecEnv(num_envs=4)
    ppo = PPO(env, PPOConfig(num_envs=4, num_steps=8, num_mini_batch=2, ppo_epoch=1, num_env_steps=32))
    import taichi_swim.train.ppo as ppo_module
    real = ppo_module.ppo_policy_loss
    calls = []

    def sometimes_nan(*args):
        calls.append(1)
        loss = real(*args)
        return loss * float("nan") if len(calls) == 1 else loss
    monkeypatch.setattr(ppo_module, "ppo_policy_loss", sometimes_nan)
    [metrics] = [ppo.train_iteration()]
    assert metrics["skipped_minibatches"] == 1 and len(calls) == 2
    assert _params_finite(ppo.actor) and _params_finite(ppo.critic)
    state = ppo.optimizer.state_dict()["state"]
    assert all(bool(torch.isfinite(s["exp_avg"]).all()) for s in state.values())


def test_shac_refuses_a_window_with_nan_and_keeps_networks_and_normaliser_finite():
    env = PoisonedPointMass(num_envs=4, poison_at=(5,))
    shac = SHAC(env, SHACConfig(num_envs=4, horizon=8, num_env_steps=3 * 32, critic_iterations=2))
    metrics = []
    shac.learn(lambda _t, m: metrics.append(m))
    assert [m["skipped_batches"] for m in metrics] == [1, 1, 1]
    assert np.isnan(metrics[0]["critic_loss"]) and np.isfinite(metrics[1]["critic_loss"])
    assert all(_params_finite(m) for m in (shac.actor, shac.critic, shac.target_critic, shac.obs_normalizer))


# ------------------------------------------------------------------------------------------ failing workers


FAILING_ID = "taichi_swim_test/FailingPointMass-v0"


class FailingPointMass(toy_envs.PointMassVecEnv):
    """PointMass whose ``step`` raises ``WorkerError`` from its ``fail_at``-th call on, as a ProcessVectorEnv whose
    worker died does."""

    def __init__(self, fail_at: int = 40, **kwargs):
        super().__init__(**kwargs)
        self.fail_at, self.calls = fail_at, 0

    def step(self, actions):
        self.calls += 1
        if self.calls >= self.fail_at:
            raise WorkerError("env worker 1 of 2 (pid 4242, envs 4..7) died: it was killed by SIGKILL")
        return super().step(actions)


if FAILING_ID not in gym.registry:
    gym.register(FAILING_ID, vector_entry_point=FailingPointMass, max_episode_steps=20)


def test_training_stops_with_a_checkpoint_and_says_how_to_resume_when_a_worker_dies(tmp_path, capsys):
    out = tmp_path / "run"
    argv = TINY + ["--algo", "ppo", "--env-name", FAILING_ID, "--save-dir", str(out), "--num-env-steps", "640",
                   "--checkpoint-every", "0"]
    assert main(argv) == 1                       # 2 iterations of 16 steps, then the 40th step fails
    err = capsys.readouterr().err
    assert "env worker 1 of 2 (pid 4242, envs 4..7) died" in err and "--resume" in err
    assert load_checkpoint(out / "latest.pt")["global_step"] == 256
    assert "continue with: python -m taichi_swim.train --resume --save-dir" in (out / "console_output.log").read_text()
    assert main(["--resume", "--save-dir", str(out), "--env-name", FAILING_ID, "--env-options",
                 '{"fail_at": 1000}', "--no-progress"]) == 0
    assert [int(r["env_steps"]) for r in _csv_rows(out / "progress.csv")] == [128, 256, 384, 512, 640]


# ------------------------------------------------------------------------------------------ kill -9, then --resume


def _cli(save_dir, *extra):
    return [sys.executable, "-m", "taichi_swim.train", "--algo", "ppo", "--env-name",
            f"toy_envs:{toy_envs.POINT_MASS_ID}", "--num-processes", "8", "--num-steps", "16", "--num-mini-batch",
            "2", "--ppo-epoch", "2", "--no-progress", "--no-tensorboard", "--checkpoint-every", "1",
            "--num-env-steps", "1280", "--save-dir", str(save_dir), "--eval-episodes", "8", *extra]


def test_kill_9_during_training_then_resume_loses_nothing_before_the_checkpoint(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    out, whole = tmp_path / "killed", tmp_path / "whole"
    uninterrupted = subprocess.Popen(_cli(whole), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True)
    proc = subprocess.Popen(_cli(out), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not (out / "latest.pt").exists() or load_checkpoint(out / "latest.pt")["global_step"] < 384:
            # latest.pt is written after ckpt_*.pt (atomically): wait for the third iteration's
            assert proc.poll() is None and time.monotonic() < deadline, "the run ended before it could be killed"
            time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    killed_at = load_checkpoint(out / "latest.pt")["global_step"]
    assert killed_at >= 384 and not (out / "final.pt").exists()
    # what a kill in the middle of a checkpoint write leaves (the kill above lands there only by chance)
    (out / ".latest.pt.k9x2f1.tmp").write_bytes((out / "latest.pt").read_bytes()[:1000])
    rows_before = _csv_rows(out / "progress.csv")
    resumed = subprocess.run(_cli(out, "--resume"), env=env, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    rows = _csv_rows(out / "progress.csv")
    assert [int(r["env_steps"]) for r in rows] == list(range(128, 1281, 128))      # every iteration, once
    kept = [r for r in rows_before if int(r["env_steps"]) <= killed_at]
    assert [{k: r[k] for k in before} for r, before in zip(rows, kept)] == kept    # the logs continue
    assert load_checkpoint(out / "final.pt")["global_step"] == 1280 and not list(out.glob(".*.tmp"))
    log = (out / "console_output.log").read_text()
    assert log.count("algo ppo |") == 2 and f"at step {killed_at}" in log
    # the resumed run's numbers beside an uninterrupted one's
    assert uninterrupted.wait(timeout=600) == 0, uninterrupted.stderr.read()
    for name, d in (("resumed", out), ("uninterrupted", whole)):
        # an iteration in which no episode ended logs NaN, as documented; after a resume that depends on the kill
        last = [r for r in _csv_rows(d / "progress.csv") if int(r["episodes"]) > 0][-1]
        assert int(last["env_steps"]) > killed_at
        evaluation = [line for line in (d / "console_output.log").read_text().splitlines()
                      if "deterministic evaluation" in line][-1]
        print(f"{name}: last training episode return {float(last['episode_return']):.3f}, {evaluation}")
        assert np.isfinite(float(last["episode_return"]))
