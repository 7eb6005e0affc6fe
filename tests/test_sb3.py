"""The Stable-Baselines3 trainers: the VecEnv adapter against SB3's own DummyVecEnv and VecCheckNan, DDPG and A2C
learning a toy task through ``python -m taichi_swim.train``, the exported networks, resume after SIGTERM."""
import csv
import json
import os
import signal

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.spaces import Box
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan, VecEnvWrapper

import toy_envs
from taichi_swim.evaluate import main as evaluate_main
from taichi_swim.train.a2c import A2C, A2CConfig
from taichi_swim.train.checkpoint import load_checkpoint
from taichi_swim.train.ddpg import DDPG, DDPGConfig
from taichi_swim.train.evaluation import load_policy, numpy_policy
from taichi_swim.train.logging_utils import RunLogger
from taichi_swim.train.run import main
from taichi_swim.train.sb3_env import SB3VecEnv

torch.set_num_threads(1)

SAME_STEP = json.dumps({"autoreset_mode": "SameStep", "dim": 1})
TOY = ["--env-name", toy_envs.POINT_MASS_ID, "--env-options", SAME_STEP, "--no-progress", "--no-tensorboard"]
LENGTHS = (2, 3, 4)       # episode length of each counter env
NAN_AT = 5                # CounterVecEnv(nan=True): env 1's observation and reward are NaN at this step


class CounterEnv(gym.Env):
    """Env ``i`` of ``CounterVecEnv`` on its own (the reference through SB3's DummyVecEnv and Monitor)."""

    def __init__(self, i: int):
        self.i, self.length = i, LENGTHS[i]
        self.observation_space = Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.array([0, self.i], np.float32), {}

    def step(self, action):
        self.t += 1
        reward = float(self.t + action[0])
        end = self.t >= self.length
        term, trunc = end and self.i == 0, end and self.i != 0       # env 0 terminates, the others time out
        return np.array([self.t, self.i], np.float32), reward, term, trunc, {}


