"""Pool water: a batched linear shallow-water height field and the box/water coupling (buoyancy, drag).

Model. The pool is ``extent`` x ``extent`` m centred at the origin, floor z = 0, still surface z = ``depth``.
Each environment has its own water: the surface displacement ``eta`` (m) at cell centres and the
depth-averaged velocities ``u`` (x faces) and ``v`` (y faces) (m/s) on a staggered (Arakawa C) grid:

    du/dt   = -g d(eta)/dx - damping u + impulse / (rho A_cell depth)
    deta/dt = -depth (du/dx + dv/dy) + d(disp)/dt

The equations are the shallow-water equations linearised about still water of depth ``depth``. The waves a
swimmer makes are centimetres high on 2 m of water, so the neglected terms (advection, eta/depth in the flux)
are about 1 % of the kept ones, while the linear form gives exact volume conservation, a discrete energy that
the time stepper conserves exactly (undamped) or never increases (damped), no wetting/drying cases and a
branch-free, cheap adjoint. Walls are reflective: the wall-face velocities are zero.

Time stepping. The water advances once per water-refresh interval: at refresh step t (t % refresh_every == 0)
by n = min(refresh_every, time_len - 1 - t) simulation steps at once, in ``substeps`` substeps of length
dts = n dt / substeps, a damped symplectic Euler from internal slot k to k' = k + n:
    u[k']   = gam u[k] - (1 + gam)/2 dts g Gx(eta[k]) + imp_u[t] / (rho A depth substeps),  gam = exp(-damping dts)
    eta[k'] = eta[k] - dts depth div(u[k'], v[k']) + disp[t] - disp_in[k],   disp_in[k'] = disp[t]
(the damping acts on the time-centred velocity, which makes the scheme's energy ``wave_energy(t, dt)``
non-increasing). Stable for c dts / dx < 1/sqrt(2), c = sqrt(g depth); ``check_dt`` demands <= 0.5. The body
reads the water and deposits its sources only on refresh steps, and holds its water forces in between, so the
steps between refreshes would be free evolution: one step of n dt does them at a fifth of the cost (with the
default refresh of 5 and 0.25 m cells, c dts / dx = 0.18).

Coupling sources (per public slot t, written by the body's ``box_wrench`` on water-refresh steps):
``disp[t]`` is the water depth displaced by the body (m, its volume below the still level / cell area) and
``imp_u[t]``, ``imp_v[t]`` the horizontal drag reaction impulses on the faces (N s). ``disp_in`` is the displacement
already contained in eta, so the water volume sum((eta - disp_in) A) is conserved to round-off.

Slots. Public slots t = 0 .. time_len-1 (the engine's simulation steps). With ``substeps`` = S the state
fields have internal slots k = t S + s n (k = t when S = 1, the default). Refresh step t reads state slot t S
and the sources of slot t and writes state slots t S + n .. (t + n) S; the slots in between are not written, so
the water is read only at refresh steps and at the window's last slot. The differentiable path launches one kernel per
stage (``step_launches``); its two solver stages carry hand-written gather-form adjoints (exact transposes of
the forward, no atomics; Taichi's own adjoint of them is ~10x slower). The fast path (``step_env``) does the same
arithmetic for one env in one thread.
"""

import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from .. import runtime

_CFL_MAX = 0.5          #: allowed c dts / dx (the scheme's limit is 1/sqrt(2))
_VEL_EPS = 1e-5         #: m/s, regularises |v_rel| in the linear drag's direction v_rel / |v_rel|


