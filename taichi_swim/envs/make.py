"""``make_env``: a vector env of a gymnasium id, with the id's native vector entry point when it has one."""
from __future__ import annotations

import importlib


class UnknownEnvError(ValueError):
    """No environment is registered under the id; the message names it."""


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
