"""``python -m taichi_swim.sweep``: many ``python -m taichi_swim.train`` runs as one Ray Tune search, and their report.

Every trial is one training run, started as a subprocess ``python -m taichi_swim.train <flags> --save-dir
<sweep-dir>/<trial>``: Taichi is one runtime per process (one arch, precision and thread count; re-initialising it
drops every field and kernel), the train command line installs signal handlers, redirects stdout and starts env
worker processes of its own. In a subprocess none of that touches Ray's worker, a crash of a trial (a segfault in
a kernel, memory) ends that trial only, the exit status and output say why, and the trial is exactly the command
a user would type (``sweep_trial.json`` in its directory records it). The subprocess gets SIGTERM when its Ray
worker dies (a stopped sweep): training then stops at the end of its iteration with ``latest.pt``.

Search space (the keys are ``train``'s flags without the dashes, e.g. ``seed``, ``algo``, ``num-env-steps``,
``ppo.lr``; ``train --help`` lists them):

- ``--grid KEY=V1,V2,...``: every combination of the listed values (values go to the flag as written; a boolean
  flag takes true/false, given as ``--KEY`` / ``--no-KEY``);
- ``--random KEY=DIST``: DIST one of ``uniform(a,b)``, ``loguniform(a,b)``, ``randint(a,b)`` (a <= n < b) or
  ``choice(v1,v2,...)``, drawn ``--num-samples`` times (times every grid point) from ``--search-seed``;
- flags after ``--`` go to every trial unchanged.

A trial's directory is named after its values (``algo=ppo,seed=1``). Running a sweep again on the same sweep dir
(``--resume`` reuses the settings saved in ``sweep.json``; the same or an extended search also works) skips the
trials that finished, continues the interrupted ones from their ``latest.pt`` (``train --resume``) and starts the
failed and missing ones. A failing trial is reported (its status, exit code and last output lines) and the other
trials go on; the sweep exits 1 when a trial failed. At the end ``--report`` runs on the sweep dir.

``--report DIR`` (no Ray needed) writes ``report.md``, ``report.csv`` and ``report.png`` in DIR: see
``taichi_swim.sweep_report``.
"""
from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import tyro

TRIAL_RECORD = "sweep_trial.json"
TRIAL_LOG = "sweep_trial.log"
SWEEP_RECORD = "sweep.json"
TUNE_DIR = "tune"
# set by the sweep from --cpus-per-trial, or by the sweep itself
RESERVED = {"save-dir": "the sweep gives each trial its directory", "resume": "the sweep resumes interrupted trials",
            "env-workers": "set from --cpus-per-trial", "threads": "set from --cpus-per-trial",
            "config": "not supported in a sweep: give the settings as flags after --",
            "progress": "trials run without a progress bar", "help": "not a setting"}
DISTRIBUTIONS = ("uniform", "loguniform", "randint", "choice")


class SweepError(ValueError):
    """Invalid sweep setting; the message names it."""


