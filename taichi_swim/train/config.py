"""Settings of ``python -m taichi_swim.train``: one dataclass per section, read from flags by tyro.

``TrainConfig`` holds the sections ``run`` (run-wide: algorithm, env, env count, budget, seed, networks, output,
evaluation protocol), ``ppo`` (``PPOConfig``), ``shac`` (``SHACConfig``), ``hybrid`` (``HybridConfig``), ``ddpg``
(``DDPGConfig``) and ``a2c`` (``A2CConfig``). tyro turns every field into a flag whose help is the field's docstring:
run-wide ones are plain (``--env-name``, ``--seed``), the others carry their section (``--ppo.clip-param``,
``--shac.horizon``, ``--hybrid.pretrain-steps``, ``--ddpg.buffer-size``, ``--a2c.n-steps``). The course assignment's PPO
flags are aliases: ``--num-processes`` (``--num-envs``), ``--num-steps``, ``--lr``, ``--entropy-coef``,
``--ppo-epoch``, ``--num-mini-batch``, ``--clip-param`` (``--ppo.*``) and ``--using-torque-ctrl 1|0``
(``--control-mode torque|position``).

A run-wide setting exists once, in ``RunConfig``; ``TrainConfig.resolved`` copies it into the sections whose
trainers read it (``RUN_WIDE``). ``--config FILE`` (JSON or TOML) takes the same settings: run-wide keys at the top
(or in a ``run`` table), the others in ``ppo``, ``shac`` and ``hybrid`` tables. Precedence: defaults < resumed
checkpoint < file < flags. Checkpoints store ``TrainConfig.sections()``: ``dataclasses.asdict`` of each section.

``--preset thesis`` (``PRESETS``) sets the thesis's settings under the file and the flags (defaults < resumed
checkpoint < preset < file < flags): its evaluation protocol for every algorithm (a test round of 5 episodes every
25 training episodes) and, for ddpg and a2c, its trainers' settings.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro

from .a2c import A2CConfig
from .ddpg import DDPGConfig
from .hybrid import HybridConfig
from .ppo import PPOConfig, require
from .shac import SHACConfig

DEFAULT_ENV = "taichi_swim/HumanoidFloat-v0"
ALGOS = ("ppo", "shac", "hybrid", "ddpg", "a2c")
ALGO_ALIASES = {"grad": "shac"}
CONTROL_MODES = {1: "torque", 0: "position"}         # --using-torque-ctrl 1|0
# the course handout's id of the float task
ENV_ALIASES = {"HumanoidSwimmerEnv-v1": DEFAULT_ENV}
# trained with control_mode "torque" unless set otherwise (position control cannot lift the head: docs/experiments)
TORQUE_CONTROL_BY_DEFAULT = {DEFAULT_ENV, "taichi_swim/HumanoidSwimForward-v0"}
# run-wide settings that the trainers read from their own config: TrainConfig.resolved copies them there
RUN_WIDE = ("num_envs", "num_env_steps", "seed", "use_linear_lr_decay", "hidden_sizes", "activation")
# env steps of a run when --num-env-steps is unset
# The hybrid's 1.8M env steps: the main job, compile included, within 15 min on a machine half as fast as the
# development machine, and past 90 % head-up (benchmarks/bench_main_job.py).
DEFAULT_ENV_STEPS = {"ppo": PPOConfig.num_env_steps, "hybrid": 1_800_000,
                     "shac": SHACConfig.num_env_steps, "ddpg": DDPGConfig.num_env_steps,
                     "a2c": A2CConfig.num_env_steps}
# (env, algo) pairs whose task needs a longer run: swimming forward at 0.59 m/s took the hybrid 8M env steps in 25 min
# (docs/experiments/swim_forward.md)
ENV_STEPS_BY_ENV = {("taichi_swim/HumanoidSwimForward-v0", "hybrid"): 8_000_000}
# --preset NAME: settings per algorithm ("*": every algorithm), {section: {key: value}}, applied under file and flags
THESIS_PROTOCOL = {"eval_every_episodes": 25, "eval_episodes_per_round": 5}
PRESETS = {"thesis": {
    "*": {"run": THESIS_PROTOCOL},
    # one hidden layer of 300 ReLU units (actor and critic), tanh actor output scaled to the bounds (always),
    # lr 1e-3, gamma 0.99, soft target factor 0.995 (tau 0.005), buffer 1000, minibatch 100, 100000 random steps
    "ddpg": {"run": {"num_envs": 1, "hidden_sizes": [300], "activation": "relu", "use_linear_lr_decay": False},
             "ddpg": {"lr": 1e-3, "gamma": 0.99, "tau": 0.005, "buffer_size": 1000, "batch_size": 100,
                      "learning_starts": 100_000, "train_freq": 1, "gradient_steps": 1}},
    # OpenAI Baselines' A2C (SB3's defaults) on 8 parallel envs
    "a2c": {"run": {"num_envs": 8}},
}}


class ConfigError(ValueError):
    """Invalid setting; the message names the key."""


def _alias(*flags: str):
    return tyro.conf.arg(aliases=flags)


@dataclass
class RunConfig:
    """Run-wide settings: what to train on, for how long, and where the outputs go."""

    algo: Literal["ppo", "shac", "hybrid", "grad", "ddpg", "a2c"] = "hybrid"
    """ppo, shac (policy gradients through the differentiable simulator; grad: same), hybrid (shac, then ppo), ddpg
    or a2c (Stable-Baselines3's)"""
    env_name: str = DEFAULT_ENV
    """gymnasium id of the task ('module:Id' imports module first)"""
    num_envs: Annotated[int, _alias("--num-processes")] = 64
    """number of parallel envs (of the hybrid's ppo phase; its shac phase: --hybrid.pretrain-num-envs)"""
    num_env_steps: int | None = None
    """env steps of the whole run, all envs together (unset: 1800000 for hybrid, 8000000 for hybrid on
    HumanoidSwimForward, 2500000 for ppo and a2c, 1000000 for shac and ddpg)"""
    seed: int = 1
    """seed of torch and of the env resets (the final evaluation resets with seed + 10000)"""
    use_linear_lr_decay: bool = True
    """decay the learning rates linearly to 0 (ppo over its env steps, shac over --shac.lr-decay-steps)"""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """hidden layer sizes of the actor and critic MLPs"""
    activation: Literal["tanh", "relu", "elu"] = "tanh"
    """hidden activation of the actor and critic MLPs"""
    control_mode: Annotated[Literal["torque", "position", 1, 0] | None, _alias("--using-torque-ctrl")] = None
    """torque or position control (1, 0: same); unset: torque for HumanoidFloat-v0, else the env's default"""
    water: Literal["grid", "flat", "assignment"] | None = None
    """water model: grid (simulated height-field surface), flat (fixed plane) or assignment (fixed plane, the
    handout's per-box forces); unset: the env's default"""
    env_options: str | None = None
    """further env constructor kwargs, a JSON object, e.g. '{"mass_scale": 1.05, "grid_resolution": 48}'"""
    save_dir: str = "trained-models"
    """directory for checkpoints, logs, TensorBoard events and the learning curve"""
    eval_episodes: int = 10
    """episodes of the deterministic evaluation at the end (0: none)"""
    eval_every_episodes: int = 0
    """training episodes between test rounds of deterministic episodes during training, logged beside the training
    returns and saved in returns.npz (0: no test rounds; the thesis: 25)"""
    eval_episodes_per_round: int = 5
    """test episodes per round, each from the env's random start pose"""
    eval_video: bool = False
    """record each test round (its episodes one after the other) to <save-dir>/videos/test_ep{episode:07d}.mp4"""
    checkpoint_every: int = 10
    """iterations between checkpoints ckpt_{iteration:06d}.pt (0: only latest.pt and final.pt at the end)"""
    video_every: int = 0
    """iterations between videos of the policy, <save-dir>/videos/iter_{iteration:06d}.mp4 (0: none)"""
    log_interval: int = 1
    """iterations between console lines (the CSV and TensorBoard get every iteration)"""
    env_workers: int | None = None
    """processes stepping a taichi_swim env's blocks of envs, one Taichi thread each (unset: one per CPU core)"""
    threads: int | None = None
    """CPU threads of Taichi and torch (unset: torch 1; Taichi all cores for ppo, 1 for shac and hybrid)"""
    precision: Literal["float32", "float64"] | None = None
    """Taichi floating-point precision (unset: keep an existing Taichi set-up, else float32)"""
    arch: Literal["cpu", "cuda", "gpu", "vulkan", "metal"] | None = None
    """Taichi backend of the simulator (unset: keep an existing Taichi set-up, else cpu)"""
    progress: bool = True
    """show a progress bar with FPS and ETA"""
    tensorboard: bool = True
    """write TensorBoard events to <save-dir>/tb"""

    def __post_init__(self):
        self.algo = ALGO_ALIASES.get(self.algo, self.algo)
        require("algo", self.algo, self.algo in ALGOS, f"must be one of {list(ALGOS)}")
        self.control_mode = CONTROL_MODES.get(self.control_mode, self.control_mode)
        require("control_mode", self.control_mode, self.control_mode in (None, "torque", "position"),
                "must be torque or position")
        require("env_name", self.env_name, bool(self.env_name), "must not be empty")
        self.env_name = ENV_ALIASES.get(self.env_name, self.env_name)
        require("water", self.water, self.water in (None, "grid", "flat", "assignment"),
                "must be grid, flat or assignment")
        require("precision", self.precision, self.precision in (None, "float32", "float64"),
                "must be float32 or float64")
        if self.env_options:
            try:
                options = json.loads(self.env_options)
            except json.JSONDecodeError as exc:
                raise ConfigError(f"env_options: not valid JSON ({exc})") from None
            require("env_options", self.env_options, isinstance(options, dict), "must be a JSON object")
        require("num_envs", self.num_envs, self.num_envs >= 1, "must be a positive integer")
        require("num_env_steps", self.num_env_steps, self.num_env_steps is None or self.num_env_steps >= 1,
                "must be a positive integer")
        for name in ("eval_episodes", "checkpoint_every", "video_every", "eval_every_episodes"):
            require(name, getattr(self, name), getattr(self, name) >= 0, "must be >= 0")
        require("eval_episodes_per_round", self.eval_episodes_per_round, self.eval_episodes_per_round >= 1,
                "must be >= 1")
        require("eval_video", self.eval_video, not self.eval_video or self.eval_every_episodes > 0,
                "needs eval_every_episodes > 0 (the test rounds it records)")
        require("log_interval", self.log_interval, self.log_interval >= 1, "must be >= 1")
        require("threads", self.threads, self.threads is None or self.threads >= 1, "must be >= 1")
        require("env_workers", self.env_workers, self.env_workers is None or self.env_workers >= 1,
                "must be a positive integer")
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)

    @property
    def env_kwargs(self) -> dict:
        """Env constructor kwargs of these settings (control mode, water model, env options)."""
        kwargs = {}
        if self.control_mode is not None:
            kwargs["control_mode"] = self.control_mode
        if self.water is not None:
            kwargs["water"] = self.water
        if self.env_options:
            kwargs.update(json.loads(self.env_options))
        return kwargs


