"""Gymnasium registration of the swimming tasks.

``gymnasium.make("taichi_swim/HumanoidFloat-v0")`` gives a single env (the high bar: ``taichi_swim/HumanoidBar-v0``);
``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` the native batched one
(``workers=W`` splits it over W processes, one Taichi thread each: ``ProcessVectorEnv``).
"""
from gymnasium.envs.registration import register, registry

from .make import make_env
from .processes import ProcessVectorEnv, make_vector_env
from .swim import REWARD_PRESETS, REWARD_TERMS, SwimConfig, SwimEnv, SwimVectorEnv

TASKS = {
    "taichi_swim/HumanoidFloat-v0": dict(task="float"),
    "taichi_swim/HumanoidSwimForward-v0": dict(task="forward"),
}

# the course handout's id of the float task
ALIASES = {"HumanoidSwimmerEnv-v1": "taichi_swim/HumanoidFloat-v0"}

for _id, _kwargs in [*TASKS.items(), *((alias, TASKS[target]) for alias, target in ALIASES.items())]:
    if _id not in registry:
        register(id=_id, entry_point="taichi_swim.envs.swim:SwimEnv",
                 vector_entry_point="taichi_swim.envs.processes:make_vector_env", kwargs=_kwargs,
                 max_episode_steps=None, disable_env_checker=False)

BAR_TASK = "taichi_swim/HumanoidBar-v0"
if BAR_TASK not in registry:
    register(id=BAR_TASK, entry_point="taichi_swim.envs.bar:BarEnv",
             vector_entry_point="taichi_swim.envs.processes:make_bar_vector_env", max_episode_steps=None,
             disable_env_checker=False)

__all__ = ["SwimConfig", "SwimEnv", "SwimVectorEnv", "ProcessVectorEnv", "make_env", "make_vector_env",
           "REWARD_PRESETS", "REWARD_TERMS", "TASKS", "ALIASES", "BAR_TASK"]
