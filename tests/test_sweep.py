"""``python -m taichi_swim.sweep`` on a local Ray instance (2 CPUs) with tiny PPO runs on the toy point mass: run
directories and report, a failing trial beside finished ones, a resumed sweep that skips finished trials and
continues an interrupted one; the search-space parsing and its errors."""
import contextlib
import csv
import io
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import ray

import toy_envs
from taichi_swim.sweep import (SweepError, main, param_args, parse_axis, train_flags, trial_name,
                               wait_for_stopped_runs)

TESTS = str(Path(__file__).parent)
# 128 env steps per PPO iteration: 8 envs x 16 steps; 4 iterations with --num-env-steps 512
TRAIN = ["--algo", "ppo", "--env-name", f"toy_envs:{toy_envs.POINT_MASS_ID}", "--num-envs", "8", "--num-steps", "16",
         "--num-mini-batch", "2", "--ppo-epoch", "2", "--eval-episodes", "0", "--no-tensorboard",
         "--checkpoint-every", "2", "--num-env-steps", "512"]
GOOD, BAD = "seed={}", "seed=x"              # train refuses --seed x


def run(argv) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(argv)
    return rc, out.getvalue()


@pytest.fixture(scope="module")
def ray_session():
    """One local Ray instance for the module (its workers inherit PYTHONPATH: the trials import toy_envs)."""
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([TESTS] + ([old] if old else []))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()
    if old is None:
        del os.environ["PYTHONPATH"]
    else:
        os.environ["PYTHONPATH"] = old


@pytest.fixture(scope="module")
def swept(ray_session, tmp_path_factory):
    """Three trials: seeds 1 and 2, and one whose seed train refuses."""
    sweep_dir = tmp_path_factory.mktemp("sweep") / "s"
    rc, out = run(["--sweep-dir", str(sweep_dir), "--grid", "seed=1,2,x", "--", *TRAIN])
    return sweep_dir, rc, out


def _steps(run_dir):
    with open(run_dir / "progress.csv", newline="") as f:
        return [int(float(r["env_steps"])) for r in csv.DictReader(f)]


def test_the_search_space_and_its_errors():
    flags = train_flags()
    assert parse_axis("seed=1, 2,3", "grid", flags) == ("seed", ["1", "2", "3"])
    assert parse_axis("ppo.lr=loguniform(1e-4, 1e-3)", "random", flags) == ("ppo.lr", ("loguniform", [1e-4, 1e-3]))
    assert parse_axis("ppo.clip_param=0.1,0.2", "grid", flags) == ("ppo.clip-param", ["0.1", "0.2"])
    assert parse_axis("algo=choice(ppo,hybrid)", "random", flags) == ("algo", ("choice", ["ppo", "hybrid"]))
    assert param_args({"ppo.norm-obs": "false", "seed": "3"}, flags) == ["--ppo.no-norm-obs", "--seed", "3"]
    assert param_args({"ppo.lr": 0.000123456789}, flags) == ["--ppo.lr", "0.000123456789"]
    assert trial_name({"algo": "ppo", "seed": "1"}) == "algo=ppo,seed=1"
    odd = trial_name({"env-name": "taichi_swim/HumanoidFloat-v0"})
    assert odd.startswith("env-name=taichi_swim_HumanoidFloat-v0-") and odd != trial_name({"env-name": "a_b"})
    for item, kind, message in [
            ("sed=1,2", "grid", "'sed' is not a flag of python -m taichi_swim.train"),
            ("save-dir=a,b", "grid", "'save-dir' cannot be set in a sweep"),
            ("seed=1,1", "grid", "a value is listed twice"),
            ("seed", "grid", "expected KEY=V1,V2"),
            ("ppo.lr=normal(0,1)", "random", "expected one of uniform(...)"),
            ("ppo.lr=loguniform(0,1)", "random", "loguniform bounds must be positive"),
            ("ppo.lr=uniform(1,x)", "random", "'x' is not a number"),
            ("seed=randint(1,1)", "random", "the lower bound must be below the upper one")]:
        with pytest.raises(SweepError, match=re.escape(message)):
            parse_axis(item, kind, flags)
    with pytest.raises(SweepError, match="switch: its values are true or false"):
        param_args({"ppo.norm-obs": "maybe"}, flags)


def test_bad_sweep_settings_exit_2_before_ray_starts(tmp_path, capsys):
    for argv, message in [
            (["--grid", "seed=1", "--", "--threads", "2"], "--threads (after --) cannot be given to a sweep"),
            (["--grid", "seed=1", "--", "--no-such-flag"], "--no-such-flag (after --) is not a flag"),
            ([], "nothing to sweep"),
            (["--grid", "seed=1", "--cpus-per-trial", "0"], "--cpus-per-trial must be >= 1"),
            (["--resume"], "sweep.json does not exist")]:
        assert main(["--sweep-dir", str(tmp_path / "s"), *argv]) == 2
        assert message in capsys.readouterr().err
    assert not ray.is_initialized()          # the settings were refused before Ray started
    assert main(["--report", str(tmp_path)]) == 2
    assert "holds no trial" in capsys.readouterr().err


