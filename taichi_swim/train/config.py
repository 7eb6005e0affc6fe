"""Command line, config files and env construction for ``python -m taichi_swim.train``.

Every field of ``RunConfig``, ``PPOConfig``, ``SHACConfig`` and ``HybridConfig`` is a flag ``--field-name`` whose help
is the field's docstring (read with ``ast`` from the source). A name shared by several dataclasses (``num_envs``,
``seed``, ``gamma`` ...) sets all of them. ``--config FILE`` (JSON or TOML) takes the same keys (dashes or
underscores, aliases such as ``num_processes``). Precedence: defaults < resumed checkpoint's config < file < flags.
Checkpoints store the settings flat (``Settings.flat``); a shared key whose sections hold different values is also
stored per section as ``section.key``, which a file or flag giving the key overrides.
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import importlib
import inspect
import json
import logging
import os
import textwrap
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path

from .hybrid import HybridConfig
from .networks import ACTIVATIONS
from .ppo import PPOConfig, require
from .shac import SHACConfig

log = logging.getLogger(__name__)

DEFAULT_ENV = "taichi_swim/HumanoidFloat-v0"
ALGOS = ("ppo", "grad", "hybrid")
ALIASES = {"num_processes": "num_envs"}  # course-assignment names -> field names
TORQUE_CONTROL_BY_DEFAULT = {DEFAULT_ENV}    # trained with torque control unless --using-torque-ctrl 0


class ConfigError(ValueError):
    """Invalid setting; the message names the key."""


@dataclass
class RunConfig:
    """Run-level settings (what to train, where to write, how to log)."""

    algo: str = "hybrid"
    """training algorithm: ppo, grad (SHAC through the differentiable simulator) or hybrid (SHAC for
    --pretrain-steps, then PPO, both on the env workers); on HumanoidFloat the hybrid needed 1.7-2x fewer
    env steps than PPO alone for ~90 % head up and about the same wall clock (README)"""
    env_name: str = DEFAULT_ENV
    """gymnasium id of the task ('module:Id' imports module first)"""
    save_dir: str = "trained-models"
    """directory for checkpoints, logs, TensorBoard events and the learning curve"""
    using_torque_ctrl: int | None = None
    """1: env kwarg control_mode='torque', 0: control_mode='position'; unset: 1 for taichi_swim/HumanoidFloat-v0
    (position control moves a target at most 0.03 rad per control step, 1.44 rad/s, too slow to lift the head out
    of the water within the 5 s episode: README), the env's default for other envs"""
    water: str | None = None
    """env water model: grid (simulated free surface) or flat (the assignment's plane); unset: the env's default"""
    env_options: str | None = None
    """extra env constructor kwargs as JSON, e.g. '{"mass_scale": 1.05, "grid_resolution": 48}'"""
    eval_episodes: int = 10
    """episodes of the deterministic evaluation at the end (0 = skip)"""
    checkpoint_every: int = 10
    """iterations between periodic checkpoints ckpt_{iter:06d}.pt (0 = only latest/final at the end)"""
    video_every: int = 0
    """iterations between videos recorded with taichi_swim's video hook (0 = never)"""
    log_interval: int = 1
    """iterations between console lines (the CSV and TensorBoard get every iteration)"""
    env_workers: int | None = None
    """processes stepping the envs (taichi_swim envs), each with one Taichi thread and a block of the envs; SHAC
    (grad, hybrid's SHAC phase) then runs each window's differentiable rollout and backward pass in the workers;
    unset: one per CPU core. 2 workers stepped 64 envs 2.4x faster than one process with 2 Taichi threads, and ran
    SHAC's windows 1.81x faster than one process (benchmarks/bench_shac.py, README)"""
    threads: int | None = None
    """CPU threads for Taichi and torch (unset: Taichi keeps its set-up, else uses all cores for ppo and 1 thread
    for grad and hybrid, whose differentiable kernels run their loops on the calling thread up to 256 envs; torch
    uses 1 thread, the fastest for small MLPs)"""
    precision: str | None = None
    """Taichi floating-point precision: float32 or float64 (unset: keep an existing Taichi set-up, else float32)"""
    progress: bool = True
    """show a tqdm progress bar with FPS and ETA"""
    tensorboard: bool = True
    """write TensorBoard events to <save_dir>/tb"""

    def __post_init__(self):
        require("algo", self.algo, self.algo in ALGOS, f"must be one of {list(ALGOS)}")
        require("precision", self.precision, self.precision in (None, "float32", "float64"),
                "must be float32 or float64")
        require("using_torque_ctrl", self.using_torque_ctrl, self.using_torque_ctrl in (None, 0, 1), "must be 0 or 1")
        if self.using_torque_ctrl is None and self.env_name in TORQUE_CONTROL_BY_DEFAULT:
            self.using_torque_ctrl = 1
        require("env_name", self.env_name, bool(self.env_name), "must not be empty")
        require("water", self.water, self.water in (None, "grid", "flat"), "must be grid or flat")
        if self.env_options:
            try:
                options = json.loads(self.env_options)
            except json.JSONDecodeError as exc:
                raise ConfigError(f"env_options: not valid JSON ({exc})") from None
            require("env_options", self.env_options, isinstance(options, dict), "must be a JSON object")
        for name in ("eval_episodes", "checkpoint_every", "video_every"):
            require(name, getattr(self, name), getattr(self, name) >= 0, "must be >= 0")
        require("log_interval", self.log_interval, self.log_interval >= 1, "must be >= 1")
        require("threads", self.threads, self.threads is None or self.threads >= 1, "must be >= 1")
        taichi_env = self.env_name.startswith("taichi_swim/")
        if self.env_workers is None:
            self.env_workers = (os.cpu_count() or 1) if taichi_env else 1
        require("env_workers", self.env_workers, isinstance(self.env_workers, int) and self.env_workers >= 1,
                "must be a positive integer")
        if self.env_workers > 1:
            require("env_workers", self.env_workers, taichi_env, f"must be 1 for {self.env_name} (not a taichi_swim env)")