# The sections as flags: the course assignment's names as aliases, the RUN_WIDE fields hidden (set from RunConfig).
@dataclass
class PPOSettings(PPOConfig):
    """PPO hyperparameters (the hybrid's second phase)."""

    num_steps: Annotated[int, _alias("--num-steps")] = PPOConfig.num_steps
    lr: Annotated[float, _alias("--lr")] = PPOConfig.lr
    entropy_coef: Annotated[float, _alias("--entropy-coef")] = PPOConfig.entropy_coef
    ppo_epoch: Annotated[int, _alias("--ppo-epoch")] = PPOConfig.ppo_epoch
    num_mini_batch: Annotated[int, _alias("--num-mini-batch")] = PPOConfig.num_mini_batch
    clip_param: Annotated[float, _alias("--clip-param")] = PPOConfig.clip_param
    num_envs: tyro.conf.Suppress[int] = PPOConfig.num_envs
    num_env_steps: tyro.conf.Suppress[int] = PPOConfig.num_env_steps
    seed: tyro.conf.Suppress[int] = PPOConfig.seed
    use_linear_lr_decay: tyro.conf.Suppress[bool] = PPOConfig.use_linear_lr_decay
    hidden_sizes: tyro.conf.Suppress[tuple[int, ...]] = PPOConfig.hidden_sizes
    activation: tyro.conf.Suppress[str] = PPOConfig.activation