@dataclass
class SweepConfig:
    """Run a grid or random search of `python -m taichi_swim.train` runs on Ray Tune (local cores, or a cluster with
    --address), or report on a sweep (--report DIR). Flags after `--` go to every trial, e.g.
    `python -m taichi_swim.sweep --sweep-dir sweeps/seeds --grid seed=1,2,3 algo=ppo,hybrid -- --num-env-steps
    200000`."""

    sweep_dir: str = "sweeps/sweep"
    """directory of the sweep: one run directory per trial, sweep.json, Ray Tune's state in tune/, the report"""
    grid: tuple[str, ...] = ()
    """grid axes KEY=V1,V2,... (KEY: a train flag without dashes, e.g. seed=1,2,3 algo=ppo,hybrid ppo.lr=3e-4,1e-3)"""
    random: tuple[str, ...] = ()
    """random axes KEY=DIST, DIST: uniform(a,b), loguniform(a,b), randint(a,b) or choice(v1,v2,...)"""
    num_samples: int = 1
    """random draws (each one for every grid point; without --random: repeats of the grid)"""
    search_seed: int = 0
    """seed of the random draws (the same seed draws the same trials again, so a resumed sweep finds them)"""
    cpus_per_trial: int = 1
    """CPU cores of one trial: its Ray Tune resources, and the train run's --env-workers (taichi_swim envs) or
    --threads (other envs)"""
    address: str | None = None
    """Ray cluster to run on ('auto', or host:port of the head from `ray start --head`); unset: a Ray instance on
    this machine"""
    num_cpus: int | None = None
    """CPU cores Ray may use on this machine (local sweeps; unset: all); trials run at once = num_cpus //
    cpus_per_trial"""
    max_concurrent: int = 0
    """at most this many trials at once (0: as many as the CPUs allow)"""
    resume: bool = False
    """continue the sweep in --sweep-dir with the search, train flags, CPU share and metric in its sweep.json
    (finished trials are not run again)"""
    report: str | None = None
    """only report on the sweep in this directory (no Ray): report.md, report.csv and report.png there"""
    metric: str = "episode_return"
    """the task metric (higher is better): a progress.csv column (e.g. episode_return, reward_head_above_water), or
    test:head_above_water / test:return of the test rounds of train --eval-every-episodes"""
    steps: tuple[int, ...] = ()
    """env steps at which the report compares the configurations (unset: 4 points up to the shortest trial)"""
    wall: tuple[float, ...] = ()
    """wall-clock seconds at which the report compares them (unset: 4 points up to the shortest trial)"""
    smooth: int = 1
    """the metric at a point is the mean of the last SMOOTH logged values up to it"""
    baseline: str | None = None
    """KEY=VALUE picking the baseline configuration (e.g. algo=ppo): the report adds, per seed, the env steps the
    other configurations take to reach the baseline's final score, and the ratio"""
    confidence: float = 0.95
    """confidence of the t-intervals over seeds"""
    train_args: tyro.conf.Suppress[tuple[str, ...]] = ()


# ---------------------------------------------------------------------------------------------------- search space
def train_flags() -> dict[str, str | None]:
    """``{flag: its negation or None}`` of ``python -m taichi_swim.train`` (``--ppo.norm-obs`` ->
    ``--ppo.no-norm-obs``): the keys a sweep may set."""
    from taichi_swim.train.config import TrainConfig

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        parser = tyro.extras.get_parser(TrainConfig)
    flags = {s for action in parser._actions for s in action.option_strings if s.startswith("--")}

    def negation(flag: str) -> str:
        prefix, _, name = flag[2:].rpartition(".")
        return f"--{prefix + '.' if prefix else ''}no-{name}"
    negations = {negation(f) for f in flags} & flags
    return {f: negation(f) if negation(f) in flags else None for f in flags - negations}


def flag_of(key: str, flags: dict[str, str | None], where: str) -> str:
    """The train flag of a sweep key (``ppo.lr`` -> ``--ppo.lr``, underscores read as dashes)."""
    key = key.strip().lstrip("-").replace("_", "-")
    if key in RESERVED:
        raise SweepError(f"{where}: '{key}' cannot be set in a sweep: {RESERVED[key]}")
    if f"--{key}" not in flags:
        raise SweepError(f"{where}: '{key}' is not a flag of python -m taichi_swim.train (see its --help)")
    return key


