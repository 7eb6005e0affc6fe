"""The thesis's evaluation protocol (``taichi_swim.train.eval_protocol``) in ``python -m taichi_swim.train``: the
schedule of the test rounds for every algorithm, ``returns.npz``, ``returns.png``, the round videos, the settings."""
import csv
import json

import imageio.v3 as iio
import numpy as np
import pytest
import torch

import toy_envs
from taichi_swim.train.config import ConfigError, parse_args
from taichi_swim.train.eval_protocol import TEST_KEYS, TRAIN_KEYS, EvalProtocol, due_round
from taichi_swim.train.run import main

torch.set_num_threads(1)

SAME_STEP = json.dumps({"autoreset_mode": "SameStep"})
SHORT = json.dumps({"autoreset_mode": "SameStep", "max_episode_steps": 4})
QUIET = ["--no-progress", "--no-tensorboard", "--eval-episodes", "0"]
TINY = {   # about 256 env steps of each algorithm on the point mass (8 envs; ddpg 4)
    "ppo": ["--num-envs", "8", "--num-steps", "16", "--num-mini-batch", "2", "--ppo-epoch", "1"],
    "shac": ["--num-envs", "8", "--shac.horizon", "16", "--shac.critic-iterations", "1"],
    "hybrid": ["--num-envs", "8", "--num-steps", "16", "--shac.horizon", "16", "--hybrid.pretrain-steps", "128",
               "--num-mini-batch", "2", "--ppo-epoch", "1", "--shac.critic-iterations", "1"],
    "ddpg": ["--num-envs", "4", "--ddpg.learning-starts", "64", "--ddpg.batch-size", "16",
             "--ddpg.iteration-steps", "64", "--hidden-sizes", "16"],
    "a2c": ["--num-envs", "8", "--a2c.iteration-steps", "64"],
}


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_due_round_is_the_highest_multiple_reached():
    assert [due_round(a, b, 25) for a, b in ((0, 24), (0, 25), (24, 26), (25, 49), (30, 80), (49, 50))] == \
        [None, 25, 25, None, 75, 50]
    assert due_round(0, 1000, 0) is None         # 0: no test rounds


def test_constant_episodes_give_the_rounds_of_the_schedule_and_npz_holds_them(tmp_path, capsys):
    # 2 envs x 10-step episodes, 10-step rollouts: 2 training episodes per iteration, counts 2, 4, ..., 12
    out = tmp_path / "run"
    args = ["--algo", "ppo", "--env-name", toy_envs.CONSTANT_ID, "--env-options", SAME_STEP, "--num-envs", "2",
            "--num-steps", "10", "--num-mini-batch", "1", "--ppo-epoch", "1", "--num-env-steps", "120",
            "--eval-every-episodes", "3", "--eval-episodes-per-round", "2", "--save-dir", str(out), *QUIET]
    assert main(args) == 0
    assert "test round at training episode 3: return 10.000 ± 0.000 over 2 episodes" in capsys.readouterr().out
    data = dict(np.load(out / "returns.npz"))
    assert set(data) == set(TRAIN_KEYS + TEST_KEYS) | {"round_episode", "round_return_mean",
                                                         "round_head_above_water"}
    np.testing.assert_array_equal(data["train_episode"], np.arange(1, 13))
    np.testing.assert_array_equal(data["train_env_steps"], np.repeat(np.arange(20, 121, 20), 2))
    assert (data["train_return"] == 10).all() and (data["train_length"] == 10).all()
    np.testing.assert_array_equal(data["round_episode"], [3, 6, 9, 12])   # after episodes 4, 6, 10 and 12
    np.testing.assert_array_equal(data["test_episode"], [3, 3, 6, 6, 9, 9, 12, 12])
    np.testing.assert_array_equal(data["test_env_steps"], [40, 40, 60, 60, 100, 100, 120, 120])
    assert (data["test_return"] == 10).all() and (data["test_length"] == 10).all()
    assert np.isnan(data["round_head_above_water"]).all()               # the env does not report it
    for key in ("train_wall_time", "test_wall_time"):
        assert (np.diff(data[key]) >= 0).all() and (data[key] > 0).all()
    assert data["train_episode"].dtype == np.int64 and data["test_return"].dtype == np.float64
    rows = _rows(out / "progress.csv")
    assert [r["test_episode"] for r in rows] == ["", "3", "6", "", "9", "12"]   # beside the training returns
    assert [r["test_return"] for r in rows][1] == "10.0"
    assert (out / "returns.png").stat().st_size > 10_000