@dataclass
class SHACSettings(SHACConfig):
    """SHAC hyperparameters (the hybrid's first phase)."""

    num_envs: tyro.conf.Suppress[int] = SHACConfig.num_envs
    num_env_steps: tyro.conf.Suppress[int] = SHACConfig.num_env_steps
    seed: tyro.conf.Suppress[int] = SHACConfig.seed
    use_linear_lr_decay: tyro.conf.Suppress[bool] = SHACConfig.use_linear_lr_decay
    hidden_sizes: tyro.conf.Suppress[tuple[int, ...]] = SHACConfig.hidden_sizes
    activation: tyro.conf.Suppress[str] = SHACConfig.activation


@dataclass
class DDPGSettings(DDPGConfig):
    """DDPG hyperparameters (Stable-Baselines3's DDPG)."""

    num_envs: tyro.conf.Suppress[int] = DDPGConfig.num_envs
    num_env_steps: tyro.conf.Suppress[int] = DDPGConfig.num_env_steps
    seed: tyro.conf.Suppress[int] = DDPGConfig.seed
    use_linear_lr_decay: tyro.conf.Suppress[bool] = DDPGConfig.use_linear_lr_decay
    hidden_sizes: tyro.conf.Suppress[tuple[int, ...]] = DDPGConfig.hidden_sizes
    activation: tyro.conf.Suppress[str] = DDPGConfig.activation