class CounterVecEnv(VectorEnv):
    """The counter envs batched, SAME_STEP autoreset (final observation in info), as our swimming envs."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, nan: bool = False):
        self.num_envs, self.nan, self.steps = len(LENGTHS), nan, 0
        self.single_observation_space = Box(-np.inf, np.inf, (2,), np.float32)
        self.single_action_space = Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.t = np.zeros(self.num_envs, np.int64)
        self.lengths = np.array(LENGTHS)

    def _obs(self):
        return np.stack([self.t, np.arange(self.num_envs)], axis=1).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        self.t[:] = 0
        return self._obs(), {}

    def step(self, actions):
        self.steps += 1
        self.t += 1
        reward = self.t + np.asarray(actions, np.float64).reshape(-1)
        end = self.t >= self.lengths
        term, trunc = end & (np.arange(self.num_envs) == 0), end & (np.arange(self.num_envs) != 0)
        obs = self._obs()
        if self.nan and self.steps == NAN_AT:
            obs[1], reward[1] = np.nan, np.inf
        info = {"final_obs": obs.copy(), "_final_obs": end.copy()}
        self.t[end] = 0
        return np.where(end[:, None], self._obs(), obs), reward, term, trunc, info


def test_adapter_steps_like_sb3s_dummy_vec_env_of_the_single_envs():
    ours = SB3VecEnv(CounterVecEnv())
    reference = DummyVecEnv([lambda i=i: Monitor(CounterEnv(i)) for i in range(len(LENGTHS))])
    assert ours.observation_space == reference.observation_space and ours.action_space == reference.action_space
    np.testing.assert_array_equal(ours.reset(), reference.reset())
    rng = np.random.default_rng(0)
    for _ in range(13):
        actions = rng.uniform(-1, 1, (3, 1)).astype(np.float32)
        obs, rewards, dones, infos = ours.step(actions)
        obs_ref, rewards_ref, dones_ref, infos_ref = reference.step(actions)
        np.testing.assert_array_equal(obs, obs_ref)
        np.testing.assert_allclose(rewards, rewards_ref, rtol=1e-6)
        np.testing.assert_array_equal(dones, dones_ref)
        for info, ref in zip(infos, infos_ref):
            assert ("terminal_observation" in info) == ("terminal_observation" in ref)
            if "terminal_observation" in ref:
                np.testing.assert_array_equal(info["terminal_observation"], ref["terminal_observation"])
            assert info.get("TimeLimit.truncated", False) == ref.get("TimeLimit.truncated", False)
            assert ("episode" in info) == ("episode" in ref)
            if "episode" in ref:
                assert info["episode"]["l"] == ref["episode"]["l"]
                assert info["episode"]["r"] == pytest.approx(ref["episode"]["r"], abs=1e-5)
    assert ours.env_steps == 13 * 3
    episodes = ours.pop_episodes()
    assert len(episodes["returns"]) == 6 + 4 + 3 and episodes["lengths"][:4] == [2, 3, 2, 4]    # as they ended
    assert episodes["env_steps"][:4] == [6, 9, 12, 12]     # the adapter's transitions when each ended


def test_adapter_keeps_nan_from_the_learner_and_refuses_next_step_envs():
    reference = VecCheckNan(_InjectNaN(DummyVecEnv([lambda: CounterEnv(0)])), raise_exception=True)
    reference.reset()
    with pytest.raises(ValueError, match="found nan in observations"):      # SB3 catches what our guard removes
        reference.step(np.zeros((1, 1), np.float32))
    ours = SB3VecEnv(CounterVecEnv(nan=True))
    checked = VecCheckNan(ours, raise_exception=True)
    checked.reset()
    for _ in range(8):
        obs, rewards, _dones, infos = checked.step(np.zeros((3, 1), np.float32))
        assert np.isfinite(obs).all() and np.isfinite(rewards).all()
        assert all(np.isfinite(i["terminal_observation"]).all() for i in infos if "terminal_observation" in i)
    assert ours.nonfinite == 1
    ours.step(np.full((3, 1), np.nan, np.float32))     # a diverged learner's actions never reach the env
    assert ours.nonfinite_actions == 3
    with pytest.raises(ValueError, match="SAME_STEP autoreset"):
        SB3VecEnv(toy_envs.PointMassVecEnv(num_envs=2, autoreset_mode="NextStep"))


class _InjectNaN(VecEnvWrapper):
    """A NaN in every observation of an SB3 VecEnv, unguarded."""

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        obs[0] = np.nan
        return obs, rewards, dones, infos


@pytest.mark.parametrize("algo,args", [
    ("ddpg", ["--num-envs", "2", "--num-env-steps", "1500", "--ddpg.learning-starts", "200",
              "--ddpg.batch-size", "64", "--ddpg.iteration-steps", "500", "--no-use-linear-lr-decay"]),
    ("a2c", ["--num-envs", "8", "--num-env-steps", "12000", "--a2c.lr", "3e-3", "--a2c.iteration-steps", "2000"]),
])
def test_ddpg_and_a2c_learn_the_point_mass(tmp_path, capsys, algo, args):
    """Doing nothing scores about -6.7 (20 steps of -x^2, x uniform in [-1, 1]); random actions much less."""
    out = tmp_path / algo
    assert main(TOY + ["--algo", algo, "--save-dir", str(out), "--eval-episodes", "16", "--checkpoint-every", "1"]
                + args) == 0
    printed = capsys.readouterr().out
    final = float(printed.split("deterministic evaluation: return ")[1].split()[0])
    assert final > -3.0, printed
    for name in ("console_output.log", "progress.csv", "learning_curve.png", "final.pt", "ckpt_000002.pt",
                 "returns.npz", "returns.png"):
        assert (out / name).is_file(), name
    with open(out / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows[-1]["algo"] == algo and int(rows[-1]["env_steps"]) >= int(args[args.index("--num-env-steps") + 1])
    assert {"episode_return", "fps", "nonfinite_transitions"} <= set(rows[-1])
    assert ("critic_loss" if algo == "ddpg" else "value_loss") in rows[-1]
    assert main(["--resume", "--save-dir", str(out), "--no-progress"]) == 0      # budget reached: nothing to do
    capsys.readouterr()
    num_envs = args[args.index("--num-envs") + 1]      # the final evaluation's env: 16 episodes, seed 1 + 10000
    assert evaluate_main(["--load-dir", str(out), "--num-trajs", "16", "--num-envs", num_envs, "--seed", "10001"]) == 0
    assert f"return {final:.3f}" in capsys.readouterr().out     # the exported actor acts as in training's evaluation


def _trainer(algo):
    env = toy_envs.PointMassVecEnv(num_envs=4, autoreset_mode="SameStep")
    if algo == "ddpg":
        return DDPG(env, DDPGConfig(num_envs=4, num_env_steps=400, learning_starts=100, batch_size=16,
                                    iteration_steps=200, hidden_sizes=(8,), activation="relu"))
    return A2C(env, A2CConfig(num_envs=4, num_env_steps=400, iteration_steps=200, hidden_sizes=(8, 8)))


@pytest.mark.parametrize("algo", ["ddpg", "a2c"])
def test_the_exported_actor_and_critic_compute_what_sb3s_networks_do(algo):
    trainer = _trainer(algo)
    trainer.learn()
    obs = np.random.default_rng(1).uniform(-1, 1, (5, 2)).astype(np.float32)
    ours = numpy_policy(trainer.actor, trainer.obs_normalizer, trainer.env.single_action_space)(obs)
    sb3, _ = trainer.model.predict(obs, deterministic=True)
    np.testing.assert_allclose(ours, sb3, atol=1e-6)
    with torch.no_grad():
        x = torch.as_tensor(obs)
        if algo == "ddpg":
            a = torch.as_tensor(sb3)
            expected = trainer.model.critic.q1_forward(x, a).squeeze(-1)
            got = trainer.critic(torch.cat([x, a], dim=1))
        else:
            expected, got = trainer.model.policy.predict_values(x).squeeze(-1), trainer.critic(x)
    torch.testing.assert_close(got, expected)
    assert not torch.allclose(trainer.actor(x), _trainer(algo).actor(x))      # training changed the weights


def test_ddpg_stops_on_sigterm_with_a_checkpoint_and_resume_continues_from_its_weights(tmp_path, monkeypatch):
    out = tmp_path / "run"
    log = RunLogger.log

    def log_then_signal(self, metrics):
        log(self, metrics)
        if metrics["env_steps"] == 400:
            os.kill(os.getpid(), signal.SIGTERM)
    monkeypatch.setattr(RunLogger, "log", log_then_signal)
    args = TOY + ["--algo", "ddpg", "--save-dir", str(out), "--num-envs", "2", "--num-env-steps", "800",
                  "--ddpg.learning-starts", "100", "--ddpg.batch-size", "16", "--ddpg.iteration-steps", "200",
                  "--hidden-sizes", "16", "--checkpoint-every", "0", "--eval-episodes", "0",
                  "--eval-every-episodes", "10", "--eval-episodes-per-round", "2"]
    assert main(args) == 128 + signal.SIGTERM
    saved = load_checkpoint(out / "latest.pt")
    assert saved["global_step"] == 400 and saved["algo"] == "ddpg" and not (out / "final.pt").exists()
    npz = dict(np.load(out / "returns.npz"))
    assert npz["train_env_steps"].max() <= 400 and len(npz["round_episode"]) > 0

    resumed = DDPG(toy_envs.PointMassVecEnv(num_envs=2, autoreset_mode="SameStep", dim=1),
                   DDPGConfig(num_envs=2, hidden_sizes=(16,), learning_starts=100, batch_size=16))
    resumed.load_state_dict(saved["trainer"])
    assert resumed.model.num_timesteps == 400
    assert all(torch.equal(resumed.actor.state_dict()[k], v) for k, v in saved["actor"].items())

    monkeypatch.setattr(RunLogger, "log", log)
    assert main(["--resume", "--save-dir", str(out), "--no-progress"]) == 0
    with open(out / "progress.csv", newline="") as f:
        assert [int(r["env_steps"]) for r in csv.DictReader(f)] == [200, 400, 600, 800]
    final = load_checkpoint(out / "final.pt")
    assert final["global_step"] == 800 and final["iteration"] == 4
    after = dict(np.load(out / "returns.npz"))
    kept = npz["train_episode"]
    np.testing.assert_array_equal(after["train_return"][:len(kept)], npz["train_return"])   # entries kept
    assert np.all(np.diff(after["train_episode"]) == 1) and after["train_env_steps"].max() == 800
    actor, _, _ = load_policy(out / "final.pt")
    assert actor.init_kwargs["action_bounds"] == [[-1.0], [1.0]]


def test_adapter_on_the_swimming_env_times_out_like_sb3_expects():
    from taichi_swim.envs.swim import SwimVectorEnv

    env = SwimVectorEnv(1, episode_length=6, water="flat", control_mode="torque")   # the kernels of the video test
    vec = SB3VecEnv(env, {"stagger": 3})
    vec.seed(4)
    first = vec.reset()
    assert first.shape == (1, env.obs_dim) and env.elapsed[0] in (0, 3)
    steps = 6 - int(env.elapsed[0])
    for t in range(steps):
        obs, rewards, dones, infos = vec.step(np.zeros((1, 23), np.float32))
        assert bool(dones[0]) == (t == steps - 1)
    assert infos[0]["TimeLimit.truncated"] is True and infos[0]["episode"]["l"] == steps
    np.testing.assert_allclose(obs[0], first[0], atol=0.2)               # the next episode's start pose ...
    assert np.abs(infos[0]["terminal_observation"] - obs[0]).max() > 1e-3   # ... and the last one apart
    episodes = vec.pop_episodes()
    assert episodes["returns"] == [pytest.approx(infos[0]["episode"]["r"])] and episodes["env_steps"] == [steps]
    assert {"reward_head_above_water", "reward_upright"} <= set(episodes["reward_terms"])
    assert vec.blown_up == vec.nonfinite == 0
    vec.close()


def test_the_linear_learning_rate_decays_to_zero_and_never_below():
    from taichi_swim.train.sb3_trainer import lr_schedule
    schedule = lr_schedule(1e-3, True)
    assert schedule(1.0) == 1e-3 and schedule(0.25) == 2.5e-4 and schedule(-0.01) == 0.0
    assert lr_schedule(1e-3, False) == 1e-3
