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
from ..kernels.state import Control, State, place, step
from ..kernels.water import ASSIGNMENT_WATER, WaterConfig
from ..model.urdf import humanoid_spec

REWARD_TERMS = ("head_above_water", "head_clearance", "surface_distance", "rise", "upright", "forward_velocity",
                "joint_velocity", "joint_limit", "torque", "alive")

# "float" weighs head_clearance 1: once the head is out, head_above_water saturates within ~5 cm and nothing else
# rewards a margin, so policies hovered the head at the surface and lost it; with the term, PPO's head-up fraction
# was higher at every checkpoint from 0.8M env steps on (91.5 % against 78.9 % at 2.3M, seed 1,
# docs/experiments/float.md).
REWARD_PRESETS = {
    "float": dict(head_above_water=1.0, head_clearance=1.0, surface_distance=1.0, rise=1.0, upright=0.2,
                  forward_velocity=0.0, joint_velocity=0.05, joint_limit=0.05, torque=0.05, alive=0.0),
    "float_sparse": dict(head_above_water=1.0, head_clearance=0.0, surface_distance=0.0, rise=0.0, upright=0.0,
                         forward_velocity=0.0, joint_velocity=0.0, joint_limit=0.0, torque=0.0, alive=0.0),
    "forward": dict(head_above_water=0.5, head_clearance=0.5, surface_distance=0.5, rise=0.5, upright=0.1,
                    forward_velocity=1.0, joint_velocity=0.05, joint_limit=0.05, torque=0.05, alive=0.0),
}

#: the observation's entries in order, each with its scale: the observation holds quantity / scale (sizes and
#: columns: ``observation_layout``)
OBS_SCALES = {"joint_angles": 1.0, "joint_velocities": 10.0, "torso_height": 1.0, "torso_axes": 1.0,
              "torso_velocity": 2.0, "torso_angular_velocity": 5.0, "head_height": 0.5, "effector_positions": 1.0,
              "pd_targets": 1.0, "submerged_fractions": 1.0}


def observation_layout(num_joints: int, num_geoms: int, position_mode: bool) -> dict[str, slice]:
    """{entry name: column slice} of the observation, in ``OBS_SCALES`` order (pd_targets only in position
    mode)."""
    sizes = {"joint_angles": num_joints, "joint_velocities": num_joints, "torso_height": 1, "torso_axes": 6,
             "torso_velocity": 3, "torso_angular_velocity": 3, "head_height": 1,
             "effector_positions": 3 * len(END_EFFECTORS), "pd_targets": num_joints if position_mode else 0,
             "submerged_fractions": num_geoms}
    layout, start = {}, 0
    for name in OBS_SCALES:
        if sizes[name]:
            layout[name] = slice(start, start + sizes[name])
            start += sizes[name]
    return layout

