"""What the Stable-Baselines3 trainers (``ddpg.py``, ``a2c.py``) share: SB3 driven as one of our ``Trainer``s.

The SB3 model trains on our vector env through ``SB3VecEnv``. Its learning loop is SB3's own
(``model.learn``); a callback cuts it into iterations of about ``iteration_steps`` env steps (at the first SB3
step at or past each boundary), and after each one our callback gets the iteration's metrics, as from PPO: env
steps, FPS, the finished training episodes (returns, lengths, ``reward_*`` terms), SB3's latest ``train/*``
values (losses, entropy, ...) and the adapter's counts of blown-up resets and zeroed non-finite values.
SB3 prints and writes nothing itself (its logger has no outputs); our run logger does it.

Checkpoints hold weights only: SB3's state dicts (``_get_torch_save_params``: policy and optimisers) and its step
and update counts in the trainer state, and the actor and critic exported into our network classes
(``export_actor``/``export_critic``), which ``evaluation.load_policy`` and ``python -m taichi_swim.evaluate``
load like PPO's. An off-policy replay buffer is not saved: a resumed run fills it anew (its random-action phase,
``learning_starts``, counts the resumed steps and does not repeat). Resuming resets the envs with seed +
global_step, as PPO does. No observation normalisation (the exported normaliser is the identity): our
observations are of order one by design.
"""
from __future__ import annotations

import math
import operator
import time

import torch
from torch import nn

from .episodes import episode_metrics, sum_means
from .networks import ACTIVATIONS, Critic, GaussianActor
from .normalization import ObsNormalizer
from .trainer import Trainer


def copy_linears(source: list[nn.Linear], target: nn.Module) -> None:
    """Copy the weights of ``source`` (Linear layers in order) into the Linear layers of ``target``, in order;
    ``ValueError`` if the layer counts or shapes differ."""
    dest = [m for m in target.modules() if isinstance(m, nn.Linear)]
    if len(dest) != len(source) or any(a.weight.shape != b.weight.shape for a, b in zip(source, dest)):
        raise ValueError(f"cannot export: layers {[tuple(m.weight.shape) for m in source]} into "
                         f"{[tuple(m.weight.shape) for m in dest]}")
    with torch.no_grad():
        for a, b in zip(source, dest):
            b.weight.copy_(a.weight)
            b.bias.copy_(a.bias)


def linears(module: nn.Module) -> list[nn.Linear]:
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


def activation_class(name: str) -> type[nn.Module]:
    if name not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {name!r}")
    return ACTIVATIONS[name]


def lr_schedule(lr: float, linear_decay: bool):
    """SB3 learning-rate schedule: constant, or linear to 0 over the run (SB3's progress_remaining 1 -> 0; it goes
    below 0 in the last rollout when that overshoots num_env_steps, where the rate stays 0)."""
    return (lambda progress_remaining: lr * max(progress_remaining, 0.0)) if linear_decay else lr


