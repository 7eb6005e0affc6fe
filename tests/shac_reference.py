"""Reference for SHAC windows run in env workers: the same blocks of envs rolled in this process."""
import copy

import pytest
import torch

from taichi_swim.train.shac import shac_rollout


def assert_windows_match_blocks(trainer, blocks, windows: int, gradient: bool = True) -> None:
    """Run ``windows`` iterations of ``trainer`` (SHAC on env workers, fresh, no terminal value) and check each
    against ``blocks`` (in-process differentiable envs of the workers' sizes, block i reset with seed + i): the
    loss and the episode count agree (some episodes must end), the parent's normaliser has folded in every step's
    observations of all envs in env order, and (``gradient``) the summed gradient shares equal the gradient of the
    batch-mean loss (pre-clip norm and clipped gradient); without it the blocks only run forward. The reference
    then takes the trainer's parameters for the next window."""
    cfg = trainer.cfg
    assert [b.num_envs for b in blocks] == list(trainer.env.sizes)
    actor, normalizer, target = (copy.deepcopy(m) for m in (trainer.actor, trainer.obs_normalizer,
                                                            trainer.target_critic))
    options = {"stagger": cfg.horizon} if cfg.stagger_episodes else None
    block_obs = [b.diff_reset(seed=cfg.seed + i, options=options) for i, b in enumerate(blocks)]
    total_episodes = 0
    for _ in range(windows):
        metrics = trainer.train_iteration()
        loss, raw_obs, episodes = torch.zeros((), dtype=torch.float64), [], 0
        for i, block in enumerate(blocks):
            with torch.set_grad_enabled(gradient):
                roll = shac_rollout(block, actor, copy.deepcopy(normalizer), target, block_obs[i], cfg.horizon,
                                    cfg.gamma, terminal_value=False)
            loss = loss + roll["actor_loss"] * block.num_envs / trainer.num_envs
            raw_obs.append(roll["raw_obs"])
            episodes += int(roll["dones"].sum())
            block.detach()
            block_obs[i] = roll["last_obs"].detach()
        assert metrics["actor_loss"] == pytest.approx(loss.item(), rel=1e-6)
        assert metrics["episodes"] == episodes
        total_episodes += episodes
        assert metrics["actor_grad_norm"] > 0
        if gradient:
            actor.zero_grad()
            loss.backward()
            grads = [torch.zeros_like(p) if p.grad is None else p.grad for p in actor.parameters()]
            norm = float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads])))
            assert metrics["actor_grad_norm"] == pytest.approx(norm, rel=1e-5)
            clip = min(1.0, cfg.actor_max_grad_norm / (norm + 1e-6))
            for got, want in zip(trainer.actor.parameters(), grads):
                torch.testing.assert_close(got.grad, want * clip, rtol=1e-5, atol=1e-7)
        for step_obs in torch.cat(raw_obs, dim=1):
            normalizer.update(step_obs)
        torch.testing.assert_close(trainer.obs_normalizer.rms.mean, normalizer.rms.mean)
        torch.testing.assert_close(trainer.obs_normalizer.rms.var, normalizer.rms.var)
        actor.load_state_dict(trainer.actor.state_dict())
        target.load_state_dict(trainer.target_critic.state_dict())
    assert total_episodes > 0, "no episode ended: the test does not cover resets inside a window"
