"""Scalarised spatial algebra (Featherstone) as Taichi funcs.

Spatial motion vectors are pairs (angular, linear) of 3-vectors; spatial forces are (moment, force).
A spatial inertia is stored as three 3x3 blocks ``[[A, B], [B^T, C]]`` (A, C symmetric).
A Plücker transform from a parent frame to a child frame is (E, r): E rotates parent coordinates into
child coordinates and r is the child origin in parent coordinates.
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
def mtm(X, Y):
    """X^T Y of 3x3 matrices."""
    return ti.Matrix([[X[0, i] * Y[0, j] + X[1, i] * Y[1, j] + X[2, i] * Y[2, j] for j in ti.static(range(3))]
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


@ti.func
def motion_to_child(E, r, w, v):
    """X m for a motion vector (w, v) given in the parent frame."""
    return mv(E, w), mv(E, v - r.cross(w))


@ti.func
def force_to_parent(E, r, n, f):
    """X^T f for a force (n, f) given in the child frame; returns it in the parent frame."""
    fp = mtv(E, f)
    return mtv(E, n) + r.cross(fp), fp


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
def congruence_sym(E, S):
    """E^T S E of a symmetric S (upper triangle computed, mirrored)."""
    T = mm(S, E)
    return ti.Matrix([[E[0, _UP[i][j][0]] * T[0, _UP[i][j][1]] + E[1, _UP[i][j][0]] * T[1, _UP[i][j][1]]
                       + E[2, _UP[i][j][0]] * T[2, _UP[i][j][1]] for j in ti.static(range(3))]
                      for i in ti.static(range(3))])


@ti.func
def inertia_to_parent(E, r, A, B, C):
    """X^T I X for a spatial inertia given in the child frame; returns the blocks in the parent frame.

    A and C must be symmetric (only their upper triangles are read; Ap and Cp are built symmetric). With
    A1 = E^T A E, B1 = E^T B E, C1 = E^T C E and rx = skew(r): Cp = C1, Bp = B1 + N with N = rx C1, and
    Ap = A1 + M + M^T - N rx with M = rx B1^T (= A1 + rx B1^T - B1 rx - rx C1 rx), the cross products written
    out: column j of rx X is r x X[:, j], row i of X rx is X[i, :] x r."""
    A1 = congruence_sym(E, A)
    B1 = mm(mtm(E, B), E)
    C1 = congruence_sym(E, C)
    N = ti.Matrix([[r[_N1[i]] * C1[_N2[i], j] - r[_N2[i]] * C1[_N1[i], j] for j in ti.static(range(3))]
                   for i in ti.static(range(3))])
    M = ti.Matrix([[r[_N1[i]] * B1[j, _N2[i]] - r[_N2[i]] * B1[j, _N1[i]] for j in ti.static(range(3))]
                   for i in ti.static(range(3))])
    Ap = ti.Matrix([[A1[_UP[i][j]] + M[_UP[i][j]] + M[_UP[i][j][1], _UP[i][j][0]]
                     - (N[_UP[i][j][0], _N1[_UP[i][j][1]]] * r[_N2[_UP[i][j][1]]]
                        - N[_UP[i][j][0], _N2[_UP[i][j][1]]] * r[_N1[_UP[i][j][1]]])
                     for j in ti.static(range(3))] for i in ti.static(range(3))])
    return Ap, B1 + N, C1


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
def axis_angle(axis, angle):
    """Rotation matrix of ``angle`` about unit ``axis`` (Rodrigues)."""
    K = skew(axis)
    return ti.Matrix.identity(float, 3) + ti.sin(angle) * K + (1.0 - ti.cos(angle)) * mm(K, K)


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