SECTIONS = {"run": RunConfig, "ppo": PPOConfig, "shac": SHACConfig, "hybrid": HybridConfig}


@dataclass
class Settings:
    """Resolved settings of one run."""

    run: RunConfig
    ppo: PPOConfig
    shac: SHACConfig
    hybrid: HybridConfig
    flat: dict            #: every key -> value (what checkpoints store as ``config``)
    resume: bool = False

    @property
    def num_env_steps(self) -> int:
        return self.shac.num_env_steps if self.run.algo == "grad" else self.ppo.num_env_steps

    @property
    def env_kwargs(self) -> dict:
        kwargs = env_kwargs(self.run.using_torque_ctrl)
        if self.run.water is not None:
            kwargs["water"] = self.run.water
        if self.run.env_options:
            kwargs.update(json.loads(self.run.env_options))
        return kwargs


def field_docs(cls) -> dict[str, str]:
    """``{field: docstring}`` from the string literal right after each annotated field in ``cls``'s source."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


@dataclass
class Option:
    """One settable key: its type, default per section and help."""

    name: str
    type: object
    sections: list[str]
    defaults: list
    help: str


def options() -> dict[str, Option]:
    """All keys of all sections, in declaration order."""
    out: dict[str, Option] = {}
    for section, cls in SECTIONS.items():
        hints, docs = typing.get_type_hints(cls), field_docs(cls)
        for f in dataclasses.fields(cls):
            if f.name in out:
                out[f.name].sections.append(section)
                out[f.name].defaults.append(f.default)
            else:
                out[f.name] = Option(f.name, hints[f.name], [section], [f.default], docs.get(f.name, ""))
    return out


def _base_type(tp):
    """(scalar type, optional, is_tuple) of an annotation such as ``int | None`` or ``tuple[int, ...]``."""
    args = typing.get_args(tp)
    optional = type(None) in args
    if optional:
        tp = next(a for a in args if a is not type(None))
    if typing.get_origin(tp) is tuple:
        return typing.get_args(tp)[0], optional, True
    return tp, optional, False


def coerce(name: str, value, tp, where: str):
    """Check/convert a config-file value for key ``name``; ``ConfigError`` names the key and ``where``."""
    scalar, optional, is_tuple = _base_type(tp)
    if value is None and optional:
        return None
    if is_tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: key '{name}' expects a list of {scalar.__name__}, got {value!r}")
        return tuple(coerce(name, v, scalar, where) for v in value)
    ok = {bool: lambda v: isinstance(v, bool) or v in (0, 1),
          int: lambda v: not isinstance(v, bool) and (isinstance(v, int) or (isinstance(v, float) and v.is_integer())),
          float: lambda v: not isinstance(v, bool) and isinstance(v, (int, float)),
          str: lambda v: isinstance(v, str)}[scalar]
    if not ok(value):
        raise ConfigError(f"{where}: key '{name}' expects {scalar.__name__}, got {value!r}")
    return scalar(value)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def build_parser() -> argparse.ArgumentParser:
    """Argument parser; flags default to SUPPRESS so only explicitly given values appear."""
    parser = argparse.ArgumentParser(
        prog="python -m taichi_swim.train", argument_default=argparse.SUPPRESS,
        description="Train a swimming policy with PPO, SHAC (grad) or SHAC-then-PPO (hybrid).")
    parser.add_argument("--config", metavar="FILE", help="JSON or TOML file with any of the keys below")
    parser.add_argument("--resume", action="store_true",
                        help="continue from <save-dir>/latest.pt (its settings, overridden by --config and flags)")
    groups = {s: parser.add_argument_group(f"{s} settings") for s in SECTIONS}
    aliases = {v: k for k, v in ALIASES.items()}
    for opt in options().values():
        scalar, _, is_tuple = _base_type(opt.type)
        flags = [_flag(aliases[opt.name])] if opt.name in aliases else []
        flags.append(_flag(opt.name))
        defaults = {str(d) for d in opt.defaults}
        shown = opt.defaults[0] if len(defaults) == 1 else ", ".join(
            f"{s}: {d}" for s, d in zip(opt.sections, opt.defaults))
        extra = f" [default: {shown}]" + (f" (sets {', '.join(opt.sections)})" if len(opt.sections) > 1 else "")
        kwargs = dict(dest=opt.name, help=opt.help.replace("%", "%%") + extra)
        if scalar is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        else:
            kwargs["type"] = scalar
            if is_tuple:
                kwargs["nargs"] = "+"
        if opt.name == "algo":
            kwargs["choices"] = ALGOS
        if opt.name == "using_torque_ctrl":
            kwargs["choices"] = (0, 1)
        if opt.name == "precision":
            kwargs["choices"] = ("float32", "float64")
        if opt.name == "activation":
            kwargs["choices"] = tuple(ACTIVATIONS)
        groups[opt.sections[0]].add_argument(*flags, **kwargs)
    return parser


def read_config_file(path) -> dict:
    """Key -> value from a JSON or TOML file (keys normalised, aliases resolved, types checked)."""
    path = Path(path)
    try:
        text = path.read_text()
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"config file {path}: cannot be read: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path}: expected a table/object of settings")
    known = options()
    out = {}
    for key, value in data.items():
        name = key.replace("-", "_")
        name = ALIASES.get(name, name)
        if name not in known:
            raise ConfigError(f"config file {path}: unknown key '{key}'")
        out[name] = coerce(name, value, known[name].type, f"config file {path}")
    return out


def resolve(values: dict, resume: bool = False) -> Settings:
    """Build and validate all sections from explicit ``values`` (everything else: defaults)."""
    sections = {}
    for section, cls in SECTIONS.items():
        names = {f.name for f in dataclasses.fields(cls)}
        try:
            sections[section] = cls(**section_values(values, section, names))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"invalid setting: {exc}") from exc
    run, ppo, shac, hybrid = sections["run"], sections["ppo"], sections["shac"], sections["hybrid"]
    if run.algo == "hybrid" and hybrid.pretrain_steps > ppo.num_env_steps:
        raise ConfigError(f"invalid setting: pretrain_steps ({hybrid.pretrain_steps}) must be <= num_env_steps "
                          f"({ppo.num_env_steps}) for algo hybrid")
    return Settings(run, ppo, shac, hybrid, flatten(sections, run.algo), resume)


def flatten(sections: dict, algo: str) -> dict:
    """Every key -> value. A key whose sections hold different values (``num_env_steps``, ``stagger_episodes`` by
    default) gets the value of the algo's main section (shac for grad, else ppo), and each section's own value
    under ``section.key``, so that a resumed run gets back exactly the settings of every section."""
    main = "shac" if algo == "grad" else "ppo"
    per_key: dict[str, dict] = {}
    for name, section in sections.items():
        for f in dataclasses.fields(section):
            per_key.setdefault(f.name, {})[name] = getattr(section, f.name)
    flat = {}
    for key, by_section in per_key.items():
        values = list(by_section.values())
        if all(v == values[0] for v in values):
            flat[key] = values[0]
        else:
            flat[key] = by_section.get(main, values[0])
            flat.update({f"{name}.{key}": v for name, v in by_section.items()})
    return flat


def section_values(values: dict, section: str, names: set[str]) -> dict:
    """The keys of ``values`` that set ``section``'s fields ``names``: plain keys, then ``section.key`` ones."""
    out = {k: v for k, v in values.items() if k in names}
    out.update({k.split(".", 1)[1]: v for k, v in values.items() if k.startswith(section + ".")
                and k.split(".", 1)[1] in names})
    return out


