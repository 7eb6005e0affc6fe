"""Reuse of compiled simulators within a process.

Taichi compiles a data-oriented kernel once per object instance, so building a second, identical simulator
would compile every kernel again (tens of seconds). ``acquire`` hands out a free simulator of the same
configuration instead; ``release`` (called by the envs' ``close`` and finalizers) returns it to the pool.
"""
from __future__ import annotations

import dataclasses
import weakref

from .. import runtime
from .articulation import Grips, Model, SimParams
from .dynamics import Simulator
from .water import WaterConfig, WaterGrid

_free: dict[tuple, list[Simulator]] = {}


def _key(spec_name, params: SimParams, num_envs, time_len, water: WaterConfig | None, requires_grad, grips):
    p = dataclasses.astuple(params)
    return (spec_name, p, int(num_envs), int(time_len), water, bool(requires_grad), grips is not None,
            runtime.generation())


def acquire(spec, params: SimParams, num_envs: int, time_len: int, water: WaterConfig | None = None,
            requires_grad: bool = False, owner=None, grips: Grips | None = None) -> Simulator:
    """A simulator of this configuration, reset to the reference pose (reused when one is free).

    ``spec`` (and ``grips``) must be the same model for the same ``spec.name`` (masses may differ: they are
    reloaded).
    If ``owner`` is given the simulator is released automatically when the owner is garbage-collected.
    """
    key = _key(spec.name, params, num_envs, time_len, water, requires_grad, grips)
    free = _free.setdefault(key, [])
    if free:
        sim = free.pop()
        sim.model.reload_inertia(spec)
        sim.model.mass_scale[None] = 1.0
        if sim.water is not None:
            sim.water.reset()
            sim.water.reset_drag()
        sim.reset_all()
    else:
        runtime.ensure_init()
        model = Model(spec, dataclasses.replace(params), requires_grad=requires_grad, grips=grips)
        grid = None if water is None else WaterGrid(water, num_envs, time_len, requires_grad=requires_grad)
        sim = Simulator(model, num_envs, time_len=time_len, water=grid, requires_grad=requires_grad)
    sim._pool_key = key
    sim._lease = object()
    if owner is not None:
        weakref.finalize(owner, release, sim, sim._lease)
    return sim


def release(sim: Simulator, lease=None) -> None:
    """Return a simulator to the pool. Idempotent; with ``lease`` only if that lease is still the current one
    (a finalizer of an old owner never frees a simulator handed out again since)."""
    current = getattr(sim, "_lease", None)
    if current is None or (lease is not None and lease is not current):
        return
    sim._lease = None
    if sim._pool_key[-1] == runtime.generation():
        _free.setdefault(sim._pool_key, []).append(sim)