@dataclass
class A2CSettings(A2CConfig):
    """A2C hyperparameters (Stable-Baselines3's A2C)."""

    num_envs: tyro.conf.Suppress[int] = A2CConfig.num_envs
    num_env_steps: tyro.conf.Suppress[int] = A2CConfig.num_env_steps
    seed: tyro.conf.Suppress[int] = A2CConfig.seed
    use_linear_lr_decay: tyro.conf.Suppress[bool] = A2CConfig.use_linear_lr_decay
    hidden_sizes: tyro.conf.Suppress[tuple[int, ...]] = A2CConfig.hidden_sizes
    activation: tyro.conf.Suppress[str] = A2CConfig.activation


SECTIONS = {"run": RunConfig, "ppo": PPOSettings, "shac": SHACSettings, "hybrid": HybridConfig,
            "ddpg": DDPGSettings, "a2c": A2CSettings}
TRAINER_SECTIONS = ("ppo", "shac", "ddpg", "a2c")     # the sections the RUN_WIDE settings are copied into


@dataclass
class TrainConfig:
    """Train a swimming policy with PPO, SHAC, SHAC-then-PPO (hybrid), DDPG or A2C."""

    config: str | None = None
    """JSON or TOML file of settings: run-wide ones at the top, others in ppo, shac, hybrid, ddpg, a2c tables"""
    preset: Literal["thesis"] | None = None
    """named settings under the file and the flags; thesis: the thesis's evaluation protocol (a test round of 5
    episodes every 25 training episodes) and, for ddpg and a2c, its trainer settings"""
    resume: tyro.conf.FlagCreatePairsOff[bool] = False
    """continue from <save-dir>/latest.pt with its settings (--config and flags override them)"""
    run: tyro.conf.OmitArgPrefixes[RunConfig] = field(default_factory=RunConfig)
    ppo: PPOSettings = field(default_factory=PPOSettings)
    shac: SHACSettings = field(default_factory=SHACSettings)
    hybrid: HybridConfig = field(default_factory=HybridConfig)
    ddpg: DDPGSettings = field(default_factory=DDPGSettings)
    a2c: A2CSettings = field(default_factory=A2CSettings)

    def sections(self) -> dict[str, dict]:
        """``{section: dataclasses.asdict(section)}``: what checkpoints store as ``config``."""
        return {name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}

    def resolved(self) -> TrainConfig:
        """Defaults that depend on other settings filled in, the ``RUN_WIDE`` settings copied into the
        ``TRAINER_SECTIONS``, and the checks across sections; ``ConfigError`` for an invalid combination."""
        run = self.run
        taichi_env = run.env_name.startswith("taichi_swim/")
        defaults = dict(num_env_steps=ENV_STEPS_BY_ENV.get((run.env_name, run.algo), DEFAULT_ENV_STEPS[run.algo]),
                        env_workers=(os.cpu_count() or 1) if taichi_env else 1,
                        control_mode="torque" if run.env_name in TORQUE_CONTROL_BY_DEFAULT else None)
        try:
            run = dataclasses.replace(run, **{k: v for k, v in defaults.items() if getattr(run, k) is None})
            if run.env_workers > 1:
                require("env_workers", run.env_workers, taichi_env, f"must be 1 for {run.env_name} (not a "
                        "taichi_swim env)")
            shared = {name: getattr(run, name) for name in RUN_WIDE}
            trainers = {name: dataclasses.replace(getattr(self, name), **shared) for name in TRAINER_SECTIONS}
        except ValueError as exc:
            raise ConfigError(f"invalid setting: {exc}") from None
        if run.algo == "hybrid" and self.hybrid.pretrain_steps > run.num_env_steps:
            raise ConfigError(f"invalid setting: hybrid.pretrain_steps ({self.hybrid.pretrain_steps}) must be <= "
                              f"num_env_steps ({run.num_env_steps}) for algo hybrid")
        return dataclasses.replace(self, run=run, **trainers)

    @classmethod
    def from_saved(cls, config: dict, where: str = "checkpoint config") -> TrainConfig:
        """The settings a checkpoint stores (``sections()``), resolved; keys this version does not know are
        ignored."""
        if not isinstance(config, dict) or not isinstance(config.get("run"), dict):
            raise ConfigError(f"{where}: no 'run' section (expected the settings per section: "
                              f"{', '.join(SECTIONS)})")
        values = {name: {k: v for k, v in config.get(name, {}).items() if k in _fields(SECTIONS[name])}
                  for name in SECTIONS}
        return apply(cls(), values, where, check_run_wide=False).resolved()


