"""Gradients of the 23-DoF humanoid task env (grid water, PD control, its reward) through ``diff_step`` against
central finite differences in float64, along random directions of the action sequence."""
import numpy as np
import pytest
import torch

from gradcheck import check_directional
from taichi_swim.envs.swim import OBS_SCALES

N = 2


@pytest.fixture(scope="module")
def humanoid_env():
    from taichi_swim.envs.swim import SwimVectorEnv
    env = SwimVectorEnv(N, reset_noise_q=0.05, reset_noise_qd=0.3)   # the humanoid in grid water (default task)
    yield env
    env.close()


@pytest.mark.parametrize("loss_name", ["total_reward", "head_depth", "forward_displacement"])
def test_humanoid_env_rollout_losses(humanoid_env, loss_name):
    """Three control steps of the 23-DoF humanoid through env.diff_step (PD control, water grid, the task's
    reward): the gradient of each loss w.r.t. the action sequence matches finite differences."""
    env = humanoid_env
    rng = np.random.default_rng(4)
    actions = torch.tensor(rng.uniform(-1, 1, (3, N, env.single_action_space.shape[0])))

    head = env.obs_layout["head_height"]
    head_scale = OBS_SCALES["head_height"]

    def loss(actions):
        env.diff_reset(seed=7)
        start_x = env._dstate.q[:, 0]
        total_reward, head_depth = 0.0, 0.0
        for a in actions:
            obs, reward, _, _, _ = env.diff_step(a, dtype=torch.float64)
            total_reward = total_reward + reward.sum()
            head_depth = head_depth - obs[:, head].sum() * head_scale
        losses = {"total_reward": total_reward, "head_depth": head_depth,
                  "forward_displacement": (env._dstate.q[:, 0] - start_x).sum()}
        return losses[loss_name]
    check_directional(loss, [actions], [loss_name], rng)
