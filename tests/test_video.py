"""Episode videos of the swimming env: ``taichi_swim.video`` (record_episode, the training hook and the CLI).

All tests but one share one env configuration (one flat-water env, num_envs=1) so the simulator pool hands the
same compiled simulator around; the wave test adds a small grid-water configuration.
"""
import types

import imageio.v3 as iio
import numpy as np
import pytest
import torch
import trimesh

from taichi_swim.envs import SwimVectorEnv
from taichi_swim.train.checkpoint import CheckpointManager
from taichi_swim.train.config import RunConfig, TrainConfig
from taichi_swim.train.run import record_video as training_hook
from taichi_swim.train.networks import Critic, GaussianActor
from taichi_swim.train.normalization import ObsNormalizer
from taichi_swim.video import VideoError, main, record_episode

ENV_ID = "taichi_swim/HumanoidFloat-v0"
FLAT = dict(episode_length=12, water="flat")
W, H = 96, 72
SIZE = ["--width", str(W), "--height", str(H)]
RED, GREEN = np.array([220, 40, 40]), np.array([40, 200, 60])  # draw_overlay's indicator colours


def _decode(path):
    return iio.imread(path, plugin="FFMPEG", index=None)


def _indicator(frames):
    """Mean colour (F, 3) of the middle of draw_overlay's head-above-water square (top right)."""
    size = max(6, H // 20)
    x1 = W - 3
    return frames[:, 3 + 2: 3 + size - 1, x1 - size + 2: x1 - 1, :3].reshape(len(frames), -1, 3).mean(axis=1)


def _zero_rollout(steps, **kwargs):
    """Reference: the env's own return and torso-box centres (after reset and after each step) with zero actions."""
    env = SwimVectorEnv(1, **kwargs)
    env.reset(seed=0)
    centres, total = [env.scene(0).centers[0].copy()], 0.0
    for _ in range(steps):
        _, reward, _, _, _ = env.step(np.zeros((1, env.nj)))
        total += float(reward[0])
        centres.append(env.scene(0).centers[0].copy())
    env.close()
    return total, np.array(centres)


def test_zero_policy_episode_to_mp4_with_overlay_and_export(tmp_path):
    calls = []

    def policy(obs):
        calls.append(obs.shape)
        return np.zeros((1, 23), np.float32)

    result = record_episode(ENV_ID, FLAT, policy, tmp_path / "zero.mp4", width=W, height=H,
                            export_dir=tmp_path / "glb")  # steps: the env's episode_length (12)
    frames = _decode(result["path"])
    assert frames.shape == (12, H, W, 3) and result["frames"] == 12 and result["lengths"] == [12]
    assert calls == [(1, 111)] * 12
    ref_return, ref_centres = _zero_rollout(12, **FLAT)
    assert result["return"] == pytest.approx(ref_return, rel=1e-9) and result["returns"] == [result["return"]]
    assert result["head_above_water"] == 0.0  # the float task starts with the head under water
    # overlay: the red indicator square on every frame, white text at the top left
    colour = _indicator(frames)
    assert (np.abs(colour - RED) < 30).all(), colour
    assert ((frames[:, :30, :50] > 230).all(axis=-1).sum(axis=(1, 2)) > 20).all()
    # one mesh per frame; frame k is the state after k steps, so the last is not the post-time-out reset pose
    exported = sorted((tmp_path / "glb").glob("frame_*.glb"))
    assert result["exported"] == 12 and [p.name for p in exported[:2]] == ["frame_00000.glb", "frame_00001.glb"]
    for k in (0, 11):
        box = trimesh.load(exported[k]).geometry["box_000"]
        np.testing.assert_allclose(box.vertices.mean(axis=0), ref_centres[k], atol=2e-5)
    assert np.linalg.norm(ref_centres[11] - ref_centres[0]) > 1e-3
    water = trimesh.load(exported[-1]).geometry["water"]
    assert np.ptp(water.vertices[:, 2]) < 1e-6  # flat water


def test_gif_with_orbit_camera_and_random_policy(tmp_path):
    rng = np.random.default_rng(0)
    result = record_episode(ENV_ID, FLAT, lambda obs: rng.uniform(-1, 1, (1, 23)), tmp_path / "clip.gif", steps=4,
                            width=W, height=H, fps=12, camera="orbit")
    frames = iio.imread(result["path"], index=None)
    assert frames.shape[:3] == (4, H, W) and result["frames"] == 4
    assert (np.abs(_indicator(frames) - RED) < 8).all()  # palette GIF: (nearly) the exact colour


def test_grid_water_shows_waves(tmp_path):
    kwargs = dict(water="grid", grid_resolution=16, episode_length=12, start_height=1.8, control_mode="torque")
    rng = np.random.default_rng(0)
    result = record_episode(ENV_ID, kwargs, lambda obs: rng.choice([-1.0, 1.0], (1, 23)), tmp_path / "waves.mp4",
                            steps=8, width=W, height=H, export_dir=tmp_path / "glb")
    assert _decode(result["path"]).shape == (8, H, W, 3)
    water = trimesh.load(tmp_path / "glb" / "frame_00007.glb").geometry["water"]
    assert np.ptp(water.vertices[:, 2]) > 1e-3  # the flailing humanoid made waves on the simulated surface


def test_cli_zero_policy(tmp_path, capsys):
    out = tmp_path / "sub" / "cli.mp4"
    assert main(["--policy", "zero", "--steps", "6", "--water", "flat", "--out", str(out), *SIZE]) == 0
    assert _decode(out).shape == (6, H, W, 3)
    text = capsys.readouterr().out
    assert f"wrote {out}: 6 frames" in text and "episode return -" in text


def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "final.pt").write_bytes(b"not a checkpoint")
    cases = [(["--load-dir", str(tmp_path / "missing")], "no such directory"),
             (["--load-dir", str(empty)], "no checkpoint in"),
             (["--load-dir", str(empty), "--iter", "3"], "no checkpoint ckpt_000003.pt"),
             (["--load-dir", str(corrupt)], "unreadable"),
             (["--env-name", "NoSuchEnv-v9"], "unknown environment id"),
             (["--steps", "0"], "--steps must be >= 1")]
    for args, message in cases:
        assert main([*args, "--out", str(tmp_path / "x.mp4")]) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
    assert main(["--policy", "zero", "--out", str(tmp_path / "x.avi")]) == 2
    assert "unknown video extension '.avi'" in capsys.readouterr().err
    assert main(["--camera", "top", "--out", str(tmp_path / "x.mp4")]) == 2  # argparse's own error
    assert "invalid choice" in capsys.readouterr().err
    assert not list(tmp_path.glob("x.*"))
    with pytest.raises(VideoError, match="extension"):
        record_episode(ENV_ID, FLAT, None, tmp_path / "x.webm")