def _number(text: str, where: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise SweepError(f"{where}: {text!r} is not a number") from None


def parse_axis(item: str, kind: str, flags: dict) -> tuple[str, object]:
    """``(key, values)`` of a ``--grid`` (``KEY=V1,V2``: a list of strings) or ``--random`` item (``KEY=DIST``: a
    ``(dist, args)`` pair); ``SweepError`` names the item."""
    where = f"--{kind} {item!r}"
    key, sep, text = item.partition("=")
    if not sep or not text.strip():
        raise SweepError(f"{where}: expected KEY={'V1,V2,...' if kind == 'grid' else 'DIST(...)'}")
    key = flag_of(key, flags, where)
    if kind == "grid":
        values = [v.strip() for v in text.split(",")]
        if not all(values):
            raise SweepError(f"{where}: an empty value")
        if len(set(values)) != len(values):
            raise SweepError(f"{where}: a value is listed twice")
        return key, values
    match = re.fullmatch(r"\s*(\w+)\((.*)\)\s*", text)
    if not match or match.group(1) not in DISTRIBUTIONS:
        raise SweepError(f"{where}: expected one of {', '.join(d + '(...)' for d in DISTRIBUTIONS)}")
    dist, args = match.group(1), [a.strip() for a in match.group(2).split(",")]
    if dist == "choice":
        if not all(args):
            raise SweepError(f"{where}: an empty choice")
        return key, (dist, args)
    if len(args) != 2:
        raise SweepError(f"{where}: {dist} takes two bounds, got {len(args)}")
    low, high = (_number(a, where) for a in args)
    if not low < high:
        raise SweepError(f"{where}: the lower bound must be below the upper one")
    if dist == "loguniform" and low <= 0:
        raise SweepError(f"{where}: loguniform bounds must be positive")
    if dist == "randint" and not (low.is_integer() and high.is_integer()):
        raise SweepError(f"{where}: randint bounds must be integers")
    return key, (dist, [low, high])


def search_space(cfg: SweepConfig, flags: dict) -> dict:
    """Ray Tune's ``param_space`` of the sweep's axes; ``SweepError`` for a bad or repeated axis."""
    from ray import tune

    space = {}
    for kind, items in (("grid", cfg.grid), ("random", cfg.random)):
        for item in items:
            key, values = parse_axis(item, kind, flags)
            if key in space:
                raise SweepError(f"--{kind} {item!r}: '{key}' is already an axis")
            if kind == "grid":
                space[key] = tune.grid_search(values)
            else:
                dist, args = values
                space[key] = {"uniform": lambda a: tune.uniform(*a), "loguniform": lambda a: tune.loguniform(*a),
                              "randint": lambda a: tune.randint(int(a[0]), int(a[1])),
                              "choice": lambda a: tune.choice(a)}[dist](args)
    if not space:
        raise SweepError("nothing to sweep: give --grid and/or --random axes (e.g. --grid seed=1,2,3)")
    return space


def format_value(value) -> str:
    """A parameter as a flag value: floats in full precision (``repr``), everything else as ``str``."""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def trial_name(params: dict) -> str:
    """Directory name of a trial: ``key=value,...`` in the search's key order; characters a path cannot hold are
    replaced, and then (or for names over 100 characters) a hash of the values keeps names apart."""
    text = ",".join(f"{k}={format_value(v)}" for k, v in params.items())
    safe = re.sub(r"[^A-Za-z0-9._=,+-]", "_", text)
    if safe != text or len(safe) > 100:
        digest = hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:8]
        safe = f"{safe[:90]}-{digest}"
    return safe


def param_args(params: dict, flags: dict) -> list[str]:
    """Train flags of a trial's parameters (boolean flags as ``--x`` / ``--no-x``)."""
    args = []
    for key, value in params.items():
        flag, negation = f"--{key}", flags[f"--{key}"]
        text = format_value(value)
        if negation is not None:
            truth = {"true": True, "1": True, "false": False, "0": False}.get(text.lower())
            if truth is None:
                raise SweepError(f"'{key}' is a switch: its values are true or false, got {text!r}")
            args.append(flag if truth else negation)
        else:
            args += [flag, text]
    return args


def check_train_args(args: tuple[str, ...], flags: dict) -> None:
    """``SweepError`` for a flag after ``--`` that the sweep sets itself or that train does not have."""
    for arg in args:
        if arg.startswith("--"):
            name = arg[2:].split("=", 1)[0]
            base = name.replace("no-", "", 1) if name.startswith("no-") else name
            if name in RESERVED or base in RESERVED:
                raise SweepError(f"train flag --{name} (after --) cannot be given to a sweep: "
                                 f"{RESERVED.get(name) or RESERVED[base]}")
            if f"--{name}" not in flags and f"--{name}" not in flags.values():
                raise SweepError(f"train flag --{name} (after --) is not a flag of python -m taichi_swim.train")


def env_name_of(args: list[str]) -> str:
    """The env a train command line trains on (the last --env-name; else train's default)."""
    from taichi_swim.train.config import DEFAULT_ENV

    name = DEFAULT_ENV
    for i, arg in enumerate(args):
        if arg == "--env-name" and i + 1 < len(args):
            name = args[i + 1]
        elif arg.startswith("--env-name="):
            name = arg.split("=", 1)[1]
    return name


# ---------------------------------------------------------------------------------------------------------- trials
def read_record(run_dir: Path) -> dict | None:
    """A trial's ``sweep_trial.json`` (None if missing or unreadable)."""
    try:
        return json.loads((Path(run_dir) / TRIAL_RECORD).read_text())
    except (OSError, ValueError):
        return None


