"""The course handout's command lines, as it writes them (budgets made tiny), on the humanoid: training with the
handout's flags and env id, the handout's load-dir layout, ``--non-det 0/1``, ``--iter``, ``--render 1`` without a
display, and the weight override of evaluate and video."""
import numpy as np
import pytest
import torch

from taichi_swim.evaluate import main as evaluate_main
from taichi_swim.train.checkpoint import load_checkpoint
from taichi_swim.train.config import parse_args
from taichi_swim.train.evaluation import evaluation_env_kwargs, resolve_load_dir
from taichi_swim.train.run import main as train_main
from taichi_swim.video import LiveWindow
from taichi_swim.video import main as video_main

torch.set_num_threads(1)


# what the tests add to section 7's training command: the handout's algorithm (PPO), one env process and no final
# evaluation, to stay fast
FAST = ["--algo", "ppo", "--env-workers", "1", "--eval-episodes", "0", "--no-progress", "--no-tensorboard"]


def handout_train(save_dir, n=64, p=2, steps=1280):
    """Section 7's training command with N = n, P = p and --num-env-steps = steps."""
    return (f"--env-name HumanoidSwimmerEnv-v1 --num-steps {n // p} --num-processes {p} --lr 3e-4 --entropy-coef 0 "
            f"--ppo-epoch 10 --num-mini-batch 32 --num-env-steps {steps} --use-linear-lr-decay --clip-param 0.2 "
            f"--save-dir {save_dir} --seed 12345 --using-torque-ctrl 1").split()


def test_handout_flags_parse_as_written():
    cfg = parse_args(handout_train("trained-models-swim-1st-trial", n=19200, p=8, steps=5_000_000))
    run, ppo = cfg.run, cfg.ppo
    assert run.env_name == "taichi_swim/HumanoidFloat-v0"             # the handout's id is the float task
    assert (ppo.num_steps, run.num_envs, ppo.lr, ppo.entropy_coef, ppo.ppo_epoch, ppo.num_mini_batch) == (
        2400, 8, 3e-4, 0.0, 10, 32)
    assert (run.num_env_steps, ppo.use_linear_lr_decay, ppo.clip_param, run.seed) == (5_000_000, True, 0.2, 12345)
    assert run.control_mode == "torque" and run.save_dir == "trained-models-swim-1st-trial"
    # the per-episode weight is an env option, passed through as given
    assert "mass_scale_range" not in run.env_kwargs
    options = parse_args(["--env-options", '{"mass_scale_range": [0.97, 1.08]}']).run.env_kwargs
    assert options["mass_scale_range"] == [0.97, 1.08]
    assert parse_args(["--env-name", "taichi_swim/HumanoidSwimForward-v0"]).run.control_mode == "torque"


def test_evaluation_kwargs_and_load_dir(tmp_path):
    kwargs = evaluation_env_kwargs({"control_mode": "torque", "mass_scale_range": [0.97, 1.08]},
                                   '{"water": "flat"}', 1.05)
    assert kwargs == {"control_mode": "torque", "water": "flat", "mass_scale": 1.05}
    with pytest.raises(ValueError, match="JSON object"):
        evaluation_env_kwargs({}, "[1, 2]")
    (tmp_path / "final.pt").write_bytes(b"")
    assert resolve_load_dir(tmp_path / "ppo") == tmp_path                  # the handout's <save-dir>/ppo
    assert resolve_load_dir(tmp_path / "other") == tmp_path / "other"
    assert resolve_load_dir(tmp_path) == tmp_path


def test_handout_commands_train_test_and_debug(tmp_path, capsys, monkeypatch):
    save = tmp_path / "trained_models"
    assert train_main(handout_train(save) + FAST) == 0
    payload = load_checkpoint(save / "final.pt")
    assert payload["config"]["run"]["env_name"] == "taichi_swim/HumanoidFloat-v0"
    assert (save / "ckpt_000020.pt").is_file()          # 1280 env steps = 20 iterations of 2 x 32
    capsys.readouterr()

    # section 7's test command (10 trajectories made 1), no display here: it says so and writes an MP4
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    test_cmd = (f"--env-name HumanoidSwimmerEnv-v1 --load-dir {save}/ppo --render 1 --using-torque-ctrl 1 "
                "--non-det 0 --num-trajs 1").split()
    assert evaluate_main(test_cmd) == 0
    out = capsys.readouterr().out
    assert "--render 1: no display" in out and f"writing the episodes to {save}/render.mp4" in out
    assert "rendered 1 episodes (240 frames)" in out and (save / "render.mp4").stat().st_size > 1000

    # section 7.1's debug command: the policy after the 20th update, sampled actions, without --render
    debug = (f"--env-name HumanoidSwimmerEnv-v1 --load-dir {save}/ppo --using-torque-ctrl 1 --non-det 1 "
             "--num-trajs 2 --iter 20").split()
    assert evaluate_main(debug) == 0
    out = capsys.readouterr().out
    assert "ckpt_000020.pt (stochastic)" in out and "over 2 episodes" in out
    assert "'mass_scale_range'" not in out                      # evaluated at the nominal weight

    # the +5 % weight as one command: --mass-scale and --env-options (one env each: the video's env size)
    assert evaluate_main(["--load-dir", str(save), "--num-trajs", "1", "--mass-scale", "1.05"]) == 0
    assert "'mass_scale': 1.05" in capsys.readouterr().out
    assert evaluate_main(["--load-dir", str(save), "--num-trajs", "1", "--env-options", '{"mass_scale": 1.05}',
                          "--non-det", "0"]) == 0
    out = capsys.readouterr().out
    assert "(deterministic)" in out and "'mass_scale': 1.05" in out
    assert video_main(["--load-dir", str(save), "--out", str(tmp_path / "heavy.gif"), "--steps", "3",
                       "--mass-scale", "1.05", "--width", "32", "--height", "24"]) == 0
    assert "'mass_scale': 1.05" in capsys.readouterr().out


def test_live_window_shows_frames_upright():
    frame = np.zeros((24, 32, 3), np.uint8)
    frame[0, :, 0] = 255                                # the top row is red
    with LiveWindow("test", 32, 24, show=False) as window:
        window.add(frame)
        window.add(frame)
    assert window.frames_written == 2
    assert window.image.shape == (32, 24, 3) and window.image[:, -1, 0].min() == 255     # GUI y points up
    assert window.image[:, 0, 0].max() == 0
