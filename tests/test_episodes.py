"""Episode statistics (``taichi_swim.train.episodes.EpisodeStats``) against the episodes of recorded rollouts."""
import numpy as np
import pytest

import toy_envs
from taichi_swim.train.episodes import EpisodeStats, episode_metrics, merged_sums, sum_means


def _episodes_by_hand(rewards, dones, valid):
    """Per env, the (return, length) of every episode that ends in the recorded (T, N) arrays."""
    out = []
    for i in range(rewards.shape[1]):
        ret, length = 0.0, 0
        for t in range(rewards.shape[0]):
            if not valid[t, i]:
                continue
            ret, length = ret + rewards[t, i], length + 1
            if dones[t, i]:
                out.append((ret, length))
                ret, length = 0.0, 0
    return sorted(out)


@pytest.mark.parametrize("mode", ["SameStep", "NextStep"])
def test_returns_are_the_sums_of_each_episodes_rewards(mode):
    """Random actions on point masses (episodes of 7 steps, some terminated early by leaving the box): every
    finished episode is reported with the sum of its rewards and its length. With same-step autoreset the step
    after an episode's end is the next episode's first; with next-step autoreset that step only resets and is
    left out through ``valid``, so every time-out episode counts exactly 7 steps."""
    n, T = 4, 40
    env = toy_envs.PointMassVecEnv(num_envs=n, max_episode_steps=7, autoreset_mode=mode, step_size=0.5)
    rng = np.random.default_rng(0)
    env.reset(seed=1)
    stats = EpisodeStats(n)
    rewards, dones, terms, valids = np.zeros((T, n)), np.zeros((T, n), bool), np.zeros((T, n), bool), []
    pending = np.zeros(n, bool)
    for t in range(T):
        _, reward, term, trunc, _ = env.step(rng.uniform(-1, 1, (n, 2)))
        valid = ~pending
        done = stats.update(reward, term, trunc, valid=valid)
        np.testing.assert_array_equal(done, (term | trunc) & valid)
        rewards[t], dones[t], terms[t] = reward, done, term & valid
        valids.append(valid)
        pending = done if mode == "NextStep" else np.zeros(n, bool)
    expected = _episodes_by_hand(rewards, dones, np.array(valids))
    assert len(expected) >= 2 * n and terms.any()       # both time-outs and terminations occur
    returns, lengths, _ = stats.pop()
    got = sorted(zip(returns, lengths))
    assert [length for _, length in got] == [length for _, length in expected]
    np.testing.assert_allclose([r for r, _ in got], [r for r, _ in expected], rtol=1e-12)
    assert max(lengths) == 7
    assert stats.pop() == ([], [], {})                    # cleared; the running episodes go on
    assert (stats.running_length > 0).any()


def test_info_sums_count_the_valid_rows_and_respect_gymnasium_masks():
    stats = EpisodeStats(3, keys=("head_above_water",), prefix="reward_")
    info = {"head_above_water": np.array([1.0, 0.0, 1.0]), "_head_above_water": np.array([True, True, False]),
            "reward_dist": np.array([-1.0, -2.0, -4.0]), "other": np.array([5.0, 5.0, 5.0])}
    stats.update(np.zeros(3), np.zeros(3, bool), None, info, valid=np.array([True, True, False]))
    stats.update(np.zeros(3), np.zeros(3, bool), None, info)
    sums = stats.pop()[2]
    assert sums == {"head_above_water": [2.0, 4], "reward_dist": [-10.0, 5]}
    assert sum_means(sums) == {"head_above_water": 0.5, "reward_dist": -2.0}
    assert merged_sums([sums, {"reward_dist": [1.0, 1]}]) == {"head_above_water": [2.0, 4], "reward_dist": [-9.0, 6]}


def test_an_episode_cut_short_and_the_metrics_of_a_rollout():
    stats = EpisodeStats(2)
    stats.update(np.array([1.0, 2.0]), np.array([False, True]))
    stats.update(np.array([0.5, 0.25]), np.array([False, False]), np.array([False, False]))
    stats.end_episode(0)                                  # e.g. a recording's step limit
    returns, lengths, _ = stats.pop()
    assert returns == [2.0, 1.5] and lengths == [1, 2]
    assert stats.running_return.tolist() == [0.0, 0.25] and stats.running_length.tolist() == [0, 1]
    assert episode_metrics(returns, lengths) == dict(episode_return=1.75, episode_length=1.5, episodes=2)
    empty = episode_metrics([], [])
    assert np.isnan(empty["episode_return"]) and np.isnan(empty["episode_length"]) and empty["episodes"] == 0
