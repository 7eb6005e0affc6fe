"""Hybrid training (SHAC pretraining, then PPO): the hand-over of actor, critic and normaliser, the share of
SHAC's learning-rate schedule left at the hand-over, the PPO phase's own env, and the CLI's separate number of
envs for the SHAC phase."""
import csv

import gymnasium as gym
import numpy as np
import pytest
import torch

import toy_envs
from taichi_swim.train.evaluation import evaluate_policy
from taichi_swim.train.run import main
from taichi_swim.train.checkpoint import load_checkpoint
from taichi_swim.train.hybrid import Hybrid, HybridConfig
from taichi_swim.train.ppo import PPOConfig
from taichi_swim.train.shac import SHACConfig

torch.set_num_threads(1)

# the hybrid on the point mass from the command line: 8 envs x 16 steps per PPO rollout and per SHAC window
TINY = ["--algo", "hybrid", "--env-name", toy_envs.POINT_MASS_ID, "--num-processes", "8", "--num-steps", "16",
        "--shac.horizon", "16", "--num-mini-batch", "2", "--ppo-epoch", "2", "--shac.critic-iterations", "2",
        "--eval-episodes", "4", "--no-progress", "--no-tensorboard"]


def test_hybrid_hands_over_actor_critic_and_normalizer_when_asked():
    env = gym.make_vec(toy_envs.POINT_MASS_ID, num_envs=16)
    shac_cfg = SHACConfig(num_envs=16, horizon=16, critic_iterations=4, actor_lr=5e-3, seed=0)
    ppo_cfg = PPOConfig(num_envs=16, num_steps=16, num_env_steps=16 * 16 * 6, num_mini_batch=2, seed=0)
    hybrid = Hybrid(env, shac_cfg, ppo_cfg, HybridConfig(pretrain_steps=16 * 16 * 4, handover_log_std=-0.5,
                                                            handover_critic=True))
    hybrid.shac.learn()
    shac = hybrid.shac
    final = evaluate_policy(env, shac.actor, shac.obs_normalizer, 16, deterministic=True, seed=7)
    mean_net = {k: v.clone() for k, v in shac.actor.mean_net.state_dict().items()}
    hybrid.handover()
    ppo = hybrid.ppo
    assert ppo.actor is shac.actor and ppo.critic is shac.critic and ppo.obs_normalizer is shac.obs_normalizer
    assert all(torch.equal(v, ppo.actor.mean_net.state_dict()[k]) for k, v in mean_net.items())
    torch.testing.assert_close(ppo.actor.log_std.detach(), torch.full((2,), -0.5))
    assert not bool(ppo.reward_normalizer.enabled)  # critic was trained on raw returns
    initial = evaluate_policy(env, ppo.actor, ppo.obs_normalizer, 16, deterministic=True, seed=7)
    assert initial["returns"] == final["returns"]
    assert (ppo.global_step, ppo.iteration) == (shac.global_step, shac.iteration) == (16 * 16 * 4, 4)
    hybrid.learn()
    assert hybrid.global_step == 16 * 16 * 6 and hybrid.iteration == 6
    assert np.isfinite(evaluate_policy(env, hybrid.actor, hybrid.obs_normalizer, 4)["return_mean"])


def _toy_hybrid(factory=None, lr_decay_steps=None, **hybrid_kwargs) -> Hybrid:
    """Hybrid on the point mass: 16 envs, 2 SHAC windows of 16 steps, then 2 PPO rollouts of 16 steps."""
    env = gym.make_vec(toy_envs.POINT_MASS_ID, num_envs=16)
    shac_cfg = SHACConfig(num_envs=16, horizon=16, critic_iterations=4, seed=0, lr_decay_steps=lr_decay_steps)
    ppo_cfg = PPOConfig(num_envs=16, num_steps=16, num_env_steps=16 * 16 * 4, num_mini_batch=2, seed=0)
    return Hybrid(env, shac_cfg, ppo_cfg, HybridConfig(pretrain_steps=16 * 16 * 2, **hybrid_kwargs), factory)


def test_hybrid_by_default_gives_ppo_its_own_critic_and_reward_normalisation():
    hybrid = _toy_hybrid()
    hybrid.shac.learn()
    shac = hybrid.shac
    hybrid.handover()
    ppo = hybrid.ppo
    assert ppo.actor is shac.actor and ppo.obs_normalizer is shac.obs_normalizer
    assert ppo.critic is not shac.critic
    assert all(not torch.equal(a, b) for a, b in zip(ppo.critic.parameters(), shac.critic.parameters()))
    assert bool(ppo.reward_normalizer.enabled)
    hybrid.learn()
    assert hybrid.global_step == 16 * 16 * 4


