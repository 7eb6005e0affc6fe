"""The swimming vector env split over worker processes, one Taichi thread each.

On the CPU, Taichi's thread pool costs two context switches per kernel launch and scales poorly with a second
thread (``benchmarks/bench_step.py`` against ``bench_env.py``); one process per core with its loops on the
calling thread (``runtime.serial_loops``) scales with the cores instead. ``ProcessVectorEnv(num_envs, workers=2, **kwargs)`` gives worker ``i`` a
contiguous block of the envs, a ``SwimVectorEnv`` of its own and the seed ``seed + i``; a step sends every
worker its actions before waiting for any of them. Observations, rewards and ``info`` entries are concatenated
in env order, so the batch behaves like one ``SwimVectorEnv`` (same autoreset, ``final_obs``, reward terms).
The differentiable step is not sent step by step: SHAC runs whole windows (rollout and backward pass) inside
the workers with ``run_async`` (``taichi_swim.train.shac.shac_window_in_worker``).

``run_async(fn, args)`` / ``run_wait()`` run a function on each worker's own envs without a round trip per step
(PPO collects whole rollouts this way, ``taichi_swim.train.rollout``); the parent is free meanwhile.

A worker that dies, or does not answer within ``worker_timeout`` seconds (a hang, a SIGSTOP), raises a
``WorkerError`` naming the worker, its pid and its envs; the env is unusable afterwards. ``close()`` never waits
long: workers that do not exit when asked are killed, and all are reaped (no zombies). On Linux a worker is
also killed by the kernel when the thread that built the env ends, so a parent killed by SIGKILL leaves no workers
behind, even ones in the middle of a kernel compile (which would notice a closed pipe only when the compile ends).
"""
from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import traceback
from multiprocessing.connection import wait as wait_any
from multiprocessing.reduction import ForkingPickler

import gymnasium as gym
import numpy as np
from gymnasium.vector import VectorEnv

from .. import runtime
from .swim import SwimVectorEnv


#: seconds a worker may take to answer one command (a step, a reset, a whole rollout or SHAC window) before it
#: counts as hung; generous, since a worker's first step or window compiles its kernels
DEFAULT_TIMEOUT = 1800.0
CLOSE_GRACE = 5.0       # seconds close() waits for a worker to exit on its own before killing it
SMALL_MESSAGE = 16384   # bytes: a message this small is written to a worker's empty pipe without blocking


class WorkerError(RuntimeError):
    """An env worker died or stopped answering; the message names the worker and its envs. The
    ``ProcessVectorEnv`` is unusable afterwards (close it)."""


def split(num_envs: int, workers: int) -> list[int]:
    """Env counts of the workers: as even as possible, larger blocks first."""
    base, extra = divmod(num_envs, workers)
    return [base + (i < extra) for i in range(workers)]


PR_SET_PDEATHSIG = 1    # prctl option: the signal this process gets when its parent thread ends (Linux)


def _die_with_parent(parent_pid: int) -> None:
    """Linux: ask the kernel to SIGKILL this process when the thread that spawned it ends; exit now if the parent
    is already gone. Elsewhere nothing: the worker then exits when it next finds its pipe closed."""
    if not sys.platform.startswith("linux"):
        return
    if ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) != 0:
        return
    if os.getppid() != parent_pid:      # the parent died before the prctl took effect
        os._exit(1)


def _worker(conn, num_envs: int, kwargs: dict, arch: str, precision: str, env_class=SwimVectorEnv,
            parent_pid: int | None = None) -> None:
    """Worker loop: build the env, then answer (command, payload) messages until 'close'. With ``parent_pid``,
    the worker dies with the thread that spawned it (``_die_with_parent``).

    'run' calls ``fn(env, store, arg)`` for a payload ``(fn, arg)``; ``store`` is a dict that persists between
    runs (a policy copy, the current observation ...)."""
    if parent_pid is not None:
        _die_with_parent(parent_pid)
    for sig in (signal.SIGINT, signal.SIGTERM):         # Ctrl-C and SIGTERM are the parent's to handle; it closes us
        signal.signal(sig, signal.SIG_IGN)
    try:
        import torch

        torch.set_num_threads(1)
        runtime.init(arch, precision, num_threads=1)
        env = env_class(num_envs, **kwargs)
        conn.send(("ok", (env.single_observation_space, env.single_action_space, env.metadata)))
    except Exception as exc:  # reported to the parent, which raises it
        conn.send(("error", (exc, traceback.format_exc())))
        conn.close()
        return
    try:
        _serve(conn, env)
    except (BrokenPipeError, ConnectionResetError):     # the parent is gone while we answered
        pass
    conn.close()