@dataclass(frozen=True)
class WaterConfig:
    """Water and water-force settings (SI units). Defaults are the assignment's pool."""

    mode: str = "grid"            #: "grid": simulated height field; "flat": the assignment's fixed plane z = depth
    resolution: int = 32          #: cells per side (16 .. 128); 32 = 0.25 m cells over the 8 m pool
    extent: float = 8.0           #: m, side of the square pool centred at the origin
    depth: float = 2.0            #: m, still-water depth (surface z = depth, floor z = 0)
    damping: float = 0.2          #: 1/s, velocity damping rate (wave energy decays about like exp(-damping t))
    density: float = 1010.0       #: kg/m^3, water density
    gravity: float = 9.81         #: m/s^2
    drag_model: str = "linear"    #: "linear" (assignment: F = -drag_coef (n.v^) A v) or "quadratic" (0.5 rho C_d A ...)
    drag_coef: float = 300.0      #: N s/m^3, linear drag coefficient per face area
    drag_cd: float = 1.0          #: quadratic drag coefficient C_d (dimensionless)
    drag_fraction: str = "box"    #: wetted share of each face: "box" (the box's submerged fraction, assignment)
    #:                               or "face" (submerged fraction of the half of the box next to the face)
    buoyancy_cells: int = 2       #: sub-boxes per box axis for buoyancy (1 = the assignment's whole-box rule; 1..3)
    smoothing: float = 1e-3       #: m, half-width of the C1 rounding of the submerged-height clamps (0 = exact)
    drag_at: str = "faces"        #: "faces": each face's drag from its own velocity; "centre": ASSIGNMENT_WATER
    substeps: int = 0             #: substeps per water step (refresh_every simulation steps); 0: the fewest within CFL
    dt: float = 1.0 / 480.0       #: s, simulation step (drag impulse deposit and CFL check)
    refresh_every: int = 5        #: water forces are recomputed every this many simulation steps, held in between

    def __post_init__(self):
        def need(ok, name, what):
            if not ok:
                raise ValueError(f"WaterConfig.{name} {what}, got {getattr(self, name)!r}")

        need(self.mode in ("grid", "flat"), "mode", "must be 'grid' or 'flat'")
        need(isinstance(self.resolution, (int, np.integer)) and 16 <= self.resolution <= 128, "resolution",
             "must be an integer in 16..128")
        for name in ("extent", "depth", "density", "gravity", "dt"):
            need(math.isfinite(getattr(self, name)) and getattr(self, name) > 0, name, "must be positive")
        for name in ("damping", "drag_coef", "drag_cd", "smoothing"):
            need(math.isfinite(getattr(self, name)) and getattr(self, name) >= 0, name, "must be >= 0")
        need(self.drag_model in ("linear", "quadratic"), "drag_model", "must be 'linear' or 'quadratic'")
        need(self.drag_fraction in ("box", "face"), "drag_fraction", "must be 'box' or 'face'")
        need(isinstance(self.buoyancy_cells, (int, np.integer)) and 1 <= self.buoyancy_cells <= 3,
             "buoyancy_cells", "must be an integer in 1..3")
        need(isinstance(self.substeps, (int, np.integer)) and 0 <= self.substeps <= 64, "substeps",
             "must be an integer in 0..64")
        need(isinstance(self.refresh_every, (int, np.integer)) and self.refresh_every >= 1, "refresh_every", "must be >= 1")
        need(self.drag_at in ("faces", "centre"), "drag_at", "must be 'faces' or 'centre'")

    @property
    def drag_parameter(self) -> float:
        """Coefficient of the configured drag law: drag_coef [N s/m^3] (linear) or drag_cd (quadratic)."""
        return self.drag_coef if self.drag_model == "linear" else self.drag_cd

    @property
    def dx(self) -> float:
        """Cell size (m)."""
        return self.extent / self.resolution

    @property
    def wave_speed(self) -> float:
        """Shallow-water wave speed sqrt(g depth) (m/s)."""
        return math.sqrt(self.gravity * self.depth)

    @property
    def num_substeps(self) -> int:
        """Substeps per water step: ``substeps``, or for 0 the fewest that keep c dts / dx <= 0.5 at ``dt``."""
        if self.substeps:
            return int(self.substeps)
        return max(1, math.ceil(self.wave_speed * self.dt * self.refresh_every / self.dx / _CFL_MAX))

    def cfl(self, dt: float) -> float:
        """Courant number c dts / dx of a water substep, dts = dt refresh_every / num_substeps, at a simulation
        step dt (s)."""
        return self.wave_speed * dt * self.refresh_every / self.num_substeps / self.dx


