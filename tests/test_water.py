"""Pool water: wave speed, conservation, energy, walls, fast = differentiable path, batching, box coupling,
gradients and long-run robustness (float64)."""
import math

import numpy as np
import pytest
import taichi as ti

from taichi_swim import runtime
from taichi_swim.kernels.water import ASSIGNMENT_WATER, WaterConfig, WaterGrid

DT = 1.0 / 480.0
G, H, RHO = 9.81, 2.0, 1010.0
C = math.sqrt(G * H)


@pytest.fixture(scope="module", autouse=True)
def f64():
    runtime.init(precision="float64")


water = WaterConfig


def grid(cfg, envs, time_len, requires_grad=False):
    return WaterGrid(cfg, envs, time_len, requires_grad)


def centres(w):
    """Cell-centre and face coordinates (m) of a grid."""
    dx, half = w.dx, w.half_extent
    xc = -half + (np.arange(w.R) + 0.5) * dx
    xf = -half + np.arange(w.R + 1) * dx
    return xc, xf


def advance(w, steps):
    """Run ``steps`` (a multiple of time_len - 1) fast steps, cycling the slots; the newest state ends in slot 0."""
    assert steps % (w.T - 1) == 0
    for s in range(steps):
        t = s % (w.T - 1)
        w.step_all_fast(t, DT)
        if t == w.T - 2:
            w.copy_last_to_first()


@ti.kernel
def fused_cycle(w: ti.template(), dt: float):
    """Steps 0 .. time_len-2 of every env in one launch, one thread per env (how the engine calls step_env)."""
    for e in range(w.E):
        for t in range(w.T - 1):
            w.step_env(t, e, dt)


def crest(w, eta_row, xmin):
    """Position (m) of the largest eta in a 1-D row at x > xmin, refined by a parabola through 3 cells."""
    xc, _ = centres(w)
    row = np.where(xc > xmin, eta_row, -np.inf)
    i = int(np.argmax(row))
    a, b, c = eta_row[i - 1], eta_row[i], eta_row[i + 1]
    return xc[i] + 0.5 * w.dx * (a - c) / (a - 2 * b + c), b


# ---------------------------------------------------------------------------------------------- config
def test_config_validation_names_the_field():
    for kw, name in [(dict(mode="wavy"), "mode"), (dict(resolution=8), "resolution"), (dict(resolution=200), "resolution"),
                     (dict(depth=0.0), "depth"), (dict(damping=-1.0), "damping"), (dict(drag_model="cubic"), "drag_model"),
                     (dict(buoyancy_cells=0), "buoyancy_cells"), (dict(substeps=-1), "substeps"),
                     (dict(drag_fraction="all"), "drag_fraction"), (dict(refresh_every=0), "refresh_every"),
                     (dict(smoothing=-1e-3), "smoothing"), (dict(density=float("nan")), "density")]:
        with pytest.raises(ValueError, match=name):
            WaterConfig(**kw)
    cfg = WaterConfig(resolution=128)
    assert cfg.cfl(DT) < 0.5
    assert cfg.num_substeps == 2 and WaterConfig(resolution=32).num_substeps == 1
    with pytest.raises(ValueError, match="substeps >= 2"):
        grid(WaterConfig(resolution=128, substeps=1), 1, 2)


# ---------------------------------------------------------------------------------------------- waves
@pytest.fixture(scope="module", params=[1, 5], ids=["water_step_1", "water_step_5"])
def undamped(request):
    """Undamped water that steps every simulation step, or once per 5 (the default refresh)."""
    return grid(water(resolution=64, damping=0.0, refresh_every=request.param), 1, request.param + 1)


def plane_wave(w, x0, sigma, amp, moving_right=False):
    xc, xf = centres(w)
    eta = np.repeat((amp * np.exp(-0.5 * ((xc - x0) / sigma) ** 2))[None, :, None], w.R, axis=2)
    u = None
    if moving_right:
        u = np.repeat((C / H * amp * np.exp(-0.5 * ((xf - x0) / sigma) ** 2))[None, :, None], w.R, axis=2)
    w.reset()
    w.set_state(0, eta, u)


