"""What the PPO and SHAC trainers share: the step budget, the training loop and the checkpointed state."""
from __future__ import annotations


class Trainer:
    """Base of ``PPO`` and ``SHAC``.

    A subclass sets ``cfg`` (with ``num_env_steps`` and ``seed``), ``actor``, ``critic``, ``obs_normalizer``,
    ``start_step``, ``global_step`` and ``iteration``, and implements ``train_iteration`` (one rollout or window
    and its update; returns the iteration's metrics, with the lists ``episode_returns`` and ``episode_lengths`` of
    the training episodes finished in it, which the CLI takes out for the evaluation protocol before logging the
    rest) and ``reset_env(seed)``. ``STATE_MODULES`` names its further
    attributes with a ``state_dict`` (optimisers, target critic, reward normaliser) saved and restored with it.
    """

    algo = ""
    STATE_MODULES: tuple[str, ...] = ()

    @property
    def end_step(self) -> int:
        return self.start_step + self.cfg.num_env_steps

    def train_iteration(self) -> dict:
        raise NotImplementedError

    def reset_env(self, seed: int | None) -> None:
        raise NotImplementedError

    def learn(self, callback=None) -> None:
        """Train until ``end_step``; ``callback(self, metrics)`` runs after every iteration."""
        while self.global_step < self.end_step:
            metrics = self.train_iteration()
            if callback is not None:
                callback(self, metrics)

    def state_dict(self) -> dict:
        """Everything needed to continue training (tensors, dicts and numbers only)."""
        state = dict(algo=self.algo, global_step=self.global_step, start_step=self.start_step,
                     iteration=self.iteration, actor=self.actor.state_dict(), actor_kwargs=self.actor.init_kwargs,
                     critic=self.critic.state_dict(), critic_kwargs=self.critic.init_kwargs,
                     obs_normalizer=self.obs_normalizer.state_dict())
        state.update({name: getattr(self, name).state_dict() for name in self.STATE_MODULES})
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore a ``state_dict``; the envs are reset (seeded with seed + global_step)."""
        for name in ("actor", "critic", "obs_normalizer", *self.STATE_MODULES):
            getattr(self, name).load_state_dict(state[name])
        self.global_step, self.start_step = int(state["global_step"]), int(state["start_step"])
        self.iteration = int(state["iteration"])
        self.reset_env(self.cfg.seed + self.global_step)
