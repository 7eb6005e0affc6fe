"""Checkpoints: round trip, damaged files, atomic saves (CLI and --resume: test_cli.py; settings: test_config.py)."""
import os

import gymnasium as gym
import pytest
import torch

import toy_envs
from taichi_swim.train.checkpoint import (CheckpointError, CheckpointManager, load_checkpoint, make_payload,
                                          save_checkpoint, set_rng_state)
from taichi_swim.train.ppo import PPO, PPOConfig

torch.set_num_threads(1)


def _ppo(seed=0):
    env = gym.make_vec(toy_envs.POINT_MASS_ID, num_envs=4)
    return PPO(env, PPOConfig(num_envs=4, num_steps=8, num_mini_batch=2, ppo_epoch=1, seed=seed))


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
    save_checkpoint(tmp_path / "flat.pt", make_payload(ppo, {}) | {"version": 1})
    torch.save({"format": "x", "obj": torch.nn.Linear(1, 1)}, tmp_path / "pickled.pt")  # not weights_only-safe
    for name, what in [("truncated.pt", "unreadable"), ("garbage.pt", "unreadable"), ("foreign.pt", "wrong format"),
                       ("future.pt", "unsupported version"), ("flat.pt", "version 1 .its settings are stored flat"),
                       ("pickled.pt", "unreadable"), ("missing.pt", "no such")]:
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