def test_front_speed_matches_sqrt_gh(undamped):
    w = undamped
    plane_wave(w, -1.5, 0.5, 0.01)     # 4 cells wide: the grid's dispersion slows the crest by ~0.7 %
    pos = []
    for steps in (120, 240):            # t = 0.25 s, then 0.75 s
        advance(w, steps)
        x, _ = crest(w, w.eta_numpy(0)[0, :, w.R // 2], -1.5)
        pos.append(x)
    speed = (pos[1] - pos[0]) / (240 * DT)
    assert abs(speed / C - 1.0) < 0.02, (speed, C)       # required: 5 %
    assert abs(pos[0] - (-1.5 + C * 0.25)) < 0.05


def test_reflective_wall_returns_the_wave(undamped):
    w = undamped
    plane_wave(w, 2.0, 0.25, 0.01, moving_right=True)
    vol0, e0 = w.volume(0)[0], w.wave_energy(0, DT)[0]
    n_out = 144 // (w.T - 1) * (w.T - 1)
    advance(w, n_out)                                     # 0.3 s: still heading for the wall at x = 4
    x_out, _ = crest(w, w.eta_numpy(0)[0, :, 5], 2.0)
    assert abs(x_out - (2.0 + C * n_out * DT)) < 0.05
    n_back = round((2 * 2.0 / C / DT - n_out) / (w.T - 1)) * (w.T - 1)     # round trip 2 -> 4 -> 2
    advance(w, n_back)
    x_back, amp = crest(w, w.eta_numpy(0)[0, :, 5], -1.0)
    u, _ = w.velocity_numpy(0)
    i = int(round((x_back + 4.0) / w.dx))
    assert abs(x_back - 2.0) < 0.1 and amp > 0.9 * 0.01
    assert u[0, i, 5] < -0.9 * C / H * amp                # now travelling towards -x
    assert abs(w.volume(0)[0] - vol0) < 1e-12 * H * 64.0
    assert abs(w.wave_energy(0, DT)[0] / e0 - 1.0) < 1e-10


def test_energy_conserved_without_damping(undamped):
    w = undamped
    xc, _ = centres(w)
    X, Y = np.meshgrid(xc, xc, indexing="ij")
    w.reset()
    w.set_state(0, (0.02 * np.exp(-((X - 0.7) ** 2 + (Y + 0.4) ** 2) / (2 * 0.35 ** 2)))[None])
    e0, p0 = w.wave_energy(0, DT)[0], w.wave_energy(0)[0]
    worst_plain = 0.0
    for _ in range(16):                                   # 16 x 60 steps = 2 s
        advance(w, 60)
        assert abs(w.wave_energy(0, DT)[0] / e0 - 1.0) < 1e-10
        worst_plain = max(worst_plain, abs(w.wave_energy(0)[0] / p0 - 1.0))
    assert worst_plain < 0.05 * w.config.cfl(DT)               # the two differ by O(c dts / dx)


@pytest.fixture(scope="module")
def damped():
    return grid(water(resolution=32, refresh_every=1), 2, 101)


def test_energy_decays_monotonically_with_damping(damped):
    w = damped
    rng = np.random.default_rng(3)
    w.reset()
    w.disp.fill(0.0)
    w.imp_u.fill(0.0)
    w.imp_v.fill(0.0)
    w.set_state(0, 0.03 * rng.normal(size=(2, 32, 32)))
    energies = [w.wave_energy(0, DT)]
    for t in range(100):
        w.step_all_fast(t, DT)
        energies.append(w.wave_energy(t + 1, DT))
    energies = np.array(energies)
    assert np.all(energies[1:] <= energies[:-1] * (1.0 + 1e-13))
    assert np.all(energies[-1] < 0.99 * energies[0])
    plain = np.array([w.wave_energy(t)[0] for t in range(101)])
    assert plain[-1] < plain[0]


def test_volume_conserved_over_10000_steps(damped):
    w = damped
    rng = np.random.default_rng(4)
    R, T = w.R, w.T
    w.reset()
    w.imp_u.fill(0.0)
    w.imp_v.fill(0.0)
    w.set_state(0, 0.05 * rng.normal(size=(2, R, R)))
    sum0 = w.eta_numpy(0).sum(axis=(1, 2))
    vol0 = w.volume(0)
    bump = np.abs(rng.normal(size=(R, R)))
    disp = np.zeros((T, 2, R, R))
    for _ in range(100):                                  # 100 x 100 steps
        disp[:, 1] = 0.02 * bump[None] * rng.uniform(0.0, 1.0, size=(T, 1, 1))   # env 1: the body moves in and out
        w.disp.from_numpy(disp)
        fused_cycle(w, DT)
        w.copy_last_to_first()
    scale = H * 64.0                                      # depth x pool area, m^3
    assert abs(w.eta_numpy(0)[0].sum() - sum0[0]) * w.cell_area < 1e-12 * scale
    assert np.all(np.abs(w.volume(0) - vol0) < 1e-12 * scale)
    assert abs(w.eta_numpy(0)[1].sum() - sum0[1]) > 1e-3  # the displacement did raise the surface


def test_no_nan_over_60_seconds_of_random_impulses(damped):
    w = damped
    rng = np.random.default_rng(5)
    R, T = w.R, w.T
    w.reset()
    w.disp.fill(0.0)
    peak = 0.0
    for cycle in range(288):                              # 288 x 100 steps = 60 s
        iu = np.zeros((T, 2, R + 1, R))
        iv = np.zeros((T, 2, R, R + 1))
        for imp in (iu, iv):
            hits = rng.integers(0, [T - 1, 2, imp.shape[2], imp.shape[3]], size=(5, 4))
            imp[tuple(hits.T)] = rng.normal(scale=30.0, size=5)         # N s: up to ~1 m/s kicks
        w.imp_u.from_numpy(iu)
        w.imp_v.from_numpy(iv)
        fused_cycle(w, DT)
        w.copy_last_to_first()
        if cycle % 24 == 0:
            eta = w.eta_numpy(0)
            assert np.all(np.isfinite(eta))
            peak = max(peak, np.abs(eta).max())
    eta, (u, v) = w.eta_numpy(0), w.velocity_numpy(0)
    assert np.all(np.isfinite(eta)) and np.all(np.isfinite(u)) and np.all(np.isfinite(v))
    assert 1e-4 < peak < H


# ---------------------------------------------------------------------------------------------- paths
@pytest.fixture(scope="module", params=[1, 2], ids=["substeps1", "substeps2"])
def paths(request):
    return grid(water(resolution=24, refresh_every=5, substeps=request.param), 3, 101)


def random_sources(w, rng, envs):
    R, T = w.R, w.T
    shapes = {"disp": (T, w.E, R, R), "imp_u": (T, w.E, R + 1, R), "imp_v": (T, w.E, R, R + 1)}
    out = {}
    for name, shape in shapes.items():
        a = np.zeros(shape)
        scale = 0.01 if name == "disp" else 5.0
        a[::w.refresh_every, envs] = scale * rng.normal(size=a[::w.refresh_every, envs].shape)
        out[name] = a
    return out


def run_path(w, state, sources, fast):
    for name, a in sources.items():
        getattr(w, name).from_numpy(a)
    w.set_state(0, *state)
    for t in range(w.T - 1):
        w.step_all_fast(t, DT) if fast else w.step(t, DT)
    return [w.eta_numpy(w.T - 1), *w.velocity_numpy(w.T - 1)]


def test_fast_and_differentiable_paths_agree(paths):
    w = paths
    rng = np.random.default_rng(6)
    R = w.R
    state = (0.02 * rng.normal(size=(3, R, R)), 0.1 * rng.normal(size=(3, R + 1, R)),
             0.1 * rng.normal(size=(3, R, R + 1)))
    src = random_sources(w, rng, slice(None))
    fast = run_path(w, state, src, fast=True)
    diff = run_path(w, state, src, fast=False)
    for a, b in zip(fast, diff):
        assert np.abs(a).max() > 1e-3
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_batched_envs_are_independent(paths):
    w = paths
    rng = np.random.default_rng(7)
    R = w.R
    state = [0.02 * rng.normal(size=(3, R, R)), 0.1 * rng.normal(size=(3, R + 1, R)),
             0.1 * rng.normal(size=(3, R, R + 1))]
    for a in state:
        a[0] = 0.0
    src = random_sources(w, rng, slice(1, 3))
    for fast in (True, False):
        out = run_path(w, state, src, fast)
        for a in out:
            assert np.all(a[0] == 0.0) and np.abs(a[1:]).max() > 1e-3


def test_settle_starts_at_rest_around_the_body():
    w = grid(water(resolution=16, refresh_every=1), 1, 3)
    rng = np.random.default_rng(8)
    disp = np.zeros((3, 1, 16, 16))
    disp[:, 0, 6:9, 7:9] = 0.3 * rng.uniform(size=(3, 2))[None]
    w.disp.from_numpy(disp)
    w.settle()
    eta0 = w.eta_numpy(0)
    np.testing.assert_allclose(eta0, disp[0].sum() / 256.0, rtol=1e-14)
    assert abs(w.volume(0)[0]) < 1e-15
    w.step_all_fast(0, DT)
    w.step_all_fast(1, DT)
    np.testing.assert_allclose(w.eta_numpy(2), eta0, rtol=0, atol=1e-15)


# ---------------------------------------------------------------------------------------------- gradients
@ti.data_oriented
class Loss:
    """loss = sum_e,i,j weight * eta[T-1]^2."""

    def __init__(self, w, weight):
        self.w = w
        self.weight = ti.field(float, weight.shape)
        self.weight.from_numpy(weight)
        self.loss = ti.field(float, (), needs_grad=True)

    @ti.kernel
    def kernel(self):
        for e, i, j in self.weight:
            self.loss[None] += self.weight[e, i, j] * self.w.eta[self.w.K - 1, e, i, j] ** 2

    def forward(self, state, sources):
        w = self.w
        for name, a in sources.items():
            getattr(w, name).from_numpy(a)
        w.set_state(0, *state)
        for t in range(w.T - 1):
            w.step(t, DT)
        self.loss[None] = 0.0
        self.kernel()
        return self.loss[None]


@pytest.mark.parametrize("substeps", [1, 2])
def test_gradient_through_20_steps_matches_finite_differences(substeps):
    w = grid(water(resolution=16, refresh_every=5, substeps=substeps), 2, 21, requires_grad=True)
    rng = np.random.default_rng(9)
    R = w.R
    state = [0.02 * rng.normal(size=(2, R, R)), 0.1 * rng.normal(size=(2, R + 1, R)),
             0.1 * rng.normal(size=(2, R, R + 1))]
    for a, axis in ((state[1], 1), (state[2], 2)):
        np.moveaxis(a, axis, 0)[[0, R]] = 0.0
    src = random_sources(w, rng, slice(None))
    loss = Loss(w, rng.uniform(0.5, 1.5, size=(2, R, R)))
    loss.forward(state, src)
    w.zero_grads()
    loss.loss.grad[None] = 1.0
    loss.kernel.grad()
    for t in reversed(range(w.T - 1)):
        w.step_grad(t, DT)
    # (input, gradient at slot 0): the initial state along 3 random directions for eta, and the sources
    inputs = [("eta", 0), ("eta", 0), ("eta", 0), ("u", 0), ("v", 0), ("disp", 0), ("imp_u", 0), ("imp_v", 0),
              ("disp", 5)]
    grads = {name: getattr(w, name).grad.to_numpy() for name in ("eta", "u", "v", "disp", "imp_u", "imp_v")}
    # the stages also work under ti.ad.Tape (state and sources set outside: their writes must not be taped)
    loss.forward(state, src)
    w.set_state(0, *state)
    loss.loss[None] = 0.0
    with ti.ad.Tape(loss=loss.loss):
        for t in range(w.T - 1):
            w.step(t, DT)
        loss.kernel()
    np.testing.assert_allclose(w.eta.grad.to_numpy()[0], grads["eta"][0], rtol=1e-12, atol=1e-12)
    h = 1e-4
    for name, slot in inputs:
        d = rng.normal(size=(2,) + grads[name].shape[2:])
        if name == "u":
            d[:, [0, R]] = 0.0
        if name == "v":
            d[:, :, [0, R]] = 0.0

        def f(sign):
            st = [a.copy() for a in state]
            sr = {k: a.copy() for k, a in src.items()}
            if name in ("eta", "u", "v"):
                st[("eta", "u", "v").index(name)] += sign * h * d
            else:
                sr[name][slot] += sign * h * d
            return loss.forward(st, sr)

        fd = (f(1) - f(-1)) / (2 * h)
        ad = float((grads[name][slot] * d).sum())
        assert abs(fd) > 1e-6 and abs(ad - fd) <= 1e-6 * abs(fd), (name, slot, ad, fd)


# ---------------------------------------------------------------------------------------------- coupling
NB = 8


@ti.data_oriented
class Probe:
    """Evaluates box_wrench for NB boxes (env 0, slot 0) from numpy inputs."""

    def __init__(self, w):
        self.w = w
        vec = lambda g=False: ti.Vector.field(3, float, NB, needs_grad=g)
        self.c, self.f, self.tq = vec(True), vec(True), vec(True)          # gradients w.r.t. the centres only
        self.half, self.v, self.om, self.org = vec(), vec(), vec(), vec()
        self.rot = ti.Matrix.field(3, 3, float, NB)

    @ti.kernel
    def _eval(self):
        for b in range(NB):
            f, tq = self.w.box_wrench_no_deposit(0, 0, self.c[b], self.rot[b], self.half[b], self.v[b], self.om[b],
                                                 self.org[b])
            self.f[b] = f
            self.tq[b] = tq

    @ti.kernel
    def _deposit(self):
        for b in range(NB):
            f, tq = self.w.box_wrench(0, 0, self.c[b], self.rot[b], self.half[b], self.v[b], self.om[b], self.org[b])
            self.f[b] = f
            self.tq[b] = tq

    def __call__(self, c, rot=None, half=(0.1, 0.15, 0.2), v=(0, 0, 0), om=(0, 0, 0), org=None, deposit=False):
        c = np.atleast_2d(np.asarray(c, float))
        n = len(c)

        def fill(a, shape):
            a = np.broadcast_to(np.asarray(a, float), (n,) + shape)
            return np.concatenate([a, np.repeat(a[:1], NB - n, axis=0)])

        self.c.from_numpy(np.concatenate([c, np.tile([[0.0, 0.0, 9.0]], (NB - n, 1))]))   # spare boxes: in the air
        self.rot.from_numpy(fill(np.eye(3) if rot is None else rot, (3, 3)))
        self.half.from_numpy(fill(half, (3,)))
        self.v.from_numpy(fill(v, (3,)))
        self.om.from_numpy(fill(om, (3,)))
        self.org.from_numpy(fill(c if org is None else org, (3,)))
        (self._deposit if deposit else self._eval)()
        return self.f.to_numpy()[:n], self.tq.to_numpy()[:n]


@pytest.fixture(scope="module")
def probes():
    return {"flat": Probe(grid(water(mode="flat"), 1, 2)),
            "exact": Probe(grid(water(mode="flat", buoyancy_cells=1, smoothing=0.0), 1, 2)),
            "quad": Probe(grid(water(mode="flat", drag_model="quadratic"), 1, 2)),
            "face": Probe(grid(water(mode="flat", drag_fraction="face"), 1, 2)),
            "grid": Probe(grid(water(mode="grid", resolution=32), 1, 2))}


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def random_rotations(rng, n):
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    return q * np.sign(np.linalg.det(q))[:, None, None]


def test_buoyancy_statics(probes):
    V = 8 * 0.1 * 0.15 * 0.2
    probes["grid"].w.reset()
    for name in ("flat", "exact", "grid"):
        f, tq = probes[name]([[0.3, -0.7, 2.0], [0.3, -0.7, 1.0], [0.3, -0.7, 3.0]])
        assert abs(f[0, 2] / (RHO * G * V / 2) - 1) < 1e-9 and abs(f[1, 2] / (RHO * G * V) - 1) < 1e-9
        assert np.abs(f[2]).max() < 1e-12 and np.abs(f[:, :2]).max() < 1e-12
        assert np.abs(tq).max() < 1e-9 * RHO * G * V


def test_tilted_box_gets_a_righting_torque(probes):
    for name in ("flat", "grid"):
        f, tq = probes[name]([[0.0, 0.0, 2.0]] * 2, rot=np.array([rot_x(0.3), rot_x(-0.3)]), half=(0.1, 0.3, 0.1))
        assert tq[0, 0] < -0.01 * f[0, 2] * 0.3 and tq[1, 0] > 0.01 * f[1, 2] * 0.3
    f, tq = probes["exact"]([[0.0, 0.0, 2.0]], rot=rot_x(0.3), half=(0.1, 0.3, 0.1))
    assert abs(tq[0, 0]) < 1e-9                           # the assignment's whole-box rule has no torque


def test_linear_and_quadratic_drag(probes):
    A = 4 * 0.15 * 0.2
    vx = 0.7
    f, tq = probes["flat"]([[0.0, 0.0, 1.0]], v=(vx, 0, 0))
    assert abs(f[0, 0] / (-300 * vx * A) - 1) < 1e-9 and abs(f[0, 1]) < 1e-12
    assert np.abs(tq).max() < 1e-9
    f, _ = probes["quad"]([[0.0, 0.0, 1.0]], v=(vx, 0, 0))
    assert abs(f[0, 0] / (-0.5 * RHO * 1.0 * A * vx * vx) - 1) < 1e-9
    # half submerged: half the drag
    f, _ = probes["flat"]([[0.0, 0.0, 2.0]], v=(vx, 0, 0))
    assert abs(f[0, 0] / (-150 * vx * A) - 1) < 1e-9


def test_face_fraction_wets_only_the_submerged_faces(probes):
    A = 4 * 0.1 * 0.15
    c = [[0.0, 0.0, 1.98]] * 2                  # 0.22 of 0.4 m submerged, moving up / down
    v = np.array([[0, 0, 0.5], [0, 0, -0.5]])
    f_box, _ = probes["flat"](c, v=v)
    f_face, _ = probes["face"](c, v=v)
    buoy = RHO * G * 8 * 0.1 * 0.15 * 0.2 * 0.55
    np.testing.assert_allclose(f_box[:, 2] - buoy, [-150 * A * 0.55, 150 * A * 0.55], rtol=1e-8)
    # top half box: 0.02 of its 0.2 m wet; bottom half box: all wet
    np.testing.assert_allclose(f_face[:, 2] - buoy, [-150 * A * 0.1, 150 * A], rtol=1e-8)


def test_drag_damps_rotation_about_a_joint(probes):
    rng = np.random.default_rng(10)
    om = rng.normal(size=(6, 3))
    c = np.tile([0.0, 0.0, 1.0], (6, 1))
    for name in ("flat", "quad", "face", "grid"):
        _, tq = probes[name](c, om=om, half=(0.03, 0.03, 0.15), org=[0.0, 0.0, 1.15])
        assert np.all(np.einsum("ij,ij->i", tq, om) < -1e-3 * np.linalg.norm(om, axis=1) ** 2)


def test_flat_mode_is_the_assignment_formula(probes):
    rng = np.random.default_rng(11)
    n = NB
    rot = random_rotations(rng, n)
    half = rng.uniform(0.03, 0.2, size=(n, 3))
    c = np.c_[rng.uniform(-3, 3, size=(n, 2)), 2.0 + rng.uniform(-0.25, 0.25, n)]
    v = rng.normal(size=(n, 3))
    v *= np.maximum(1.0, 0.5 / np.linalg.norm(v, axis=1))[:, None]
    org = c + rng.normal(scale=0.2, size=(n, 3))
    f, tq = probes["exact"](c, rot=rot, half=half, v=v, org=org)
    ext = np.abs(rot[:, 2, :] * half).sum(axis=1)
    frac = np.clip((2.0 - (c[:, 2] - ext)) / (2 * ext), 0.0, 1.0)
    vol = 8 * half.prod(axis=1)
    vhat = v / np.linalg.norm(v, axis=1)[:, None]
    facing = 0.0
    for k in range(3):
        area = 4 * half[:, (k + 1) % 3] * half[:, (k + 2) % 3]
        facing = facing + np.abs(np.einsum("ij,ij->i", rot[:, :, k], vhat)) * area     # one of the 2 faces faces v
    expect = -300.0 * v * (facing * frac)[:, None]
    expect[:, 2] += RHO * G * vol * frac
    assert np.any((frac > 0) & (frac < 1)) and frac.min() == 0.0 and frac.max() == 1.0
    np.testing.assert_allclose(f, expect, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(tq, np.cross(c - org, expect), rtol=1e-9, atol=1e-9)


def test_still_grid_equals_flat_and_deposits_match(probes):
    rng = np.random.default_rng(12)
    n = NB
    args = dict(rot=random_rotations(rng, n), half=rng.uniform(0.03, 0.2, size=(n, 3)),
                v=rng.normal(size=(n, 3)), om=rng.normal(size=(n, 3)))
    c = np.c_[rng.uniform(-3.9, 3.9, size=(n, 2)), 2.0 + rng.uniform(-0.2, 0.2, n)]
    org = c + rng.normal(scale=0.2, size=(n, 3))
    w = probes["grid"].w
    w.reset()
    f_flat, t_flat = probes["flat"](c, org=org, **args)
    f_grid, t_grid = probes["grid"](c, org=org, **args)
    np.testing.assert_allclose(f_grid, f_flat, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(t_grid, t_flat, rtol=1e-12, atol=1e-12)
    # deposits: submerged volume and drag impulse
    w.clear_sources(0)
    f_still, _ = probes["grid"](c, org=org, deposit=True, **{**args, "v": np.zeros((n, 3)), "om": np.zeros((n, 3))})
    submerged = f_still[:, 2].sum() / (RHO * G)
    assert submerged > 0.01
    assert abs(w.disp.to_numpy()[0].sum() * w.cell_area / submerged - 1) < 1e-12
    assert np.all(w.imp_u.to_numpy()[0] == 0.0)
    w.clear_sources(0)
    f_mov, _ = probes["grid"](c, org=org, deposit=True, **args)
    drag = f_mov - f_still
    dtr = w.config.dt * w.config.refresh_every
    np.testing.assert_allclose(w.imp_u.to_numpy()[0].sum(), -drag[:, 0].sum() * dtr, rtol=1e-12)
    np.testing.assert_allclose(w.imp_v.to_numpy()[0].sum(), -drag[:, 1].sum() * dtr, rtol=1e-12)


def test_buoyancy_response_to_the_surface_is_the_transpose_of_the_displacement(probes):
    # dF_z / d eta_i = -rho g A_cell d disp_i / d z: the buoyancy's work on the body and the source's work on the
    # waves cancel, so the coupling cannot pump energy into body + water (it did when disp depended on eta)
    p = probes["grid"]
    w = p.w
    c = np.array([[0.31, -0.17, 2.03], [-1.1, 0.6, 1.95]])       # both cut the surface; sub-boxes span cells
    rot = np.array([rot_x(0.2), random_rotations(np.random.default_rng(14), 1)[0]])
    half = (0.2, 0.3, 0.1)
    h = 1e-6

    def deposit(dz):
        w.reset()
        w.clear_sources(0)
        p(c + [0, 0, dz], rot=rot, half=half, deposit=True)
        return w.disp.to_numpy()[0, 0]

    ddisp_dz = (deposit(h) - deposit(-h)) / (2 * h)
    cells = np.argwhere(np.abs(ddisp_dz) > 0)
    assert len(cells) > 12                                        # the boxes cover many 0.25 m cells
    dF = np.zeros_like(ddisp_dz)
    for i, j in cells:
        fz = []
        for sign in (1, -1):
            eta = np.zeros((1, w.R, w.R))
            eta[0, i, j] = sign * h
            w.set_state(0, eta)
            fz.append(p(c, rot=rot, half=half)[0][:, 2].sum())
        dF[i, j] = (fz[0] - fz[1]) / (2 * h)
    w.reset()
    np.testing.assert_allclose(dF, -RHO * G * w.cell_area * ddisp_dz, rtol=1e-6, atol=1e-6 * np.abs(dF).max())


def test_wave_surface_lifts_the_box(probes):
    w = probes["grid"].w
    eta = np.zeros((1, w.R, w.R))
    eta[0] = 0.05
    w.set_state(0, eta)
    f, _ = probes["grid"]([[0.0, 0.0, 2.0]])
    V = 8 * 0.1 * 0.15 * 0.2
    assert abs(f[0, 2] / (RHO * G * V * 0.625) - 1) < 1e-9        # surface 5 cm higher: 0.25 m of 0.4 m submerged
    w.reset()


def test_deposit_gradient_matches_finite_differences():
    # reverse mode of the sub-box displacement splat: d(sum W disp) / d(box centre), float64 central differences
    w = grid(water(mode="grid", resolution=32), 1, 2, requires_grad=True)
    p = Probe(w)
    rng = np.random.default_rng(15)
    n = NB
    args = dict(rot=random_rotations(rng, n), half=rng.uniform(0.05, 0.2, size=(n, 3)))
    c = np.c_[rng.uniform(-3, 3, size=(n, 2)), 2.0 + rng.uniform(-0.05, 0.05, n)]
    weight = rng.uniform(0.5, 1.5, size=(w.R, w.R))

    def loss(cc):
        w.clear_sources(0)
        p(cc, deposit=True, **args)
        return float((w.disp.to_numpy()[0, 0] * weight).sum())

    loss(c)
    w.zero_grads()
    w.disp.grad.from_numpy(np.broadcast_to(weight, (2, 1, w.R, w.R)).copy())
    p.f.grad.fill(0.0)
    p.tq.grad.fill(0.0)
    p.c.grad.fill(0.0)
    p._deposit.grad()
    ad = p.c.grad.to_numpy()[:n]
    h = 1e-6
    fd = np.zeros((n, 3))
    for b in range(n):
        for d in range(3):
            dc = np.zeros((n, 3))
            dc[b, d] = h
            fd[b, d] = (loss(c + dc) - loss(c - dc)) / (2 * h)
    assert np.abs(fd[:, 2]).min() > 1e-3                  # every box cuts the still level
    np.testing.assert_allclose(ad, fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())


def test_box_wrench_gradient_matches_finite_differences(probes):
    p = probes["grid"]
    w = p.w
    rng = np.random.default_rng(13)
    w.set_state(0, 0.03 * rng.normal(size=(1, w.R, w.R)), 0.2 * rng.normal(size=(1, w.R + 1, w.R)),
                0.2 * rng.normal(size=(1, w.R, w.R + 1)))
    n = NB
    args = dict(rot=random_rotations(rng, n), half=rng.uniform(0.05, 0.2, size=(n, 3)), v=rng.normal(size=(n, 3)),
                om=rng.normal(size=(n, 3)))
    c = np.c_[rng.uniform(-3, 3, size=(n, 2)), 2.0 + rng.uniform(-0.03, 0.03, n)]
    org = c + rng.normal(scale=0.2, size=(n, 3))
    p(c, org=org, **args)
    p.f.grad.from_numpy(np.tile([0.0, 0.0, 1.0], (NB, 1)))
    p.c.grad.fill(0.0)
    p._eval.grad()
    grad_z = p.c.grad.to_numpy()[:n, 2]
    h = 1e-6
    up, _ = p(c + [0, 0, h], org=org, **args)
    dn, _ = p(c - [0, 0, h], org=org, **args)
    fd = (up[:, 2] - dn[:, 2]) / (2 * h)
    assert np.abs(fd).min() > 50.0                        # every box cuts the surface
    np.testing.assert_allclose(grad_z, fd, rtol=1e-6)
    w.reset()


def handout_forces(c, rot, half, v, om, org, surface=H, c_drag=300.0):
    """The course handout's fluid forces on one box, by its formulas: buoyancy rho g V f and the faces' linear drag
    -c A_k f (n_k . v)+ v / |v|, from the centre's velocity v (v_org + om x (c - org)), both at the centre; f is the
    fraction of the box's vertical span [z - e, z + e], e = sum_k |R_zk| h_k, below the surface. Returns (force,
    torque about org)."""
    v = np.asarray(v) + np.cross(om, np.asarray(c) - org)
    e = np.abs(rot[2]) @ half
    f = min(max((surface - (c[2] - e)) / (2 * e), 0.0), 1.0)
    force = np.array([0.0, 0.0, RHO * G * 8 * np.prod(half) * f])
    speed = np.linalg.norm(v)
    for k in range(3):
        area = 4 * half[(k + 1) % 3] * half[(k + 2) % 3]
        force -= c_drag * area * f * abs(rot[:, k] @ v) / speed * np.asarray(v)
    return force, np.cross(np.asarray(c) - org, force)


def test_assignment_mode_is_the_handouts_formulas():
    probe = Probe(grid(water(mode="flat", **ASSIGNMENT_WATER), 1, 2))
    flat = Probe(grid(water(mode="flat"), 1, 2))
    rng = np.random.default_rng(22)
    rot = np.array([rot_x(0.4), random_rotations(rng, 1)[0], np.eye(3), rot_x(-1.1)])
    half = np.array([[0.1, 0.15, 0.2], [0.05, 0.2, 0.08], [0.1, 0.1, 0.3], [0.04, 0.25, 0.06]])
    c = np.array([[0.5, -1.0, 1.95], [0.0, 0.0, 2.03], [1.0, 2.0, 1.0], [-2.0, 0.0, 2.5]])   # part, part, all, none
    v = np.array([[0.3, -0.2, 0.5], [-1.0, 0.4, 0.1], [0.0, 0.7, -0.2], [1.0, 1.0, 1.0]])
    om = np.array([[1.0, 2.0, -3.0], [0.0, -4.0, 1.0], [5.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    org = c + np.array([[0.1, -0.2, 0.3], [0.2, 0.0, -0.1], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]])
    got_f, got_t = probe(c, rot=rot, half=half, v=v, om=om, org=org)
    for b in range(4):
        want_f, want_t = handout_forces(c[b], rot[b], half[b], v[b], om[b], org[b])
        np.testing.assert_allclose(got_f[b], want_f, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(got_t[b], want_t, rtol=1e-8, atol=1e-10)
    assert abs(got_f[0, 2]) > 10 and np.abs(got_f[3]).max() == 0.0       # in and out of the water
    # hand-computed: an upright 0.2 x 0.3 x 0.4 m box 0.1 m deep (a quarter under), its centre moving at 1 m/s
    # along x and spinning about it
    f, t = probe([[0.0, 0.0, 2.1]], half=(0.1, 0.15, 0.2), v=(1.0, 0, 0), om=(0, 0, 7.0))
    np.testing.assert_allclose(f[0], [-300 * 0.12 * 0.25, 0.0, 1010 * 9.81 * 0.024 * 0.25], rtol=1e-9)
    np.testing.assert_allclose(t[0], [0.0, 0.0, 0.0], atol=1e-12)
    # the default flat mode is not this model: its drag sees the spin and its buoyancy the sub-boxes' torque
    flat_f, flat_t = flat(c, rot=rot, half=half, v=v, om=om, org=org)
    assert np.abs(flat_f[:3] - got_f[:3]).max() > 1e-3 and np.abs(flat_t[:3] - got_t[:3]).max() > 1e-3
