"""Gymnasium environments: API conformance, determinism, reward identity, truncation, buoyancy tasks."""
import gymnasium as gym
import numpy as np
import pytest
import torch

import taichi_swim
import taichi_swim.envs  # noqa: F401  (registers the ids)
from taichi_swim.envs import TASKS, SwimVectorEnv
from taichi_swim.envs.swim import REWARD_TERMS

N = 4


@pytest.fixture(scope="module", autouse=True)
def f64():
    taichi_swim.init(precision="float64")


def make_vec(**kw):
    kw.setdefault("water", "flat")
    return gym.make_vec("taichi_swim/HumanoidFloat-v0", num_envs=N, vectorization_mode="vector_entry_point", **kw)


@pytest.mark.parametrize("env_id", list(TASKS))
def test_check_env_passes(env_id):
    from gymnasium.utils.env_checker import check_env
    env = gym.make(env_id, water="flat", episode_length=20)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_make_vec_returns_native_vector_env():
    env = make_vec()
    assert isinstance(env.unwrapped if hasattr(env, "unwrapped") else env, SwimVectorEnv)
    obs, info = env.reset(seed=0)
    assert obs.shape == (N, env.single_observation_space.shape[0])
    assert obs.dtype == np.float32
    assert np.abs(obs).max() < 5.0, "observation entries should be of order one"
    env.close()


def test_seeded_rollouts_are_bit_identical_and_reward_terms_sum_exactly():
    rollouts = []
    for _ in range(2):
        env = make_vec()
        obs, _ = env.reset(seed=123)
        rng = np.random.default_rng(0)
        trace = [obs]
        for _ in range(20):
            obs, reward, term, trunc, info = env.step(rng.uniform(-1, 1, (N, 23)))
            total = np.zeros(N)
            for name in REWARD_TERMS:
                total = total + info[f"reward_{name}"]
            assert np.array_equal(total, reward)
            trace += [obs, reward]
        rollouts.append(trace)
        env.close()
    for a, b in zip(*rollouts):
        assert np.array_equal(a, b)