def write_record(run_dir: Path, record: dict) -> None:
    path = Path(run_dir) / TRIAL_RECORD
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    os.replace(tmp, path)


def is_finished(run_dir: Path) -> bool:
    """True when a trial's run finished: its record says so and ``final.pt`` exists."""
    record = read_record(run_dir)
    return bool(record) and record.get("status") == "done" and (Path(run_dir) / "final.pt").is_file()


def _parent_death_signal():
    """A function for ``preexec_fn`` (Linux): the subprocess gets SIGTERM when the Ray worker that started it dies.
    libc is loaded here, before the fork, so the child only makes the one system call. The subprocess has a session
    of its own, so that this is its one stop signal (a second one would stop training at once)."""
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):          # not Linux
        return None
    return lambda: prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG


def _tail(path: Path, lines: int = 8) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def failure_line(text: str) -> str:
    """The line of a failed run's output that says why: the last ``error: ...`` line, else the last ``...Error...:``
    line (a traceback's exception, tyro's message box), else the last line."""
    lines = [line.strip(" \t│╭╮╰╯─") for line in text.splitlines()]
    lines = [line for line in lines if line]
    for pattern in (r"error: ", r"\w*(Error|error)\b[^:]*: \S"):
        found = [line for line in lines if re.match(pattern, line)]
        if found:
            return found[-1]
    return lines[-1] if lines else "(no output)"


def own_flags(args: list[str], cpus: int, run_dir) -> list[str]:
    """The flags the sweep adds to a trial's train command: its CPU share (a taichi_swim env: ``--env-workers``,
    one process per core, the parent keeping train's thread defaults: a second torch thread beside the workers
    slows PPO's loop; any other env: ``--threads``), no progress bar, its run directory."""
    share = ["--env-workers", str(cpus)] if env_name_of(args).startswith("taichi_swim/") else ["--threads", str(cpus)]
    return [*share, "--no-progress", "--save-dir", str(run_dir)]


def run_trial(config: dict, settings: dict) -> None:
    """Ray Tune trainable: one train run for the parameters ``config`` (or the result of its earlier finished run).

    Reports to Tune ``returncode``, ``env_steps``, ``wall_time`` and the last ``metric`` of its learning curve, and
    ``skipped`` (True for an earlier result); raises ``RuntimeError`` with the last lines of its output when the
    run fails."""
    from ray import tune

    params = {k: config[k] for k in settings["keys"]}
    run_dir = Path(settings["sweep_dir"]) / trial_name(params)
    run_dir.mkdir(parents=True, exist_ok=True)
    if is_finished(run_dir):
        tune.report(dict(read_record(run_dir)["result"], skipped=True))
        return
    args = list(settings["train_args"]) + param_args(params, settings["flags"])
    own = own_flags(args, settings["cpus_per_trial"], run_dir)
    resumed = (run_dir / "latest.pt").is_file()
    command = [sys.executable, "-m", "taichi_swim.train", *args, *own, *(["--resume"] if resumed else [])]
    record = dict(params=params, command=command, status="running", resumed=resumed, started=time.time())
    with open(run_dir / TRIAL_LOG, "ab") as log:
        proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                cwd=settings["cwd"] if os.path.isdir(settings["cwd"]) else None,   # another node
                                start_new_session=True, preexec_fn=_parent_death_signal())  # noqa: PLW1509
        write_record(run_dir, dict(record, pid=proc.pid, host=socket.gethostname()))
        rc = proc.wait()
    record.update(returncode=rc, ended=time.time())
    if rc != 0 or not (run_dir / "final.pt").is_file():
        tail = _tail(run_dir / TRIAL_LOG, 40)
        record.update(status="failed", error=failure_line(tail))
        write_record(run_dir, record)
        raise RuntimeError(f"train exited with status {rc}: {record['error']}\nlast lines of {run_dir / TRIAL_LOG}:\n"
                           f"{tail}")
    from taichi_swim.sweep_report import TEST_PREFIX, read_curve, read_test_rounds

    rows = read_test_rounds(run_dir) if settings["metric"].startswith(TEST_PREFIX) else read_curve(run_dir)
    last = rows[-1] if rows else {}
    record["result"] = dict(returncode=rc, env_steps=last.get("env_steps", math.nan),
                            wall_time=last.get("wall_time", math.nan),
                            **{settings["metric"]: last.get(settings["metric"], math.nan)})
    record["status"] = "done"
    write_record(run_dir, record)
    tune.report(dict(record["result"], skipped=False))