class SB3Trainer(Trainer):
    """Base of ``DDPG`` and ``A2C``: a subclass sets ``algo`` and implements ``build_model`` (the SB3 model on
    ``self.vec``), ``export_actor`` and ``export_critic``. ``cfg`` needs ``num_env_steps``, ``seed``,
    ``iteration_steps`` and ``stagger_episodes``."""

    def __init__(self, env, cfg):
        self.env, self.cfg = env, cfg
        from .sb3_env import SB3VecEnv     # imports SB3: not before a trainer is built (--help stays fast)

        torch.manual_seed(cfg.seed)
        self.vec = SB3VecEnv(env, {"stagger": True} if cfg.stagger_episodes else None)
        self.obs_dim = int(math.prod(env.single_observation_space.shape))
        self.act_dim = int(math.prod(env.single_action_space.shape))
        self.model = self.build_model()
        from stable_baselines3.common.logger import Logger
        self.model.set_logger(Logger(folder=None, output_formats=[]))
        self.obs_normalizer = ObsNormalizer(self.obs_dim, enabled=False)
        self.start_step = self.global_step = 0
        self.iteration = 0
        self._counts = (0, 0, 0)
        self._iteration_start()

    def build_model(self):
        raise NotImplementedError

    def export_actor(self) -> GaussianActor:
        raise NotImplementedError

    def export_critic(self) -> Critic:
        raise NotImplementedError

    @property
    def actor(self) -> GaussianActor:
        """The SB3 policy's actor in our network class (a copy of its current weights)."""
        return self.export_actor()

    @property
    def critic(self) -> Critic:
        return self.export_critic()

    # ------------------------------------------------------------------------------------------- training
    def learn(self, callback=None) -> None:
        """Train until ``end_step`` with SB3's ``learn``; ``callback(self, metrics)`` after every iteration."""
        from stable_baselines3.common.callbacks import BaseCallback

        trainer = self

        class Iterations(BaseCallback):
            def _on_training_start(self) -> None:
                trainer._iteration_start()

            def _on_step(self) -> bool:
                trainer.global_step = int(self.model.num_timesteps)
                if trainer.global_step - trainer._iter_step >= trainer.cfg.iteration_steps:
                    trainer._end_iteration(callback)
                return True

        remaining = self.end_step - self.global_step
        if remaining > 0:
            self.model.learn(total_timesteps=remaining, callback=Iterations(), log_interval=None,
                             reset_num_timesteps=False, progress_bar=False)
        self.global_step = int(self.model.num_timesteps)
        if self.global_step > self._iter_step:
            self._end_iteration(callback)

    def _iteration_start(self) -> None:
        self._iter_step, self._iter_t0 = self.global_step, time.perf_counter()

    def _end_iteration(self, callback) -> None:
        steps = self.global_step - self._iter_step
        self.iteration += 1
        episodes = self.vec.pop_episodes()
        counts = (self.vec.blown_up, self.vec.nonfinite, self.vec.nonfinite_actions)
        new = [now - before for now, before in zip(counts, self._counts)]
        self._counts = counts
        sb3 = {k.split("/", 1)[1]: v for k, v in self.model.logger.name_to_value.items()
               if k.startswith("train/") and isinstance(v, (int, float)) and k != "train/learning_rate"}
        metrics = dict(algo=self.algo, iteration=self.iteration, env_steps=self.global_step,
                       fps=steps / max(time.perf_counter() - self._iter_t0, 1e-9),
                       lr=float(self.model.lr_schedule(self.model._current_progress_remaining)),
                       **episode_metrics(episodes["returns"], episodes["lengths"]), **sb3,
                       blown_up_resets=new[0], nonfinite_transitions=new[1], nonfinite_actions=new[2],
                       episode_returns=episodes["returns"], episode_lengths=episodes["lengths"],
                       episode_env_steps=episodes["env_steps"])
        metrics.update(sum_means(episodes["reward_terms"]))
        if callback is not None:
            callback(self, metrics)
        self._iteration_start()

    def reset_env(self, seed: int | None) -> None:
        """The envs are reset with ``seed`` when training (re)starts (SB3 resets them in ``learn``)."""
        self.model._last_obs = None
        self.vec.seed(seed)
        self.vec.env_steps = self.global_step

    # ------------------------------------------------------------------------------------------- state
    def _modules(self) -> dict[str, object]:
        names, _ = self.model._get_torch_save_params()
        return {name: operator.attrgetter(name)(self.model) for name in names}

    def state_dict(self) -> dict:
        return dict(algo=self.algo, global_step=self.global_step, start_step=self.start_step,
                    iteration=self.iteration, num_timesteps=int(self.model.num_timesteps),
                    n_updates=int(self.model._n_updates),
                    sb3={name: module.state_dict() for name, module in self._modules().items()})

    def load_state_dict(self, state: dict) -> None:
        """Restore a ``state_dict``; the envs are reset (seeded with seed + global_step) when training goes on."""
        for name, module in self._modules().items():
            module.load_state_dict(state["sb3"][name])
        self.global_step, self.start_step = int(state["global_step"]), int(state["start_step"])
        self.iteration = int(state["iteration"])
        self.model.num_timesteps = int(state["num_timesteps"])
        self.model._n_updates = int(state["n_updates"])
        self._iteration_start()
        self.reset_env(self.cfg.seed + self.global_step)
