"""Gymnasium environments of the box humanoid in the pool, batched natively on the Taichi simulator.

``SwimVectorEnv`` steps all N environments with one call into the kernels; ``SwimEnv`` is a batch of one.
Observations and rewards are computed in torch from the simulator's state so that the differentiable step
(``SwimVectorEnv.diff_step``) reuses exactly the same task definition.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv

from .. import runtime
from ..kernels import pool
from ..kernels.articulation import SimParams
from ..kernels.water import WaterConfig
from ..model.urdf import humanoid_spec

REWARD_TERMS = ("head_above_water", "head_clearance", "surface_distance", "rise", "upright", "forward_velocity",
                "joint_velocity", "joint_limit", "torque", "alive")

# "float" weighs head_clearance 1: once the head is out, head_above_water saturates within ~5 cm and nothing else
# rewards a margin, so policies hovered the head at the surface and lost it; with the term, PPO's head-up fraction
# was higher at every checkpoint from 0.8M env steps on (91.5 % against 78.9 % at 2.3M, seed 1, README).
REWARD_PRESETS = {
    "float": dict(head_above_water=1.0, head_clearance=1.0, surface_distance=1.0, rise=1.0, upright=0.2,
                  forward_velocity=0.0, joint_velocity=0.05, joint_limit=0.05, torque=0.05, alive=0.0),
    "float_sparse": dict(head_above_water=1.0, head_clearance=0.0, surface_distance=0.0, rise=0.0, upright=0.0,
                         forward_velocity=0.0, joint_velocity=0.0, joint_limit=0.0, torque=0.0, alive=0.0),
    "forward": dict(head_above_water=0.5, head_clearance=0.0, surface_distance=0.5, rise=0.5, upright=0.1,
                    forward_velocity=1.0, joint_velocity=0.05, joint_limit=0.05, torque=0.05, alive=0.0),
}

HEAD_OFFSET = (0.0, 0.0, 0.19)      # head centre in the torso frame (m)
HEAD_CLEARANCE = 0.15               # head height above the surface where the head_clearance term saturates (m)
END_EFFECTORS = ("right_foot", "left_foot", "right_hand", "left_hand")


@dataclass
class SwimConfig:
    """Task and simulation options of the swimming environments."""

    task: str = "float"
    """'float' (keep the head above water) or 'forward' (swim along +x with the head up)"""
    control_mode: str = "position"
    """'position': tar_q += action_scale·a, PD with max torques; 'torque': τ = clip(a, -1, 1)·max torque"""
    action_scale: float = 0.03
    """position mode: target change per control step per unit action [rad]"""
    torque_speed_limit: float = 0.0
    """torque mode: scale max torque by 1/(1+(q̇/limit)²) [rad/s]; 0 = off"""
    control_skip: int = 10
    """simulation steps per control step"""
    fluid_refresh: int = 5
    """fluid forces are recomputed every this many simulation steps (must divide control_skip)"""
    episode_length: int = 240
    """control steps per episode (then truncated)"""
    water: str = "grid"
    """'grid' (simulated free surface) or 'flat' (the assignment's plane)"""
    grid_resolution: int = 32
    """water cells per side in grid mode (32 = 0.25 m cells; chosen by measurement, see README)"""
    water_damping: float = 0.2
    """wave damping rate [1/s]"""
    drag_coef: float = 300.0
    """linear drag coefficient [N·s/m³]"""
    mass_scale: float = 1.0
    """body weight scale (1.05 = the assignment's +5 % task)"""
    start_height: float | None = None
    """torso start height [m]; default 1.3 (float) or 1.75 (forward)"""
    reset_noise_q: float = 0.01
    """uniform noise on joint angles at reset [rad]"""
    reset_noise_qd: float = 0.1
    """uniform noise on joint velocities at reset [rad/s]"""
    reward_preset: str | None = None
    """named reward weights (see REWARD_PRESETS); default by task"""
    reward_weights: dict = field(default_factory=dict)
    """overrides of individual reward weights"""
    invalid_action: str = "raise"
    """NaN/inf actions: 'raise' a ValueError or 'zero' them (and flag info['invalid_action'])"""
    blowup_velocity: float = 1000.0
    """a state with any |q̇| above this [rad/s or m/s] (or non-finite) counts as blown up and is reset"""

    def validate(self) -> None:
        def need(ok, name, what):
            if not ok:
                raise ValueError(f"SwimConfig.{name} {what}, got {getattr(self, name)!r}")
        need(self.task in ("float", "forward"), "task", "must be 'float' or 'forward'")
        need(self.control_mode in ("position", "torque"), "control_mode", "must be 'position' or 'torque'")
        need(self.water in ("grid", "flat"), "water", "must be 'grid' or 'flat'")
        for name in ("control_skip", "fluid_refresh", "episode_length"):
            need(isinstance(getattr(self, name), int) and getattr(self, name) >= 1, name, "must be a positive int")
        need(self.control_skip % self.fluid_refresh == 0, "fluid_refresh", "must divide control_skip")
        for name in ("action_scale", "mass_scale", "drag_coef", "blowup_velocity"):
            need(math.isfinite(getattr(self, name)) and getattr(self, name) > 0, name, "must be finite and > 0")
        for name in ("reset_noise_q", "reset_noise_qd", "water_damping", "torque_speed_limit"):
            need(math.isfinite(getattr(self, name)) and getattr(self, name) >= 0, name, "must be finite and >= 0")
        need(self.invalid_action in ("raise", "zero"), "invalid_action", "must be 'raise' or 'zero'")
        need(self.reward_preset is None or self.reward_preset in REWARD_PRESETS, "reward_preset",
             f"must be one of {sorted(REWARD_PRESETS)}")
        unknown = set(self.reward_weights) - set(REWARD_TERMS)
        need(not unknown, "reward_weights", f"has unknown terms {sorted(unknown)}; known: {REWARD_TERMS}")

    @property
    def weights(self) -> dict:
        preset = self.reward_preset or ("float" if self.task == "float" else "forward")
        w = dict(REWARD_PRESETS[preset])
        w.update(self.reward_weights)
        return w

    @property
    def torso_start(self) -> float:
        if self.start_height is not None:
            return self.start_height
        return 1.3 if self.task == "float" else 1.75


class SwimVectorEnv(VectorEnv):
    """N swimming humanoids stepped together by the Taichi kernels.

    Action (23,), in [-1, 1]: position mode changes the PD targets by ``action_scale``·a per control step;
    torque mode applies a·max torque. Out-of-range actions are clipped; NaN/inf follow ``invalid_action``.

    Observation (float32), every entry of order one:
      joint angles q [rad] (23) · joint velocities q̇/10 [rad/s] (23) · torso height − surface z [m] (1) ·
      torso x and z axes in world (6) · torso velocity /2 [m/s] (3, world) · torso angular velocity /5 [rad/s]
      (3, torso frame) · head height above the local water surface ×2 [m] (1) · feet and hands positions
      relative to the torso in the torso frame [m] (12) · PD targets [rad] (23, position mode only) ·
      submerged fraction of every box (16).

    Reward: the weighted sum of named terms, each bounded in [-1, 1] (``info["reward_<term>"]`` holds the
    weighted terms, which add up exactly to the reward): head_above_water (smooth indicator of the head
    centre above the local surface), head_clearance (height of the head centre above the surface, clipped to
    [0, 0.15 m], / 0.15), surface_distance (−depth of the head below the surface, clipped to 1 m),
    rise (torso upward velocity, clipped to ±1 m/s, while the head is under water),
    upright (torso z axis · world z), forward_velocity (torso x velocity, clipped to ±1 m/s), joint_velocity
    (−mean (q̇/10)², clipped), joint_limit (−share of joints in the outer 5 % of their range), torque
    (−mean (τ/τ_max)²), alive (1 per step).

    Task metrics in ``info`` (per env): ``head_above_water`` (bool, head centre above the local surface),
    ``head_height`` (head centre minus local surface z [m], negative under water), ``forward_velocity`` [m/s].

    Episodes end by time-out only (``truncated``) unless the simulation blows up: that env is reset and
    flagged (``info["blown_up"]``, ``terminated``). Autoreset is same-step: the returned observation of a
    finished env is its new episode's first; ``info["final_obs"]`` holds the last one.
    ``reset(options={"stagger": True})`` starts each env's first episode at a random elapsed step in
    [0, episode_length), so that the batch's time-outs (truncations) are spread over time rather than all at once;
    ``{"stagger": k}`` (an int) draws the elapsed steps from the multiples of k below episode_length.
    ``diff_reset`` takes the same options.
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.SAME_STEP, "render_fps": 48}

    def __init__(self, num_envs: int = 1, config: SwimConfig | None = None, render_mode: str | None = None,
                 precision: str | None = None, **overrides):
        config = replace(config or SwimConfig(), **overrides)
        config.validate()
        if precision is not None:
            runtime.init(precision=precision)
        runtime.ensure_init()
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config, self.num_envs, self.render_mode = config, int(num_envs), render_mode
        spec = humanoid_spec(mass_scale=config.mass_scale)
        self.model_spec = spec
        params = SimParams(position_control=config.control_mode == "position",
                           torque_speed_limit=config.torque_speed_limit)
        water = WaterConfig(mode=config.water, resolution=config.grid_resolution, damping=config.water_damping,
                            drag_coef=config.drag_coef, dt=params.dt, refresh_every=config.fluid_refresh)
        self.sim = pool.acquire(spec, params, self.num_envs, config.control_skip + 1, water, owner=self)
        self._lease = self.sim._lease
        self.model, self.water = self.sim.model, self.sim.fluid
        self.nj = spec.num_dofs
        self.max_torque = spec.joint_max_torque[1:].astype(np.float64)
        self.lower, self.upper = spec.joint_lower[1:].astype(np.float64), spec.joint_upper[1:].astype(np.float64)
        self.effector_bodies = [spec.body_names.index(n) for n in END_EFFECTORS]
        self.obs_dim = 23 + 23 + 1 + 6 + 3 + 3 + 1 + 12 + (23 if self.position_mode else 0) + self.model.ng
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (self.nj,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.weights = config.weights
        self.targets = np.zeros((self.num_envs, self.nj))
        self.elapsed = np.zeros(self.num_envs, dtype=np.int64)
        self.episode_return = np.zeros(self.num_envs)
        self._rng = np.random.default_rng()
        self._renderer = None
        self._last_obs = None

    @property
    def position_mode(self) -> bool:
        return self.config.control_mode == "position"

    # ------------------------------------------------------------------ reset / step
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self.action_space.seed(seed)
            self.observation_space.seed(seed)
        self._reset_envs(np.arange(self.num_envs))
        self._stagger(options)
        obs, _ = self._observe()
        self._last_obs = obs
        return obs.astype(np.float32), {}

    def _stagger(self, options: dict | None) -> None:
        """Apply the reset options: {"stagger": True | k} sets each env's elapsed steps to a random multiple of k
        (True: 1) below episode_length."""
        options = options or {}
        unknown = set(options) - {"stagger"}
        if unknown:
            raise ValueError(f"reset options: unknown {sorted(unknown)} (known: 'stagger')")
        stagger = options.get("stagger", False)
        if isinstance(stagger, bool):
            stagger = int(stagger)
        if not isinstance(stagger, (int, np.integer)) or stagger < 0:
            raise ValueError(f"reset option 'stagger' must be a bool or a step count >= 0, got {stagger!r}")
        if stagger:
            phases = -(-self.config.episode_length // stagger)  # multiples of stagger below episode_length
            self.elapsed[:] = stagger * self._rng.integers(0, phases, self.num_envs)

    def _reset_envs(self, envs: np.ndarray) -> None:
        """Put the listed envs at the start pose with reset noise, still water, zero targets."""
        n = len(envs)
        if n == 0:
            return
        c = self.config
        q = np.tile(self.sim.default_q(), (n, 1))
        q[:, :3] = (0.0, 0.0, c.torso_start)
        q[:, 3:7] = (1.0, 0.0, 0.0, 0.0)
        q[:, 7:] = self._rng.uniform(-c.reset_noise_q, c.reset_noise_q, (n, self.nj))
        qd = np.zeros((n, self.model.nv))
        qd[:, 6:] = self._rng.uniform(-c.reset_noise_qd, c.reset_noise_qd, (n, self.nj))
        self.sim.set_state(0, q, qd, envs)
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[envs] = True
        self.water.reset(mask)
        self.sim.settle_water(mask)
        self.targets[envs] = 0.0
        self.elapsed[envs] = 0
        self.episode_return[envs] = 0.0

    def _check_actions(self, actions) -> tuple[np.ndarray, np.ndarray]:
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, self.nj)
        bad = ~np.all(np.isfinite(a), axis=1)
        if bad.any():
            if self.config.invalid_action == "raise":
                raise ValueError(f"actions of envs {np.nonzero(bad)[0].tolist()} contain NaN or inf")
            a = np.where(np.isfinite(a), a, 0.0)
        return np.clip(a, -1.0, 1.0), bad

    def step(self, actions):
        a, invalid = self._check_actions(actions)
        if self.position_mode:
            self.targets = np.clip(self.targets + self.config.action_scale * a, self.lower, self.upper)
            self.sim.set_control(target=self.targets)
        else:
            self.sim.set_control(tau=a * self.max_torque)
        k = self.config.control_skip
        self.sim.steps(0, k)
        self.sim.copy_slot(k, 0)
        self.water.copy_last_to_first()
        blown = self.sim.blown_up(0, self.config.blowup_velocity)
        obs, parts = self._observe()
        reward, terms = self._reward(parts, a)
        self.elapsed += 1
        truncated = self.elapsed >= self.config.episode_length
        terminated = blown.copy()
        reward = np.where(blown, 0.0, reward)
        self.episode_return += reward
        info = {f"reward_{name}": np.where(blown, 0.0, value) for name, value in terms.items()}
        info["head_above_water"] = parts["head_rel"] > 0
        info["head_height"] = parts["head_rel"]
        info["forward_velocity"] = parts["vel"][:, 0]
        info["blown_up"] = blown
        info["invalid_action"] = invalid
        done = terminated | truncated
        if done.any():
            info["final_obs"] = obs.astype(np.float32).copy()
            info["_final_obs"] = done.copy()
            info["episode"] = {"r": self.episode_return.copy(), "l": self.elapsed.copy(), "_r": done.copy()}
            self._reset_envs(np.nonzero(done)[0])
            fresh, _ = self._observe()
            obs = np.where(done[:, None], fresh, obs)
        self._last_obs = obs
        return obs.astype(np.float32), reward, terminated, truncated, info

    # ------------------------------------------------------------------ observation and reward
    def _observe(self):
        """Observation (N, obs_dim) float64 and the named quantities the reward uses (numpy)."""
        self.sim.kinematics(0)
        pw, Rw = self.sim.body_poses()
        eta = torch.from_numpy(self.water.eta_numpy(0)) if self.water.has_grid else None
        obs, parts = self.observe_torch(torch.from_numpy(self.sim.get_q(0)), torch.from_numpy(self.sim.get_qd(0)),
                                        torch.from_numpy(pw), torch.from_numpy(Rw), eta,
                                        torch.from_numpy(self.targets))
        return obs.numpy(), {k: v.numpy() for k, v in parts.items()}

    def observe_torch(self, q, qd, pw, Rw, eta, targets):
        """Observation (N, obs_dim) and task quantities from state tensors (differentiable in torch).

        q (N, nq), qd (N, nv), pw (N, nb, 3), Rw (N, nb, 3, 3), eta (N, R, R) or None, targets (N, nj)."""
        m = self.model.spec
        dtype = q.dtype
        gb = torch.as_tensor(m.geom_body)
        centres = pw[:, gb] + torch.einsum("nbij,bj->nbi", Rw[:, gb], torch.as_tensor(m.geom_pos, dtype=dtype))
        rot = torch.einsum("nbij,bjk->nbik", Rw[:, gb], torch.as_tensor(m.geom_rot, dtype=dtype))
        reach = torch.einsum("nbij,bj->nbi", rot.abs(), torch.as_tensor(m.geom_half, dtype=dtype))[..., 2]
        geom_surface = self.surface_torch(eta, centres[..., 0], centres[..., 1])
        low, high = centres[..., 2] - reach, centres[..., 2] + reach
        geom_frac = ((geom_surface - low) / (high - low)).clamp(0.0, 1.0)
        surface = self.surface_torch(eta, pw[:, :, 0], pw[:, :, 1])
        parts = task_quantities(q, qd, pw, Rw, surface, self.effector_bodies)
        pieces = [parts["q"], parts["qd"] / 10.0, parts["torso_rel"][:, None], parts["axes"],
                  parts["vel"] / 2.0, parts["omega"] / 5.0, 2.0 * parts["head_rel"][:, None], parts["effectors"]]
        if self.position_mode:
            pieces.append(targets.to(dtype))
        pieces.append(geom_frac)
        return torch.cat(pieces, dim=1), parts

    def surface_torch(self, eta, x, y):
        """Local surface height z [m] at world points x, y (N, k); eta (N, R, R) or None (flat)."""
        depth = self.water.config.depth
        if eta is None:
            return torch.full_like(x, depth)
        return depth + bilinear(eta, x, y, self.water.config.extent)

    def _reward(self, parts, actions):
        reward, terms = self.reward_torch({k: torch.from_numpy(np.asarray(v)) for k, v in parts.items()},
                                          torch.from_numpy(self.targets), torch.from_numpy(actions))
        return reward.numpy(), {k: v.numpy() for k, v in terms.items()}

    def reward_torch(self, parts, targets, actions):
        """Reward (N,) and weighted terms from task quantities (torch; differentiable where smooth)."""
        if self.position_mode:
            predicted = parts["q"] + self.model.params.dt * parts["qd"]
            max_torque = torch.as_tensor(self.max_torque, dtype=parts["q"].dtype)
            kp = self.model.params.kp_per_max_torque * max_torque
            raw = kp * (targets - predicted) - self.model.params.kd_per_kp * kp * parts["qd"]
            torque_ratio = torch.tanh(raw / max_torque)
        else:
            torque_ratio = actions
        raw_terms = reward_terms(parts, torque_ratio, torch.as_tensor(self.lower), torch.as_tensor(self.upper))
        terms = {name: self.weights[name] * raw_terms[name] for name in REWARD_TERMS}
        reward = torch.zeros_like(parts["head_rel"])
        for name in REWARD_TERMS:
            reward = reward + terms[name]
        return reward, terms

    # ------------------------------------------------------------------ differentiable mode
    def _diff_setup(self):
        if getattr(self, "_stepper", None) is None:
            from ..kernels.autodiff import DiffStepper
            sim = self.sim
            self._diff_sim = pool.acquire(self.model_spec, sim.model.params, self.num_envs, sim.T,
                                          sim.fluid.config if sim.fluid is not None else None,
                                          requires_grad=True, owner=self)
            self._diff_lease = self._diff_sim._lease
            self._stepper = DiffStepper(self._diff_sim)
            self._dparams = (torch.tensor(1.0, dtype=self._stepper.dtype),
                             torch.as_tensor(self.max_torque, dtype=self._stepper.dtype), self._stepper.default_drag())

    def _start_state_torch(self, envs):
        """Fresh start states (reset noise) of the listed envs as torch tensors, plus their observation."""
        self._reset_envs(envs)
        q, qd = torch.from_numpy(self.sim.get_q(0)), torch.from_numpy(self.sim.get_qd(0))
        state = [q, qd]
        if self.water.has_grid:
            w = self.water
            state += [torch.from_numpy(f.to_numpy()[0]) for f in (w.eta, w.u, w.v, w.disp_in)]
        obs, _ = self._observe()
        return state, torch.from_numpy(obs)

    def diff_reset(self, seed: int | None = None, options: dict | None = None) -> torch.Tensor:
        """Start a differentiable rollout: all envs at the start pose (``options`` as in ``reset``); returns obs
        (N, obs_dim) float32."""
        self._diff_setup()
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        state, obs = self._start_state_torch(np.arange(self.num_envs))
        self._stagger(options)
        self._dstate = state
        self._dtargets = torch.zeros(self.num_envs, self.nj, dtype=self._stepper.dtype)
        return obs.float()

    def detach(self) -> None:
        """Cut the gradient tape at the current differentiable state (truncation between windows)."""
        self._dstate = [x.detach() for x in self._dstate]
        self._dtargets = self._dtargets.detach()

    def diff_step(self, actions: torch.Tensor, dtype: torch.dtype = torch.float32):
        """Differentiable control step: actions (N, nj) torch -> (obs, reward, terminated, truncated, info).

        obs (N, obs_dim) and reward (N,) carry autograd graphs back to the actions and earlier states; they are
        returned as ``dtype`` (float32 for policies; torch.float64 keeps a float64 simulation's precision).
        Finished envs are reset (their graph is cut) and ``info["final_obs"]`` holds their last observation.
        """
        if getattr(self, "_dstate", None) is None:
            raise RuntimeError("call diff_reset() before diff_step()")
        dtype = self._stepper.dtype
        a = actions.to(dtype).reshape(self.num_envs, self.nj)
        if not torch.isfinite(a).all():
            raise ValueError("actions contain NaN or inf")
        a = a.clamp(-1.0, 1.0)
        lower, upper = torch.as_tensor(self.lower, dtype=dtype), torch.as_tensor(self.upper, dtype=dtype)
        if self.position_mode:
            targets = torch.minimum(torch.maximum(self._dtargets + self.config.action_scale * a, lower), upper)
            tau = torch.zeros_like(a)
        else:
            targets = torch.zeros_like(a)
            tau = a * torch.as_tensor(self.max_torque, dtype=dtype)
        from ..kernels.autodiff import control_step
        state, pw, Rw = control_step(self._stepper, self._dstate, tau, targets, *self._dparams)
        eta = state[2] if self.water.has_grid else None
        obs, parts = self.observe_torch(state[0], state[1], pw, Rw, eta, targets)
        reward, terms = self.reward_torch(parts, targets, a)
        self.elapsed += 1
        blown = ~torch.isfinite(state[1]).all(dim=1) | (state[1].abs() > self.config.blowup_velocity).any(dim=1)
        truncated = torch.from_numpy(self.elapsed >= self.config.episode_length)
        terminated = blown
        reward = torch.where(blown, torch.zeros_like(reward), reward)
        info = {f"reward_{k}": v.detach() for k, v in terms.items()}
        info["head_above_water"] = (parts["head_rel"] > 0).detach()
        info["head_height"] = parts["head_rel"].detach()
        info["forward_velocity"] = parts["vel"][:, 0].detach()
        done = terminated | truncated
        self._dstate, self._dtargets = list(state), targets
        if done.any():
            info["final_obs"] = obs
            envs = np.nonzero(done.numpy())[0]
            fresh, fresh_obs = self._start_state_torch(envs)
            mask = done
            self._dstate = [torch.where(mask.view(-1, *([1] * (x.dim() - 1))), f.to(x.dtype), x)
                            for x, f in zip(self._dstate, fresh)]
            self._dtargets = torch.where(mask[:, None], torch.zeros_like(targets), targets)
            obs = torch.where(mask[:, None], fresh_obs.to(obs.dtype), obs)
        return obs.to(dtype), reward.to(dtype), terminated, truncated, info

    # ------------------------------------------------------------------ rendering
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self.render_frame(0)

    def scene(self, env: int = 0):
        """The renderer's Scene of env ``env`` at the current state."""
        from ..render.renderer import Scene
        self.sim.kinematics(0)
        pw, Rw = self.sim.body_poses()
        m = self.model.spec
        centres = pw[env, m.geom_body] + np.einsum("bij,bj->bi", Rw[env, m.geom_body], m.geom_pos)
        rot = np.einsum("bij,bjk->bik", Rw[env, m.geom_body], m.geom_rot)
        eta = self.water.eta_numpy(0)[env] if self.water.has_grid else None
        return Scene(centers=centres, rotations=rot, half_extents=m.geom_half.copy(), eta=eta,
                     water_level=self.water.config.depth)

    def render_frame(self, env: int = 0, width: int = 320, height: int = 240, camera_mode: str = "side"):
        """(H, W, 3) uint8 frame of env ``env`` with a camera following the torso."""
        from ..render.renderer import Camera, Renderer
        if self._renderer is None or (self._renderer.width, self._renderer.height) != (width, height):
            self._renderer = Renderer(width, height)
        scene = self.scene(env)
        torso = self.sim.get_q(0)[env, :3]
        return self._renderer.render(scene, Camera.follow(torso, mode=camera_mode))

    def close(self, **kwargs):
        self._renderer = None
        pool.release(self.sim, self._lease)
        if getattr(self, "_stepper", None) is not None:
            pool.release(self._diff_sim, self._diff_lease)
            self._stepper = None


def bilinear(grid: torch.Tensor, x: torch.Tensor, y: torch.Tensor, extent: float) -> torch.Tensor:
    """Sample per-env cell-centred grids (N, R, R) at points x, y (N, k) [m]; clamped at the walls."""
    n, res = grid.shape[0], grid.shape[1]
    dx = extent / res
    fx = ((x + extent / 2) / dx - 0.5).clamp(0, res - 1 - 1e-9)
    fy = ((y + extent / 2) / dx - 0.5).clamp(0, res - 1 - 1e-9)
    i, j = fx.detach().floor().long(), fy.detach().floor().long()
    i1, j1 = (i + 1).clamp(max=res - 1), (j + 1).clamp(max=res - 1)
    ax, ay = fx - i, fy - j
    e = torch.arange(n)[:, None]
    return ((1 - ax) * (1 - ay) * grid[e, i, j] + ax * (1 - ay) * grid[e, i1, j] + (1 - ax) * ay * grid[e, i, j1]
            + ax * ay * grid[e, i1, j1])


def task_quantities(q, qd, pw, Rw, surface, effector_bodies):
    """Named task quantities (torch, differentiable) from q (N, nq), qd (N, nv), body poses (N, nb, 3/3x3)
    and the surface height under each body origin (N, nb)."""
    R0 = Rw[:, 0]
    head = pw[:, 0] + R0 @ torch.tensor(HEAD_OFFSET, dtype=q.dtype)
    head_surface = surface[:, 0]        # sampled under the torso origin: the head is right above it
    rel = torch.einsum("nji,nkj->nki", R0, pw[:, effector_bodies] - pw[:, :1])
    return {
        "q": q[:, 7:], "qd": qd[:, 6:], "vel": qd[:, 0:3], "omega": qd[:, 3:6],
        "torso_rel": pw[:, 0, 2] - surface[:, 0],
        "axes": torch.cat([R0[:, :, 0], R0[:, :, 2]], dim=1),
        "head_rel": head[:, 2] - head_surface,
        "effectors": rel.reshape(rel.shape[0], -1),
        "up": R0[:, 2, 2],
    }


def reward_terms(parts, torque_ratio, lower, upper):
    """Unweighted reward terms (torch (N,)), each in [-1, 1]."""
    head_rel = parts["head_rel"]
    q = parts["q"]
    span = upper - lower
    near_limit = ((q - lower) < 0.05 * span) | ((upper - q) < 0.05 * span)
    return {
        "head_above_water": torch.sigmoid((head_rel / 0.02).clamp(-50, 50)),
        "head_clearance": head_rel.clamp(0.0, HEAD_CLEARANCE) / HEAD_CLEARANCE,
        "surface_distance": -(-head_rel).clamp(0.0, 1.0),
        "rise": parts["vel"][:, 2].clamp(-1.0, 1.0) * torch.sigmoid((-head_rel / 0.02).clamp(-50, 50)),
        "upright": parts["up"],
        "forward_velocity": parts["vel"][:, 0].clamp(-1.0, 1.0),
        "joint_velocity": -((parts["qd"] / 10.0) ** 2).mean(dim=1).clamp(0.0, 1.0),
        "joint_limit": -near_limit.to(q.dtype).mean(dim=1),
        "torque": -(torque_ratio.to(q.dtype) ** 2).mean(dim=1),
        "alive": torch.ones_like(head_rel),
    }


class SwimEnv(gym.Env):
    """A single swimming humanoid: the vector env with one environment (see ``SwimVectorEnv``)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 48}

    def __init__(self, render_mode: str | None = None, **kwargs):
        self.vec = SwimVectorEnv(1, render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, _ = self.vec.reset(seed=seed)
        return obs[0], {}

    def step(self, action):
        if self.vec.elapsed[0] >= self.vec.config.episode_length:
            raise RuntimeError("episode is over: call reset()")
        obs, reward, terminated, truncated, info = self.vec.step(np.asarray(action)[None])
        single = {k: (v[0] if isinstance(v, np.ndarray) and v.shape[:1] == (1,) else v) for k, v in info.items()
                  if k not in ("final_obs", "_final_obs", "episode")}
        if terminated[0] or truncated[0]:
            obs = info["final_obs"]
            self.vec.elapsed[0] = self.vec.config.episode_length     # stay finished until reset()
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), single

    def render(self):
        return self.vec.render()

    def close(self):
        self.vec.close()