@pytest.mark.parametrize("algo", list(TINY))
def test_every_algorithm_runs_the_rounds_its_episode_counts_call_for(tmp_path, algo):
    out = tmp_path / algo
    assert main(["--algo", algo, "--env-name", toy_envs.POINT_MASS_ID, "--env-options", SHORT,
                 "--num-env-steps", "256", "--eval-every-episodes", "10", "--eval-episodes-per-round", "3",
                 "--save-dir", str(out), *QUIET, *TINY[algo]]) == 0
    rows = _rows(out / "progress.csv")
    counts = np.cumsum([int(r["episodes"]) for r in rows])
    expected = [due_round(a, b, 10) for a, b in zip([0, *counts[:-1]], counts)]
    assert [int(r["test_episode"]) if r.get("test_episode") else None for r in rows] == expected
    data = np.load(out / "returns.npz")
    assert len(data["train_episode"]) == counts[-1] > 10
    assert list(data["round_episode"]) == [e for e in expected if e is not None]
    assert len(data["test_return"]) == 3 * len(data["round_episode"])
    assert np.isfinite(data["test_return"]).all() and (data["test_length"] >= 1).all()
    assert (0 <= data["round_head_above_water"]).all() and (data["round_head_above_water"] <= 1).all()


def test_eval_video_records_each_round_named_by_episode(tmp_path):
    out = tmp_path / "run"
    options = json.dumps({"episode_length": 6, "water": "flat"})
    # A2C: Stable-Baselines3 through the adapter on the swimming env as well
    assert main(["--algo", "a2c", "--env-name", "taichi_swim/HumanoidFloat-v0", "--env-options", options,
                 "--env-workers", "1", "--num-envs", "1", "--a2c.n-steps", "6", "--a2c.iteration-steps", "6",
                 "--a2c.no-stagger-episodes", "--num-env-steps", "24",
                 "--eval-every-episodes", "2", "--eval-episodes-per-round", "2", "--eval-video",
                 "--save-dir", str(out), *QUIET]) == 0
    data = np.load(out / "returns.npz")
    labels = list(data["round_episode"])           # 2 and 4 (1 episode per iteration), unless a sim blew up
    assert len(labels) >= 2 and all(label % 2 == 0 for label in labels)
    videos = sorted((out / "videos").glob("*.mp4"))
    assert [v.name for v in videos] == [f"test_ep{label:07d}.mp4" for label in labels]
    for video, label in zip(videos, labels):
        frames = iio.imread(video, plugin="FFMPEG", index=None)
        # the round's episodes one after the other: one frame per step of each (the recorded ones are the test ones)
        assert frames.shape == (int(data["test_length"][data["test_episode"] == label].sum()), 240, 320, 3)
        assert frames.std() > 1.0


def test_protocol_settings_are_checked_and_the_thesis_preset_sets_them(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    for key, message in (("eval_every_episodes = -1", "eval_every_episodes must be >= 0, got -1"),
                         ("eval_episodes_per_round = 0", "eval_episodes_per_round must be >= 1, got 0"),
                         ("eval_video = true", "eval_video needs eval_every_episodes > 0")):
        path.write_text(key + "\n")
        with pytest.raises(ConfigError, match=message):
            parse_args(["--config", str(path)])
    assert main(["--eval-every-episodes", "-1", "--save-dir", str(tmp_path / "x")]) == 2
    assert "eval_every_episodes must be >= 0, got -1" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    cfg = parse_args(["--algo", "ppo", "--preset", "thesis"])
    assert (cfg.run.eval_every_episodes, cfg.run.eval_episodes_per_round) == (25, 5) and cfg.run.num_envs == 64
    cfg = parse_args(["--algo", "ddpg", "--preset", "thesis"])
    assert cfg.run.num_envs == 1 and cfg.run.hidden_sizes == (300,) and cfg.run.activation == "relu"
    d = cfg.ddpg
    assert (d.lr, d.gamma, d.tau, d.buffer_size, d.batch_size, d.learning_starts) == (1e-3, 0.99, 0.005, 1000, 100,
                                                                                      100_000)
    assert d.hidden_sizes == (300,) and not d.use_linear_lr_decay          # the run-wide settings, copied
    cfg = parse_args(["--algo", "a2c", "--preset", "thesis", "--num-envs", "16", "--eval-every-episodes", "50"])
    assert cfg.a2c.num_envs == 16 and cfg.run.eval_every_episodes == 50      # flags over the preset
    assert parse_args(["--algo", "a2c", "--preset", "thesis"]).a2c.num_envs == 8
    with pytest.raises(SystemExit):
        parse_args(["--preset", "nosuch"])


def test_resumed_protocol_keeps_the_entries_up_to_the_resumed_step(tmp_path):
    first = EvalProtocol(tmp_path, 2, lambda label, seed: {"returns": [float(seed)], "lengths": [5]}, seed=100)
    clock = iter(range(100)).__next__
    first.after_iteration([1.0, 2.0], [5, 5], 10, 10, clock)        # episodes 1, 2: round 2 (seed 100)
    first.after_iteration([3.0], [5], 20, 20, clock)
    first.after_iteration([4.0, 5.0], [5, 5], 30, 30, clock)        # episodes 4, 5: round 4 (seed 101)
    resumed = EvalProtocol(tmp_path, 2, first.run_round, seed=100, start_step=20)
    assert resumed.data["train_return"] == [1.0, 2.0, 3.0] and resumed.data["round_episode"] == [2]
    assert resumed.after_iteration([6.0], [5], 30, 30, clock) == dict(test_episode=4, test_return=101.0,
                                                                      test_return_std=0.0, test_length=5.0)
    assert resumed.data["train_episode"] == [1, 2, 3, 4]
