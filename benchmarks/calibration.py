"""CPU calibration printed beside every wall-clock figure: the time of a fixed pure-Python loop.

``calibration()`` runs ``sum(i * i % 7 for i in range(5_000_000))`` three times and returns the best time in
seconds (about 0.3-0.5 s on the development machine); a figure measured on a machine where this takes twice as
long would take roughly twice as long too. ``describe()`` adds the 1-minute load average.
"""
import os
import time

LOOP = 5_000_000


def calibration(repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        sum(i * i % 7 for i in range(LOOP))
        best = min(best, time.perf_counter() - t)
    return best


def describe() -> str:
    return (f"CPU calibration: pure-Python loop of {LOOP:,} iterations {calibration():.3f} s (best of 3); "
            f"load average (1 min) {os.getloadavg()[0]:.2f}; {os.cpu_count()} cores")


if __name__ == "__main__":
    print(describe())