HEAD_OFFSET = (0.0, 0.0, 0.19)      # head centre in the torso frame (m)
HEAD_CLEARANCE = 0.15               # head height above the surface where the head_clearance term saturates (m)
END_EFFECTORS = ("right_foot", "left_foot", "right_hand", "left_hand")
MAX_START_HEIGHT = 10.0             # torso start heights above this (m; the water is 2 m deep) are refused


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
    water_refresh: int = 5
    """water forces are recomputed every this many simulation steps (must divide control_skip)"""
    episode_length: int = 240
    """control steps per episode (then truncated)"""
    water: str = "grid"
    """'grid' (simulated free surface), 'flat' (still plane; per-face drag, sub-box buoyancy) or 'assignment' (the
    handout's fluid model: still plane, one buoyancy and one drag force per box at its centre from the box's own
    velocity; docs/physics_vs_handout.md)"""
    grid_resolution: int = 32
    """water cells per side in grid mode (32 = 0.25 m cells; the choice is measured in benchmarks/README.md)"""
    water_damping: float = 0.2
    """wave damping rate [1/s]"""
    drag_coef: float = 300.0
    """linear drag coefficient [N·s/m³]"""
    mass_scale: float = 1.0
    """body weight scale (1.05 = the assignment's +5 % task)"""
    mass_scale_range: tuple[float, float] | None = None
    """per-episode weight scale drawn uniformly from [low, high]: the weight beyond mass_scale's is a downward
    force at each body's centre of mass (inertia stays mass_scale's); None = off"""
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
    rise_speed_limit: float = 1.0
    """the rise term rewards the torso's upward speed up to this [m/s] while the head is under water"""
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
        need(self.water in ("grid", "flat", "assignment"), "water", "must be 'grid', 'flat' or 'assignment'")
        for name in ("control_skip", "water_refresh", "episode_length"):
            need(isinstance(getattr(self, name), int) and getattr(self, name) >= 1, name, "must be a positive int")
        need(self.control_skip % self.water_refresh == 0, "water_refresh", "must divide control_skip")
        for name in ("action_scale", "mass_scale", "drag_coef", "blowup_velocity", "rise_speed_limit"):
            need(math.isfinite(getattr(self, name)) and getattr(self, name) > 0, name, "must be finite and > 0")
        for name in ("reset_noise_q", "reset_noise_qd", "water_damping", "torque_speed_limit"):
            need(math.isfinite(getattr(self, name)) and getattr(self, name) >= 0, name, "must be finite and >= 0")
        need(self.reset_noise_q <= math.pi, "reset_noise_q", "must be <= pi")
        need(self.reset_noise_qd <= self.blowup_velocity / 10, "reset_noise_qd", "must be <= blowup_velocity / 10")
        need(self.start_height is None or (isinstance(self.start_height, (int, float)) and
                                           0 < self.start_height <= MAX_START_HEIGHT),
             "start_height", f"must be unset or in (0, {MAX_START_HEIGHT}] m")
        need(isinstance(self.reward_weights, dict) and all(
            isinstance(w, (int, float)) and not isinstance(w, bool) and math.isfinite(w)
            for w in self.reward_weights.values()), "reward_weights", "must map terms to finite numbers")
        need(self.invalid_action in ("raise", "zero"), "invalid_action", "must be 'raise' or 'zero'")
        r = self.mass_scale_range
        need(r is None or (isinstance(r, (tuple, list)) and len(r) == 2
                           and all(isinstance(x, (int, float)) and math.isfinite(x) for x in r) and 0 < r[0] <= r[1]),
             "mass_scale_range", "must be None or (low, high) with 0 < low <= high")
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

    Observation (float32), every entry of order one, in the order of ``obs_layout`` ({name: column slice},
    from ``observation_layout``; each quantity divided by ``OBS_SCALES[name]``):
      joint_angles q [rad] (23) · joint_velocities q̇ [rad/s] (23) · torso_height − surface z [m] (1) ·
      torso_axes: torso x and z axes in world (6) · torso_velocity [m/s] (3, world) · torso_angular_velocity
      [rad/s] (3, torso frame) · head_height above the local water surface [m] (1) · effector_positions: feet
      and hands relative to the torso in the torso frame [m] (12) · pd_targets [rad] (23, position mode only) ·
      submerged_fractions of every box (16).

    Reward: the weighted sum of named terms, each bounded in [-1, 1] (``info["reward_<term>"]`` holds the
    weighted terms, which add up exactly to the reward): head_above_water (smooth indicator of the head
    centre above the local surface), head_clearance (height of the head centre above the surface, clipped to
    [0, 0.15 m], / 0.15), surface_distance (−depth of the head below the surface, clipped to 1 m),
    rise (torso upward velocity, clipped to ±rise_speed_limit, 1 m/s by default, while the head is under water),
    upright (torso z axis · world z), forward_velocity (torso x velocity, clipped to ±1 m/s), joint_velocity
    (−mean (q̇/10)², clipped), joint_limit (−share of joints in the outer 5 % of their range), torque
    (−mean (τ/τ_max)²), alive (1 per step).

    Task metrics in ``info`` (per env): ``head_above_water`` (bool, head centre above the local surface),
    ``head_height`` (head centre minus local surface z [m], negative under water), ``forward_velocity`` [m/s].

    Episodes end by time-out only (``truncated``) unless the simulation blows up (``State.blown_up``): that
    env is reset and flagged (``info["blown_up"]``, ``terminated``), its reward, reward terms, task metrics
    and final observation are zeros (no NaN leaves the env). Autoreset is same-step: the returned observation of a
    finished env is its new episode's first; ``info["final_obs"]`` holds the last one.
    ``reset(options={"stagger": True})`` starts each env's first episode at a random elapsed step in
    [0, episode_length), so that the batch's time-outs (truncations) are spread over time rather than all at once;
    ``{"stagger": k}`` (an int) draws the elapsed steps from the multiples of k below episode_length.
    ``diff_reset`` takes the same options.

    ``state`` (a ``taichi_swim.kernels.state.State``) is the batch's current simulation state; ``step`` and
    ``diff_step`` advance it through the same ``_finish_step`` (observation, reward, termination, info).
    ``differentiable=True`` builds the simulator with gradient fields, so that ``diff_step`` runs on it rather
    than on a second simulator whose kernels would compile again (SHAC and the hybrid ask for it).
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.SAME_STEP, "render_fps": 48}

    def __init__(self, num_envs: int = 1, config: SwimConfig | None = None, render_mode: str | None = None,
                 precision: str | None = None, differentiable: bool = False, **overrides):
        config = replace(config or SwimConfig(), **overrides)
        config.validate()
        if config.mass_scale_range is not None:
            config = replace(config, mass_scale_range=tuple(float(x) for x in config.mass_scale_range))
        self._init_batch(num_envs, config, render_mode, precision)
        spec = humanoid_spec(mass_scale=config.mass_scale)
        self.model_spec = spec
        params = SimParams(position_control=config.control_mode == "position",
                           torque_speed_limit=config.torque_speed_limit)
        water = WaterConfig(mode="flat" if config.water == "assignment" else config.water,
                            resolution=config.grid_resolution, damping=config.water_damping,
                            drag_coef=config.drag_coef, dt=params.dt, refresh_every=config.water_refresh,
                            **(ASSIGNMENT_WATER if config.water == "assignment" else {}))
        self.sim = pool.acquire(spec, params, self.num_envs, config.control_skip + 1, water, owner=self,
                                requires_grad=differentiable)
        self._lease = self.sim._lease
        self.model, self.water = self.sim.model, self.sim.water
        self.nj = spec.num_dofs
        self.max_torque = spec.joint_max_torque[1:].astype(np.float64)
        self.lower, self.upper = spec.joint_lower[1:].astype(np.float64), spec.joint_upper[1:].astype(np.float64)
        self.effector_bodies = [spec.body_names.index(n) for n in END_EFFECTORS]
        self._unit_mass = spec.body_mass / config.mass_scale          # (nb,) kg per unit of weight scale
        self.episode_mass_scale = np.full(self.num_envs, config.mass_scale)   # weight scale of each env's episode
        self.obs_layout = observation_layout(self.nj, self.model.ng, self.position_mode)
        self.obs_dim = max(s.stop for s in self.obs_layout.values())
        self._init_state()
        self.weights = config.weights

    def _init_batch(self, num_envs, config, render_mode, precision) -> None:
        """Check the constructor's arguments, set up Taichi (``precision``) and keep them."""
        if precision is not None:
            runtime.init(precision=precision)
        runtime.ensure_init()
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config, self.num_envs, self.render_mode = config, int(num_envs), render_mode

    def _init_state(self) -> None:
        """The batch's states, control, spaces and episode counters (after ``sim``, ``nj`` and ``obs_dim``)."""
        self.state = State.reference(self.sim)
        self._next = State.zeros(self.sim)
        self._blank = State.zeros(self.sim)     # what _finish_step reads in place of a blown-up env's state
        self.control = Control.zeros(self.sim)
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (self.nj,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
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
        self._start_envs(envs, q)
        if c.mass_scale_range is not None:
            self.episode_mass_scale[envs] = self._rng.uniform(*c.mass_scale_range, n)

    def _start_envs(self, envs: np.ndarray, q: np.ndarray) -> None:
        """Start the listed envs' episodes at coordinates q (len(envs), nq), joint rates drawn within
        ``reset_noise_qd``, the root at rest; zero targets, elapsed steps and returns."""
        n = len(envs)
        qd = np.zeros((n, self.model.nv))
        noise = self.config.reset_noise_qd
        qd[:, 6:] = self._rng.uniform(-noise, noise, (n, self.nj))
        rows = torch.from_numpy(np.asarray(envs))
        self.state.q[rows] = torch.from_numpy(q).to(self.state.q.dtype)
        self.state.qd[rows] = torch.from_numpy(qd).to(self.state.qd.dtype)
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[envs] = True
        place(self.sim, self.state, mask)
        self.targets[envs] = 0.0
        self.elapsed[envs] = 0
        self.episode_return[envs] = 0.0

    def _apply_extra_weight(self, state: State) -> None:
        """control.body_force / body_torque: the weight of (episode_mass_scale - mass_scale) of each body's mass,
        at its centre of mass (a force at the body origin plus the torque of its arm), for ``mass_scale_range``."""
        if self.config.mass_scale_range is None:
            return
        extra = (self.episode_mass_scale - self.config.mass_scale)[:, None] * self._unit_mass[None]   # (N, nb) kg
        force = np.zeros(extra.shape + (3,))
        force[..., 2] = extra * self.model.params.gravity[2]
        arm = np.einsum("nbij,bj->nbi", state.body_rot.detach().numpy(), self.model_spec.body_com)
        self.control.body_force[:] = torch.from_numpy(force)
        self.control.body_torque[:] = torch.from_numpy(np.cross(arm, force))

    def _check_actions(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions (N, nj) clipped to [-1, 1], and (N,) bool: which envs had NaN/inf (zeroed or raised as
        ``invalid_action`` says)."""
        a = actions.reshape(self.num_envs, self.nj)
        bad = ~torch.isfinite(a).all(dim=1)
        if bad.any():
            if self.config.invalid_action == "raise":
                raise ValueError(f"actions of envs {torch.nonzero(bad).flatten().tolist()} contain NaN or inf")
            a = torch.where(torch.isfinite(a), a, torch.zeros_like(a))
        return a.clamp(-1.0, 1.0), bad

    def step(self, actions):
        a, invalid = self._check_actions(torch.as_tensor(np.asarray(actions, dtype=np.float64)))
        a = a.numpy()
        if self.position_mode:
            self.targets = np.clip(self.targets + self.config.action_scale * a, self.lower, self.upper)
            self.control.target[:] = torch.from_numpy(self.targets)
        else:
            self.control.tau[:] = torch.from_numpy(a * self.max_torque)
        self._apply_extra_weight(self.state)
        step(self.sim, self.state, self.control, self._next, self.config.control_skip)
        self.state, self._next = self._next, self.state
        obs, reward, terminated, truncated, info = self._finish_step(self.state, torch.from_numpy(self.targets),
                                                                     torch.from_numpy(a), invalid)
        obs, reward, terminated, truncated = obs.numpy(), reward.numpy(), terminated.numpy(), truncated.numpy()
        info = {k: v.numpy() for k, v in info.items()}
        self.episode_return += reward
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

    def _finish_step(self, state: State, targets: torch.Tensor, actions: torch.Tensor, invalid: torch.Tensor):
        """The part of a control step shared by ``step`` and ``diff_step``, after the simulation: observation,
        reward and its terms, blow-up check, termination, truncation and info (torch tensors; obs and reward
        differentiable where the state is). Advances ``elapsed``. A blown-up env gets zeros for its observation,
        reward, reward terms and task metrics; its state is checked first and never read (the observation, the
        surface lookup and the reward see an all-zero state in its place)."""
        blown = self._blown_up(state)
        if bool(blown.any()):
            state = state.where(blown, self._blank)
        obs, parts = self.observe(state, targets)
        reward, terms = self.reward_torch(parts, targets, actions)
        self.elapsed += 1
        truncated = torch.from_numpy(self.elapsed >= self.config.episode_length)

        def clean(x):
            """x with the rows of blown-up envs zeroed."""
            return torch.where(blown.view(-1, *([1] * (x.dim() - 1))), torch.zeros_like(x), x)
        info = {f"reward_{name}": clean(value).detach() for name, value in terms.items()}
        info.update(self._task_info(parts, clean))
        info["blown_up"] = blown
        info["invalid_action"] = invalid
        return clean(obs), clean(reward), blown.clone(), truncated, info

    def _blown_up(self, state: State) -> torch.Tensor:
        """(N,) bool: envs whose state is non-finite or too fast (``State.blown_up``)."""
        return state.blown_up(self.config.blowup_velocity)

    def _task_info(self, parts: dict, clean) -> dict:
        """The task metrics of ``info`` from the task quantities (``clean`` zeroes blown-up envs' rows)."""
        head = clean(parts["head_rel"]).detach()
        return {"head_above_water": head > 0, "head_height": head,
                "forward_velocity": clean(parts["vel"][:, 0]).detach()}

    # ------------------------------------------------------------------ observation and reward
    def _observe(self):
        """Observation (N, obs_dim) and the named task quantities (numpy) of the current state."""
        obs, parts = self.observe(self.state, torch.from_numpy(self.targets))
        return obs.numpy(), {k: v.numpy() for k, v in parts.items()}

    def observe(self, state: State, targets: torch.Tensor):
        """Observation (N, obs_dim) in ``obs_layout`` order and the named task quantities of ``state`` (torch;
        differentiable where ``state`` is). targets (N, nj): the PD targets [rad]."""
        m = self.model.spec
        pw, Rw, dtype = state.body_pos, state.body_rot, state.q.dtype
        eta = state.water_eta
        gb = torch.as_tensor(m.geom_body)
        centres = pw[:, gb] + torch.einsum("nbij,bj->nbi", Rw[:, gb], torch.as_tensor(m.geom_pos, dtype=dtype))
        rot = torch.einsum("nbij,bjk->nbik", Rw[:, gb], torch.as_tensor(m.geom_rot, dtype=dtype))
        reach = torch.einsum("nbij,bj->nbi", rot.abs(), torch.as_tensor(m.geom_half, dtype=dtype))[..., 2]
        geom_surface = self.surface_torch(eta, centres[..., 0], centres[..., 1])
        low, high = centres[..., 2] - reach, centres[..., 2] + reach
        geom_frac = ((geom_surface - low) / (high - low)).clamp(0.0, 1.0)
        surface = self.surface_torch(eta, pw[:, :, 0], pw[:, :, 1])
        parts = task_quantities(state, surface, self.effector_bodies)
        entries = {"joint_angles": parts["q"], "joint_velocities": parts["qd"],
                   "torso_height": parts["torso_rel"][:, None], "torso_axes": parts["axes"],
                   "torso_velocity": parts["vel"], "torso_angular_velocity": parts["omega"],
                   "head_height": parts["head_rel"][:, None], "effector_positions": parts["effectors"],
                   "pd_targets": targets.to(dtype), "submerged_fractions": geom_frac}
        pieces = []
        for name, columns in self.obs_layout.items():
            x = entries[name] if OBS_SCALES[name] == 1.0 else entries[name] / OBS_SCALES[name]
            assert x.shape[1] == columns.stop - columns.start, name
            pieces.append(x)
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
        raw_terms = reward_terms(parts, torque_ratio, torch.as_tensor(self.lower), torch.as_tensor(self.upper),
                                 self.config.rise_speed_limit)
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
            if sim.requires_grad:           # built ``differentiable``: its fast kernels are the same ones
                self._diff_sim, self._diff_lease = sim, None
            else:
                self._diff_sim = pool.acquire(self.model_spec, sim.model.params, self.num_envs, sim.T,
                                              sim.water.config if sim.water is not None else None,
                                              requires_grad=True, owner=self, grips=sim.model.grips)
                self._diff_lease = self._diff_sim._lease
            self._stepper = DiffStepper(self._diff_sim)
            self._dparams = (torch.tensor(1.0, dtype=self._stepper.dtype),
                             torch.as_tensor(self.max_torque, dtype=self._stepper.dtype), self._stepper.default_drag())

    def _start_states(self, envs):
        """Reset the listed envs (reset noise); a copy of the batch's state and its observation (torch)."""
        self._reset_envs(envs)
        obs, _ = self.observe(self.state, torch.from_numpy(self.targets))
        return self.state.clone(), obs

    def diff_reset(self, seed: int | None = None, options: dict | None = None) -> torch.Tensor:
        """Start a differentiable rollout: all envs at the start pose (``options`` as in ``reset``); returns obs
        (N, obs_dim) float32."""
        self._diff_setup()
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._dstate, obs = self._start_states(np.arange(self.num_envs))
        self._stagger(options)
        self._dtargets = torch.zeros(self.num_envs, self.nj, dtype=self._stepper.dtype)
        return obs.float()

    @property
    def diff_state(self) -> State:
        """The differentiable rollout's current ``State`` (after ``diff_reset``, advanced by ``diff_step``). Assign a
        state of this env (e.g. an earlier one's ``detach()``) to go on from it, as model-predictive control does;
        the elapsed steps (``elapsed``) and, under position control, the targets are left as they are."""
        if getattr(self, "_dstate", None) is None:
            raise RuntimeError("call diff_reset() before reading diff_state")
        return self._dstate

    @diff_state.setter
    def diff_state(self, state: State) -> None:
        if getattr(self, "_dstate", None) is None:
            raise RuntimeError("call diff_reset() before setting diff_state")
        state.check(self._diff_sim)
        self._dstate = state

    def detach(self) -> None:
        """Cut the gradient tape at the current differentiable state (truncation between windows)."""
        self._dstate = self._dstate.detach()
        self._dtargets = self._dtargets.detach()

    def diff_step(self, actions: torch.Tensor, dtype: torch.dtype = torch.float32):
        """Differentiable control step: actions (N, nj) torch -> (obs, reward, terminated, truncated, info).

        obs (N, obs_dim) and reward (N,) carry autograd graphs back to the actions and earlier states; they are
        returned as ``dtype`` (float32 for policies; torch.float64 keeps a float64 simulation's precision).
        Finished envs are reset (their graph is cut) and ``info["final_obs"]`` holds their last observation.
        Observation, reward, termination and info come from the same ``_finish_step`` as ``step``'s.
        """
        if getattr(self, "_dstate", None) is None:
            raise RuntimeError("call diff_reset() before diff_step()")
        sdtype = self._stepper.dtype
        a, invalid = self._check_actions(actions.to(sdtype))
        lower, upper = torch.as_tensor(self.lower, dtype=sdtype), torch.as_tensor(self.upper, dtype=sdtype)
        if self.position_mode:
            targets = torch.minimum(torch.maximum(self._dtargets + self.config.action_scale * a, lower), upper)
            tau = torch.zeros_like(a)
        else:
            targets = torch.zeros_like(a)
            tau = a * torch.as_tensor(self.max_torque, dtype=sdtype)
        from ..kernels.autodiff import control_step
        self._apply_extra_weight(self._dstate)
        control = Control(tau=tau, target=targets, body_force=self.control.body_force,
                          body_torque=self.control.body_torque)
        state = control_step(self._stepper, self._dstate, control, *self._dparams)
        obs, reward, terminated, truncated, info = self._finish_step(state, targets, a, invalid)
        self._dstate, self._dtargets = state, targets
        done = terminated | truncated
        if done.any():
            info["final_obs"] = obs
            fresh, fresh_obs = self._start_states(np.nonzero(done.numpy())[0])
            self._dstate = state.where(done, fresh)
            self._dtargets = torch.where(done[:, None], torch.zeros_like(targets), targets)
            obs = torch.where(done[:, None], fresh_obs.to(obs.dtype), obs)
        return obs.to(dtype), reward.to(dtype), terminated, truncated, info

    # ------------------------------------------------------------------ rendering
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self.render_frame(0)

    def scene(self, env: int = 0):
        """The renderer's Scene of env ``env`` at the current state."""
        from ..render.renderer import Scene
        pw, Rw = self.state.body_pos[env].numpy(), self.state.body_rot[env].numpy()
        m = self.model.spec
        centres = pw[m.geom_body] + np.einsum("bij,bj->bi", Rw[m.geom_body], m.geom_pos)
        rot = np.einsum("bij,bjk->bik", Rw[m.geom_body], m.geom_rot)
        eta = self.state.water_eta[env].numpy() if self.state.water_eta is not None else None
        return Scene(centers=centres, rotations=rot, half_extents=m.geom_half.copy(), eta=eta,
                     water_level=self.water.config.depth)

    def render_frame(self, env: int = 0, width: int = 320, height: int = 240, camera_mode: str = "side"):
        """(H, W, 3) uint8 frame of env ``env`` with a camera following the torso."""
        from ..render.renderer import Camera, Renderer
        if self._renderer is None or (self._renderer.width, self._renderer.height) != (width, height):
            self._renderer = Renderer(width, height)
        scene = self.scene(env)
        torso = self.state.q[env, :3].numpy()
        return self._renderer.render(scene, Camera.follow(torso, mode=camera_mode))

    def close(self, **kwargs):
        self._renderer = None
        pool.release(self.sim, self._lease)
        if getattr(self, "_stepper", None) is not None:
            if self._diff_sim is not self.sim:
                pool.release(self._diff_sim, self._diff_lease)
            self._stepper = None


def bilinear(grid: torch.Tensor, x: torch.Tensor, y: torch.Tensor, extent: float) -> torch.Tensor:
    """Sample per-env cell-centred grids (N, R, R) at points x, y (N, k) [m]; clamped at the walls (a NaN
    point samples a corner cell)."""
    n, res = grid.shape[0], grid.shape[1]
    dx = extent / res
    fx = torch.nan_to_num((x + extent / 2) / dx - 0.5, nan=0.0).clamp(0, res - 1 - 1e-9)   # NaN: a blown-up env
    fy = torch.nan_to_num((y + extent / 2) / dx - 0.5, nan=0.0).clamp(0, res - 1 - 1e-9)
    i, j = fx.detach().floor().long(), fy.detach().floor().long()
    i1, j1 = (i + 1).clamp(max=res - 1), (j + 1).clamp(max=res - 1)
    ax, ay = fx - i, fy - j
    e = torch.arange(n)[:, None]
    return ((1 - ax) * (1 - ay) * grid[e, i, j] + ax * (1 - ay) * grid[e, i1, j] + (1 - ax) * ay * grid[e, i, j1]
            + ax * ay * grid[e, i1, j1])


def task_quantities(state: State, surface, effector_bodies):
    """Named task quantities (torch, differentiable) of ``state`` and the surface height under each body origin
    (N, nb)."""
    q, qd, pw = state.q, state.qd, state.body_pos
    R0 = state.body_rot[:, 0]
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


def reward_terms(parts, torque_ratio, lower, upper, rise_speed_limit: float = 1.0):
    """Unweighted reward terms (torch (N,)), each in [-1, 1] but ``rise``, the torso's upward speed [m/s] within
    ±``rise_speed_limit`` while the head is under water."""
    head_rel = parts["head_rel"]
    q = parts["q"]
    span = upper - lower
    near_limit = ((q - lower) < 0.05 * span) | ((upper - q) < 0.05 * span)
    return {
        "head_above_water": torch.sigmoid((head_rel / 0.02).clamp(-50, 50)),
        "head_clearance": head_rel.clamp(0.0, HEAD_CLEARANCE) / HEAD_CLEARANCE,
        "surface_distance": -(-head_rel).clamp(0.0, 1.0),
        "rise": parts["vel"][:, 2].clamp(-rise_speed_limit, rise_speed_limit)
        * torch.sigmoid((-head_rel / 0.02).clamp(-50, 50)),
        "upright": parts["up"],
        "forward_velocity": parts["vel"][:, 0].clamp(-1.0, 1.0),
        "joint_velocity": -((parts["qd"] / 10.0) ** 2).mean(dim=1).clamp(0.0, 1.0),
        "joint_limit": -near_limit.to(q.dtype).mean(dim=1),
        "torque": -(torque_ratio.to(q.dtype) ** 2).mean(dim=1),
        "alive": torch.ones_like(head_rel),
    }


class SwimEnv(gym.Env):
    """A single swimming humanoid: the vector env with one environment (see ``SwimVectorEnv``)."""

    vector_class = SwimVectorEnv
    metadata = {"render_modes": ["rgb_array"], "render_fps": 48}

    def __init__(self, render_mode: str | None = None, **kwargs):
        self.vec = self.vector_class(1, render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, _ = self.vec.reset(seed=seed, options=options)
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
