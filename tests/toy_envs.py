"""Tiny, fast tasks for the training tests, in pure torch.

``PointMassVecEnv``: a batched velocity-controlled point in R^dim that must reach the origin. Observation = position
(uniform in [-1, 1]^dim at reset), action in [-1, 1]^dim, ``pos' = pos + step_size * clip(a)``, reward
``-|pos'|^2 - 0.01 |a|^2`` (terms in ``info["reward_dist"]``, ``info["reward_ctrl"]``), terminated (with a -10 penalty)
when a coordinate leaves [-bound, bound], truncated after ``max_episode_steps``. It is a gymnasium ``VectorEnv``
(numpy API, NEXT_STEP or SAME_STEP autoreset) and a ``DifferentiableVectorEnv`` (torch API, same-step reset).
``info["head_above_water"]`` (1 when |pos'| < 0.25) and ``info["forward_velocity"]`` (speed towards the origin)
stand in for the swimming task metrics.

``ConstantRewardVecEnv``: observation always 0, reward 1, never terminates, truncated after ``max_episode_steps``.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium.spaces import Box
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

POINT_MASS_ID = "taichi_swim_test/PointMass-v0"            # vector_entry_point (batched, differentiable)
POINT_MASS_SYNC_ID = "taichi_swim_test/PointMassSync-v0"   # single env only -> SyncVectorEnv (not differentiable)
CONSTANT_ID = "taichi_swim_test/ConstantReward-v0"


class PointMassVecEnv(VectorEnv):
    def __init__(self, num_envs: int = 8, max_episode_steps: int = 20, autoreset_mode="NextStep", dim: int = 2,
                 step_size: float = 0.2, bound: float = 1.5, control_mode: str = "position"):
        if control_mode not in ("position", "torque"):
            raise ValueError(f"control_mode must be 'position' or 'torque', got {control_mode!r}")
        self.num_envs, self.max_episode_steps = num_envs, max_episode_steps
        self.step_size, self.bound, self.control_mode = step_size, bound, control_mode
        self.metadata = {"autoreset_mode": AutoresetMode(autoreset_mode)}
        self.single_observation_space = Box(-np.inf, np.inf, (dim,), np.float32)
        self.single_action_space = Box(-1.0, 1.0, (dim,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.gen = torch.Generator().manual_seed(0)
        self.pos = torch.zeros(num_envs, dim)
        self.t = torch.zeros(num_envs, dtype=torch.long)
        self._pending = torch.zeros(num_envs, dtype=torch.bool)

    # -- shared dynamics -------------------------------------------------------------------------------------
    def _initial(self, n: int) -> torch.Tensor:
        return torch.rand(n, self.pos.shape[1], generator=self.gen) * 2 - 1

    def _reset_all(self, seed):
        if seed is not None:
            self.gen.manual_seed(seed)
        self.pos = self._initial(self.num_envs)
        self.t.zero_()
        self._pending.zero_()

    def _transition(self, actions: torch.Tensor):
        a = torch.clamp(actions, -1.0, 1.0)
        new = self.pos + self.step_size * a
        dist = -(new * new).sum(-1)
        ctrl = -0.01 * (a * a).sum(-1)
        term = (new.detach().abs() > self.bound).any(-1)
        self.t += 1
        trunc = (self.t >= self.max_episode_steps) & ~term
        reward = dist + ctrl - 10.0 * term.float()
        r_old, r_new = self.pos.detach().norm(dim=-1), new.detach().norm(dim=-1)
        info = {"reward_dist": dist.detach(), "reward_ctrl": ctrl.detach(),
                "head_above_water": (r_new < 0.25).float(), "forward_velocity": (r_old - r_new) / self.step_size}
        return new, reward, term, trunc, info

    def _same_step_reset(self, new: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        self.pos = torch.where(done[:, None], self._initial(self.num_envs), new)
        self.t[done] = 0
        return self.pos

    # -- gymnasium VectorEnv API (numpy) ---------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        self._reset_all(seed)
        return self.pos.numpy().copy(), {}

    def step(self, actions):
        with torch.no_grad():
            pending = self._pending.clone()
            new, reward, term, trunc, info = self._transition(torch.as_tensor(np.asarray(actions), dtype=torch.float32))
            if self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP:
                new = torch.where(pending[:, None], self._initial(self.num_envs), new)
                reward[pending], term[pending], trunc[pending] = 0.0, False, False
                self.t[pending] = 0
                self.pos = new
                self._pending = term | trunc
                obs = new
            else:
                done = term | trunc
                info["final_obs"] = new.numpy().copy()
                info["_final_obs"] = done.numpy()
                obs = self._same_step_reset(new, done)
        info = {k: (v.numpy().copy() if isinstance(v, torch.Tensor) else v) for k, v in info.items()}
        return obs.numpy().copy(), reward.numpy().astype(np.float64), term.numpy(), trunc.numpy(), info

    # -- DifferentiableVectorEnv API (torch) -------------------------------------------------------------------
    def diff_reset(self, seed: int | None = None, options: dict | None = None) -> torch.Tensor:
        """``options={"stagger": k}``: elapsed steps start at random multiples of k below the episode length."""
        self._reset_all(seed)
        k = int((options or {}).get("stagger", 0))
        if k:
            self.t = k * torch.randint(0, -(-self.max_episode_steps // k), (self.num_envs,), generator=self.gen)
        return self.pos.clone()

    def diff_step(self, actions: torch.Tensor):
        new, reward, term, trunc, info = self._transition(actions)
        done = term | trunc
        info["final_obs"] = new
        obs = self._same_step_reset(new, done)
        return obs, reward, term, trunc, info

    def detach(self) -> None:
        self.pos = self.pos.detach()


class PointMassEnv(gym.Env):
    """Single-env PointMass (numpy; time limit added by ``gymnasium.make``)."""

    def __init__(self, dim: int = 2, step_size: float = 0.2, bound: float = 1.5, control_mode: str = "position"):
        self.observation_space = Box(-np.inf, np.inf, (dim,), np.float32)
        self.action_space = Box(-1.0, 1.0, (dim,), np.float32)
        self.step_size, self.bound = step_size, bound
        self.pos = np.zeros(dim, np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-1, 1, self.pos.shape).astype(np.float32)
        return self.pos.copy(), {}

    def step(self, action):
        a = np.clip(action, -1.0, 1.0)
        self.pos = (self.pos + self.step_size * a).astype(np.float32)
        term = bool(np.any(np.abs(self.pos) > self.bound))
        dist, ctrl = -float(self.pos @ self.pos), -0.01 * float(a @ a)
        return self.pos.copy(), dist + ctrl - 10.0 * term, term, False, {"reward_dist": dist, "reward_ctrl": ctrl}


class ConstantRewardVecEnv(VectorEnv):
    def __init__(self, num_envs: int = 4, max_episode_steps: int = 10, autoreset_mode="NextStep"):
        self.num_envs, self.max_episode_steps = num_envs, max_episode_steps
        self.metadata = {"autoreset_mode": AutoresetMode(autoreset_mode)}
        self.single_observation_space = Box(-np.inf, np.inf, (1,), np.float32)
        self.single_action_space = Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.t = np.zeros(num_envs, dtype=np.int64)
        self._pending = np.zeros(num_envs, dtype=bool)

    def reset(self, *, seed=None, options=None):
        self.t[:] = 0
        self._pending[:] = False
        return np.zeros((self.num_envs, 1), np.float32), {}

    def step(self, actions):
        obs = np.zeros((self.num_envs, 1), np.float32)
        reward = np.ones(self.num_envs)
        term = np.zeros(self.num_envs, dtype=bool)
        self.t += 1
        trunc = self.t >= self.max_episode_steps
        info = {}
        if self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP:
            reward[self._pending] = 0.0
            trunc[self._pending] = False
            self.t[self._pending] = 0
            self._pending = trunc.copy()
        else:
            info = {"final_obs": obs.copy(), "_final_obs": trunc.copy()}
            self.t[trunc] = 0
        return obs, reward, term, trunc, info


def _register():
    if POINT_MASS_ID not in gym.registry:
        gym.register(POINT_MASS_ID, entry_point=PointMassEnv, vector_entry_point=PointMassVecEnv, max_episode_steps=20)
        gym.register(POINT_MASS_SYNC_ID, entry_point=PointMassEnv, max_episode_steps=20)
        gym.register(CONSTANT_ID, vector_entry_point=ConstantRewardVecEnv, max_episode_steps=10)


_register()