def test_a_stopped_sweep_waits_for_its_runs_still_saving_a_checkpoint(tmp_path):
    """After Tune ends, a train run of this machine that is still going (SIGTERM, saving latest.pt) is waited for;
    finished runs, runs of other hosts and dead processes are not."""
    run = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(1.5)"])
    records = {"going": dict(status="running", pid=run.pid, host=socket.gethostname()),
               "other-host": dict(status="running", pid=run.pid, host="elsewhere"),
               "done": dict(status="done", pid=run.pid, host=socket.gethostname())}
    for name, record in records.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "sweep_trial.json").write_text(json.dumps(record))
    t0 = time.monotonic()
    wait_for_stopped_runs(tmp_path, ["other-host", "done"])
    assert time.monotonic() - t0 < 0.5 and run.poll() is None
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        wait_for_stopped_runs(tmp_path, ["going", "other-host", "done"])
    assert run.poll() is not None or run.wait(timeout=0.5) == 0      # it returned once the run had exited
    assert out.getvalue() == f"waiting for going (pid {run.pid}) to stop with a checkpoint\n"
    t0 = time.monotonic()
    wait_for_stopped_runs(tmp_path, ["going"])                       # its process is gone now
    assert time.monotonic() - t0 < 0.5


def test_a_sweep_writes_each_trials_run_directory_and_the_report(swept):
    sweep_dir = swept[0]
    for seed in (1, 2):
        run_dir = sweep_dir / GOOD.format(seed)
        assert (run_dir / "final.pt").is_file() and (run_dir / "console_output.log").is_file()
        assert _steps(run_dir) == [128, 256, 384, 512]
        record = json.loads((run_dir / "sweep_trial.json").read_text())
        assert record["status"] == "done" and record["params"] == {"seed": str(seed)}
        command = " ".join(record["command"])
        assert "-m taichi_swim.train --algo ppo" in command and f"--seed {seed}" in command
        assert f"--threads 1 --no-progress --save-dir {run_dir}" in command and "--env-workers" not in command
    # seed 1 and seed 2 are one configuration; the report's tables have it with both seeds
    md = (sweep_dir / "report.md").read_text()
    assert "| all | 2 |" in md and "at fixed env steps" in md and "at fixed wall-clock" in md
    assert "| 128 | 256 | 384 | 512 |" in md
    assert (sweep_dir / "report.png").stat().st_size > 1000
    with open(sweep_dir / "report.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["axis"] == "env_steps" and r["at"] == "512"]
    assert len(rows) == 1 and rows[0]["n"] == "2" and rows[0]["values"].startswith("1:")
    assert json.loads((sweep_dir / "sweep.json").read_text())["grid"] == ["seed=1,2,x"]


def test_a_failing_trial_is_reported_and_the_others_finish(swept):
    sweep_dir, rc, out = swept
    assert rc == 1
    record = json.loads((sweep_dir / BAD / "sweep_trial.json").read_text())
    assert record["status"] == "failed" and record["returncode"] == 2 and not (sweep_dir / BAD / "final.pt").exists()
    why = "Error parsing --seed: invalid literal for int() with base 10: 'x'"
    assert record["error"] == why
    assert [line.split()[:2] for line in out.splitlines() if why in line] == [["FAILED", BAD + ":"]]
    assert "1 trial(s) failed; the others went on" in out
    assert f"Not included (not finished): {BAD} (failed)" in (sweep_dir / "report.md").read_text()


def test_a_resumed_sweep_skips_finished_trials_and_continues_an_interrupted_one(swept):
    sweep_dir, _, _ = swept
    done, cut = sweep_dir / GOOD.format(1), sweep_dir / GOOD.format(2)
    before = {p: p.stat().st_mtime_ns for p in (done / "final.pt", done / "sweep_trial.log", done / "progress.csv")}
    # seed 2 as if the sweep had been stopped after its iteration 2: latest.pt is that checkpoint, no final.pt
    shutil.copyfile(cut / "ckpt_000002.pt", cut / "latest.pt")
    (cut / "final.pt").unlink()
    record = json.loads((cut / "sweep_trial.json").read_text())
    (cut / "sweep_trial.json").write_text(json.dumps(dict(record, status="running")))

    rc, out = run(["--sweep-dir", str(sweep_dir), "--resume"])       # the grid and train flags from sweep.json
    assert rc == 1                                                    # the refused seed fails again
    assert {p: p.stat().st_mtime_ns for p in before} == before       # seed 1 was not run again
    assert any(line.strip().startswith("done earlier") and GOOD.format(1) in line for line in out.splitlines())
    record = json.loads((cut / "sweep_trial.json").read_text())
    assert record["status"] == "done" and record["resumed"] and record["command"][-1] == "--resume"
    assert f"resumed from {cut / 'latest.pt'} at step 256" in (cut / "console_output.log").read_text()
    assert (cut / "final.pt").is_file()
    assert _steps(cut) == [128, 256, 384, 512]


def test_a_trial_of_a_taichi_swim_env_gets_env_workers_and_keeps_the_parents_thread_defaults(tmp_path):
    """The CPU share goes to the env workers (one process per core); a --threads beside them would also give the
    parent's torch that many threads, competing with the workers. Other envs run in-process: --threads."""
    from taichi_swim.sweep import own_flags
    ours = own_flags(["--env-name", "taichi_swim/HumanoidBar-v0"], 2, tmp_path)
    assert ours == ["--env-workers", "2", "--no-progress", "--save-dir", str(tmp_path)]
    assert own_flags([], 2, tmp_path)[:2] == ["--env-workers", "2"]          # the default env is ours
    assert own_flags(["--env-name=Pendulum-v1"], 3, tmp_path)[:2] == ["--threads", "3"]