def test_process_vector_env_equals_in_process_blocks_and_raises_worker_errors():
    """Two worker processes (serial loops, one Taichi thread each) give exactly the observations of two in-process
    envs with the workers' blocks and seeds, through a time-out (rewards to 1 ulp: torch's reductions differ
    with its thread count); a NaN action raises here and the env goes on."""
    kw = dict(water="flat", episode_length=3)
    env = gym.make_vec("taichi_swim/HumanoidFloat-v0", num_envs=5, vectorization_mode="vector_entry_point",
                       workers=2, **kw)
    assert env.sizes == [3, 2]
    blocks = [SwimVectorEnv(3, **kw), SwimVectorEnv(2, **kw)]
    obs, _ = env.reset(seed=7)
    ref = np.concatenate([b.reset(seed=7 + i)[0] for i, b in enumerate(blocks)])
    np.testing.assert_array_equal(obs, ref)
    rng = np.random.default_rng(0)
    for step in range(4):
        a = rng.uniform(-1, 1, (5, 23))
        obs, reward, term, trunc, info = env.step(a)
        outs = [b.step(a[lo:hi]) for b, (lo, hi) in zip(blocks, [(0, 3), (3, 5)])]
        np.testing.assert_array_equal(obs, np.concatenate([o[0] for o in outs]))
        np.testing.assert_allclose(reward, np.concatenate([o[1] for o in outs]), rtol=1e-13, atol=1e-15)
        np.testing.assert_array_equal(trunc, np.concatenate([o[3] for o in outs]))
        assert not term.any()
        np.testing.assert_allclose(info["reward_upright"], np.concatenate([o[4]["reward_upright"] for o in outs]),
                                   rtol=1e-13)
        if step == 2:       # the time-out: final observations of every env
            assert info["_final_obs"].all()
            np.testing.assert_array_equal(info["final_obs"], np.concatenate([o[4]["final_obs"] for o in outs]))
    bad = np.zeros((5, 23))
    bad[4, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(bad)
    assert np.isfinite(env.step(np.zeros((5, 23)))[0]).all()
    env.close()
    for b in blocks:
        b.close()


def test_merged_worker_infos_fill_keys_only_some_workers_returned():
    from taichi_swim.envs.processes import merge_infos, split

    assert split(5, 2) == [3, 2] and split(4, 4) == [1, 1, 1, 1]
    done_in_second = {"head_height": np.array([0.1, 0.2]), "final_obs": np.ones((2, 3), np.float32),
                      "_final_obs": np.array([False, True]), "episode": {"r": np.array([0.0, 5.0])}}
    merged = merge_infos([{"head_height": np.array([0.3, 0.4, 0.5])}, done_in_second], [3, 2])
    np.testing.assert_array_equal(merged["head_height"], [0.3, 0.4, 0.5, 0.1, 0.2])
    np.testing.assert_array_equal(merged["_final_obs"], [False, False, False, False, True])
    assert merged["final_obs"].shape == (5, 3) and merged["final_obs"].dtype == np.float32
    np.testing.assert_array_equal(merged["final_obs"][:3], 0.0)
    np.testing.assert_array_equal(merged["episode"]["r"], [0.0, 0.0, 0.0, 0.0, 5.0])


def test_zero_noise_reset_is_exactly_the_start_state():
    env = SwimVectorEnv(N, water="flat", reset_noise_q=0.0, reset_noise_qd=0.0)
    env.reset(seed=5)
    q, qd = env.state.q.numpy(), env.state.qd.numpy()
    expected = np.zeros_like(q)
    expected[:, 2], expected[:, 3] = 1.3, 1.0
    assert np.array_equal(q, expected)
    assert np.array_equal(qd, np.zeros_like(qd))
    env.close()


def test_time_outs_are_truncations_with_final_observation():
    env = SwimVectorEnv(N, water="flat", episode_length=5)
    env.reset(seed=0)
    for step in range(5):
        obs, reward, term, trunc, info = env.step(np.zeros((N, 23)))
    assert trunc.all() and not term.any()
    assert info["_final_obs"].all()
    assert not np.array_equal(info["final_obs"], obs)       # obs is already the next episode's first
    assert np.all(env.elapsed == 0)
    env.close()


def test_staggered_reset_spreads_the_first_time_outs_over_the_batch():
    env = SwimVectorEnv(8, water="flat", episode_length=6)
    env.reset(seed=0, options={"stagger": True})
    start = env.elapsed.copy()
    assert start.min() >= 0 and start.max() < 6 and len(set(start.tolist())) > 1
    first_time_out = np.full(8, -1)
    for step in range(6):
        _, _, term, trunc, _ = env.step(np.zeros((8, 23)))
        assert not term.any()
        first_time_out[trunc & (first_time_out < 0)] = step
    np.testing.assert_array_equal(first_time_out, 5 - start)      # truncated after the remaining steps
    with pytest.raises(ValueError, match="unknown.*'elapsed'"):
        env.reset(options={"elapsed": 3})
    env.reset(seed=0)
    assert np.all(env.elapsed == 0)
    env.close()


def test_stagger_by_a_step_count_starts_episodes_at_its_multiples_also_for_diff_reset():
    env = SwimVectorEnv(64, water="flat", episode_length=10)
    env.reset(seed=0, options={"stagger": 4})
    assert set(env.elapsed.tolist()) == {0, 4, 8}                 # the multiples of 4 below 10, all drawn
    env.diff_reset(seed=0, options={"stagger": 4})
    assert set(env.elapsed.tolist()) == {0, 4, 8}
    env.diff_reset(seed=0)
    assert np.all(env.elapsed == 0)
    for bad in (-1, 2.5, "4"):
        with pytest.raises(ValueError, match="'stagger' must be a bool or a step count"):
            env.reset(options={"stagger": bad})
    env.close()


def test_invalid_actions_raise_or_are_zeroed_without_poisoning_state():
    env = SwimVectorEnv(N, water="flat")
    env.reset(seed=0)
    bad = np.zeros((N, 23))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(bad)
    env.close()
    env = SwimVectorEnv(N, water="flat", invalid_action="zero")
    env.reset(seed=0)
    obs, _, _, _, info = env.step(bad)
    assert info["invalid_action"][1] and not info["invalid_action"][0]
    assert np.all(np.isfinite(obs))
    env.close()


@pytest.mark.parametrize("water", ["flat", "grid"])
@pytest.mark.parametrize("fault", ["fast joint", "nan velocity", "nan water"])
def test_blown_up_env_is_reset_and_flagged_with_nothing_non_finite_leaving_the_env(water, fault):
    env = SwimVectorEnv(N, water=water)
    env.reset(seed=0)
    if fault == "nan water" and water == "flat":
        pytest.skip("flat water has no state")
    if fault == "fast joint":
        env.state.qd[2, 10] = 1e6
    elif fault == "nan velocity":
        env.state.qd[2, 0] = float("nan")
    else:
        env.state.water_eta[2, 3, 4] = float("nan")
    for _ in range(2):                          # the env goes on from the reset: the next step is clean
        obs, reward, term, trunc, info = env.step(np.zeros((N, 23)))
        arrays = [obs, reward, info["final_obs"]] + [v for k, v in info.items() if k.startswith(("reward_", "head_"))]
        assert all(np.isfinite(np.asarray(x, dtype=np.float64)).all() for x in arrays)
        assert info["blown_up"][2] and term[2] and not info["blown_up"][[0, 1, 3]].any() and env.elapsed[2] == 0
        assert reward[2] == 0.0 and not info["head_above_water"][2] and np.all(info["final_obs"][2] == 0.0)
        assert np.isfinite(env.state.qd.numpy()).all() and env.state.blown_up(1000.0).sum() == 0
        if fault == "nan water":
            env.state.water_eta[2, 3, 4] = float("nan")
        elif fault == "nan velocity":
            env.state.qd[2, 0] = float("nan")
        else:
            env.state.qd[2, 10] = 1e6
    env.close()


def test_default_body_floats_and_five_percent_heavier_sinks_without_control():
    heights = {}
    for scale in (1.0, 1.05):
        env = SwimVectorEnv(N, water="flat", mass_scale=scale, episode_length=1000)
        env.reset(seed=0)
        for _ in range(4 * 48):
            env.step(np.zeros((N, 23)))
        heights[scale] = env.state.q[:, 2].mean().item()
        env.close()
    print("torso height after 4 s (start 1.3 m):", heights)
    assert heights[1.0] > 1.35          # rises from 1.3 m
    assert heights[1.05] < 1.25         # sinks (slowly: drag 300 N·s/m³ caps the speed)


def test_rise_term_rewards_upward_speed_under_water_up_to_its_limit():
    """The rise term is the torso's upward speed clipped to ±rise_speed_limit, times the smooth under-water flag;
    the env reads the limit from its config and refuses a non-positive one."""
    from taichi_swim.envs.swim import reward_terms
    nj = 23
    vz = torch.tensor([-4.0, 0.5, 2.5, 4.0], dtype=torch.float64)
    parts = {"head_rel": torch.tensor([-0.3, -0.3, -0.3, 0.3], dtype=torch.float64),
             "q": torch.zeros(4, nj, dtype=torch.float64), "qd": torch.zeros(4, nj, dtype=torch.float64),
             "vel": torch.stack([torch.zeros(4), torch.zeros(4), vz], dim=1).to(torch.float64),
             "up": torch.ones(4, dtype=torch.float64)}
    lower, upper = -torch.ones(nj, dtype=torch.float64), torch.ones(nj, dtype=torch.float64)
    under = torch.sigmoid(-parts["head_rel"] / 0.02)
    default = reward_terms(parts, torch.zeros(4, nj), lower, upper)["rise"]
    wide = reward_terms(parts, torch.zeros(4, nj), lower, upper, 3.0)["rise"]
    torch.testing.assert_close(default, torch.tensor([-1.0, 0.5, 1.0, 1.0], dtype=torch.float64) * under)
    torch.testing.assert_close(wide, torch.tensor([-3.0, 0.5, 2.5, 3.0], dtype=torch.float64) * under)
    assert wide[3] < 1e-6                                     # head out: no rise reward
    env = SwimVectorEnv(4, water="flat", control_mode="torque", rise_speed_limit=3.0)
    _, terms = env.reward_torch(parts, torch.zeros(4, nj), torch.zeros(4, nj, dtype=torch.float64))
    torch.testing.assert_close(terms["rise"], env.weights["rise"] * wide)
    env.close()
    with pytest.raises(ValueError, match="rise_speed_limit"):
        SwimVectorEnv(1, water="flat", rise_speed_limit=0.0)


def test_render_returns_frames_for_every_task():
    for env_id in TASKS:
        env = gym.make(env_id, water="flat", render_mode="rgb_array")
        env.reset(seed=0)
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        env.close()


def test_stable_baselines3_ppo_runs_on_the_single_env():
    sb3 = pytest.importorskip("stable_baselines3")
    env = gym.make("taichi_swim/HumanoidFloat-v0", water="flat", episode_length=64)
    model = sb3.PPO("MlpPolicy", env, n_steps=512, batch_size=128, n_epochs=2, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=2048)
    assert model.num_timesteps >= 2048
    action, _ = model.predict(env.reset(seed=1)[0], deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))
    env.close()


