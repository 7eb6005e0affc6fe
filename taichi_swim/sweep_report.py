"""The report of a sweep (``python -m taichi_swim.sweep --report DIR``): statistics over seeds per configuration.

A configuration is the values of a trial's sweep parameters other than ``seed``; its trials are its seeds. Only
trials that finished (``sweep_trial.json`` status ``done``) count; the report lists the others. From each trial's
``progress.csv``:

- the metric at fixed env steps and at fixed wall-clock seconds (``value_at``: the mean of the last ``smooth``
  logged values at or before the point; a trial whose curve ends before the point has no value there, nothing is
  extrapolated), then per configuration the mean and the t-interval over seeds (``t_interval``);
- with a baseline configuration (``baseline="algo=ppo"``), per seed: the baseline's final score (``final_value``),
  the env steps each other configuration takes to reach it (``steps_to_reach``: the first logged step where its
  smoothed metric is at least that score) and the ratio baseline env steps / those steps, with the t-interval over
  the seeds that reached it.

The metric is a column of ``progress.csv`` (the training rollouts), or with ``test:`` one of the deterministic test
rounds of ``train --eval-every-episodes`` in ``returns.npz``: ``test:return``, ``test:head_above_water`` (the share
of steps with the head above water, the README's score), at the env steps and wall-clock of each round.

Writes ``report.md`` (tables), ``report.csv`` (one row per configuration and point, with the per-seed values) and
``report.png`` (mean and interval against env steps and against wall-clock) in the sweep directory.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TRIAL_RECORD = "sweep_trial.json"       # the same names as taichi_swim.sweep (which imports Ray lazily)
CSV_LOG = "progress.csv"
# the test rounds of train --eval-every-episodes (taichi_swim.train.eval_protocol; not imported: it loads torch)
RETURNS_NPZ, TEST_PREFIX = "returns.npz", "test:"
REPORT_MD, REPORT_CSV, REPORT_PNG = "report.md", "report.csv", "report.png"


class ReportError(ValueError):
    """A sweep directory that cannot be reported on; the message says why."""


@dataclass(frozen=True)
class Interval:
    """Mean and two-sided t-interval of ``n`` values (``low``/``high`` NaN for fewer than 2 values)."""

    mean: float
    low: float
    high: float
    n: int

    def format(self, digits: int = 4) -> str:
        if self.n == 0:
            return "–"
        if self.n == 1:
            return f"{self.mean:.{digits}g} (n=1)"
        return f"{self.mean:.{digits}g} [{self.low:.{digits}g}, {self.high:.{digits}g}]"


def t_interval(values, confidence: float = 0.95) -> Interval:
    """Mean and ``confidence`` t-interval (Student's t, n - 1 degrees of freedom) of the finite ``values``:
    mean ± t_{(1+confidence)/2, n-1} · s / √n with s the sample standard deviation."""
    from scipy import stats

    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    n = len(x)
    if n == 0:
        return Interval(math.nan, math.nan, math.nan, 0)
    mean = float(x.mean())
    if n == 1:
        return Interval(mean, math.nan, math.nan, 1)
    half = float(stats.t.ppf((1 + confidence) / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return Interval(mean, mean - half, mean + half, n)


def _finite(row: dict, key: str) -> float | None:
    value = row.get(key)
    return value if isinstance(value, float) and math.isfinite(value) else None


def value_at(rows: list[dict], x_key: str, x: float, metric: str, smooth: int = 1) -> float:
    """The mean of the last ``smooth`` finite ``metric`` values of the rows with ``x_key`` <= ``x``; NaN when the
    curve ends before ``x`` (its last ``x_key`` is smaller) or has no finite value up to it."""
    if not rows or _finite(rows[-1], x_key) is None or rows[-1][x_key] < x:
        return math.nan
    values = [v for r in rows if (_finite(r, x_key) or math.inf) <= x and (v := _finite(r, metric)) is not None]
    return float(np.mean(values[-smooth:])) if values else math.nan


def final_value(rows: list[dict], metric: str, smooth: int = 1) -> float:
    """The mean of the last ``smooth`` finite ``metric`` values of a curve (NaN without any)."""
    values = [v for r in rows if (v := _finite(r, metric)) is not None]
    return float(np.mean(values[-smooth:])) if values else math.nan


def steps_to_reach(rows: list[dict], metric: str, target: float, smooth: int = 1) -> float:
    """The first ``env_steps`` at which the mean of the last ``smooth`` finite ``metric`` values is >= ``target``
    (NaN if the curve never gets there)."""
    values = []
    for row in rows:
        v = _finite(row, metric)
        if v is None:
            continue
        values.append(v)
        if np.mean(values[-smooth:]) >= target:
            return row["env_steps"]
    return math.nan


def read_curve(run_dir) -> list[dict]:
    """The rows of a run's ``progress.csv``: numbers as float (NaN for an empty cell), other text as it is."""
    path = Path(run_dir) / CSV_LOG
    if not path.is_file():
        return []
    rows = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            out = {}
            for key, text in row.items():
                try:
                    out[key] = float(text) if text not in (None, "") else math.nan
                except ValueError:
                    out[key] = text
            rows.append(out)
    return rows


def read_test_rounds(run_dir) -> list[dict]:
    """The deterministic test rounds of a run's ``returns.npz`` (``train --eval-every-episodes``) as rows:
    ``env_steps`` and ``wall_time`` of the round, ``test:return`` (mean return) and ``test:head_above_water``
    (fraction of steps with the head above water); [] without rounds."""
    path = Path(run_dir) / RETURNS_NPZ
    if not path.is_file():
        return []
    try:
        with np.load(path) as data:
            d = {k: data[k] for k in data.files}
        rows = []
        for label, ret, head in zip(d["round_episode"], d["round_return_mean"], d["round_head_above_water"]):
            episodes = d["test_episode"] == label
            rows.append({"env_steps": float(d["test_env_steps"][episodes].max()),
                         "wall_time": float(d["test_wall_time"][episodes].max()),
                         f"{TEST_PREFIX}return": float(ret), f"{TEST_PREFIX}head_above_water": float(head)})
    except (OSError, ValueError, KeyError) as exc:
        raise ReportError(f"{path} cannot be read: {type(exc).__name__}: {exc}") from None
    return rows


@dataclass
class Trial:
    """One trial of a sweep: its parameters, seed, status, learning curve and test rounds."""

    name: str
    params: dict
    seed: int | str
    status: str
    rows: list[dict] = field(default_factory=list)
    test_rows: list[dict] = field(default_factory=list)

    @property
    def config(self) -> str:
        """Its configuration: the parameters other than ``seed`` (``all`` when there are none)."""
        return ",".join(f"{k}={v}" for k, v in self.params.items() if k != "seed") or "all"


def _seed(record: dict) -> int | str:
    """The --seed of a trial's train command (train's default 1 without one; as written if not an integer: that
    trial failed)."""
    command, seed = record.get("command", []), "1"
    for i, arg in enumerate(command):
        if arg == "--seed" and i + 1 < len(command):
            seed = command[i + 1]
        elif arg.startswith("--seed="):
            seed = arg.split("=", 1)[1]
    try:
        return int(seed)
    except ValueError:
        return seed


def load_trials(sweep_dir) -> list[Trial]:
    """Every trial directory of ``sweep_dir`` (one holding ``sweep_trial.json``), by name."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise ReportError(f"{sweep_dir} is not a directory")
    trials = []
    for path in sorted(sweep_dir.glob(f"*/{TRIAL_RECORD}")):
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ReportError(f"{path} cannot be read: {exc}") from None
        trials.append(Trial(path.parent.name, record.get("params", {}), _seed(record), record.get("status", "?"),
                            read_curve(path.parent), read_test_rounds(path.parent)))
    if not trials:
        raise ReportError(f"{sweep_dir} holds no trial (no */{TRIAL_RECORD}): is it a sweep directory?")
    return trials


def configurations(trials: list[Trial]) -> dict[str, list[Trial]]:
    """``{configuration: its finished trials by seed}``."""
    groups: dict[str, list[Trial]] = {}
    for trial in trials:
        if trial.status == "done":
            groups.setdefault(trial.config, []).append(trial)
    return {k: sorted(v, key=lambda t: t.seed) for k, v in groups.items()}


def default_points(trials: list[Trial], x_key: str, count: int = 4) -> list[float]:
    """``count`` evenly spaced points up to the end of the shortest curve (so that every trial has a value)."""
    ends = [t.rows[-1][x_key] for t in trials if t.rows and _finite(t.rows[-1], x_key) is not None]
    if not ends:
        return []
    end = min(ends)
    return [end * (i + 1) / count for i in range(count)]


def point_table(groups: dict[str, list[Trial]], x_key: str, points, metric: str, smooth: int,
                confidence: float) -> list[dict]:
    """One row per configuration and point: ``config``, ``axis``, ``at``, the ``Interval`` and the per-seed
    values."""
    out = []
    for config, trials in groups.items():
        for x in points:
            values = {t.seed: value_at(t.rows, x_key, x, metric, smooth) for t in trials}
            out.append(dict(config=config, axis=x_key, at=x, interval=t_interval(values.values(), confidence),
                            values=values))
    return out


def baseline_table(groups: dict[str, list[Trial]], baseline: str, metric: str, smooth: int,
                   confidence: float) -> tuple[str, list[dict], list[dict]]:
    """``(baseline configuration, per-seed rows, per-configuration summaries)`` of the env steps each
    configuration takes to reach the baseline's final score of the same seed, and the ratio."""
    key, sep, value = baseline.partition("=")
    if not sep:
        raise ReportError(f"--baseline {baseline!r}: expected KEY=VALUE, e.g. algo=ppo")
    key = key.strip().lstrip("-").replace("_", "-")
    matches = [c for c, ts in groups.items() if str(ts[0].params.get(key)) == value.strip()]
    if len(matches) != 1:
        raise ReportError(f"--baseline {baseline!r} matches {len(matches)} configurations "
                          f"({', '.join(matches) or 'none'}) of {', '.join(groups)}; it must pick exactly one")
    base = {t.seed: t for t in groups[matches[0]]}
    rows, summaries = [], []
    for config, trials in groups.items():
        if config == matches[0]:
            continue
        per_seed = []
        for trial in trials:
            if trial.seed not in base:
                continue
            ref = base[trial.seed]
            target = final_value(ref.rows, metric, smooth)
            base_steps = ref.rows[-1]["env_steps"] if ref.rows else math.nan
            steps = steps_to_reach(trial.rows, metric, target, smooth) if math.isfinite(target) else math.nan
            row = dict(config=config, seed=trial.seed, baseline_final=target, baseline_steps=base_steps,
                       steps=steps, ratio=base_steps / steps if math.isfinite(steps) and steps > 0 else math.nan)
            per_seed.append(row)
        rows += per_seed
        summaries.append(dict(config=config, seeds=len(per_seed),
                              reached=sum(math.isfinite(r["steps"]) for r in per_seed),
                              steps=t_interval([r["steps"] for r in per_seed], confidence),
                              ratio=t_interval([r["ratio"] for r in per_seed], confidence)))
    return matches[0], rows, summaries


def _markdown_points(table: list[dict], points, x_label: str, metric: str, confidence: float) -> list[str]:
    pct = f"{100 * confidence:g} %"
    head = [f"### {metric} at fixed {x_label} (mean [{pct} t-interval] over seeds)", "",
            "| configuration | seeds | " + " | ".join(_fmt_point(p, x_label) for p in points) + " |",
            "|---|---|" + "---|" * len(points)]
    lines = []
    for config in dict.fromkeys(r["config"] for r in table):
        cells = [r for r in table if r["config"] == config]
        seeds = len(cells[0]["values"])
        lines.append(f"| {config} | {seeds} | " + " | ".join(_cell(c["interval"], seeds) for c in cells) + " |")
    return head + lines + [""]


def _cell(interval: Interval, seeds: int) -> str:
    """An interval, with the number of seeds it rests on when some have no value at the point."""
    text = interval.format()
    return f"{text} (n={interval.n})" if 1 < interval.n < seeds else text


def _steps_text(steps: float) -> str:
    return f"{steps:.0f}" if math.isfinite(steps) else "not reached"


def _fmt_point(x: float, x_label: str) -> str:
    return f"{x:.0f}" if x_label == "env steps" else f"{x:.4g} s"


def report(sweep_dir, metric: str = "episode_return", steps=(), wall=(), smooth: int = 1, baseline: str | None = None,
           confidence: float = 0.95) -> dict[str, Path]:
    """Write ``report.md``, ``report.csv`` and ``report.png`` of the sweep in ``sweep_dir`` and print the
    markdown; returns their paths. ``ReportError`` for a directory without finished trials or an unknown
    metric."""
    sweep_dir = Path(sweep_dir)
    if smooth < 1:
        raise ReportError(f"--smooth must be >= 1, got {smooth}")
    if not 0 < confidence < 1:
        raise ReportError(f"--confidence must be in (0, 1), got {confidence}")
    trials = load_trials(sweep_dir)
    if metric.startswith(TEST_PREFIX):          # the curve of the test rounds instead of progress.csv
        trials = [dataclasses.replace(t, rows=t.test_rows) for t in trials]
    groups = configurations(trials)
    done = [t for ts in groups.values() for t in ts]
    if not done:
        raise ReportError(f"{sweep_dir}: no trial has finished ({', '.join(f'{t.name}: {t.status}' for t in trials)})")
    missing = [t.name for t in done if not any(metric in r for r in t.rows)]
    if missing:
        columns = sorted({k for t in done for r in t.rows for k in r})
        where = "the test rounds of returns.npz (train --eval-every-episodes)" if metric.startswith(TEST_PREFIX) \
            else "progress.csv"
        raise ReportError(f"metric {metric!r} is not in {where} of {', '.join(missing)} "
                          f"(there: {', '.join(columns) or 'nothing'})")
    steps = list(steps) or [round(x) for x in default_points(done, "env_steps")]
    wall = list(wall) or default_points(done, "wall_time")
    by_steps = point_table(groups, "env_steps", steps, metric, smooth, confidence)
    by_wall = point_table(groups, "wall_time", wall, metric, smooth, confidence)

    md = [f"## Sweep {sweep_dir.name}: {metric}", "",
          (f"{len(done)} finished trials in {len(groups)} configurations; the metric at a point is the mean of the "
           f"last {smooth} logged value{'s' if smooth > 1 else ''} up to it."), ""]
    others = [f"{t.name} ({t.status})" for t in trials if t.status != "done"]
    if others:
        md += [f"Not included (not finished): {', '.join(others)}.", ""]
    md += _markdown_points(by_steps, steps, "env steps", metric, confidence)
    md += _markdown_points(by_wall, wall, "wall-clock", metric, confidence)
    csv_rows = [dict(table="points", config=r["config"], axis=r["axis"], at=r["at"], n=r["interval"].n,
                     mean=r["interval"].mean, low=r["interval"].low, high=r["interval"].high,
                     values=";".join(f"{s}:{v:.6g}" for s, v in r["values"].items())) for r in by_steps + by_wall]
    if baseline:
        base, per_seed, summaries = baseline_table(groups, baseline, metric, smooth, confidence)
        pct = f"{100 * confidence:g} %"
        md += [f"### env steps to the final {metric} of {base}, per seed", "",
               "| configuration | seed | baseline final | baseline env steps | env steps to reach it | ratio |",
               "|---|---|---|---|---|---|"]
        md += [f"| {r['config']} | {r['seed']} | {r['baseline_final']:.4g} | {r['baseline_steps']:.0f} | "
               f"{_steps_text(r['steps'])} | "
               f"{r['ratio']:.3g} |" for r in per_seed]
        md += ["", f"| configuration | seeds reaching it | env steps (mean [{pct}]) | ratio (mean [{pct}]) |",
               "|---|---|---|---|"]
        md += [f"| {s['config']} | {s['reached']}/{s['seeds']} | {s['steps'].format()} | {s['ratio'].format(3)} |"
               for s in summaries]
        md += ["", "The intervals are over the seeds that reached the score.", ""]
        csv_rows += [dict(table="baseline", config=r["config"], axis="seed", at=r["seed"], n=1, mean=r["ratio"],
                          low=math.nan, high=math.nan,
                          values=f"baseline_final:{r['baseline_final']:.6g};baseline_steps:{r['baseline_steps']:.0f};"
                                 f"steps:{r['steps']:.0f}") for r in per_seed]
        csv_rows += [dict(table="baseline_ratio", config=s["config"], axis="ratio", at=math.nan, n=s["ratio"].n,
                          mean=s["ratio"].mean, low=s["ratio"].low, high=s["ratio"].high,
                          values=f"reached:{s['reached']}/{s['seeds']}") for s in summaries]
    paths = {"md": sweep_dir / REPORT_MD, "csv": sweep_dir / REPORT_CSV, "png": sweep_dir / REPORT_PNG}
    paths["md"].write_text("\n".join(md))
    with open(paths["csv"], "w", newline="") as f:
        writer = csv.DictWriter(f, ["table", "config", "axis", "at", "n", "mean", "low", "high", "values"])
        writer.writeheader()
        writer.writerows(csv_rows)
    plot(groups, metric, smooth, confidence, paths["png"])
    print("\n".join(md))
    print(f"report: {paths['md']}, {paths['csv']}, {paths['png']}")
    return paths


def plot(groups: dict[str, list[Trial]], metric: str, smooth: int, confidence: float, path: Path) -> Path:
    """Mean and t-interval band over seeds of each configuration, against env steps and against wall-clock, over
    the range where every seed of the configuration has a value."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2))
    FigureCanvasAgg(fig)
    for ax, x_key, label in zip(fig.subplots(1, 2), ("env_steps", "wall_time"), ("env steps", "wall-clock (s)")):
        for i, (config, trials) in enumerate(groups.items()):
            starts = [t.rows[0][x_key] for t in trials if t.rows]
            points = default_points(trials, x_key, count=60)
            xs = [x for x in points if x >= max(starts, default=math.inf)]
            if not xs:
                continue
            stats = [t_interval([value_at(t.rows, x_key, x, metric, smooth) for t in trials], confidence) for x in xs]
            means = np.array([s.mean for s in stats])
            ax.plot(xs, means, color=f"C{i % 10}", label=f"{config} (n={len(trials)})")
            low, high = np.array([s.low for s in stats]), np.array([s.high for s in stats])
            if np.isfinite(low).any():
                ax.fill_between(xs, low, high, color=f"C{i % 10}", alpha=0.2, linewidth=0)
        ax.set_xlabel(label)
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
    for ax in fig.axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.suptitle(f"{metric}: mean and {100 * confidence:g} % t-interval over seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