# ----------------------------------------------------------------------------------------------------------- sweep
def saved_settings(sweep_dir: Path) -> dict:
    try:
        return json.loads((sweep_dir / SWEEP_RECORD).read_text())
    except OSError:
        raise SweepError(f"--resume: {sweep_dir / SWEEP_RECORD} does not exist (no sweep to resume there)") from None
    except ValueError as exc:
        raise SweepError(f"--resume: {sweep_dir / SWEEP_RECORD} cannot be read: {exc}") from None


SEARCH_FIELDS = ("grid", "random", "num_samples", "search_seed", "cpus_per_trial", "metric", "train_args")


def sweep(cfg: SweepConfig) -> int:
    """Run the sweep (``ray.init`` here, or on ``cfg.address``), then the report; 0 when every trial finished, 1
    when one failed."""
    sweep_dir = Path(cfg.sweep_dir).resolve()
    if cfg.resume:
        saved = saved_settings(sweep_dir)
        cfg = dataclasses.replace(cfg, **{k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()
                                          if k in SEARCH_FIELDS})
    if cfg.cpus_per_trial < 1:
        raise SweepError(f"--cpus-per-trial must be >= 1, got {cfg.cpus_per_trial}")
    if cfg.num_samples < 1:
        raise SweepError(f"--num-samples must be >= 1, got {cfg.num_samples}")
    if cfg.num_cpus is not None and cfg.num_cpus < cfg.cpus_per_trial:
        raise SweepError(f"--num-cpus ({cfg.num_cpus}) must be >= --cpus-per-trial ({cfg.cpus_per_trial})")
    flags = train_flags()
    check_train_args(cfg.train_args, flags)
    space = search_space(cfg, flags)
    if sweep_dir.exists() and not sweep_dir.is_dir():
        raise SweepError(f"--sweep-dir {sweep_dir} is a file")

    import ray
    from ray import tune
    from ray.tune.search import BasicVariantGenerator

    sweep_dir.mkdir(parents=True, exist_ok=True)
    (sweep_dir / SWEEP_RECORD).write_text(json.dumps({k: getattr(cfg, k) for k in SEARCH_FIELDS}, indent=1))
    if not ray.is_initialized():
        if cfg.address:
            ray.init(address=cfg.address, log_to_driver=False)
        else:
            # Ray SIGKILLs a worker's child processes when the worker exits (a stopped sweep); without that, the
            # trial's train run gets its SIGTERM (PR_SET_PDEATHSIG) and stops at the end of the iteration with
            # latest.pt. On a cluster the nodes' `ray start` needs the same variable.
            os.environ.setdefault("RAY_kill_child_processes_on_worker_exit", "0")
            ray.init(num_cpus=cfg.num_cpus, include_dashboard=False, log_to_driver=False)
    settings = dict(keys=list(space), flags=flags, train_args=list(cfg.train_args), sweep_dir=str(sweep_dir),
                    cpus_per_trial=cfg.cpus_per_trial, metric=cfg.metric, cwd=os.getcwd())
    trainable = tune.with_resources(tune.with_parameters(run_trial, settings=settings), {"cpu": cfg.cpus_per_trial})
    tuner = tune.Tuner(
        trainable, param_space=space,
        tune_config=tune.TuneConfig(num_samples=cfg.num_samples, max_concurrent_trials=cfg.max_concurrent or None,
                                    search_alg=BasicVariantGenerator(random_state=cfg.search_seed)),
        run_config=tune.RunConfig(name=TUNE_DIR, storage_path=str(sweep_dir), verbose=0,
                                  callbacks=[_progress_callback(list(space), sweep_dir)],
                                  failure_config=tune.FailureConfig(max_failures=0, fail_fast=False)))
    results = tuner.fit()
    wait_for_stopped_runs(sweep_dir, [trial_name({k: r.config[k] for k in space}) for r in results])
    unfinished = print_summary(results, list(space), cfg.metric, sweep_dir)
    from taichi_swim.sweep_report import report

    if any(is_finished(sweep_dir / trial_name({k: r.config[k] for k in space})) for r in results):
        report(sweep_dir, **report_options(cfg))
    else:
        print("no trial has finished: no report")
    return 1 if unfinished else 0