def _save_policy(directory, bias: float) -> None:
    """A tiny checkpoint (ckpt_000001.pt + latest.pt) of a policy whose mean action is ``bias`` everywhere."""
    env = SwimVectorEnv(1, **FLAT)
    obs_dim, act_dim = env.obs_dim, env.nj
    env.close()
    actor = GaussianActor(obs_dim, act_dim, hidden_sizes=(8,))
    with torch.no_grad():
        actor.mean_net[-1].bias.fill_(bias)
    trainer = types.SimpleNamespace(algo="ppo", global_step=8, iteration=1, actor=actor,
                                    critic=Critic(obs_dim, hidden_sizes=(8,)), obs_normalizer=ObsNormalizer(obs_dim),
                                    state_dict=lambda: {})
    run = RunConfig(algo="ppo", env_name=ENV_ID, control_mode="position", water="flat")  # the env's defaults
    config = TrainConfig(run=run).sections()
    CheckpointManager(directory).save(trainer, config)


def _printed_return(text: str) -> float:
    return float(text.split("episode return ")[1].split(",")[0].split()[0])


def test_cli_records_a_saved_policy(tmp_path, capsys):
    run = tmp_path / "run"
    _save_policy(run, bias=1.0)
    out = tmp_path / "policy.mp4"
    assert main(["--load-dir", str(run), "--steps", "5", "--out", str(out), *SIZE]) == 0  # latest.pt (no final.pt)
    text = capsys.readouterr().out
    assert "latest.pt (deterministic)" in text and "'water': 'flat'" in text  # the run's env settings
    assert _decode(out).shape == (5, H, W, 3)
    policy_return = _printed_return(text)
    assert main(["--load-dir", str(run), "--iter", "1", "--non-det", "--steps", "5", "--out",
                 str(tmp_path / "sampled.gif"), *SIZE]) == 0
    assert "ckpt_000001.pt (stochastic)" in capsys.readouterr().out
    assert main(["--policy", "zero", "--water", "flat", "--steps", "5", "--out", str(tmp_path / "zero.mp4"),
                 *SIZE]) == 0
    assert abs(policy_return - _printed_return(capsys.readouterr().out)) > 1e-3  # the policy drove the actions


def test_training_hook_writes_a_video(tmp_path):
    shapes = []

    def policy(obs):
        shapes.append(obs.shape)
        return np.zeros((obs.shape[0], 23), np.float32)

    path = tmp_path / "videos" / "iter_000002.mp4"
    assert training_hook(ENV_ID, FLAT, policy, path) is True
    assert _decode(path).shape == (12, 240, 320, 3)  # the hook's defaults: 320x240, the env's episode length
    assert shapes == [(1, 111)] * 12
