"""The thesis's high bar: MuJoCo's humanoid hanging from a bar by both hands, learning to swing up and balance on
top (``taichi_swim/HumanoidBar-v0``), batched natively on the Taichi simulator like the pool.

The model is ``assets/humanoid_bar.xml`` (gymnasium's humanoid with the thesis's changes), loaded through
``model.mjcf.load_mjcf``; both hands are held at the bar by the engine's grips (loop-closure constraints, free
to rotate about the bar) and the body collides with the bar. Start poses: ``assets/humanoid_bar_poses.npz``,
made by ``scripts/bar_poses.py`` in this simulator.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from ..kernels import pool
from ..kernels.articulation import Grips, SimParams, reference_body_poses
from ..kernels.state import State
from ..model.mjcf import MjcfModel, _quat_mat, load_mjcf
from ..model.spec import mat_to_quat
from .swim import SwimEnv, SwimVectorEnv

ASSETS = Path(__file__).resolve().parent.parent / "assets"
MODEL_FILE = ASSETS / "humanoid_bar.xml"
POSES_FILE = ASSETS / "humanoid_bar_poses.npz"
BAR_HEIGHT = 2.06             # the thesis's HEIGHT [m]
GRIP_LIMIT = 0.05             # a grip farther than this from its anchor [m] counts as a blow-up

#: observation entries in order, each with its scale (the observation holds quantity / scale)
BAR_OBS_SCALES = {"joint_angles": 1.0, "joint_velocities": 10.0, "torso_position": 1.0, "torso_axes": 1.0,
                  "torso_velocity": 2.0, "torso_angular_velocity": 5.0, "bar_angle": 1.0,
                  "bar_angular_velocity": 5.0, "body_heights": 1.0}


@dataclass
class BarConfig:
    """Task and simulation options of the high-bar environment."""

    episode_length: int = 500
    """control steps per episode (then truncated); the thesis's final set-up: 500, its first: 1000"""
    random_start: bool = True
    """start each episode from one of the 8 poses around the bar at random (thesis 3.2.2); False: hanging"""
    top_start_fraction: float = 0.0
    """share of the random starts that begin in the handstand on top of the bar (pose 8, a training curriculum)"""
    control_skip: int = 10
    """simulation steps per control step (10 x 1.5 ms = MuJoCo's humanoid control step, 5 x 3 ms)"""
    dt: float = 0.0015
    """simulation time step [s]"""
    arm_gear: float | None = None
    """gear of the shoulder and elbow motors (None: the asset's, 100)"""
    mass_scale: float = 1.0
    """the body's masses and inertias x this (the thesis lightened its humanoid for the random starts; 1: the file's)"""
    reset_noise_qd: float = 0.1
    """uniform noise on the joint velocities at reset [rad/s] (angles are not perturbed: the hands stay on the bar)"""
    invalid_action: str = "raise"
    """NaN/inf actions: 'raise' a ValueError or 'zero' them (and flag info['invalid_action'])"""
    blowup_velocity: float = 1000.0
    """a state with any |q̇| above this (or non-finite, or a hand 5 cm off the bar) is blown up and reset"""
    # what the shared step core reads of a task config
    control_mode: str = "torque"
    action_scale: float = 0.0
    mass_scale_range: None = None

    def validate(self) -> None:
        def need(ok, name, what):
            if not ok:
                raise ValueError(f"BarConfig.{name} {what}, got {getattr(self, name)!r}")
        for name in ("episode_length", "control_skip"):
            need(isinstance(getattr(self, name), int) and getattr(self, name) >= 1, name, "must be a positive int")
        need(isinstance(self.random_start, bool), "random_start", "must be a bool")
        need(math.isfinite(self.dt) and 0 < self.dt <= 0.005, "dt", "must be in (0, 0.005] s")
        need(self.arm_gear is None or (math.isfinite(self.arm_gear) and self.arm_gear > 0), "arm_gear",
             "must be None or > 0")
        for name in ("mass_scale", "blowup_velocity"):
            need(math.isfinite(getattr(self, name)) and getattr(self, name) > 0, name, "must be finite and > 0")
        need(math.isfinite(self.top_start_fraction) and 0 <= self.top_start_fraction <= 1, "top_start_fraction",
             "must be in [0, 1]")
        need(math.isfinite(self.reset_noise_qd) and 0 <= self.reset_noise_qd <= 10, "reset_noise_qd",
             "must be in [0, 10] rad/s")
        need(self.invalid_action in ("raise", "zero"), "invalid_action", "must be 'raise' or 'zero'")
        need(self.control_mode == "torque", "control_mode", "must be 'torque' (the bar's motors)")