def test_hybrid_ppo_phase_runs_on_the_factory_env_and_closes_it():
    """``ppo_env_factory`` (the CLI's env workers) gives PPO its own env at the hand-over, once, and on resume."""
    built = []

    def factory():
        built.append(gym.make_vec(toy_envs.POINT_MASS_ID, num_envs=16))
        return built[-1]

    hybrid = _toy_hybrid(factory)
    hybrid.shac.learn()
    assert built == []                    # the SHAC phase steps the differentiable env only
    hybrid.handover()
    hybrid.learn()
    assert len(built) == 1 and hybrid.ppo.env is built[0] and hybrid.shac.env is hybrid.env
    assert hybrid.global_step == 16 * 16 * 4
    state = hybrid.state_dict()
    resumed = Hybrid(hybrid.env, hybrid.shac.cfg, hybrid.ppo_cfg, hybrid.cfg, factory)
    resumed.load_state_dict(state)
    assert len(built) == 2 and resumed.ppo.env is built[1] and resumed.global_step == hybrid.global_step
    hybrid.close()
    assert built[0].closed and not built[1].closed


@pytest.mark.parametrize("freeze", [False, True])
def test_hybrid_freeze_normalizer_keeps_the_handed_over_statistics(freeze):
    hybrid = _toy_hybrid(handover_freeze_normalizer=freeze)
    hybrid.shac.learn()
    before = {k: v.clone() for k, v in hybrid.shac.obs_normalizer.state_dict().items()}
    hybrid.handover()
    hybrid.learn()
    after = hybrid.ppo.obs_normalizer.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in before.items()) == freeze


@pytest.mark.parametrize("fraction, decay_steps, expected", [(0.5, None, 0.5), (1.0, None, 0.0), (0.5, 16 * 16 * 8, 0.75)])
def test_hybrid_hands_over_with_the_share_of_shacs_schedule_left(fraction, decay_steps, expected):
    """SHAC's rates at the hand-over: 1 - fraction of the initial ones by default; --lr-decay-steps overrides."""
    hybrid = _toy_hybrid(lr_decay_steps=decay_steps, pretrain_lr_decay_fraction=fraction)
    hybrid.shac.learn()
    assert hybrid.shac.cfg.lr_decay_steps == (decay_steps or 16 * 16 * 2 / fraction)
    # the second (last) window's rate, and what is left of the schedule after it
    assert hybrid.shac.actor_optimizer.param_groups[0]["lr"] == pytest.approx(
        hybrid.shac.cfg.actor_lr * (1 - 16 * 16 / hybrid.shac.cfg.lr_decay_steps))
    assert 1 - 16 * 16 * 2 / hybrid.shac.cfg.lr_decay_steps == pytest.approx(expected)
    with pytest.raises(ValueError, match="pretrain_lr_decay_fraction"):
        HybridConfig(pretrain_lr_decay_fraction=0.0)


def test_hybrid_pretrains_on_its_own_number_of_envs_then_ppo_on_num_envs(tmp_path):
    """--hybrid.pretrain-num-envs 4: SHAC windows of 4 envs x 16 steps, then PPO rollouts of 8 envs x 16 steps."""
    out = tmp_path / "run"
    assert main(TINY + ["--save-dir", str(out), "--num-env-steps", "384", "--hybrid.pretrain-steps", "128",
                        "--hybrid.pretrain-num-envs", "4", "--eval-episodes", "0", "--checkpoint-every", "0"]) == 0
    with open(out / "progress.csv", newline="") as f:
        rows = [(r["algo"], int(r["env_steps"])) for r in csv.DictReader(f)]
    assert rows == [("shac", 64), ("shac", 128), ("ppo", 256), ("ppo", 384)]
    assert "num_envs 8, SHAC phase 4 envs" in (out / "console_output.log").read_text()
    resumed = main(TINY + ["--save-dir", str(out), "--num-env-steps", "512", "--hybrid.pretrain-steps", "128",
                           "--hybrid.pretrain-num-envs", "4", "--eval-episodes", "0", "--resume"])
    assert resumed == 0 and load_checkpoint(out / "final.pt")["global_step"] == 512
