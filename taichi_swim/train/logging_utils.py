"""Run outputs: console tee (``console_output.log``), CSV (``progress.csv``), TensorBoard (``tb/``), learning
curve (``learning_curve.png``), a tqdm progress bar with FPS and ETA, and videos of the policy (``record_video``)."""
from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path

from tqdm import tqdm

CONSOLE_LOG, CSV_LOG, CURVE_PNG, TB_DIR = "console_output.log", "progress.csv", "learning_curve.png", "tb"


class Tee:
    """File-like object writing to a stream and to a log file."""

    def __init__(self, stream, file):
        self.stream, self.file = stream, file

    def write(self, text: str) -> int:
        self.stream.write(text)
        self.file.write(text)
        self.file.flush()
        return len(text)

    def flush(self) -> None:
        self.stream.flush()
        self.file.flush()

    def isatty(self) -> bool:
        return self.stream.isatty()

    def __getattr__(self, name):
        return getattr(self.stream, name)


class RunLogger:
    """Logs one training run to ``save_dir``; use as a context manager (restores stdout/stderr on exit).

    While open, everything written to stdout/stderr is also appended to ``console_output.log``. ``log(metrics)``
    appends a CSV row (columns grow as new keys appear), writes TensorBoard scalars at step ``env_steps`` and
    advances the progress bar. With ``start_step > 0`` (resume) CSV rows past ``start_step`` are dropped, logs are
    appended and wall time continues.
    """

    def __init__(self, save_dir, total_steps: int, start_step: int = 0, log_interval: int = 1,
                 progress: bool = True, tensorboard: bool = True):
        self.dir = Path(save_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.log_interval = log_interval
        self.rows: list[dict] = []
        self.columns: list[str] = []
        csv_path = self.dir / CSV_LOG
        if start_step > 0 and csv_path.exists():
            with open(csv_path, newline="") as f:
                reader = csv.DictReader(f)
                self.columns = list(reader.fieldnames or [])
                self.rows = [r for r in reader if _float(r.get("env_steps")) <= start_step]
        self._write_csv()
        self.wall_offset = max((_float(r.get("wall_time")) for r in self.rows), default=0.0)
        if math.isnan(self.wall_offset):
            self.wall_offset = 0.0
        self.t0 = time.perf_counter()
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter
            self.writer = SummaryWriter(str(self.dir / TB_DIR), purge_step=start_step + 1 if start_step > 0 else None)
        self._stdout, self._stderr = sys.stdout, sys.stderr
        self.bar = tqdm(total=total_steps, initial=min(start_step, total_steps), unit="step", unit_scale=True,
                        dynamic_ncols=True, file=self._stderr, disable=not progress, smoothing=0.1)
        self._console = open(self.dir / CONSOLE_LOG, "a" if start_step > 0 else "w", encoding="utf-8")
        sys.stdout, sys.stderr = Tee(self._stdout, self._console), Tee(self._stderr, self._console)

    def print(self, message: str) -> None:
        """Print above the progress bar (to the console and ``console_output.log``)."""
        tqdm.write(message, file=sys.stdout)

    @property
    def wall_time(self) -> float:
        return self.wall_offset + time.perf_counter() - self.t0

    def log(self, metrics: dict) -> None:
        """Record one iteration's metrics (needs ``env_steps``; numbers go to TensorBoard; lists, such as the
        per-episode ``episode_returns``, are left out)."""
        row = {k: v for k, v in metrics.items() if not isinstance(v, (list, tuple))}
        row["wall_time"] = round(self.wall_time, 3)
        new = [k for k in row if k not in self.columns]
        self.rows.append(row)
        if new:
            self.columns += new
            self._write_csv()
        else:
            with open(self.dir / CSV_LOG, "a", newline="") as f:
                csv.DictWriter(f, self.columns).writerow(row)
        step = int(row["env_steps"])
        if self.writer is not None:
            for key, value in row.items():
                if isinstance(value, (int, float)) and not isinstance(value, bool) and key != "env_steps":
                    self.writer.add_scalar(f"train/{key}", value, step)
        self.bar.update(max(0, min(step, self.bar.total) - self.bar.n))
        self.bar.set_postfix(fps=f"{row.get('fps', float('nan')):.0f}", ret=f"{row.get('episode_return', float('nan')):.3g}",
                             refresh=False)
        if int(row.get("iteration", 0)) % self.log_interval == 0:
            self.print(format_metrics(row))

    def _write_csv(self) -> None:
        with open(self.dir / CSV_LOG, "w", newline="") as f:
            writer = csv.DictWriter(f, self.columns)
            writer.writeheader()
            writer.writerows(self.rows)

    def plot(self) -> Path:
        """Write ``learning_curve.png``: episode return (and reward terms) against env steps."""
        return plot_learning_curve(self.rows, self.dir / CURVE_PNG)

    def close(self) -> None:
        self.bar.close()
        if self.writer is not None:
            self.writer.close()
        sys.stdout, sys.stderr = self._stdout, self._stderr
        self._console.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _float(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


def format_metrics(row: dict) -> str:
    """One console line per iteration."""
    keys = ("episode_return", "fps", "policy_loss", "value_loss", "actor_loss", "critic_loss", "actor_grad_norm", "lr")
    parts = [f"[{row.get('algo', '?')}] it {row.get('iteration')} steps {row.get('env_steps')}"]
    parts += [f"{k} {_float(row[k]):.4g}" for k in keys if k in row]
    return " | ".join(parts)


def plot_learning_curve(rows: list[dict], path) -> Path:
    """Matplotlib (Agg, no pyplot) plot of ``episode_return`` and ``reward_*`` columns against ``env_steps``;
    a dashed line marks where the algorithm changes (hybrid hand-over)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    fig = Figure(figsize=(10, 4))
    FigureCanvasAgg(fig)
    ax_ret, ax_terms = fig.subplots(1, 2)
    terms = sorted({k for r in rows for k in r if k.startswith("reward_")})
    for ax, keys, title in ((ax_ret, ["episode_return"], "episode return"), (ax_terms, terms, "reward terms (per step)")):
        for key in keys:
            pts = [(_float(r.get("env_steps")), _float(r.get(key))) for r in rows]
            pts = [(x, y) for x, y in pts if not (math.isnan(x) or math.isnan(y))]
            if pts:
                ax.plot(*zip(*pts), label=key)
        for prev, row in zip(rows, rows[1:]):
            if row.get("algo") != prev.get("algo"):  # hybrid hand-over
                ax.axvline(_float(prev.get("env_steps")), color="grey", linestyle="--", linewidth=1)
        ax.set_xlabel("env steps")
        ax.set_title(title)
        if ax.lines:
            ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path