def wait_for_stopped_runs(sweep_dir: Path, names: list[str], timeout: float = 600.0) -> None:
    """Wait (up to ``timeout`` s) for train runs of this machine still going after Tune ended (a stopped sweep):
    their Ray worker is gone, they got SIGTERM and are saving ``latest.pt``. Ray shuts down when this process
    exits, and that would signal them a second time (which stops training at once, without the checkpoint)."""
    host, deadline = socket.gethostname(), time.monotonic() + timeout
    for name in names:
        record = read_record(sweep_dir / name) or {}
        pid = record.get("pid") if record.get("status") == "running" and record.get("host") == host else None
        if pid is None or not _alive(pid):
            continue
        print(f"waiting for {name} (pid {pid}) to stop with a checkpoint", flush=True)
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.5)


def _alive(pid: int) -> bool:
    """True while process ``pid`` runs (a zombie, exited but not yet reaped by its parent, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False
    except OSError:                              # no /proc: not Linux
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


def _progress_callback(keys: list[str], sweep_dir: Path):
    """A Tune callback printing one line when a trial starts, finishes or fails (Tune's own tables are off)."""
    from ray import tune

    class Progress(tune.Callback):
        def _say(self, what: str, trial) -> None:
            name = trial_name({k: trial.config[k] for k in keys})
            print(f"[sweep {time.strftime('%H:%M:%S')}] {what:<8} {name}", flush=True)

        def on_trial_start(self, iteration, trials, trial, **info):
            self._say("started", trial)

        def on_trial_complete(self, iteration, trials, trial, **info):
            self._say("finished", trial)

        def on_trial_error(self, iteration, trials, trial, **info):
            self._say("FAILED", trial)
    return Progress()


def print_summary(results, keys: list[str], metric: str, sweep_dir: Path) -> int:
    """Print one line per trial (status, env steps, final metric, directory, the error of a failed one); returns
    the number of trials that did not finish (failed or stopped)."""
    failed = stopped = 0
    print(f"\nsweep {sweep_dir}: {len(results)} trials")
    for result in results:
        params = {k: result.config[k] for k in keys}
        name = trial_name(params)
        if result.error is not None:
            failed += 1
            record = read_record(sweep_dir / name) or {}
            detail = record.get("error") or failure_line(str(result.error))
            print(f"  {'FAILED':<12} {name}: {detail} (log: {sweep_dir / name / TRIAL_LOG})")
            continue
        m = result.metrics or {}
        if "returncode" not in m:               # the sweep was stopped before the trial ended
            stopped += 1
            print(f"  {'stopped':<12} {name}: {sweep_dir / name} (continues on --resume)")
            continue
        status = "done earlier" if m.get("skipped") else "done"
        print(f"  {status:<12} {name}: env steps {m.get('env_steps', math.nan):.0f}, {metric} "
              f"{m.get(metric, math.nan):.4g}, "
              f"wall {m.get('wall_time', math.nan):.1f} s")
    if failed:
        print(f"{failed} trial(s) failed; the others went on. Run the sweep again (--resume) to retry them.")
    return failed + stopped


def report_options(cfg: SweepConfig) -> dict:
    return dict(metric=cfg.metric, steps=cfg.steps, wall=cfg.wall, smooth=cfg.smooth, baseline=cfg.baseline,
                confidence=cfg.confidence)


def main(argv=None) -> int:
    """CLI entry point: 0 on success, 1 when a trial failed, 2 with ``error: ...`` for invalid settings."""
    argv = list(sys.argv[1:] if argv is None else argv)
    train_args: list[str] = []
    if "--" in argv:
        at = argv.index("--")
        argv, train_args = argv[:at], argv[at + 1:]
    try:
        cfg = tyro.cli(SweepConfig, args=argv, prog="python -m taichi_swim.sweep")
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    cfg = dataclasses.replace(cfg, train_args=tuple(train_args))
    from taichi_swim.sweep_report import ReportError, report

    try:
        if cfg.report is not None:
            report(Path(cfg.report), **report_options(cfg))
            return 0
        return sweep(cfg)
    except (SweepError, ReportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        if exc.name and exc.name.split(".")[0] in ("ray", "scipy"):
            print(f"error: {exc.name} is not installed: pip install -e '.[cluster]'", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
