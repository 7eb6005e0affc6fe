"""Faults in the humanoid envs: blown-up states during a real PPO run, env workers that die or hang."""
import csv
import os
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch

import taichi_swim
from taichi_swim.envs import SwimVectorEnv
from taichi_swim.envs.processes import CLOSE_GRACE, ProcessVectorEnv, WorkerError
from taichi_swim.train.logging_utils import RunLogger
from taichi_swim.train.ppo import PPO, PPOConfig

torch.set_num_threads(1)


@pytest.fixture(scope="module", autouse=True)
def f64():
    taichi_swim.init(precision="float64")


class InjectFaults(gym.vector.VectorWrapper):
    """Before every step, puts a NaN velocity, a 1e30 coordinate and a NaN water cell into three random envs."""

    def __init__(self, env, seed=0):
        super().__init__(env)
        self.rng = np.random.default_rng(seed)
        self.injected = 0

    def step(self, actions):
        state = self.env.state
        nan_qd, huge_q, nan_water = self.rng.choice(self.env.num_envs, 3, replace=False)
        state.qd[nan_qd, self.rng.integers(state.qd.shape[1])] = float("nan")
        state.q[huge_q, self.rng.integers(3)] = 1e30
        state.water_eta[nan_water, self.rng.integers(state.water_eta.shape[1]), 5] = float("nan")
        self.injected += 3
        return self.env.step(actions)


def test_ppo_on_64_grid_water_envs_with_injected_blow_ups_keeps_finite_weights_and_logs_the_resets(tmp_path):
    env = InjectFaults(SwimVectorEnv(64, water="grid", episode_length=50))
    swim, read = env.unwrapped, []
    surface, reward = swim.surface_torch, swim.reward_torch

    def surface_torch(eta, x, y):       # what the surface lookup and the reward read is finite
        read.append(all(bool(torch.isfinite(a).all()) for a in (eta, x, y) if a is not None))
        return surface(eta, x, y)

    def reward_torch(parts, targets, actions):
        read.append(all(bool(torch.isfinite(v).all()) for v in parts.values()))
        return reward(parts, targets, actions)
    swim.surface_torch, swim.reward_torch = surface_torch, reward_torch
    cfg = PPOConfig(num_envs=64, num_steps=4, num_mini_batch=4, ppo_epoch=2, num_env_steps=3 * 64 * 4)
    ppo = PPO(env, cfg)
    with RunLogger(tmp_path, cfg.num_env_steps, progress=False, tensorboard=False) as logger:
        ppo.learn(lambda _trainer, metrics: logger.log(metrics))
    env.close()
    with open(tmp_path / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(read) > 36 and all(read)
    assert len(rows) == 3 and sum(int(r["blown_up_resets"]) for r in rows) == env.injected == 36
    assert all(int(r["skipped_batches"]) == 0 and np.isfinite(float(r["policy_loss"])) for r in rows)
    for module in (ppo.actor, ppo.critic, ppo.obs_normalizer):
        assert all(bool(torch.isfinite(p).all()) for p in module.parameters())
    assert all(bool(torch.isfinite(b).all()) for b in ppo.obs_normalizer.buffers())


def _reaped(proc) -> bool:
    return proc.exitcode is not None and not os.path.exists(f"/proc/{proc.pid}")


def _workers(env):
    return list(env._procs)


def test_a_killed_worker_is_named_with_its_envs_and_close_reaps_every_worker():
    env = ProcessVectorEnv(3, workers=2, water="flat")
    env.reset(seed=0)
    procs = _workers(env)
    os.kill(procs[1].pid, signal.SIGKILL)              # killed while idle
    with pytest.raises(WorkerError, match=r"env worker 1 of 2 \(pid \d+, envs 2\.\.2\) died: it was killed by SIGKILL"):
        env.reset(seed=1)
    with pytest.raises(WorkerError, match="unusable.*env worker 1"):      # and it stays an error, not a hang
        env.step(np.zeros((3, 23)))
    t0 = time.monotonic()
    env.close()
    assert time.monotonic() - t0 < CLOSE_GRACE + 10
    assert all(_reaped(p) for p in procs)


def test_a_stopped_worker_times_out_naming_it_and_close_does_not_block():
    env = ProcessVectorEnv(3, workers=2, water="flat", worker_timeout=3.0)
    env.reset(seed=0)
    procs = _workers(env)
    os.kill(procs[0].pid, signal.SIGSTOP)              # hung
    try:
        t0 = time.monotonic()
        with pytest.raises(WorkerError, match=r"env worker 0 of 2 \(pid \d+, envs 0\.\.1\): no answer within 3 s"):
            env.reset(seed=1)
        assert time.monotonic() - t0 < 15
        t0 = time.monotonic()
        env.close()
        assert time.monotonic() - t0 < CLOSE_GRACE + 10
        assert all(_reaped(p) for p in procs)
    finally:
        for p in procs:
            if p.exitcode is None:
                os.kill(p.pid, signal.SIGKILL)


PARENT_SCRIPT = """
import time

from taichi_swim.envs.processes import ProcessVectorEnv


class SlowToBuild:
    '''An env whose construction takes a minute, as a long first kernel compile does.'''

    def __init__(self, num_envs, **kwargs):
        time.sleep(60)


if __name__ == "__main__":
    ProcessVectorEnv(2, workers=2, env_class=SlowToBuild)
"""


def _stat(pid) -> list[str] | None:
    """The fields of /proc/PID/stat after the command name (state first, then the parent's pid), or None."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()
    except FileNotFoundError:       # exited meanwhile
        return None


def _children(pid: int) -> list[int]:
    return [int(e) for e in filter(str.isdigit, os.listdir("/proc")) if (_stat(e) or [0, -1])[1] == str(pid)]


def _cmdline(pid: int) -> bytes:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read()
    except FileNotFoundError:
        return b""


def _alive(pid: int) -> bool:
    stat = _stat(pid)
    return stat is not None and stat[0] != "Z"


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs Linux's /proc and prctl")
def test_workers_building_their_envs_die_with_a_parent_killed_by_sigkill(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT_SCRIPT)
    parent = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path)
    workers = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(workers) < 2:   # the two workers (and spawn's resource tracker)
            time.sleep(0.2)
            workers = [p for p in _children(parent.pid) if b"spawn_main" in _cmdline(p)]
        assert len(workers) == 2, "the workers did not start"
        time.sleep(2.0)                             # they are now in their minute-long construction
        assert all(_alive(p) for p in workers)
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(p) for p in workers):
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers), "workers outlived their killed parent"
    finally:
        parent.kill()
        for p in filter(_alive, workers):
            os.kill(p, signal.SIGKILL)