@cache
def bar_model(arm_gear: float | None = None, mass_scale: float = 1.0) -> tuple[MjcfModel, Grips]:
    """The loaded asset (motor torques with ``arm_gear`` on the shoulders and elbows, masses x ``mass_scale``)
    and its grips with the bar."""
    mj = load_mjcf(MODEL_FILE)
    spec = mj.spec
    gear = mj.gear.copy()
    if arm_gear is not None:
        for k, joint in enumerate(spec.dof_names):
            if "shoulder" in joint or "elbow" in joint:
                gear[k] = arm_gear
    spec = replace(spec, joint_max_torque=np.concatenate([[0.0], np.abs(gear) * mj.ctrl_limit]),
                   body_mass=spec.body_mass * mass_scale, body_inertia=spec.body_inertia * mass_scale)
    mj = replace(mj, spec=spec, gear=gear)
    bar = next(g for g in mj.world_geoms if g["name"] == "bar")
    half = bar["rot"][:, 2] * bar["size"][1]
    grips = Grips(body=mj.grip_body, point=mj.grip_point, anchor=mj.grip_anchor, bar_from=bar["pos"] - half,
                  bar_to=bar["pos"] + half, bar_radius=float(bar["size"][0]))
    return mj, grips


def load_poses() -> dict:
    """The shipped start poses: ``q`` (8, nq) at rest, ``angle`` (8,) of the COM about the bar [rad, 0 =
    hanging], ``max_step_reward`` (the handstand's per-step reward)."""
    if not POSES_FILE.is_file():
        raise FileNotFoundError(f"{POSES_FILE} is missing: run scripts/bar_poses.py to make it")
    with np.load(POSES_FILE) as data:
        return {k: data[k] for k in data.files}


def forward(spec, q: np.ndarray):
    """Body positions (nb, 3) and rotations (nb, 3, 3) of full coordinates q (root xyz, quat wxyz, joints); numpy."""
    s = dataclasses.replace(spec, root_pos=q[:3], root_rot=_quat_mat(q[3:7]))
    return reference_body_poses(s, q[7:])


def com_angle(spec, q: np.ndarray, centre: np.ndarray):
    """Angle of the centre of mass about the bar through ``centre`` (0 straight below) [rad], and the COM [m]."""
    P, R = forward(spec, q)
    com = sum(spec.body_mass[b] * (P[b] + R[b] @ spec.body_com[b]) for b in range(spec.num_bodies)) / spec.total_mass()
    rel = com - centre
    return float(np.arctan2(rel[0], -rel[2])), com


def hanging_start(mj: MjcfModel, centre: np.ndarray) -> np.ndarray:
    """(nq,) the model's zero joint angles with the root turned about y so that the COM is straight below the
    grips' midpoint and the grips at their anchors."""
    spec = mj.spec
    q = np.zeros(7 + spec.num_dofs)
    q[3] = 1.0
    P, R = forward(spec, q)
    hands = np.array([P[b] + R[b] @ c for b, c in zip(mj.grip_body, mj.grip_point)])
    com = sum(spec.body_mass[b] * (P[b] + R[b] @ spec.body_com[b]) for b in range(spec.num_bodies)) / spec.total_mass()
    v = com - hands.mean(0)
    th = np.arctan2(v[0], v[2]) - np.pi
    c, s = np.cos(-th), np.sin(-th)
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    q[:3] = mj.grip_anchor.mean(0) - Ry @ hands.mean(0)
    q[3:7] = mat_to_quat(Ry)
    return q


