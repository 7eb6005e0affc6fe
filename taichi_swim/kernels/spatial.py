"""Scalarised spatial algebra (Featherstone) as Taichi funcs.

Spatial motion vectors are pairs (angular, linear) of 3-vectors; spatial forces are (moment, force).
A spatial inertia is stored as three 3x3 blocks ``[[A, B], [B^T, C]]`` (A, C symmetric).
"""
import taichi as ti

# Products are written out entry by entry: Taichi 1.7's ``@`` accumulates into a mutable local matrix, whose
# reverse mode compiles super-linearly (two 3x3 products: 90 s; written out: 2 s).


@ti.func
def mm(X, Y):
    """X Y of 3x3 matrices."""
    return ti.Matrix([[X[i, 0] * Y[0, j] + X[i, 1] * Y[1, j] + X[i, 2] * Y[2, j] for j in ti.static(range(3))]
                      for i in ti.static(range(3))])


@ti.func
def mv(X, v):
    """X v of a 3x3 matrix and a 3-vector."""
    return ti.Vector([X[i, 0] * v[0] + X[i, 1] * v[1] + X[i, 2] * v[2] for i in ti.static(range(3))])


@ti.func
def mtv(X, v):
    """X^T v of a 3x3 matrix and a 3-vector."""
    return ti.Vector([X[0, i] * v[0] + X[1, i] * v[1] + X[2, i] * v[2] for i in ti.static(range(3))])


@ti.func
def skew(v):
    """3x3 matrix of the cross product ``v x .``."""
    return ti.Matrix([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


# (i, j) -> the upper-triangle index pair of a symmetric 3x3 matrix's entry: entries (i, j) and (j, i) are built
# from the same expression (merged by common-subexpression elimination), so symmetric results are computed once
# and are exactly symmetric.
_UP = tuple(tuple((min(i, j), max(i, j)) for j in range(3)) for i in range(3))
# (i + 1) % 3 and (i + 2) % 3: the index pairs of the cross product's components.
_N1 = (1, 2, 0)
_N2 = (2, 0, 1)


@ti.func
def sym(S):
    """The symmetric matrix of S's upper triangle (S's lower triangle is not read)."""
    return ti.Matrix([[S[_UP[i][j]] for j in ti.static(range(3))] for i in ti.static(range(3))])


@ti.func
def rotate_sym(R, S):
    """R S R^T of a symmetric S (upper triangle computed, mirrored): S's axes rotated by R."""
    T = mm(R, S)
    return ti.Matrix([[T[_UP[i][j][0], 0] * R[_UP[i][j][1], 0] + T[_UP[i][j][0], 1] * R[_UP[i][j][1], 1]
                       + T[_UP[i][j][0], 2] * R[_UP[i][j][1], 2] for j in ti.static(range(3))]
                      for i in ti.static(range(3))])


@ti.func
def project_joint(A, B, C, Kw, Kv, Uw, Uv):
    """The blocks of I - K U^T (K = U / D): a spatial inertia with the joint's direction projected out. A and C
    symmetric (upper triangles read; the results built symmetric)."""
    Aa = ti.Matrix([[A[_UP[i][j]] - Kw[_UP[i][j][0]] * Uw[_UP[i][j][1]] for j in ti.static(range(3))]
                    for i in ti.static(range(3))])
    Ba = ti.Matrix([[B[i, j] - Kw[i] * Uv[j] for j in ti.static(range(3))] for i in ti.static(range(3))])
    Ca = ti.Matrix([[C[_UP[i][j]] - Kv[_UP[i][j][0]] * Uv[_UP[i][j][1]] for j in ti.static(range(3))]
                    for i in ti.static(range(3))])
    return Aa, Ba, Ca


@ti.func
def inertia_mul(A, B, C, w, v):
    """I (w, v) -> (moment, force)."""
    return mv(A, w) + mv(B, v), mtv(B, w) + mv(C, v)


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
    """Spatial inertia blocks about the body origin of a rigid body (mass, COM, inertia about COM; Ic symmetric,
    its upper triangle read): A = Ic - mass skew(com)^2 = Ic + mass (|com|^2 1 - com com^T) (built symmetric),
    B = mass skew(com), C = mass 1."""
    cc = com.dot(com)
    A = ti.Matrix([[Ic[_UP[i][j]] - mass * com[_UP[i][j][0]] * com[_UP[i][j][1]] + (mass * cc if i == j else 0.0)
                    for j in ti.static(range(3))] for i in ti.static(range(3))])
    B = mass * skew(com)
    C = mass * ti.Matrix.identity(float, 3)
    return A, B, C


@ti.func
def rigid_momentum(mass, com, A, w, v):
    """I (w, v) of a rigid inertia from ``rigid_inertia`` (A its rotational block): (A w + mass com x v,
    mass (v - com x w))."""
    return mv(A, w) + mass * com.cross(v), mass * (v - com.cross(w))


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
    S = A - mm(mm(B, Ci), B.transpose())
    xa = mv(S.inverse(), ra - mv(B, mv(Ci, rl)))
    xl = mv(Ci, rl - mtv(B, xa))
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


@ti.func
def tanh(x):
    """tanh(x) as 1 - 2 / (exp(2x) + 1), x clamped to +-20 (tanh(20) is 1 to float64 round-off): a third of
    Taichi's CPU ``ti.tanh`` (a libm call) in time; absolute error ~1 ulp of 1, and finite derivatives."""
    return 1.0 - 2.0 / (ti.exp(2.0 * ti.min(ti.max(x, -20.0), 20.0)) + 1.0)