def test_vector_env_follows_gymnasium_vector_conventions_like_sync_vector_env():
    """The native vector env against gymnasium's own SyncVectorEnv of the single env (same-step autoreset):
    batched spaces are ``batch_space`` of the single ones, every observation lies in the observation space, and
    without reset noise both give the same observations, rewards, time-out truncations and final observations."""
    kw = dict(water="flat", episode_length=3, reset_noise_q=0.0, reset_noise_qd=0.0)
    native = make_vec(**kw)
    sync = gym.make_vec("taichi_swim/HumanoidFloat-v0", num_envs=N, vectorization_mode="sync",
                        vector_kwargs=dict(autoreset_mode=gym.vector.AutoresetMode.SAME_STEP), **kw)
    assert native.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    for space in ("observation_space", "action_space"):
        assert getattr(native, space) == gym.vector.utils.batch_space(getattr(native, "single_" + space), N)
        assert getattr(native, "single_" + space) == getattr(sync, "single_" + space)
    obs_n, _ = native.reset(seed=0)
    obs_s, _ = sync.reset(seed=0)
    np.testing.assert_allclose(obs_n, obs_s, rtol=1e-6, atol=1e-6)
    rng = np.random.default_rng(1)
    for step in range(4):
        a = rng.uniform(-1, 1, (N, 23)).astype(np.float32)
        obs_n, r_n, term_n, trunc_n, info_n = native.step(a)
        obs_s, r_s, term_s, trunc_s, info_s = sync.step(a)
        assert native.observation_space.contains(obs_n)
        np.testing.assert_allclose(obs_n, obs_s, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(r_n, r_s, rtol=1e-6, atol=1e-9)
        np.testing.assert_array_equal(term_n, term_s)
        np.testing.assert_array_equal(trunc_n, trunc_s)
        assert trunc_n.all() == (step == 2)
        if step == 2:
            final_s = np.stack(info_s["final_obs"])
            np.testing.assert_allclose(info_n["final_obs"], final_s, rtol=1e-6, atol=1e-6)
    native.close()
    sync.close()


@pytest.mark.parametrize("control_mode, differentiable", [("position", False), ("torque", False), ("torque", True)])
def test_step_and_diff_step_share_one_step_core(control_mode, differentiable):
    """The fast ``step`` and the differentiable ``diff_step`` from the same seed on the same actions: the same
    observations, rewards, terminations, truncations and info, through time-outs (episodes of 4 steps) and a
    blow-up (env 1 at step 5, reset and flagged by both). An env built ``differentiable`` runs ``diff_step`` on
    its one simulator."""
    fast = SwimVectorEnv(2, control_mode=control_mode, episode_length=4)
    diff = SwimVectorEnv(2, control_mode=control_mode, episode_length=4, differentiable=differentiable)
    obs, _ = fast.reset(seed=11)
    diff_obs = diff.diff_reset(seed=11)
    assert (diff._diff_sim is diff.sim) == differentiable
    np.testing.assert_array_equal(obs, diff_obs.numpy())
    rng = np.random.default_rng(0)
    for t in range(9):
        if t == 5:
            fast.state.qd[1, 10] = 1e6
            with torch.no_grad():
                diff._dstate.qd[1, 10] = 1e6
        actions = rng.uniform(-1.2, 1.2, (2, 23))
        got = fast.step(actions)
        want = diff.diff_step(torch.tensor(actions, dtype=torch.float32))
        for name, a, b in zip(("obs", "reward", "terminated", "truncated"), got[:4], want[:4]):
            np.testing.assert_allclose(a, b.detach().numpy(), rtol=1e-5, atol=1e-6, err_msg=f"{name}, step {t}")
        info, diff_info = got[4], want[4]
        assert set(diff_info) == set(info) - {"_final_obs", "episode"}, (sorted(info), sorted(diff_info))
        for key, value in diff_info.items():
            np.testing.assert_allclose(np.asarray(info[key], dtype=np.float64), value.detach().numpy(), rtol=1e-5,
                                       atol=1e-6, err_msg=f"info[{key!r}], step {t}")
        assert bool(got[2][1]) == (t == 5) and bool(got[3][0]) == (t in (3, 7))
    fast.close()
    diff.close()