def saved_values(config: dict, where: str) -> dict:
    """Checked values of a checkpoint's flat ``config``, ``section.key`` entries included (unknown keys ignored)."""
    known = options()
    out = {}
    for key, value in config.items():
        section, _, name = key.rpartition(".")
        if name in known and (not section or section in known[name].sections):
            out[key] = coerce(name, value, known[name].type, where)
    return out


def settings_from_saved(config: dict) -> Settings:
    """``Settings`` of a checkpoint's saved flat ``config`` (keys this version does not know are ignored).

    A saved ``using_torque_ctrl`` of None stays None (the env's default control mode): runs made before
    ``TORQUE_CONTROL_BY_DEFAULT`` stored None for the position-controlled default; newer runs store 0 or 1."""
    settings = resolve(saved_values(config, "checkpoint config"))
    if "using_torque_ctrl" in config and config["using_torque_ctrl"] is None:
        settings.run.using_torque_ctrl = None
    return settings


def parse_args(argv=None) -> Settings:
    """Parse flags, ``--config`` and (with ``--resume``) the checkpoint's saved settings; ``ConfigError`` on bad input."""
    from .checkpoint import CheckpointManager, load_checkpoint

    explicit = vars(build_parser().parse_args(argv))
    config_file, resume = explicit.pop("config", None), explicit.pop("resume", False)
    file_values = read_config_file(config_file) if config_file else {}
    values = {}
    if resume:
        save_dir = explicit.get("save_dir", file_values.get("save_dir", RunConfig.save_dir))
        saved = load_checkpoint(CheckpointManager(save_dir).latest)["config"]
        values.update(saved_values(saved, "resumed checkpoint config"))
    given = {**file_values, **explicit}
    values = {k: v for k, v in values.items() if k.rpartition(".")[2] not in given}  # a given key sets every section
    values.update(given)
    return resolve(values, resume)


