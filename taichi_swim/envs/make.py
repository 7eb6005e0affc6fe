"""``make_env``: a vector env of a gymnasium id, with the id's native vector entry point when it has one."""
from __future__ import annotations

import importlib


class UnknownEnvError(ValueError):
    """No environment is registered under the id; the message names it."""


def is_registered(env_id: str) -> bool:
    """Whether ``env_id`` is a registered gymnasium id (after ``taichi_swim.envs`` registered its own); a
    ``module:Id`` form is not (it would import ``module``)."""
    import gymnasium as gym

    import taichi_swim.envs  # noqa: F401  (registers taichi_swim/* ids)

    return ":" not in env_id and env_id in gym.registry


def require_registered(env_id: str, source: str) -> None:
    """``UnknownEnvError`` unless ``env_id`` (read from ``source``, e.g. a checkpoint) is a registered id: ids from
    files are data, never a module to import."""
    if not is_registered(env_id):
        raise UnknownEnvError(f"env_name {env_id!r} from {source} is not a registered environment id (ids read "
                              "from files are never imported; give the env with --env-name to use it)")


def _taichi_swim_classes(env_id: str):
    """(gymnasium spec, config class, vector env class) of a taichi_swim env id (the pool's or the bar's), None for
    other ids."""
    import gymnasium as gym

    try:
        spec = gym.spec(env_id.split(":", 1)[-1])
    except gym.error.Error:
        return None
    entry = str(spec.vector_entry_point or "")
    if not entry.startswith("taichi_swim."):
        return None
    if entry.endswith(":make_bar_vector_env"):
        from .bar import BarConfig, BarVectorEnv
        return spec, BarConfig, BarVectorEnv
    from .swim import SwimConfig, SwimVectorEnv
    return spec, SwimConfig, SwimVectorEnv


def check_env_kwargs(env_id: str, kwargs: dict | None):
    """For a taichi_swim env: its task config (``SwimConfig`` or ``BarConfig``) with ``kwargs``, checked by its
    ``validate``, without building the env, so that bad ``--env-options`` fail before any worker starts
    (``ValueError`` naming the first unknown or invalid kwarg). None for other envs, whose kwargs are left to their
    constructors."""
    import dataclasses
    import inspect

    from .processes import ProcessVectorEnv

    classes = _taichi_swim_classes(env_id)
    if classes is None:
        return None
    spec, config_class, vector_class = classes
    config_keys = {f.name for f in dataclasses.fields(config_class)}
    known = config_keys | (set(inspect.signature(vector_class.__init__).parameters)
                           | set(inspect.signature(ProcessVectorEnv.__init__).parameters)) - {"self", "kwargs", "config"}
    options = {**(spec.kwargs or {}), **(kwargs or {})}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"env_options: unknown option {unknown[0]!r} for {env_id}; known: {sorted(known)}")
    try:
        config = config_class(**{k: v for k, v in options.items() if k in config_keys})
        config.validate()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"env_options: {exc}") from None
    return config


def space_sizes(env_id: str, kwargs: dict | None) -> tuple[int, int] | None:
    """(observation size, action size) of a taichi_swim env with these kwargs, worked out without building it
    (no Taichi, no worker); None for other envs. The kwargs are checked first (``check_env_kwargs``)."""
    config = check_env_kwargs(env_id, kwargs)
    if config is None:
        return None
    from .bar import BarConfig, bar_model, bar_observation_layout
    if isinstance(config, BarConfig):
        mj, _ = bar_model(config.arm_gear, config.mass_scale)
        layout = bar_observation_layout(mj.spec.num_dofs, len(mj.body_names))
        return max(s.stop for s in layout.values()), mj.spec.num_dofs
    from ..model.urdf import humanoid_spec
    from .swim import observation_layout
    model = humanoid_spec()
    layout = observation_layout(model.num_dofs, len(model.geom_body), config.control_mode == "position")
    return max(s.stop for s in layout.values()), model.num_dofs


def make_env(env_id: str, num_envs: int, kwargs: dict | None = None, workers: int = 1):
    """``gymnasium.make_vec`` with the id's vector entry point when it has one, else a ``SyncVectorEnv``.

    ``workers`` > 1 splits a taichi_swim env over that many processes (at most one per env). ``module:Id`` imports
    ``module`` first (it registers ``Id``); the taichi_swim ids are registered by ``taichi_swim.envs``.
    ``UnknownEnvError`` for an id that is not registered.
    """
    import gymnasium as gym

    import taichi_swim.envs  # noqa: F401  (registers taichi_swim/* ids)

    if ":" in env_id:
        module, env_id = env_id.split(":", 1)
        importlib.import_module(module)
    try:
        spec = gym.spec(env_id)
    except gym.error.Error as exc:
        raise UnknownEnvError(f"env_name: unknown environment id {env_id!r} ({exc})") from exc
    mode = "vector_entry_point" if spec.vector_entry_point is not None else "sync"
    kwargs = dict(kwargs or {})
    if workers > 1:
        kwargs["workers"] = min(workers, num_envs)
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode, **kwargs)
