"""CPU calibration printed beside every wall-clock figure: the time of a fixed pure-Python loop.

``calibration()`` runs ``sum(i * i % 7 for i in range(5_000_000))`` three times and returns the best time in
seconds (0.19 s on the fastest machine of this project's kind seen so far, 0.4-0.5 s on slow ones); a figure
measured on a machine where this takes twice as long would take roughly twice as long too. ``describe()`` adds the
1-minute load average.

The speed of these virtual machines can change within minutes, so a calibration taken before and after a long run
may not describe the run. ``CalibrationSampler`` samples the loop in a background thread during the run and times
it by that thread's CPU time, which other processes sharing the core do not inflate.
"""
import os
import statistics
import threading
import time

LOOP = 5_000_000
FASTEST = 0.19      #: the fastest calibration seen on a machine of this kind [s]
SLOW = 2 * FASTEST  #: a machine 2x slower per core than the fastest: the one wall-clock goals must hold on [s]


def _loop(n: int) -> None:
    sum(i * i % 7 for i in range(n))


def calibration(repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        _loop(LOOP)
        best = min(best, time.perf_counter() - t)
    return best


def describe() -> str:
    return (f"CPU calibration: pure-Python loop of {LOOP:,} iterations {calibration():.3f} s (best of 3); "
            f"load average (1 min) {os.getloadavg()[0]:.2f}; {os.cpu_count()} cores")


def cpu_calibration(fraction: int = 5) -> float:
    """The calibration loop's CPU time [s]: 1/``fraction`` of it run on this thread and scaled up (thread CPU
    time, so the figure is the core's speed whether or not other processes share it)."""
    t = time.thread_time()
    _loop(LOOP // fraction)
    return fraction * (time.thread_time() - t)


class CalibrationSampler:
    """``with CalibrationSampler() as s: run()``: ``cpu_calibration()`` every ``period`` s during the run, in a
    daemon thread (about 0.1 s of CPU per sample); ``s.samples`` [s], ``s.summary()`` their median and range."""

    def __init__(self, period: float = 20.0):
        self.period, self.samples = period, []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.samples.append(cpu_calibration())
            self._stop.wait(self.period)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def median(self) -> float:
        return statistics.median(self.samples)

    def summary(self) -> str:
        return (f"CPU calibration during the run: median {self.median():.3f} s, range {min(self.samples):.3f}-"
                f"{max(self.samples):.3f} s ({len(self.samples)} samples, thread CPU time)")


if __name__ == "__main__":
    print(describe())