def env_kwargs(using_torque_ctrl: int | None) -> dict:
    """Env constructor kwargs implied by the run settings."""
    if using_torque_ctrl is None:
        return {}
    return {"control_mode": "torque" if using_torque_ctrl else "position"}


def make_env(env_id: str, num_envs: int, kwargs: dict | None = None, workers: int = 1):
    """``gymnasium.make_vec`` with the id's vector entry point when it has one, else a ``SyncVectorEnv``.

    ``workers`` > 1 splits a taichi_swim env over that many processes (at most one per env).

    ``taichi_swim.envs`` is imported first (it registers the task ids); ``module:Id`` imports ``module`` too.
    """
    import gymnasium as gym

    try:
        import taichi_swim.envs  # noqa: F401  (registers taichi_swim/* ids)
    except ImportError as exc:
        log.debug("taichi_swim.envs not importable: %s", exc)
    if ":" in env_id:
        module, env_id = env_id.split(":", 1)
        importlib.import_module(module)
    try:
        spec = gym.spec(env_id)
    except gym.error.Error as exc:
        raise ConfigError(f"env_name: unknown environment id {env_id!r} ({exc})") from exc
    mode = "vector_entry_point" if spec.vector_entry_point is not None else "sync"
    kwargs = dict(kwargs or {})
    if workers > 1:
        kwargs["workers"] = min(workers, num_envs)
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode, **kwargs)