def _fields(cls) -> dict[str, object]:
    """``{field: type}`` of a dataclass (``Annotated`` markers dropped)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def check_value(key: str, value, tp, where: str):
    """``value`` of a file or checkpoint for a field of type ``tp`` (bool, int, float, str, Literal, tuple[X, ...],
    X | None), converted (lists to tuples, whole floats to int); ``ConfigError`` names ``key`` and ``where``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        [tp] = [a for a in args if a is not type(None)]
        return check_value(key, value, tp, where)
    if origin is Literal:
        if not isinstance(value, bool) and value in args:
            return value
        raise ConfigError(f"{where}: key '{key}' expects one of {list(args)}, got {value!r}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: key '{key}' expects a list of {args[0].__name__}, got {value!r}")
        return tuple(check_value(key, v, args[0], where) for v in value)
    ok = {bool: lambda v: isinstance(v, bool),
          int: lambda v: not isinstance(v, bool) and (isinstance(v, int) or (isinstance(v, float) and v.is_integer())),
          float: lambda v: not isinstance(v, bool) and isinstance(v, (int, float)),
          str: lambda v: isinstance(v, str)}[tp]
    if not ok(value):
        raise ConfigError(f"{where}: key '{key}' expects {tp.__name__}, got {value!r}")
    return tp(value)


def apply(cfg: TrainConfig, values: dict[str, dict], where: str, check_run_wide: bool = True) -> TrainConfig:
    """``cfg`` with ``{section: {key: value}}`` set (types checked, ``dataclasses.replace`` per section);
    ``check_run_wide``: refuse the ``RUN_WIDE`` keys in the ppo and shac sections (they are set in run)."""
    sections = {}
    for name, cls in SECTIONS.items():
        fields = _fields(cls)
        given = {}
        for key, value in values.get(name, {}).items():
            label = key if name == "run" else f"{name}.{key}"
            if key not in fields:
                raise ConfigError(f"{where}: unknown key '{label}'")
            if check_run_wide and name != "run" and key in RUN_WIDE:
                raise ConfigError(f"{where}: key '{label}' is a run-wide setting: give it as '{key}' at the top")
            given[key] = check_value(label, value, fields[key], where)
        try:
            sections[name] = dataclasses.replace(getattr(cfg, name), **given)
        except ValueError as exc:
            raise ConfigError(f"{where}: {exc}") from None
    return dataclasses.replace(cfg, **sections)


