"""Scalarised spatial algebra (Featherstone) as Taichi funcs.

Spatial motion vectors are pairs (angular, linear) of 3-vectors; spatial forces are (moment, force).
A spatial inertia is stored as three 3x3 blocks ``[[A, B], [B^T, C]]`` (A, C symmetric).
A Plücker transform from a parent frame to a child frame is (E, r): E rotates parent coordinates into
child coordinates and r is the child origin in parent coordinates.
"""
import taichi as ti


@ti.func
def skew(v):
    """3x3 matrix of the cross product ``v x .``."""
    return ti.Matrix([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@ti.func
def motion_to_child(E, r, w, v):
    """X m for a motion vector (w, v) given in the parent frame."""
    return E @ w, E @ (v - r.cross(w))


@ti.func
def force_to_parent(E, r, n, f):
    """X^T f for a force (n, f) given in the child frame; returns it in the parent frame."""
    fp = E.transpose() @ f
    return E.transpose() @ n + r.cross(fp), fp


@ti.func
def inertia_to_parent(E, r, A, B, C):
    """X^T I X for a spatial inertia given in the child frame; returns the blocks in the parent frame."""
    Et = E.transpose()
    A1 = Et @ A @ E
    B1 = Et @ B @ E
    C1 = Et @ C @ E
    rx = skew(r)
    Ap = A1 + rx @ B1.transpose() - B1 @ rx - rx @ C1 @ rx
    Bp = B1 + rx @ C1
    return Ap, Bp, C1


@ti.func
def inertia_mul(A, B, C, w, v):
    """I (w, v) -> (moment, force)."""
    return A @ w + B @ v, B.transpose() @ w + C @ v


@ti.func
def cross_force(w, v, n, f):
    """(w, v) x* (n, f)."""
    return w.cross(n) + v.cross(f), w.cross(f)


@ti.func
def cross_motion(w, v, a, b):
    """(w, v) x (a, b)."""
    return w.cross(a), w.cross(b) + v.cross(a)


@ti.func
def rigid_inertia(mass, com, Ic):
    """Spatial inertia blocks about the body origin of a rigid body (mass, COM, inertia about COM)."""
    cx = skew(com)
    A = Ic - mass * (cx @ cx)
    B = mass * cx
    C = mass * ti.Matrix.identity(float, 3)
    return A, B, C


@ti.func
def axis_angle(axis, angle):
    """Rotation matrix of ``angle`` about unit ``axis`` (Rodrigues)."""
    K = skew(axis)
    return ti.Matrix.identity(float, 3) + ti.sin(angle) * K + (1.0 - ti.cos(angle)) * (K @ K)


@ti.func
def quat_to_mat(w, x, y, z):
    """Rotation matrix of the unit quaternion (w, x, y, z)."""
    return ti.Matrix([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


@ti.func
def solve_spd6(A, B, C, ra, rl):
    """Solve [[A, B], [B^T, C]] (xa, xl) = (ra, rl) for a symmetric positive definite 6x6 by Schur complement."""
    Ci = C.inverse()
    S = A - B @ Ci @ B.transpose()
    xa = S.inverse() @ (ra - B @ (Ci @ rl))
    xl = Ci @ (rl - B.transpose() @ xa)
    return xa, xl


@ti.func
def softplus(x, width):
    """Smooth max(x, 0) with transition ``width`` (same units as x)."""
    z = x / width
    return ti.select(z < 20.0, width * ti.log(1.0 + ti.exp(ti.min(z, 20.0))), x)


@ti.func
def sigmoid(x, width):
    """Smooth step of ``x`` with transition ``width``: derivative of softplus."""
    return 1.0 / (1.0 + ti.exp(-ti.max(ti.min(x / width, 40.0), -40.0)))
