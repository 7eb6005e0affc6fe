"""Taichi runtime set-up: the user picks arch, precision and threads; nothing runs at import.

``init()`` is idempotent for the same settings and re-initialises Taichi (invalidating every field made
before) when the settings change. Kernels are compiled once per settings and kept in Taichi's offline
cache, so a second run of the same program does not recompile.
"""
from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass

import numpy as np
import taichi as ti

PRECISIONS = {"float32": ti.f32, "float64": ti.f64}
# Taichi's offline cache deletes a quarter of its files (least recently used) whenever it outgrows its limit,
# 100 MB by default. This project's kernels filled that (3519 files, 97 MB on the development machine after the
# tests, training and benchmarks), and then the humanoid's adjoint kernels compiled again: 195 s instead of 16 s
# from the cache for the first differentiable step.
OFFLINE_CACHE_MAX_BYTES = 1 << 30      # 1 GiB (Taichi stores the limit as a C int)
ARCHS = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan, "metal": ti.metal, "gpu": ti.gpu}
CPU_BACKENDS = ("x64", "arm64")


class ArchUnavailable(RuntimeError):
    """The requested Taichi backend is not usable here (no such GPU, or torch cannot share its device)."""


@dataclass(frozen=True)
class RuntimeConfig:
    """Settings Taichi was initialised with."""

    arch: str = "cpu"
    precision: str = "float32"
    num_threads: int | None = None
    ad_stack_size: int = 64
    debug: bool = False


_current: RuntimeConfig | None = None
_backend: str | None = None
_generation = 0


def init(arch: str = "cpu", precision: str = "float32", num_threads: int | None = None,
         ad_stack_size: int = 64, debug: bool = False) -> RuntimeConfig:
    """Initialise Taichi for taichi_swim.

    arch: "cpu" (default), "cuda", "gpu", "vulkan" or "metal". precision: "float32" or "float64".
    num_threads: CPU worker threads (None = all cores).

    Raises ``ArchUnavailable`` (Taichi left uninitialised) when a GPU arch is asked for and Taichi finds none (it
    would fall back to the CPU), or when Taichi runs on CUDA and torch has no CUDA (the simulator's torch tensors
    live on Taichi's device).
    """
    global _current, _backend, _generation
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
    if arch not in ARCHS:
        raise ValueError(f"arch must be one of {sorted(ARCHS)}, got {arch!r}")
    if num_threads is not None and (not isinstance(num_threads, int) or num_threads < 1):
        raise ValueError(f"num_threads must be a positive integer or None, got {num_threads!r}")
    config = RuntimeConfig(arch, precision, num_threads, ad_stack_size, debug)
    if config == _current:
        return config
    if _current is not None:
        ti.reset()
    kwargs = dict(arch=ARCHS[arch], default_fp=PRECISIONS[precision], default_ip=ti.i32,
                  offline_cache=True, offline_cache_max_size_of_files=OFFLINE_CACHE_MAX_BYTES,
                  ad_stack_size=ad_stack_size, debug=debug,
                  log_level=os.environ.get("TAICHI_SWIM_LOG", "warn"))
    if num_threads is not None:
        kwargs["cpu_max_num_threads"] = num_threads
    ti.init(**kwargs)
    _generation += 1
    backend = ti.lang.impl.current_cfg().arch.name
    problem = None
    if arch != "cpu" and backend in CPU_BACKENDS:
        problem = f"arch {arch!r}: Taichi finds no usable {arch} device on this machine (it fell back to the CPU)"
    elif backend == "cuda":
        import torch

        if not torch.cuda.is_available():
            problem = (f"arch {arch!r}: Taichi runs on CUDA but torch {torch.__version__} has no CUDA device; the "
                       "simulator's tensors live on Taichi's device: install a CUDA build of torch")
    if problem is not None:
        ti.reset()
        _current, _backend = None, None
        raise ArchUnavailable(f"{problem}; use arch 'cpu'")
    _current, _backend = config, backend
    return config


@contextlib.contextmanager
def compile_settings(**settings):
    """Taichi compile settings (``ti.init`` keywords, e.g. ``advanced_optimization=False``) for the kernels
    compiled inside; launches of kernels compiled before are unaffected. Taichi's offline cache does not key on
    every setting (not on ``cache_loop_invariant_global_vars``): a kernel it holds loads as it was compiled."""
    cfg = ti.lang.impl.current_cfg()
    previous = {name: getattr(cfg, name) for name in settings}
    for name, value in settings.items():
        setattr(cfg, name, value)
    try:
        yield
    finally:
        for name, value in previous.items():
            setattr(cfg, name, value)


def adjoint_compile():
    """``compile_settings`` without Taichi's advanced IR optimisations (whole-kernel CSE and the iterated
    simplification passes), which more than double some adjoint kernels' compile time for little run-time gain
    (``kernels.dynamics.LIGHT_ADJOINTS``)."""
    return compile_settings(advanced_optimization=False)


def ensure_init(**kwargs) -> RuntimeConfig:
    """Initialise with defaults (or ``kwargs``) unless taichi_swim already initialised Taichi."""
    if _current is None:
        return init(**kwargs)
    return _current


def current() -> RuntimeConfig | None:
    """The active settings, or None before ``init``."""
    return _current


def backend() -> str:
    """The Taichi backend running the kernels ("x64", "arm64", "cuda", "vulkan", "metal", ...)."""
    ensure_init()
    return _backend


def torch_device() -> str:
    """The torch device of arrays shared with the kernels: "cuda" when Taichi runs on CUDA, else "cpu"."""
    return "cuda" if backend() == "cuda" else "cpu"


def generation() -> int:
    """Counter bumped by every (re-)initialisation; objects holding fields compare it to detect staleness."""
    return _generation


def serial_loops() -> bool:
    """True when kernels should run their env loops on the calling thread: the CPU backend with one thread.

    Taichi hands every parallel loop to its thread pool, even with one worker: two context switches per launch
    (~35 µs measured) and, with several taichi_swim processes on the same cores, waits on each other's threads.
    Kernels on the stepping path pass this to ``ti.loop_config(serialize=...)``.
    """
    config = ensure_init()
    return config.arch == "cpu" and config.num_threads == 1


def real():
    """The Taichi float type of the active precision."""
    return PRECISIONS[ensure_init().precision]


def numpy_real():
    """The numpy float type of the active precision (np.float32 or np.float64)."""
    return np.float64 if ensure_init().precision == "float64" else np.float32