class BarVectorEnv(SwimVectorEnv):
    """N humanoids on the high bar stepped together by the Taichi kernels.

    Action (17,), in [-1, 1]: motor torque a x gear x 0.4 (the asset's control range), per joint, as MuJoCo's
    motors; out-of-range actions are clipped, NaN/inf follow ``invalid_action``.

    Observation (float32), in the order of ``obs_layout`` ({name: column slice}; each quantity divided by
    ``BAR_OBS_SCALES[name]``): joint_angles [rad] (17) · joint_velocities [rad/s] (17) · torso_position relative
    to the bar's centre [m] (3) · torso_axes: torso x and z axes in world (6) · torso_velocity [m/s] (3, world) ·
    torso_angular_velocity [rad/s] (3, torso frame) · bar_angle: cos and sin of the centre of mass's angle about
    the bar (0 hanging, pi on top) (2) · bar_angular_velocity: that angle's rate [rad/s] (1) · body_heights:
    each body origin's height above the bar [m] (15, the reward's terms).

    Reward (thesis eq. 3.1): the sum over the 15 bodies of (body origin height - 2.06 m); ``info["reward_<body>"]``
    holds each body's term (they add up exactly to the reward). ``max_step_reward``: the reward of the body
    straight in a handstand on the bar (computed from the model; the learning goal is a fraction of it).

    Task metrics in ``info``: ``bar_angle`` [rad] (0 hanging, +-pi on top), ``com_height`` above the bar [m],
    ``grip_error`` (the farther hand's distance from its grip point [m]), ``step_reward_fraction`` (reward /
    ``max_step_reward``; the learning goal: its episode mean >= 0.8 from every start pose).

    Episodes end by time-out (``truncated``) unless the simulation blows up (non-finite, too fast, or a hand
    5 cm off the bar): that env is reset, flagged (``info["blown_up"]``, ``terminated``) and gets zeros.
    ``reset(options={"pose": k})`` starts every env from start pose k (0..7; 0 is hanging; 8 the handstand), else
    poses 0..7 are drawn at random (``random_start``; a share ``top_start_fraction`` of them pose 8) or hanging.
    Autoreset is same-step, as the pool's.
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": gym.vector.AutoresetMode.SAME_STEP,
                "render_fps": 67}

    def __init__(self, num_envs: int = 1, config: BarConfig | None = None, render_mode: str | None = None,
                 precision: str | None = None, differentiable: bool = False, **overrides):
        config = replace(config or BarConfig(), **overrides)
        config.validate()
        self._init_batch(num_envs, config, render_mode, precision)
        self.mjcf, grips = bar_model(config.arm_gear, config.mass_scale)
        spec = self.model_spec = self.mjcf.spec
        params = SimParams(dt=config.dt, position_control=False, floor=False)
        self.sim = pool.acquire(spec, params, self.num_envs, config.control_skip + 1, None, owner=self, grips=grips,
                                requires_grad=differentiable)
        self._lease = self.sim._lease
        self.model, self.water = self.sim.model, None
        self.nj = spec.num_dofs
        self.max_torque = spec.joint_max_torque[1:].astype(np.float64)
        self.lower, self.upper = spec.joint_lower[1:].astype(np.float64), spec.joint_upper[1:].astype(np.float64)
        self.body_names = list(self.mjcf.body_names)
        self._origin_body = torch.as_tensor(self.mjcf.body_origin[:, 0].astype(np.int64))
        self._origin_offset = torch.as_tensor(self.mjcf.body_origin[:, 1:])
        self._mass = torch.as_tensor(spec.body_mass)
        self._com = torch.as_tensor(spec.body_com)
        self.bar_centre = torch.as_tensor((grips.bar_from + grips.bar_to) / 2)
        self.grip_anchor = torch.as_tensor(grips.anchor)
        self._grip_body = torch.as_tensor(grips.body)
        self._grip_point = torch.as_tensor(grips.point)
        poses = load_poses()
        if poses["q"].shape[1] != self.model.nq:
            raise ValueError(f"{POSES_FILE}: poses have {poses['q'].shape[1]} coordinates, the model {self.model.nq}")
        self.start_poses = poses["q"]
        self.start_angles = poses["angle"]
        self._reset_poses = np.concatenate([poses["q"], poses["handstand_q"][None]])    # pose 8: the handstand
        self.max_step_reward = float(poses["max_step_reward"])
        self.obs_layout = bar_observation_layout(self.nj, len(self.body_names))
        self.obs_dim = max(s.stop for s in self.obs_layout.values())
        self._init_state()
        self.episode_pose = np.zeros(self.num_envs, dtype=np.int64)   # start pose of each env's episode
        self._pose_option = None

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = dict(options or {})
        self._pose_option = self._check_pose(options.pop("pose", None))
        try:
            return super().reset(seed=seed, options=options)
        finally:
            self._pose_option = None

    def diff_reset(self, seed: int | None = None, options: dict | None = None) -> torch.Tensor:
        options = dict(options or {})
        self._pose_option = self._check_pose(options.pop("pose", None))
        try:
            return super().diff_reset(seed=seed, options=options)
        finally:
            self._pose_option = None

    def _check_pose(self, pose):
        if pose is not None and not (isinstance(pose, (int, np.integer)) and 0 <= pose < len(self._reset_poses)):
            raise ValueError(f"reset option 'pose' must be an int in 0..{len(self._reset_poses) - 1}, got {pose!r}")
        return pose

    def _reset_envs(self, envs: np.ndarray) -> None:
        """Put the listed envs at a start pose at rest (plus joint-rate noise), zero torques."""
        n = len(envs)
        if n == 0:
            return
        c = self.config
        if self._pose_option is not None:
            pose = np.full(n, self._pose_option)
        elif c.random_start:
            pose = self._rng.integers(0, len(self.start_poses), n)
            if c.top_start_fraction > 0:
                pose[self._rng.random(n) < c.top_start_fraction] = len(self.start_poses)
        else:
            pose = np.zeros(n, dtype=np.int64)
        self._start_envs(envs, self._reset_poses[pose])
        self.episode_pose[envs] = pose

    def _stagger(self, options: dict | None) -> None:
        unknown = set(options or {}) - {"stagger"}
        if unknown:
            raise ValueError(f"reset options: unknown {sorted(unknown)} (known: 'pose', 'stagger')")
        super()._stagger(options)

    # ------------------------------------------------------------------ observation, reward, checks
    def body_origins(self, state: State) -> torch.Tensor:
        """(N, 15, 3) world positions of the MuJoCo bodies' origins (``xpos``) [m]."""
        dtype = state.q.dtype
        R = state.body_rot[:, self._origin_body]
        return state.body_pos[:, self._origin_body] + torch.einsum("nbij,bj->nbi", R, self._origin_offset.to(dtype))

    def grip_error(self, state: State) -> torch.Tensor:
        """(N,) the larger distance of a grip point from its anchor [m]."""
        dtype = state.q.dtype
        R = state.body_rot[:, self._grip_body]
        points = state.body_pos[:, self._grip_body] + torch.einsum("ngij,gj->ngi", R, self._grip_point.to(dtype))
        return (points - self.grip_anchor.to(dtype)).norm(dim=-1).max(dim=1).values

    def observe(self, state: State, targets: torch.Tensor):
        """Observation (N, obs_dim) in ``obs_layout`` order and the named task quantities of ``state`` (torch;
        differentiable where ``state`` is); ``targets`` is unused (torque control)."""
        dtype = state.q.dtype
        q, qd = state.q, state.qd
        R0 = state.body_rot[:, 0]
        centre = self.bar_centre.to(dtype)
        mass = self._mass.to(dtype)
        com_b = state.body_pos + torch.einsum("nbij,bj->nbi", state.body_rot, self._com.to(dtype))
        vel_b = state.body_lin_vel + torch.cross(state.body_ang_vel, com_b - state.body_pos, dim=-1)
        com = (mass[None, :, None] * com_b).sum(1) / mass.sum()
        com_vel = (mass[None, :, None] * vel_b).sum(1) / mass.sum()
        rel = com - centre
        # angle of the COM about the bar (y axis): 0 straight below, +-pi straight above
        angle = torch.atan2(rel[:, 0], -rel[:, 2])
        rate = (rel[:, 2] * com_vel[:, 0] - rel[:, 0] * com_vel[:, 2]) / (rel[:, 0] ** 2 + rel[:, 2] ** 2 + 1e-9)
        heights = self.body_origins(state)[..., 2] - BAR_HEIGHT
        entries = {"joint_angles": q[:, 7:], "joint_velocities": qd[:, 6:], "torso_position": q[:, :3] - centre,
                   "torso_axes": torch.cat([R0[:, :, 0], R0[:, :, 2]], dim=1), "torso_velocity": qd[:, :3],
                   "torso_angular_velocity": qd[:, 3:6],
                   "bar_angle": torch.stack([torch.cos(angle), torch.sin(angle)], dim=1),
                   "bar_angular_velocity": rate[:, None], "body_heights": heights}
        pieces = [entries[name] if BAR_OBS_SCALES[name] == 1.0 else entries[name] / BAR_OBS_SCALES[name]
                  for name in self.obs_layout]
        parts = {"heights": heights, "angle": angle, "com_height": rel[:, 2], "grip_error": self.grip_error(state)}
        return torch.cat(pieces, dim=1), parts

    def reward_torch(self, parts, targets, actions):
        """Reward (N,) and per-body terms (thesis eq. 3.1)."""
        terms = {name: parts["heights"][:, i] for i, name in enumerate(self.body_names)}
        return parts["heights"].sum(dim=1), terms

    def _blown_up(self, state: State) -> torch.Tensor:
        off = ~(self.grip_error(state) <= GRIP_LIMIT)      # NaN counts as off
        return state.blown_up(self.config.blowup_velocity) | off

    def _task_info(self, parts: dict, clean) -> dict:
        return {"bar_angle": clean(parts["angle"]).detach(), "com_height": clean(parts["com_height"]).detach(),
                "grip_error": clean(parts["grip_error"]).detach(),
                "step_reward_fraction": clean(parts["heights"].sum(dim=1)).detach() / self.max_step_reward}

    # ------------------------------------------------------------------ rendering
    def scene(self, env: int = 0):
        """The renderer's Scene of env ``env``: the body's geoms as boxes, the bar, no water."""
        from ..render.renderer import Scene
        pw, Rw = self.state.body_pos[env].numpy(), self.state.body_rot[env].numpy()
        m = self.model_spec
        centres = pw[m.geom_body] + np.einsum("bij,bj->bi", Rw[m.geom_body], m.geom_pos)
        rot = np.einsum("bij,bjk->bik", Rw[m.geom_body], m.geom_rot)
        return Scene(centers=centres, rotations=rot, half_extents=m.geom_half.copy(), water_level=None,
                     bar_height=BAR_HEIGHT)

    def camera(self):
        """The renderer's camera side-on to the bar: looking along its axis at the swing plane."""
        from ..render.renderer import Camera
        target = self.bar_centre.numpy() + np.array([0.0, 0.0, -0.2])
        return Camera(eye=tuple(target + np.array([0.0, -4.5, 0.3])), target=tuple(target))

    def render_frame(self, env: int = 0, width: int = 320, height: int = 240, camera_mode: str = "side"):
        """(H, W, 3) uint8 frame of env ``env`` from ``camera()`` (``camera_mode`` is the pool's; unused)."""
        from ..render.renderer import Renderer
        if self._renderer is None or (self._renderer.width, self._renderer.height) != (width, height):
            self._renderer = Renderer(width, height)
        return self._renderer.render(self.scene(env), self.camera())


def bar_observation_layout(num_joints: int, num_bodies: int) -> dict[str, slice]:
    """{entry name: column slice} of the bar's observation, in ``BAR_OBS_SCALES`` order."""
    sizes = {"joint_angles": num_joints, "joint_velocities": num_joints, "torso_position": 3, "torso_axes": 6,
             "torso_velocity": 3, "torso_angular_velocity": 3, "bar_angle": 2, "bar_angular_velocity": 1,
             "body_heights": num_bodies}
    layout, start = {}, 0
    for name in BAR_OBS_SCALES:
        layout[name] = slice(start, start + sizes[name])
        start += sizes[name]
    return layout


class BarEnv(SwimEnv):
    """A single humanoid on the high bar: the vector env with one environment (see ``BarVectorEnv``)."""

    vector_class = BarVectorEnv
    metadata = {"render_modes": ["rgb_array"], "render_fps": 67}

    @property
    def max_step_reward(self) -> float:
        return self.vec.max_step_reward
