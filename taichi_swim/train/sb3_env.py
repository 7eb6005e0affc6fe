"""Our batched gymnasium ``VectorEnv`` (``SwimVectorEnv``, ``ProcessVectorEnv``, any same-step autoreset vector env)
as a Stable-Baselines3 ``VecEnv``.

SB3's semantics, from ``stable_baselines3.common.vec_env.DummyVecEnv`` over ``Monitor``/``TimeLimit`` envs:
``step_wait`` returns ``(obs, rewards, dones, infos)`` with ``dones = terminated | truncated``, the observation of a
finished env already the next episode's first, ``infos[i]["terminal_observation"]`` its last one, and
``infos[i]["TimeLimit.truncated"]`` True when the episode ended by time-out only (SB3 then bootstraps its value).
``infos[i]["episode"] = {"r", "l", "t"}`` for each finished episode (what ``Monitor`` reports). Our envs reset a
finished env inside ``step`` (gymnasium's SAME_STEP autoreset, the last observation in ``info["final_obs"]``): the
adapter only moves that into SB3's keys. A NEXT_STEP env is refused: its reset step would reach SB3 as a
transition that never happened.

No NaN reaches a learner: a non-finite observation, terminal observation or reward is zeroed (and counted in
``nonfinite``); a non-finite action from the learner is zeroed before the env sees it (``nonfinite_actions``).
Envs that the env itself reset for a blown-up simulation (``info["blown_up"]``: terminated, zero observation and
reward) are counted in ``blown_up``. ``EpisodeStats`` keeps the finished training episodes (returns, lengths,
the env steps at which they ended and the ``reward_*`` terms) until ``pop_episodes``.
"""
from __future__ import annotations

import time

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .episodes import EpisodeStats, to_numpy
from .rollout import count_blown_up, get_autoreset_mode, successor_obs


class SB3VecEnv(VecEnv):
    """SB3 ``VecEnv`` view of the gymnasium vector env ``env`` (Box spaces, SAME_STEP autoreset).

    ``reset_options``: the options of every ``reset`` (e.g. ``{"stagger": True}``); SB3's ``seed(s)`` seeds the next
    reset with ``s`` (our envs take one seed for the batch). ``env_steps`` counts transitions (all envs together)."""

    def __init__(self, env, reset_options: dict | None = None):
        mode = get_autoreset_mode(env)
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(f"the SB3 adapter needs a vector env with SAME_STEP autoreset, got {mode} (toy envs: "
                             "env option autoreset_mode 'SameStep')")
        self.env = env
        self.reset_options = dict(reset_options or {})
        self.render_mode = None
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self._obs_shape = env.single_observation_space.shape
        self._actions = None
        self.env_steps = 0
        self.nonfinite = self.nonfinite_actions = self.blown_up = 0
        self.episodes = EpisodeStats(self.num_envs, prefix="reward_")
        self.episode_steps: list[int] = []
        self._t0 = time.perf_counter()

    # ------------------------------------------------------------------------------------------- SB3 VecEnv API
    def reset(self):
        seed = self._seeds[0]
        obs, info = self.env.reset(seed=seed, options=self.reset_options or None)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self.episodes = EpisodeStats(self.num_envs, prefix="reward_")   # running episodes start afresh
        self.episode_steps = []
        obs = self._batch(obs)
        self.nonfinite += _zero_nonfinite_rows(obs)
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.array(actions, dtype=np.float32).reshape(self.num_envs, *self.action_space.shape)
        bad = ~np.isfinite(actions).reshape(self.num_envs, -1).all(axis=1)
        if bad.any():
            actions[bad] = 0.0
            self.nonfinite_actions += int(bad.sum())
        self._actions = actions

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        obs, reward, terminated, truncated, info = self.env.step(self._actions)
        self._actions = None
        n = self.num_envs
        obs = self._batch(obs)
        reward = to_numpy(reward).astype(np.float32).reshape(n)
        terminated = to_numpy(terminated).astype(bool).reshape(n)
        truncated = to_numpy(truncated).astype(bool).reshape(n)
        dones = terminated | truncated
        final = successor_obs(obs.reshape(n, -1), info, dones, AutoresetMode.SAME_STEP) if dones.any() else None
        bad = ~np.isfinite(reward) | ~np.isfinite(obs.reshape(n, -1)).all(axis=1)
        if final is not None:
            bad |= ~np.isfinite(final).all(axis=1)
        if bad.any():
            reward[bad] = 0.0
            obs.reshape(n, -1)[bad] = 0.0
            if final is not None:
                final[bad] = 0.0
            self.nonfinite += int(bad.sum())
        self.blown_up += count_blown_up(info)
        self.env_steps += n
        ended = self.episodes.update(reward, terminated, truncated, info)
        infos: list[dict] = [{} for _ in range(n)]
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = final[i].reshape(self._obs_shape).astype(np.float32)
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        if ended.any():
            finished = self.episodes.returns[-int(ended.sum()):]
            lengths = self.episodes.lengths[-int(ended.sum()):]
            wall = round(time.perf_counter() - self._t0, 6)
            for i, r, length in zip(np.flatnonzero(ended), finished, lengths):
                infos[i]["episode"] = {"r": float(r), "l": int(length), "t": wall}
            self.episode_steps += [self.env_steps] * int(ended.sum())
        return obs, reward, dones, infos

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        value = getattr(self.env.unwrapped if attr_name != "render_mode" else self, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        raise AttributeError(f"SB3VecEnv: setting {attr_name!r} on the batched env's members is not supported")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        raise AttributeError(f"SB3VecEnv: calling {method_name!r} on the batched env's members is not supported")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    # ----------------------------------------------------------------------------------------------- ours
    def pop_episodes(self) -> dict:
        """The training episodes finished since the last call: ``returns``, ``lengths``, ``env_steps`` (the
        adapter's transition count when each ended) and ``reward_terms`` ``{key: [sum, count]}``."""
        returns, lengths, terms = self.episodes.pop()
        steps, self.episode_steps = self.episode_steps, []
        return dict(returns=returns, lengths=lengths, env_steps=steps, reward_terms=terms)

    def _batch(self, obs) -> np.ndarray:
        return np.array(to_numpy(obs), dtype=np.float32).reshape(self.num_envs, *self._obs_shape)


def _zero_nonfinite_rows(obs: np.ndarray) -> int:
    """Zero the rows (envs) of ``obs`` with a NaN or inf; returns how many."""
    flat = obs.reshape(obs.shape[0], -1)
    bad = ~np.isfinite(flat).all(axis=1)
    flat[bad] = 0.0
    return int(bad.sum())
