"""The sweep report's statistics against hand-computed values and scipy, and the report of a made-up sweep."""
import csv
import json
import math

import numpy as np
import pytest
from scipy import stats

from taichi_swim.sweep_report import (ReportError, Trial, baseline_table, configurations, final_value, report,
                                      steps_to_reach, t_interval, value_at)


def test_t_interval_is_students_t_over_the_finite_values():
    # mean 3, s = sqrt(2.5), t_{0.975, 4} = 2.776445: half width 2.776445 * sqrt(2.5) / sqrt(5) = 1.963243
    got = t_interval([1, 2, 3, 4, 5, math.nan, None])
    assert got.n == 5 and got.mean == 3
    assert got.low == pytest.approx(1.036757, abs=1e-6) and got.high == pytest.approx(4.963243, abs=1e-6)
    x = np.array([0.3, 1.7, 0.9, 2.4])
    for confidence in (0.9, 0.95, 0.99):
        want = stats.t.interval(confidence, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
        got = t_interval(x, confidence)
        assert (got.low, got.high) == pytest.approx(want, rel=1e-12)
    one = t_interval([2.0])
    assert one.n == 1 and one.mean == 2 and math.isnan(one.low) and math.isnan(one.high)
    assert one.format() == "2 (n=1)" and t_interval([]).format() == "–" and t_interval([]).n == 0
    assert t_interval([1, 2, 3, 4, 5]).format() == "3 [1.037, 4.963]"
    with pytest.raises(ValueError, match="confidence"):
        t_interval([1, 2], 1.0)


ROWS = [{"env_steps": 100.0, "wall_time": 10.0, "m": 1.0}, {"env_steps": 200.0, "wall_time": 20.0, "m": math.nan},
        {"env_steps": 300.0, "wall_time": 30.0, "m": 3.0}]


def test_value_at_a_point_is_the_last_logged_values_and_nothing_is_extrapolated():
    assert value_at(ROWS, "env_steps", 250, "m") == 1.0          # NaN rows are passed over
    assert value_at(ROWS, "env_steps", 300, "m") == 3.0
    assert value_at(ROWS, "env_steps", 300, "m", smooth=2) == 2.0
    assert value_at(ROWS, "wall_time", 15, "m") == 1.0
    assert math.isnan(value_at(ROWS, "env_steps", 301, "m"))    # after the curve's end
    assert math.isnan(value_at(ROWS, "env_steps", 50, "m"))     # before its first row
    assert math.isnan(value_at([], "env_steps", 50, "m"))
    assert final_value(ROWS, "m") == 3.0 and final_value(ROWS, "m", smooth=5) == 2.0


def test_steps_to_reach_is_the_first_step_the_smoothed_metric_gets_there():
    assert steps_to_reach(ROWS, "m", 2.5) == 300 and steps_to_reach(ROWS, "m", 1.0) == 100
    assert steps_to_reach(ROWS, "m", 2.0, smooth=2) == 300 and math.isnan(steps_to_reach(ROWS, "m", 3.5))


def _curve(values, step=100, seconds=10.0):
    return [{"env_steps": float(step * (i + 1)), "wall_time": seconds * (i + 1), "m": float(v)}
            for i, v in enumerate(values)]


def _trial(algo, seed, values, seconds=10.0):
    return Trial(f"algo={algo},seed={seed}", {"algo": algo, "seed": str(seed)}, seed, "done",
                 _curve(values, seconds=seconds))


def test_the_baseline_table_pairs_seeds_and_gives_steps_to_the_baselines_final_score():
    trials = [_trial("ppo", 1, [0, 1, 2, 4]), _trial("ppo", 2, [0, 2, 2, 3]), _trial("ppo", 3, [1, 1, 1, 1]),
              _trial("hybrid", 1, [1, 5, 5, 5]), _trial("hybrid", 2, [3, 3, 3, 3]), _trial("hybrid", 3, [0, 0, 0, 0]),
              Trial("algo=hybrid,seed=4", {"algo": "hybrid", "seed": "4"}, 4, "failed", _curve([9]))]
    groups = configurations(trials)
    assert list(groups) == ["algo=ppo", "algo=hybrid"] and [t.seed for t in groups["algo=hybrid"]] == [1, 2, 3]
    base, rows, summaries = baseline_table(groups, "algo=ppo", "m", 1, 0.95)
    assert base == "algo=ppo"
    # seed 1: ppo ends at 4 after 400 steps, hybrid is >= 4 at 200; seed 2: 3 at 100; seed 3: never reaches 1
    assert [(r["seed"], r["baseline_final"], r["steps"]) for r in rows][:2] == [(1, 4.0, 200.0), (2, 3.0, 100.0)]
    assert rows[2]["seed"] == 3 and math.isnan(rows[2]["steps"]) and math.isnan(rows[2]["ratio"])
    [summary] = summaries
    assert summary["reached"] == 2 and summary["seeds"] == 3
    assert summary["ratio"] == t_interval([2.0, 4.0]) and summary["steps"] == t_interval([200.0, 100.0])
    with pytest.raises(ReportError, match="matches 0 configurations"):
        baseline_table(groups, "algo=shac", "m", 1, 0.95)
    with pytest.raises(ReportError, match="expected KEY=VALUE"):
        baseline_table(groups, "ppo", "m", 1, 0.95)


def _write_trial(sweep_dir, trial, status="done"):
    run_dir = sweep_dir / trial.name
    run_dir.mkdir(parents=True)
    command = ["python", "-m", "taichi_swim.train", "--algo", trial.params["algo"], "--seed", str(trial.seed)]
    (run_dir / "sweep_trial.json").write_text(json.dumps({"params": trial.params, "status": status,
                                                          "command": command}))
    with open(run_dir / "progress.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, ["algo", "env_steps", "m", "wall_time"])
        writer.writeheader()
        writer.writerows([dict(r, algo=trial.params["algo"]) for r in trial.rows])


def test_the_report_of_a_sweep_directory(tmp_path, capsys):
    sweep_dir = tmp_path / "sweep"
    for trial in (_trial("ppo", 1, [1, 2]), _trial("ppo", 2, [2, 3]), _trial("ppo", 3, [3, 7]),
                  _trial("hybrid", 1, [3, 3], seconds=20), _trial("hybrid", 2, [4, 4], seconds=20)):
        _write_trial(sweep_dir, trial)
    _write_trial(sweep_dir, _trial("hybrid", 3, [0]), status="failed")
    paths = report(sweep_dir, metric="m", steps=(100, 200), wall=(20,), baseline="algo=ppo")
    md = paths["md"].read_text()
    assert md in capsys.readouterr().out
    # ppo at 100 steps: 1, 2, 3 -> 2 ± t_{0.975,2} * 1 / sqrt(3) = 2 ± 4.302653 / 1.732051 = 2 ± 2.484138;
    # at 200 steps: 2, 3, 7 (scipy's interval)
    low, high = stats.t.interval(0.95, 2, loc=4, scale=stats.sem([2, 3, 7]))
    assert f"| algo=ppo | 3 | 2 [-0.4841, 4.484] | 4 [{low:.4g}, {high:.4g}] |" in md
    # hybrid: 3, 4 -> 3.5 ± t_{0.975,1} * 0.5 = 3.5 ± 12.7062 * 0.5
    assert "| algo=hybrid | 2 | 3.5 [-2.853, 9.853] | 3.5 [-2.853, 9.853] |" in md
    # at 20 s the ppo runs are at their second row, the hybrid ones at their first
    assert f"| algo=ppo | 3 | 4 [{low:.4g}, {high:.4g}] |" in md and "| algo=hybrid | 2 | 3.5 [" in md
    assert "Not included (not finished): algo=hybrid,seed=3 (failed)" in md
    # ppo's finals per seed 2, 3 (after 200 steps): hybrid seed 1 is at 3 >= 2 from 100 steps, seed 2 at 4 >= 3
    assert "| algo=hybrid | 1 | 2 | 200 | 100 | 2 |" in md and "| algo=hybrid | 2 | 3 | 200 | 100 | 2 |" in md
    assert "| algo=hybrid | 2/2 | 100 [100, 100] | 2 [2, 2] |" in md
    with open(paths["csv"], newline="") as f:
        rows = list(csv.DictReader(f))
    ppo = [r for r in rows if r["config"] == "algo=ppo" and r["axis"] == "env_steps" and r["at"] == "200"]
    assert len(ppo) == 1 and ppo[0]["values"] == "1:2;2:3;3:7" and float(ppo[0]["high"]) == pytest.approx(high)
    assert paths["png"].stat().st_size > 1000
    with pytest.raises(ReportError, match="metric 'head_up' is not in progress.csv of "):
        report(sweep_dir, metric="head_up")
    with pytest.raises(ReportError, match="metric 'test:head_above_water' is not in the test rounds of returns.npz"):
        report(sweep_dir, metric="test:head_above_water")


def test_the_report_of_the_test_rounds_in_returns_npz(tmp_path):
    """``test:`` metrics: the deterministic test rounds of train --eval-every-episodes, at each round's env steps
    (the test episodes labelled with the round) and wall-clock."""
    sweep_dir = tmp_path / "sweep"
    for seed, heads in ((1, [0.2, 0.6]), (2, [0.4, 1.0]), (3, None)):
        trial = _trial("ppo", seed, [0, 0])
        _write_trial(sweep_dir, trial)
        if heads is None:
            continue
        np.savez(sweep_dir / trial.name / "returns.npz", round_episode=np.array([25, 50]),
                 round_return_mean=np.array([1.0, 2.0]), round_head_above_water=np.array(heads),
                 test_episode=np.array([25, 25, 50, 50]), test_env_steps=np.array([300, 300, 700, 700]),
                 test_wall_time=np.array([3.0, 3.5, 7.0, 7.5]))
    np.savez(sweep_dir / "algo=ppo,seed=3" / "returns.npz", round_episode=np.array([25]),
             round_return_mean=np.array([1.0]), round_head_above_water=np.array([0.9]),
             test_episode=np.array([25]), test_env_steps=np.array([200]), test_wall_time=np.array([2.0]))
    paths = report(sweep_dir, metric="test:head_above_water", steps=(300, 699, 700), wall=(7.5,))
    md = paths["md"].read_text()
    # seed 3's rounds end at 200 steps: no value at the points, and the cells say the interval is over 2 seeds
    # at 300 steps: 0.2, 0.4 -> 0.3 ± 12.7062 * 0.1; at 699 the same rounds; at 700: 0.6, 1.0 -> 0.8 ± 12.7062 * 0.2
    assert ("| algo=ppo | 3 | 0.3 [-0.9706, 1.571] (n=2) | 0.3 [-0.9706, 1.571] (n=2) | 0.8 [-1.741, 3.341] (n=2) |"
            in md)
    assert "| algo=ppo | 3 | 0.8 [-1.741, 3.341] (n=2) |" in md.split("at fixed wall-clock")[1]
    with pytest.raises(ReportError, match="holds no trial"):
        report(tmp_path)