def _serve(conn, env) -> None:
    """Answer the parent's messages until 'close' or until the parent is gone."""
    store: dict = {}
    while True:
        try:
            command, payload = conn.recv()
        except EOFError:            # the parent is gone
            break
        try:
            if command == "step":
                result = env.step(payload)
            elif command == "reset":
                result = env.reset(**payload)
            elif command == "render":
                result = env.render()
            elif command == "run":
                fn, arg = payload
                result = fn(env, store, arg)
            elif command == "close":
                env.close()
                conn.send(("ok", None))
                break
            else:
                raise ValueError(f"unknown worker command {command!r}")
            conn.send(("ok", result))
        except (BrokenPipeError, ConnectionResetError):
            raise
        except Exception as exc:
            conn.send(("error", (exc, traceback.format_exc())))


def merge_infos(infos: list[dict], sizes: list[int]) -> dict:
    """One vector ``info`` from the workers' ones: per-env arrays concatenated in env order.

    A key that only some workers returned (``final_obs`` when only their envs finished) is filled with zeros
    elsewhere, and its ``_key`` mask with False; nested dicts (``episode``) are merged the same way.
    """
    out = {}
    for key in dict.fromkeys(k for info in infos for k in info):
        present = [info[key] for info in infos if key in info]
        if all(isinstance(v, dict) for v in present):
            out[key] = merge_infos([info.get(key, {}) for info in infos], sizes)
            continue
        ref = np.asarray(present[0])
        parts = []
        for info, n in zip(infos, sizes):
            if key in info:
                parts.append(np.asarray(info[key]))
            else:
                parts.append(np.zeros((n, *ref.shape[1:]), dtype=ref.dtype))
        out[key] = np.concatenate(parts)
    return out