@ti.data_oriented
class WaterGrid:
    """Water of ``num_envs`` environments with ``time_len`` public time slots (see the module docstring).

    Fields (grid mode; S = substeps, K = (time_len - 1) S + 1 internal slots, R = resolution):
      eta (K, E, R, R) m, u (K, E, R+1, R) m/s, v (K, E, R, R+1) m/s, disp_in (K, E, R, R) m: state;
      disp (time_len, E, R, R) m, imp_u (time_len, E, R+1, R) N s, imp_v (time_len, E, R, R+1) N s: sources.
    Cell (i, j) has centre (-extent/2 + (i + 1/2) dx, -extent/2 + (j + 1/2) dx); u face (i, j) sits at
    x = -extent/2 + i dx (i = 0 and R are walls, always 0), v face (i, j) at y = -extent/2 + j dx.
    requires_grad allocates the gradient fields (differentiable path).

    Stepping: differentiable ``step_launches(t, dt)`` / ``step`` / ``step_grad`` over the stages
    ``step_velocity``, ``step_height``; fast ``step_env`` (func) / ``step_all_fast`` (kernel). Sources:
    ``clear_sources`` / ``clear_sources_env``, deposits by ``box_wrench``. Coupling funcs: ``surface_height``,
    ``water_velocity``, ``box_wrench``, ``box_wrench_no_deposit``.
    In flat mode no field exists; only the coupling funcs are usable (``has_grid`` is False).
    """

    def __init__(self, config: WaterConfig, num_envs: int, time_len: int, requires_grad: bool = False):
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if not (isinstance(time_len, (int, np.integer)) and time_len >= 2):
            raise ValueError(f"time_len must be an integer >= 2, got {time_len!r}")
        c = config
        self.config = c
        self.E, self.T, self.S = int(num_envs), int(time_len), c.num_substeps
        self.K = (self.T - 1) * self.S + 1
        self.R = int(c.resolution)
        self.has_grid = c.mode == "grid"
        self.refresh_every = int(c.refresh_every)
        self.requires_grad = bool(requires_grad)
        self._generation = runtime.generation()
        self.serial = runtime.serial_loops()    # fast-path loops on the calling thread (see runtime.serial_loops)
        # compile-time constants used by the funcs
        self.dx = c.dx
        self.inv_dx = 1.0 / c.dx
        self.half_extent = 0.5 * c.extent
        self.cell_area = c.dx * c.dx
        self.imp_scale = 1.0 / (c.density * self.cell_area * c.depth * self.S)
        self.dt_refresh = c.dt * c.refresh_every
        self.nb = int(c.buoyancy_cells)
        self.check_dt(c.dt)
        #: drag coefficient of the configured law (a differentiable parameter): drag_coef [N s/m^3] or C_d
        self.drag = ti.field(runtime.real(), (), needs_grad=self.requires_grad)
        self.reset_drag()
        if not self.has_grid:
            return
        real, g, K, T, E, R = runtime.real(), self.requires_grad, self.K, self.T, self.E, self.R
        self.eta = ti.field(real, (K, E, R, R), needs_grad=g)
        self.u = ti.field(real, (K, E, R + 1, R), needs_grad=g)
        self.v = ti.field(real, (K, E, R, R + 1), needs_grad=g)
        self.disp_in = ti.field(real, (K, E, R, R), needs_grad=g)
        self.disp = ti.field(real, (T, E, R, R), needs_grad=g)
        self.imp_u = ti.field(real, (T, E, R + 1, R), needs_grad=g)
        self.imp_v = ti.field(real, (T, E, R, R + 1), needs_grad=g)
        self._acc = ti.field(real, E)
        self._stages()

    # ------------------------------------------------------------------ checks
    def check_dt(self, dt: float) -> None:
        """Raise ValueError if the simulation step dt (s) violates the water CFL limit with the configured substeps."""
        cfl = self.config.cfl(dt)
        if not cfl <= _CFL_MAX:
            need = math.ceil(cfl * self.S / _CFL_MAX)
            raise ValueError(f"water CFL number {cfl:.3f} > {_CFL_MAX} at dt={dt}: set WaterConfig.substeps >= {need}")

    def _live(self, t: int | None = None, last: int | None = None) -> None:
        if not self.has_grid:
            raise RuntimeError("flat-mode water has no grid")
        if self._generation != runtime.generation():
            raise RuntimeError("the WaterGrid was built before Taichi was re-initialised; build it again")
        if t is not None and not 0 <= t <= (self.T - 1 if last is None else last):
            raise ValueError(f"time slot {t} outside 0..{self.T - 1 if last is None else last}")

    # ------------------------------------------------------------------ per-row updates
    @ti.func
    def _interval(self, t, s):
        """Substep s of refresh step t's water step: (k, k1, n), reading internal slot k, writing k1 = k + n,
        over n simulation steps."""
        n = ti.min(self.refresh_every, self.T - 1 - t)
        k = t * self.S + s * n
        return k, k + n, n

    @ti.func
    def _coefs(self, n, dt):
        """(gam, kick, flux) of a substep of a water step over n simulation steps of dt (s)."""
        dts = n * dt / self.S
        gam = ti.exp(-self.config.damping * dts)
        return gam, 0.5 * (1.0 + gam) * dts * self.config.gravity * self.inv_dx, self.config.depth * dts * self.inv_dx

    @ti.func
    def _u_row(self, t, s, e, i, dt):
        """Interior x faces (i, 0..R-1), 1 <= i < R."""
        k, k1, n = self._interval(t, s)
        gam, kick, _ = self._coefs(n, dt)
        for j in range(self.R):
            self.u[k1, e, i, j] = (gam * self.u[k, e, i, j] - kick * (self.eta[k, e, i, j] - self.eta[k, e, i - 1, j])
                                   + self.imp_scale * self.imp_u[t, e, i, j])

    @ti.func
    def _v_row(self, t, s, e, i, dt):
        """Interior y faces (i, 1..R-1), 0 <= i < R."""
        k, k1, n = self._interval(t, s)
        gam, kick, _ = self._coefs(n, dt)
        for j in range(1, self.R):
            self.v[k1, e, i, j] = (gam * self.v[k, e, i, j] - kick * (self.eta[k, e, i, j] - self.eta[k, e, i, j - 1])
                                   + self.imp_scale * self.imp_v[t, e, i, j])

    @ti.func
    def _cell_row(self, t, s, e, i, dt):
        """Cells (i, 0..R-1)."""
        k, k1, n = self._interval(t, s)
        _, _, flux = self._coefs(n, dt)
        for j in range(self.R):
            div = ((self.u[k1, e, i + 1, j] - self.u[k1, e, i, j])
                   + (self.v[k1, e, i, j + 1] - self.v[k1, e, i, j]))
            src = self.disp[t, e, i, j]
            self.eta[k1, e, i, j] = self.eta[k, e, i, j] - flux * div + (src - self.disp_in[k, e, i, j])
            self.disp_in[k1, e, i, j] = src

    @ti.func
    def _velocity_adjoint_row(self, t, s, e, i, dt):
        """Adjoint of _u_row/_v_row for row i, in gather form (each thread writes only row i: no atomics)."""
        k, k1, n = self._interval(t, s)
        gam, kick, _ = self._coefs(n, dt)
        R = ti.static(self.R)
        for j in range(R):
            ug = self.u.grad[k1, e, i, j] * ti.cast(i > 0, float)
            vg = self.v.grad[k1, e, i, j] * ti.cast(j > 0, float)
            ug1 = self.u.grad[k1, e, i + 1, j] * ti.cast(i + 1 < R, float)
            vg1 = self.v.grad[k1, e, i, j + 1] * ti.cast(j + 1 < R, float)
            self.u.grad[k, e, i, j] = self.u.grad[k, e, i, j] + gam * ug
            self.v.grad[k, e, i, j] = self.v.grad[k, e, i, j] + gam * vg
            self.imp_u.grad[t, e, i, j] = self.imp_u.grad[t, e, i, j] + self.imp_scale * ug
            self.imp_v.grad[t, e, i, j] = self.imp_v.grad[t, e, i, j] + self.imp_scale * vg
            self.eta.grad[k, e, i, j] = self.eta.grad[k, e, i, j] + kick * ((ug1 - ug) + (vg1 - vg))

    @ti.func
    def _height_adjoint_row(self, t, s, e, i, dt):
        """Adjoint of _cell_row for row i, in gather form."""
        k, k1, n = self._interval(t, s)
        _, _, flux = self._coefs(n, dt)
        for j in range(self.R):
            eg = self.eta.grad[k1, e, i, j]
            self.eta.grad[k, e, i, j] = self.eta.grad[k, e, i, j] + eg
            self.disp_in.grad[k, e, i, j] = self.disp_in.grad[k, e, i, j] - eg
            self.disp.grad[t, e, i, j] = self.disp.grad[t, e, i, j] + eg + self.disp_in.grad[k1, e, i, j]
            if i > 0:
                self.u.grad[k1, e, i, j] = self.u.grad[k1, e, i, j] + flux * (eg - self.eta.grad[k1, e, i - 1, j])
            if j > 0:
                self.v.grad[k1, e, i, j] = self.v.grad[k1, e, i, j] + flux * (eg - self.eta.grad[k1, e, i, j - 1])

    # ------------------------------------------------------------------ differentiable path (one stage per kernel)
    @ti.kernel
    def _velocity(self, t: ti.i32, s: ti.i32, dt: float):
        for e, i in ti.ndrange(self.E, self.R):
            if i > 0:
                self._u_row(t, s, e, i, dt)
            self._v_row(t, s, e, i, dt)

    @ti.kernel
    def _velocity_adjoint(self, t: ti.i32, s: ti.i32, dt: float):
        for e, i in ti.ndrange(self.E, self.R):
            self._velocity_adjoint_row(t, s, e, i, dt)

    @ti.kernel
    def _height(self, t: ti.i32, s: ti.i32, dt: float):
        for e, i in ti.ndrange(self.E, self.R):
            self._cell_row(t, s, e, i, dt)

    @ti.kernel
    def _height_adjoint(self, t: ti.i32, s: ti.i32, dt: float):
        for e, i in ti.ndrange(self.E, self.R):
            self._height_adjoint_row(t, s, e, i, dt)

    def _stages(self):
        """The public differentiable stages: callables (t, s, dt) with a hand-written ``.grad`` (gather-form
        adjoint, ~10x faster than Taichi's atomic one) that also work inside ``ti.ad.Tape``. Substep s of refresh
        step t's water step (internal slots k -> k1, see ``_interval``; dt the simulation step):

        step_velocity(t, s, dt): reads eta[k], u[k], v[k], imp_u[t], imp_v[t]; writes u[k1], v[k1].
        step_height(t, s, dt): reads eta[k], disp_in[k], u[k1], v[k1], disp[t]; writes eta[k1], disp_in[k1].
        """
        for name, fwd, adj in (("step_velocity", self._velocity, self._velocity_adjoint),
                               ("step_height", self._height, self._height_adjoint)):
            stage = ti.ad.grad_replaced(lambda t, s, dt, fwd=fwd: fwd(t, s, dt))
            ti.ad.grad_for(stage)(lambda t, s, dt, adj=adj: adj(t, s, dt))
            stage.__name__ = stage.__qualname__ = name
            setattr(self, name, stage)

    @ti.kernel
    def clear_sources(self, t: ti.i32):
        """Refresh step t, before the box_wrench deposits: disp[t] = imp_u[t] = imp_v[t] = 0 (its grad only zeroes
        their gradients, so it belongs after the deposits' grads in a reverse pass)."""
        for e in range(self.E):
            self.clear_sources_env(t, e)

    def step_launches(self, t: int, dt: float) -> list:
        """Differentiable step t -> t+1 as [(kernel, args), ...] in order: the water step of the interval on a
        refresh step, nothing on the others. Run them forward in order; reverse mode calls ``kernel.grad(*args)``
        in reverse order. Empty in flat mode."""
        if not self.has_grid:
            return []
        self._live(t, self.T - 2)
        self.check_dt(dt)
        if t % self.refresh_every:
            return []
        return [launch for s in range(self.S)
                for launch in ((self.step_velocity, (t, s, dt)), (self.step_height, (t, s, dt)))]

    def step(self, t: int, dt: float) -> None:
        """Differentiable path: advance all envs from slot t to t+1 (runs ``step_launches``)."""
        for kernel, args in self.step_launches(t, dt):
            kernel(*args)

    def step_grad(self, t: int, dt: float) -> None:
        """Reverse mode of ``step(t, dt)``: gradients of the water step's last slot (and of sources of slot t)
        flow into slot t."""
        self.zero_intermediate_grads(t)
        for kernel, args in reversed(self.step_launches(t, dt)):
            kernel.grad(*args)

    # ------------------------------------------------------------------ fast path (one env per thread)
    @ti.func
    def clear_sources_env(self, t, e):
        """``clear_sources`` for env e only (serial)."""
        for i, j in ti.ndrange(self.R, self.R):
            self.disp[t, e, i, j] = 0.0
        for i, j in ti.ndrange(self.R + 1, self.R):
            self.imp_u[t, e, i, j] = 0.0
        for i, j in ti.ndrange(self.R, self.R + 1):
            self.imp_v[t, e, i, j] = 0.0

    @ti.func
    def step_env(self, t, e, dt):
        """Step t -> t+1 of env e in the calling thread: on a refresh step the same water step as
        ``step_launches``, else nothing. Not differentiable (it reads what it wrote)."""
        if t % self.refresh_every == 0:
            for s in range(self.S):
                for i in range(self.R):
                    if i > 0:
                        self._u_row(t, s, e, i, dt)
                    self._v_row(t, s, e, i, dt)
                for i in range(self.R):
                    self._cell_row(t, s, e, i, dt)

    @ti.kernel
    def step_all_fast(self, t: ti.i32, dt: float):
        """Fast path: ``step_env(t, e, dt)`` for every env, one thread per env (one launch)."""
        for e in range(self.E):
            self.step_env(t, e, dt)

    # ------------------------------------------------------------------ slots, reset, gradients
    @ti.kernel
    def _copy_last_to_first(self):
        ti.loop_config(serialize=self.serial)
        for e, i, j in ti.ndrange(self.E, self.R, self.R):
            self.eta[0, e, i, j] = self.eta[self.K - 1, e, i, j]
            self.disp_in[0, e, i, j] = self.disp_in[self.K - 1, e, i, j]
        ti.loop_config(serialize=self.serial)
        for e, i, j in ti.ndrange(self.E, self.R + 1, self.R):
            self.u[0, e, i, j] = self.u[self.K - 1, e, i, j]
        ti.loop_config(serialize=self.serial)
        for e, i, j in ti.ndrange(self.E, self.R, self.R + 1):
            self.v[0, e, i, j] = self.v[self.K - 1, e, i, j]

    def copy_last_to_first(self) -> None:
        """Copy the state of the last slot to slot 0 (between control steps). No-op in flat mode."""
        if self.has_grid:
            self._live()
            self._copy_last_to_first()

    @ti.kernel
    def _reset(self, mask: ti.types.ndarray()):
        for e, i, j in ti.ndrange(self.E, self.R + 1, self.R + 1):
            if mask[e] != 0:
                if i < self.R and j < self.R:
                    self.eta[0, e, i, j] = 0.0
                    self.disp_in[0, e, i, j] = 0.0
                if j < self.R:
                    self.u[0, e, i, j] = 0.0
                if i < self.R:
                    self.v[0, e, i, j] = 0.0

    @ti.kernel
    def _settle(self, mask: ti.types.ndarray()):
        for e in range(self.E):
            self._acc[e] = 0.0
        for e, i, j in ti.ndrange(self.E, self.R, self.R):
            self._acc[e] += self.disp[0, e, i, j]
        for e, i, j in ti.ndrange(self.E, self.R, self.R):
            if mask[e] != 0:
                self.eta[0, e, i, j] = self._acc[e] / (self.R * self.R)
                self.disp_in[0, e, i, j] = self.disp[0, e, i, j]

    def _mask(self, env_mask) -> np.ndarray:
        if env_mask is None:
            return np.ones(self.E, np.int32)
        m = np.asarray(env_mask.cpu() if hasattr(env_mask, "cpu") else env_mask).astype(np.int32).reshape(-1)
        if m.shape != (self.E,):
            raise ValueError(f"env_mask must have {self.E} entries, got shape {m.shape}")
        return m

    def reset(self, env_mask=None) -> None:
        """Still water (eta = u = v = disp_in = 0) in slot 0 of the envs where env_mask (E,) is true (None: all)."""
        if self.has_grid:
            self._live()
            self._reset(self._mask(env_mask))

    def settle(self, env_mask=None) -> None:
        """Start the selected envs at rest around the body deposited in disp[0] (after ``reset``, ``clear_sources(0)``
        and the body's deposits): slot 0 gets a flat surface raised by the displaced volume / pool area and
        disp_in[0] = disp[0], so no wave is made by the body appearing in the water."""
        if self.has_grid:
            self._live()
            m = self._mask(env_mask)
            self._reset(m)
            self._settle(m)

    def zero_intermediate_grads(self, t: int | None = None) -> None:
        """Zero the gradients of the sources of slot t and of step t's inner substep slots (None: every slot).

        Call before the reverse pass of step t (``step_grad`` does it itself; ``DiffStepper.backward`` zeroes every
        slot once per control step, as each slot's are touched by its own step's reverse pass only).
        Passing t touches one slot instead of all time_len.
        """
        if self.has_grid and self.requires_grad:
            if t is None:
                self._zero_step_grads(0, self.T)
            else:
                self._live(t)
                self._zero_step_grads(t, t + 1)

    def zero_state_grads(self) -> None:
        """Zero the gradients of the water state (eta, u, v, disp_in) in every slot, in one launch (Taichi's
        ``fill`` took 6-9x as long on the staggered fields, whose side is R + 1)."""
        if self.has_grid and self.requires_grad:
            self._zero_state_grads()

    @ti.kernel
    def _zero_state_grads(self):
        for k, e, i in ti.ndrange(self.K, self.E, self.R + 1):
            for j in range(self.R + 1):
                self._zero_state_grad_cell(k, e, i, j)

    @ti.func
    def _zero_state_grad_cell(self, k, e, i, j):
        """Zero the state gradients of internal slot k at staggered index (i, j), 0 <= i, j <= R."""
        if i < self.R and j < self.R:
            self.eta.grad[k, e, i, j] = 0.0
            self.disp_in.grad[k, e, i, j] = 0.0
        if j < self.R:
            self.u.grad[k, e, i, j] = 0.0
        if i < self.R:
            self.v.grad[k, e, i, j] = 0.0

    @ti.kernel
    def _zero_step_grads(self, t0: ti.i32, t1: ti.i32):
        for t, e, i in ti.ndrange((t0, t1), self.E, self.R + 1):
            for j in range(self.R + 1):
                if i < self.R and j < self.R:
                    self.disp.grad[t, e, i, j] = 0.0
                if j < self.R:
                    self.imp_u.grad[t, e, i, j] = 0.0
                if i < self.R:
                    self.imp_v.grad[t, e, i, j] = 0.0
                if t < self.T - 1:
                    for s in range(1, self.S):
                        self._zero_state_grad_cell(t * self.S + s, e, i, j)

    def reset_drag(self) -> None:
        """Drag coefficient back to the config's value (drag_coef, or drag_cd for the quadratic law)."""
        self.drag[None] = self.config.drag_parameter

    def zero_grads(self) -> None:
        """Zero every gradient field."""
        if self.requires_grad:
            self.drag.grad[None] = 0.0
        if self.has_grid and self.requires_grad:
            for f in (self.eta, self.u, self.v, self.disp_in, self.disp, self.imp_u, self.imp_v):
                f.grad.fill(0.0)

    # ------------------------------------------------------------------ host access (copies)
    @ti.kernel
    def _get(self, f: ti.template(), k: ti.i32, out: ti.types.ndarray()):
        for e, i, j in ti.ndrange(out.shape[0], out.shape[1], out.shape[2]):
            out[e, i, j] = f[k, e, i, j]

    @ti.kernel
    def _put(self, f: ti.template(), k: ti.i32, src: ti.types.ndarray()):
        for e, i, j in ti.ndrange(src.shape[0], src.shape[1], src.shape[2]):
            f[k, e, i, j] = src[e, i, j]

    def _dtype(self):
        return np.float64 if runtime.real() == ti.f64 else np.float32

    def eta_numpy(self, t: int) -> np.ndarray:
        """Copy of eta at public slot t, (E, R, R) m."""
        self._live(t)
        out = np.zeros((self.E, self.R, self.R), self._dtype())
        self._get(self.eta, t * self.S, out)
        return out

    def velocity_numpy(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Copies of u (E, R+1, R) and v (E, R, R+1) at public slot t, m/s."""
        self._live(t)
        u = np.zeros((self.E, self.R + 1, self.R), self._dtype())
        v = np.zeros((self.E, self.R, self.R + 1), self._dtype())
        self._get(self.u, t * self.S, u)
        self._get(self.v, t * self.S, v)
        return u, v

    def set_state(self, t: int, eta, u=None, v=None, disp_in=None) -> None:
        """Write the state of public slot t: eta (E, R, R) m; u (E, R+1, R), v (E, R, R+1) m/s (None: zero;
        wall faces are forced to 0); disp_in (E, R, R) m (None: zero)."""
        self._live(t)
        dt, E, R = self._dtype(), self.E, self.R
        eta = np.ascontiguousarray(eta, dt)
        u = np.zeros((E, R + 1, R), dt) if u is None else np.array(u, dt)
        v = np.zeros((E, R, R + 1), dt) if v is None else np.array(v, dt)
        di = np.zeros((E, R, R), dt) if disp_in is None else np.ascontiguousarray(disp_in, dt)
        for name, a, shape in (("eta", eta, (E, R, R)), ("u", u, (E, R + 1, R)), ("v", v, (E, R, R + 1)),
                               ("disp_in", di, (E, R, R))):
            if a.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
        u[:, [0, R], :] = 0.0
        v[:, :, [0, R]] = 0.0
        k = t * self.S
        for f, a in ((self.eta, eta), (self.u, u), (self.v, v), (self.disp_in, di)):
            self._put(f, k, a)

    # ------------------------------------------------------------------ diagnostics
    @ti.kernel
    def _energy(self, k: ti.i32, dts: float):
        g, h = self.config.gravity, self.config.depth
        for e in range(self.E):
            self._acc[e] = 0.0
        for e, i, j in ti.ndrange(self.E, self.R, self.R):
            self._acc[e] += g * self.eta[k, e, i, j] ** 2
        for e, i, j in ti.ndrange(self.E, (1, self.R), self.R):
            uu = self.u[k, e, i, j]
            self._acc[e] += h * uu * (uu - dts * g * (self.eta[k, e, i, j] - self.eta[k, e, i - 1, j]) * self.inv_dx)
        for e, i, j in ti.ndrange(self.E, self.R, (1, self.R)):
            vv = self.v[k, e, i, j]
            self._acc[e] += h * vv * (vv - dts * g * (self.eta[k, e, i, j] - self.eta[k, e, i, j - 1]) * self.inv_dx)
        for e in range(self.E):
            self._acc[e] *= 0.5 * self.config.density * self.cell_area

    def wave_energy(self, t: int, dt: float = 0.0) -> np.ndarray:
        """Wave energy per env (E,) J at public slot t: 1/2 rho A (g sum eta^2 + h sum u^2 + h sum v^2
        - dts g h sum u Grad(eta)). dt = 0 gives the plain potential + kinetic energy; dt = the simulation step gives
        the discrete energy (dts = dt refresh_every / substeps) that the stepper conserves exactly without damping
        and never increases with damping (it differs from the plain one by O(c dts / dx))."""
        self._live(t)
        self._energy(t * self.S, dt * self.refresh_every / self.S)
        return self._acc.to_numpy()

    @ti.kernel
    def _volume(self, k: ti.i32):
        for e in range(self.E):
            self._acc[e] = 0.0
        for e, i, j in ti.ndrange(self.E, self.R, self.R):
            self._acc[e] += (self.eta[k, e, i, j] - self.disp_in[k, e, i, j]) * self.cell_area

    def volume(self, t: int) -> np.ndarray:
        """Water volume above still water per env (E,) m^3 at public slot t: sum((eta - disp_in) A); conserved."""
        self._live(t)
        self._volume(t * self.S)
        return self._acc.to_numpy()

    # ------------------------------------------------------------------ sampling and splatting
    # The coupling funcs are written assign-once (no in-place updates of locals, no matrix @), which keeps their
    # reverse-mode code small and free of uninitialised-load warnings.
    @ti.func
    def _coord(self, x, shift, n):
        """Grid coordinate of position x (m) on a row of n nodes at -extent/2 + (idx + shift) dx, clamped."""
        f = ti.min(ti.max((x + self.half_extent) * self.inv_dx - shift, 0.0), n - 1.0)
        i0 = ti.min(ti.cast(ti.floor(f), ti.i32), n - 2)
        return i0, f - i0

    @ti.func
    def _sample(self, f: ti.template(), k, e, x, y, sx, sy, nx, ny):
        i, wx = self._coord(x, sx, nx)
        j, wy = self._coord(y, sy, ny)
        return ((1.0 - wx) * ((1.0 - wy) * f[k, e, i, j] + wy * f[k, e, i, j + 1])
                + wx * ((1.0 - wy) * f[k, e, i + 1, j] + wy * f[k, e, i + 1, j + 1]))

    @ti.func
    def _splat(self, f: ti.template(), t, e, x, y, sx, sy, nx, ny, val):
        i, wx = self._coord(x, sx, nx)
        j, wy = self._coord(y, sy, ny)
        f[t, e, i, j] += (1.0 - wx) * (1.0 - wy) * val
        f[t, e, i, j + 1] += (1.0 - wx) * wy * val
        f[t, e, i + 1, j] += wx * (1.0 - wy) * val
        f[t, e, i + 1, j + 1] += wx * wy * val

    @ti.func
    def _surface_plane(self, t, e, x, y):
        """Surface z (m) at (x, y) and its slope (d/dx, d/dy) from the same bilinear stencil (flat: depth, 0, 0)."""
        if ti.static(self.has_grid):
            k = t * self.S
            i, wx = self._coord(x, 0.5, self.R)
            j, wy = self._coord(y, 0.5, self.R)
            e00, e01 = self.eta[k, e, i, j], self.eta[k, e, i, j + 1]
            e10, e11 = self.eta[k, e, i + 1, j], self.eta[k, e, i + 1, j + 1]
            return (self.config.depth + (1.0 - wx) * ((1.0 - wy) * e00 + wy * e01) + wx * ((1.0 - wy) * e10 + wy * e11),
                    ((1.0 - wy) * (e10 - e00) + wy * (e11 - e01)) * self.inv_dx,
                    ((1.0 - wx) * (e01 - e00) + wx * (e11 - e10)) * self.inv_dx)
        else:
            return x * 0.0 + self.config.depth, x * 0.0, x * 0.0

    @ti.func
    def surface_height(self, t, e, x, y):
        """z (m) of the water surface above (x, y) at public slot t: depth + bilinear eta (flat mode: depth)."""
        z, _, _ = self._surface_plane(t, e, x, y)
        return z

    @ti.func
    def water_velocity(self, t, e, x, y):
        """Depth-averaged water velocity (2-vector, m/s) at (x, y), public slot t (flat mode: 0)."""
        if ti.static(self.has_grid):
            k = t * self.S
            return ti.Vector([self._sample(self.u, k, e, x, y, 0.0, 0.5, self.R + 1, self.R),
                              self._sample(self.v, k, e, x, y, 0.5, 0.0, self.R, self.R + 1)])
        else:
            return ti.Vector([x * 0.0, x * 0.0])

    # ------------------------------------------------------------------ box coupling
    @ti.func
    def _relu(self, x):
        """max(x, 0), rounded to a C1 quadratic for |x| < ``smoothing`` (m); exact outside that band."""
        if ti.static(self.config.smoothing > 0.0):
            w = ti.static(self.config.smoothing)
            c = ti.min(ti.max(x, -w), w) + w
            return c * c * (0.25 / w) + ti.max(x - w, 0.0)
        else:
            return ti.max(x, 0.0)

    @ti.func
    def _fraction(self, dz, ext):
        """Submerged fraction of a vertical span centre +- ext (m) whose centre is dz (m) below the surface."""
        return (self._relu(dz + ext) - self._relu(dz - ext)) / (2.0 * ext)

    @ti.func
    def _face_drag(self, vc, spin, axis, area, sgn: ti.template(), frac):
        """Drag (3,) N on the face with outward normal sgn * axis whose centre moves at vc + sgn * spin (m/s)."""
        vr = vc + sgn * spin
        vn = ti.max(sgn * axis.dot(vr), 0.0)
        if ti.static(self.config.drag_model == "linear"):
            return -(self.drag[None] * area * frac * vn / ti.sqrt(vr.dot(vr) + _VEL_EPS ** 2)) * vr
        else:
            return -(0.5 * self.config.density * self.drag[None] * area * frac * vn) * vr

    @ti.func
    def _face_fraction(self, dz0, m, rot, half, ext_box, frac_box, k: ti.template(), sgn: ti.template()):
        """Wetted share of face sgn * axis k: the box's fraction, or that of the half box next to the face."""
        if ti.static(self.config.drag_fraction == "face"):
            return self._fraction(dz0 + 0.5 * sgn * half[k] * m[k], ext_box - 0.5 * ti.abs(rot[2, k]) * half[k])
        else:
            return frac_box

    @ti.func
    def _wrench(self, t, e, center, rot, half, v_origin, omega, origin, deposit: ti.template()):
        n = ti.static(self.nb)
        offs = ti.static([(2 * a + 1 - n, 2 * b + 1 - n, 2 * c + 1 - n)
                          for a in range(n) for b in range(n) for c in range(n)])
        s0, gx, gy = self._surface_plane(t, e, center[0], center[1])
        # depth below the local surface plane of the point center + rot @ o is dz0 + m . o (face drag fractions)
        dz0 = s0 - center[2]
        m = ti.Vector([gx * rot[0, k] + gy * rot[1, k] - rot[2, k] for k in ti.static(range(3))])
        ext_box = ti.abs(rot[2, 0]) * half[0] + ti.abs(rot[2, 1]) * half[1] + ti.abs(rot[2, 2]) * half[2]
        sh = half / n
        subs = [center + ti.Vector([rot[d, 0] * (a * sh[0]) + rot[d, 1] * (b * sh[1]) + rot[d, 2] * (c * sh[2])
                                    for d in ti.static(range(3))]) for a, b, c in offs]     # sub-box centres
        # sub-box fractions against the surface sampled at each sub-box centre
        fr = ti.Vector([self._fraction(self.surface_height(t, e, p[0], p[1]) - p[2], ext_box / n) for p in subs])
        w = fr.sum()
        wo = ti.Vector([fr.dot(ti.Vector([float(o[d]) for o in offs])) * sh[d] for d in ti.static(range(3))])
        vsub = 8.0 * sh[0] * sh[1] * sh[2]
        fb = self.config.density * self.config.gravity * vsub
        r = center - origin
        # sum of fb_i (p_i - origin), x and y
        arm = ti.Vector([fb * (w * r[d] + rot[d, 0] * wo[0] + rot[d, 1] * wo[1] + rot[d, 2] * wo[2])
                         for d in ti.static(range(2))])
        frac_box = w / n ** 3
        wv = self.water_velocity(t, e, center[0], center[1])
        vc = v_origin + omega.cross(r) - ti.Vector([wv[0], wv[1], 0.0])
        axes = [ti.Vector([rot[0, k], rot[1, k], rot[2, k]]) for k in ti.static(range(3))]
        spins = [ti.static(self.config.drag_at == "faces") * half[k] * omega.cross(axes[k]) for k in ti.static(range(3))]
        areas = [4.0 * half[(k + 1) % 3] * half[(k + 2) % 3] for k in ti.static(range(3))]
        fm = [self._face_drag(vc, spins[k], axes[k], areas[k], -1.0,
                              self._face_fraction(dz0, m, rot, half, ext_box, frac_box, k, -1.0)) for k in ti.static(range(3))]
        fp = [self._face_drag(vc, spins[k], axes[k], areas[k], 1.0,
                              self._face_fraction(dz0, m, rot, half, ext_box, frac_box, k, 1.0)) for k in ti.static(range(3))]
        fd = fm[0] + fm[1] + fm[2] + fp[0] + fp[1] + fp[2]
        td = [ti.static(self.config.drag_at == "faces") * (half[k] * axes[k]).cross(fp[k] - fm[k]) for k in ti.static(range(3))]
        force = fd + ti.Vector([0.0, 0.0, fb * w])
        torque = td[0] + td[1] + td[2] + r.cross(fd) + ti.Vector([arm[1], -arm[0], 0.0])
        if ti.static(deposit and self.has_grid):
            for p in ti.static(subs):       # volume below the still level, at the points the surface is sampled
                self._splat(self.disp, t, e, p[0], p[1], 0.5, 0.5, self.R, self.R,
                            vsub / self.cell_area * self._fraction(self.config.depth - p[2], ext_box / n))
            x, y = center[0], center[1]
            self._splat(self.imp_u, t, e, x, y, 0.0, 0.5, self.R + 1, self.R, -fd[0] * self.dt_refresh)
            self._splat(self.imp_v, t, e, x, y, 0.5, 0.0, self.R, self.R + 1, -fd[1] * self.dt_refresh)
        return force, torque

    @ti.func
    def box_wrench(self, t, e, center, rot, half, v_origin, omega, origin):
        """Buoyancy + drag on one box of env e at public slot t; in grid mode also deposits its sources.

        center (3,) m box centre, rot (3, 3) columns = box axes, half (3,) m half extents (> 0), v_origin (3,) m/s
        velocity of the point ``origin`` (3,) m, omega (3,) rad/s; all world frame. A point p moves with
        v_origin + omega x (p - origin). Returns (force (3,) N, torque (3,) N m about ``origin``).

        Buoyancy: per sub-box (buoyancy_cells^3) rho g V_sub frac up at the sub-box centre, frac measured between the
        sub-box's lowest and highest corner against the surface (bilinear eta) sampled at the sub-box centre (the
        assignment's rule per sub-box; lowering the point of a vertical force would not change its torque).
        Drag, per face (outward normal n, area A) at the face centre: v_rel = point velocity - (water velocity at
        the box centre, 0); if n.v_rel > 0, linear F = -drag_coef (n.v_rel / |v_rel|) A frac v_rel or quadratic
        F = -1/2 rho C_d A frac (n.v_rel) v_rel. frac: the box's submerged fraction (drag_fraction "box") or that
        of the half box next to the face against the bilinear surface's tangent plane at the box centre ("face").
        Kinks (continuous, derivative jumps): n.v_rel = 0, a box axis exactly horizontal (|R_zk| in the corner
        heights), the submerged-height clamps when smoothing = 0. A box spinning about its own centre gets no drag
        torque (its face centres move tangentially); rotation about a joint is damped.
        Deposits (grid mode, atomic adds, after clear_sources): per sub-box its volume below the STILL level
        z = depth / cell area into disp[t], splatted bilinearly at the sub-box centre (the transpose of the surface
        sampling); the drag reaction -F_xy dt refresh_every into imp_u[t], imp_v[t], splatted bilinearly at the box
        centre (the share landing on wall faces goes into the wall).
        Why the still level: eta already contains the body's own displacement (disp_in), so a displacement measured
        against eta feeds back on itself with gain ~ (sub-box area / cell area) per refresh, which grows without
        bound in cells smaller than the box. Measured against the still level the source depends on the body
        alone, and with sampling = splat^T the buoyancy's work on the body equals minus the work of the source on
        the waves (rho g eta dV): the coupling exchanges energy without creating it (linear theory's radiation
        from the body's motion; the diffraction of passing waves by the body is not modelled).
        """
        return self._wrench(t, e, center, rot, half, v_origin, omega, origin, True)

    @ti.func
    def box_wrench_no_deposit(self, t, e, center, rot, half, v_origin, omega, origin):
        """``box_wrench`` without deposits (evaluation only)."""
        return self._wrench(t, e, center, rot, half, v_origin, omega, origin, False)


#: ``WaterConfig(mode="flat", **ASSIGNMENT_WATER)`` is the course handout's fluid model: per box one buoyancy force
#: rho g V f (f: the submerged fraction between the box's lowest and highest corner, clamped exactly) and one drag
#: force, the faces' linear drag -drag_coef A f (n.v)+ v / |v| from the box centre's own velocity (``drag_at``
#: "centre": every face moves with the centre, so a spin about the centre meets no drag), both at the box centre
#: (their torque about the body origin is r x F). docs/physics_vs_handout.md
ASSIGNMENT_WATER = dict(buoyancy_cells=1, drag_at="centre", smoothing=0.0)