def read_config_file(path) -> dict[str, dict]:
    """``{section: {key: value}}`` of a JSON or TOML file (dashes in keys read as underscores); run-wide keys at the
    top level or in a ``run`` table, the others in ``ppo``, ``shac``, ``hybrid``, ``ddpg`` and ``a2c`` tables."""
    path = Path(path)
    where = f"config file {path}"
    try:
        text = path.read_text()
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{where}: cannot be read: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table/object of settings")
    values: dict[str, dict] = {name: {} for name in SECTIONS}
    run_fields = _fields(RunConfig)
    for key, value in data.items():
        name = key.replace("-", "_")
        if name in SECTIONS and isinstance(value, dict):
            values[name].update({k.replace("-", "_"): v for k, v in value.items()})
        elif name in run_fields or not any(name in _fields(cls) for cls in SECTIONS.values()):
            values["run"][name] = value      # unknown keys are reported by apply
        else:
            owner = next(s for s, cls in SECTIONS.items() if name in _fields(cls))
            raise ConfigError(f"{where}: key '{key}' belongs in the '{owner}' table")
    return values


def _launch_options(argv) -> argparse.Namespace:
    """``--config``, ``--resume``, ``--save-dir``, ``--preset`` and ``--algo``, read before the other flags: they
    choose the defaults (file, checkpoint, preset) that the flags then override."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--config")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--save-dir")
    parser.add_argument("--preset")
    parser.add_argument("--algo")
    return parser.parse_known_args(argv)[0]


def parse_args(argv=None) -> TrainConfig:
    """Resolved settings of a command line (flags over ``--config`` over the resumed checkpoint over defaults);
    ``ConfigError`` for invalid settings, ``SystemExit`` for unparsable flags (tyro prints why) and ``--help``."""
    from .checkpoint import CheckpointManager

    argv = list(argv) if argv is not None else None
    launch = _launch_options(argv)
    file_values = read_config_file(launch.config) if launch.config else {}
    default = TrainConfig()
    saved_env = None
    if launch.resume:
        save_dir = launch.save_dir or file_values.get("run", {}).get("save_dir") or RunConfig.save_dir
        saved = CheckpointManager(save_dir).resumable()[1]["config"]
        default = TrainConfig.from_saved(saved, "resumed checkpoint config")
        # the run goes on where it was read from, never where the checkpoint says it was written
        default = dataclasses.replace(default, run=dataclasses.replace(default.run, save_dir=str(save_dir)))
        saved_env = default.run.env_name
    if launch.preset in PRESETS:        # another name: tyro refuses it below, naming the choices
        algo = launch.algo or file_values.get("run", {}).get("algo") or default.run.algo
        default = apply(default, preset_values(launch.preset, ALGO_ALIASES.get(algo, algo)), f"preset {launch.preset}")
    if file_values:
        default = apply(default, file_values, f"config file {launch.config}")
    cfg = tyro.cli(TrainConfig, args=argv, default=default, prog="python -m taichi_swim.train")
    given = file_values.get("run", {}).get("env_name") is not None or any(
        a == "--env-name" or a.startswith("--env-name=") for a in (sys.argv[1:] if argv is None else argv))
    if saved_env is not None and cfg.run.env_name == saved_env and not given:
        from taichi_swim.envs.make import UnknownEnvError, require_registered
        try:
            require_registered(saved_env, "the resumed checkpoint")
        except UnknownEnvError as exc:
            raise ConfigError(str(exc)) from None
    return cfg.resolved()


def preset_values(name: str, algo: str) -> dict[str, dict]:
    """``{section: {key: value}}`` of preset ``name`` for ``algo``: its settings for every algorithm, then its
    settings for ``algo``."""
    values: dict[str, dict] = {}
    for part in ("*", algo):
        for section, settings in PRESETS[name].get(part, {}).items():
            values.setdefault(section, {}).update(settings)
    return values


def init_taichi(precision: str | None, threads: int | None = None, default_threads: int | None = None,
                arch: str | None = None) -> None:
    """Initialise Taichi through ``taichi_swim.runtime``; an existing set-up is only changed by explicit settings.

    ``default_threads`` is the thread count of a new set-up when ``threads`` is unset (None: all cores)."""
    from taichi_swim import runtime

    current = runtime.current()
    if current is not None and precision is None and threads is None and arch is None:
        return
    base = current or runtime.RuntimeConfig(**({} if default_threads is None else {"num_threads": default_threads}))
    wanted = dataclasses.replace(base, precision=precision or base.precision, arch=arch or base.arch,
                                 num_threads=base.num_threads if threads is None else threads)
    try:
        runtime.init(**dataclasses.asdict(wanted))
    except runtime.ArchUnavailable as exc:
        raise ConfigError(str(exc)) from None