class ProcessVectorEnv(VectorEnv):
    """``num_envs`` swimming humanoids stepped by ``workers`` processes (see the module docstring).

    ``kwargs`` are ``env_class``'s (``SwimVectorEnv``: task, control mode, water ...). The workers use the arch and precision
    of ``taichi_swim.runtime`` (initialised here with defaults if needed). Errors inside a worker (an invalid
    action, a bad config value) are raised here as the same exception, with the worker's traceback attached; a
    worker that dies or does not answer a command within ``worker_timeout`` seconds (None: wait for ever; building
    the envs gets at least ``DEFAULT_TIMEOUT``) raises ``WorkerError``.
    Workers are spawned (Taichi's runtime must not be forked): build this env under ``if __name__ == "__main__":``.
    """

    def __init__(self, num_envs: int = 2, workers: int = 2, render_mode: str | None = None,
                 worker_timeout: float | None = DEFAULT_TIMEOUT, env_class=SwimVectorEnv, **kwargs):
        if not (worker_timeout is None or worker_timeout > 0):
            raise ValueError(f"worker_timeout must be > 0 seconds or None, got {worker_timeout!r}")
        self.timeout, self._failure = worker_timeout, None
        if not (isinstance(workers, (int, np.integer)) and workers >= 1):
            raise ValueError(f"workers must be a positive integer, got {workers!r}")
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= workers):
            raise ValueError(f"num_envs must be an integer >= workers ({workers}), got {num_envs!r}")
        config = runtime.ensure_init()
        self.num_envs, self.render_mode = int(num_envs), render_mode
        self.sizes = split(self.num_envs, int(workers))
        self._offsets = np.cumsum([0] + self.sizes)
        ctx = mp.get_context("spawn")          # Taichi's runtime must not be forked
        self._conns, self._procs, self._running = [], [], False
        # The kernel's parent-death signal follows the spawning thread: only a main thread outlives the env.
        parent_pid = os.getpid() if threading.current_thread() is threading.main_thread() else None
        for n in self.sizes:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, n, dict(kwargs, render_mode=render_mode),
                                                     config.arch, config.precision, env_class, parent_pid),
                               daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        try:       # building the envs compiles kernels: at least the default timeout
            replies = self._gather(None if worker_timeout is None else max(worker_timeout, DEFAULT_TIMEOUT))
        except BaseException:
            self.close()
            raise
        self.single_observation_space, self.single_action_space, metadata = replies[0]
        self.metadata = dict(metadata)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)

    @property
    def workers(self) -> int:
        return len(self._conns)

    def _describe(self, i: int) -> str:
        lo, hi = int(self._offsets[i]), int(self._offsets[i + 1])
        return f"env worker {i} of {self.workers} (pid {self._procs[i].pid}, envs {lo}..{hi - 1})"

    def _fail(self, message: str):
        """Record the failure (every later call raises it too) and raise it as a ``WorkerError``."""
        self._failure = message
        self._running = False
        raise WorkerError(message)

    def _dead(self, i: int) -> str:
        proc = self._procs[i]
        proc.join(timeout=1.0)
        code = proc.exitcode
        how = (f"was killed by {signal.Signals(-code).name}" if code is not None and code < 0 else
               f"exited with status {code}" if code is not None else "closed its pipe")
        return (f"{self._describe(i)} died: it {how} (its output, if any, is above; workers are spawned, so a "
                "script that builds a ProcessVectorEnv must do so under `if __name__ == \"__main__\":`)")

    def _gather(self, timeout: float | None = -1.0) -> list:
        """Replies of every worker, in order; a worker's error is raised after all replies are in. A worker that
        dies, or gives no answer within ``timeout`` seconds (default ``self.timeout``), raises a ``WorkerError``
        naming it and its envs."""
        timeout = self.timeout if timeout == -1.0 else timeout
        deadline = None if timeout is None else time.monotonic() + timeout
        replies, waiting = [None] * self.workers, set(range(self.workers))
        while waiting:
            left = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            handles = {self._conns[i]: i for i in waiting} | {self._procs[i].sentinel: i for i in waiting}
            ready = wait_any(list(handles), timeout=left)
            if not ready:
                hung = ", ".join(self._describe(i) for i in sorted(waiting))
                self._fail(f"{hung}: no answer within {timeout:g} s (hung or stopped?); raise the "
                           "ProcessVectorEnv's worker_timeout if its work takes longer")
            for handle in ready:
                i = handles[handle]
                if i not in waiting:
                    continue
                conn = self._conns[i]
                if handle is not conn and not conn.poll():
                    self._fail(self._dead(i))
                try:
                    replies[i] = conn.recv()
                except (EOFError, OSError):
                    self._fail(self._dead(i))
                waiting.discard(i)
        error = next(((i, *payload) for i, (status, payload) in enumerate(replies) if status == "error"), None)
        if error is not None:
            i, exc, trace = error
            if hasattr(exc, "add_note"):
                exc.add_note(f"(raised in env worker {i} of {self.workers}:\n{trace})")
            raise exc
        return [payload for _, payload in replies]

    def _broadcast(self, command: str, payloads) -> list:
        self._send(command, payloads)
        return self._gather()

    def _send(self, command: str, payloads) -> None:
        if self._failure is not None:
            raise WorkerError(f"ProcessVectorEnv is unusable: {self._failure}")
        if self._running:
            raise RuntimeError(f"ProcessVectorEnv: cannot {command} while a run_async is in flight; call run_wait() first")
        payloads = list(payloads)
        for i, proc in enumerate(self._procs):
            if not proc.is_alive():
                self._fail(self._dead(i))
        # A message that fits the pipe's buffer is written at once: the worker has read every earlier one (each
        # command waits for its reply), so the buffer is empty. A large one blocks in send until the worker reads
        # it: send those from threads, so that a hung worker cannot block us beyond the timeout. (A thread for every
        # message made the bar env's step at 64 envs 1.45x slower: benchmarks/README.md, bench_bar.py.)
        messages = [ForkingPickler.dumps((command, payload)) for payload in payloads]
        errors = [None] * self.workers

        def send(i):
            try:
                self._conns[i].send_bytes(messages[i])
            except (BrokenPipeError, ConnectionResetError, OSError) as exc:
                errors[i] = exc
        large = {i for i, m in enumerate(messages) if len(m) > SMALL_MESSAGE}
        for i in set(range(self.workers)) - large:
            send(i)
        threads = {i: threading.Thread(target=send, args=(i,), daemon=True) for i in sorted(large)}
        for t in threads.values():
            t.start()
        deadline = None if self.timeout is None else time.monotonic() + self.timeout
        for i, t in threads.items():
            t.join(None if deadline is None else max(deadline - time.monotonic(), 0.0))
            if t.is_alive():
                self._fail(f"{self._describe(i)}: does not read its messages within {self.timeout:g} s "
                           "(hung or stopped?)")
        for i in range(self.workers):
            if errors[i] is not None:
                self._fail(self._dead(i))

    def run_async(self, fn, args: list) -> None:
        """Start ``fn(env, store, args[i])`` in worker ``i`` on its ``SwimVectorEnv`` and return at once.

        ``fn`` must be a module-level function (it is pickled by name); ``store`` is the worker's dict that
        persists between runs. Until ``run_wait`` no other command may be sent."""
        if len(args) != self.workers:
            raise ValueError(f"run_async needs one argument per worker ({self.workers}), got {len(args)}")
        self._send("run", [(fn, arg) for arg in args])
        self._running = True

    def run_wait(self) -> list:
        """Results of the ``run_async`` in flight, in worker order (a worker's exception is raised here)."""
        if not self._running:
            raise RuntimeError("ProcessVectorEnv.run_wait: no run_async in flight")
        self._running = False
        return self._gather()

    @property
    def running(self) -> bool:
        """Whether a ``run_async`` awaits its ``run_wait``."""
        return self._running

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        seeds = [None if seed is None else seed + i for i in range(self.workers)]
        replies = self._broadcast("reset", [dict(seed=s, options=options) for s in seeds])
        obs = np.concatenate([r[0] for r in replies])
        return obs, merge_infos([r[1] for r in replies], self.sizes)

    def step(self, actions):
        a = np.asarray(actions).reshape(self.num_envs, -1)
        blocks = [a[lo:hi] for lo, hi in zip(self._offsets[:-1], self._offsets[1:])]
        replies = self._broadcast("step", blocks)
        obs, reward, terminated, truncated = (np.concatenate([r[k] for r in replies]) for k in range(4))
        return obs, reward, terminated, truncated, merge_infos([r[4] for r in replies], self.sizes)

    def render(self):
        """Worker 0's ``render()`` (its first env)."""
        if self._running:
            raise RuntimeError("ProcessVectorEnv: cannot render while a run_async is in flight; call run_wait() first")
        if self._failure is not None:
            raise WorkerError(f"ProcessVectorEnv is unusable: {self._failure}")
        try:
            self._conns[0].send(("render", None))
        except (BrokenPipeError, ConnectionResetError, OSError):
            self._fail(self._dead(0))
        if not self._conns[0].poll(self.timeout):
            self._fail(f"{self._describe(0)}: no answer within {self.timeout:g} s (hung or stopped?)")
        try:
            status, payload = self._conns[0].recv()
        except (EOFError, OSError):
            self._fail(self._dead(0))
        if status == "error":
            raise payload[0]
        return payload

    def close(self, **kwargs):
        """Stop the workers. Never blocks for long: a worker that does not exit within ``CLOSE_GRACE`` seconds
        of being asked (hung, stopped, busy with a run in flight) is killed; every worker is reaped."""
        if not getattr(self, "_procs", None):
            return
        self._running = False
        deadline = time.monotonic() + CLOSE_GRACE
        if self._failure is None:
            closing = [threading.Thread(target=_send_quietly, args=(conn, ("close", None)), daemon=True)
                       for conn in self._conns]
            for t in closing:
                t.start()
            for t in closing:
                t.join(max(deadline - time.monotonic(), 0.0))
        for proc in self._procs:
            proc.join(timeout=max(deadline - time.monotonic(), 0.0))
            if proc.is_alive():
                proc.kill()          # SIGKILL also ends a stopped process
            proc.join(timeout=5.0)
        for conn in self._conns:
            conn.close()
        self._conns, self._procs = [], []

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def _send_quietly(conn, message) -> None:
    try:
        conn.send(message)
    except (BrokenPipeError, ConnectionResetError, OSError):
        pass


def make_vector_env(num_envs: int = 1, workers: int = 1, **kwargs):
    """``gymnasium.make_vec``'s vector entry point: ``SwimVectorEnv`` for ``workers=1``, else ``ProcessVectorEnv``
    (``worker_timeout`` applies to the latter only)."""
    if workers == 1:
        kwargs.pop("worker_timeout", None)
        return SwimVectorEnv(num_envs, **kwargs)
    return ProcessVectorEnv(num_envs, workers, **kwargs)


def make_bar_vector_env(num_envs: int = 1, workers: int = 1, **kwargs):
    """The high bar's vector entry point: ``BarVectorEnv``, or ``ProcessVectorEnv`` of them."""
    from .bar import BarVectorEnv

    if workers == 1:
        kwargs.pop("worker_timeout", None)
        return BarVectorEnv(num_envs, **kwargs)
    return ProcessVectorEnv(num_envs, workers, env_class=BarVectorEnv, **kwargs)
