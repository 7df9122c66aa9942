"""The Kalman measurement update with one scalar measurement of the first state, shared by the
clutch-torque filter on (4)/(16b) (`firmware_sim.tcu.estimator`) and the wheel-speed observer
on (5) (`firmware_sim.tcu.wheel_observer`).

With H = [1, 0, ...]: K = P[:, 0] / (P[0, 0] + r), x+ = x + K (z - x[0]), P+ = P - K P[0, :],
symmetrised as (P+ + P+^T) / 2. All elementwise, so it is done in Python floats (the same
IEEE-double operations in the same order as the numpy form, without its per-call overhead on
2x2 and 3x3 arrays).

`propagate_values` is the time update of both filters, A x and A P A^T + Q, in Python floats
too. Both models have an upper-triangular A (the torque states drive the speed, nothing drives
the torque states back: (4) with the clutch-torque model, (5) with the disturbance), and P and
Q are symmetric, so only A's upper triangle is multiplied and only P's upper triangle computed
(mirrored below). Its products are rounded one by one; numpy's BLAS products fuse multiplies
and adds, so its last bits differ from the numpy form's.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fuse_first_state", "fuse_first_state_values", "propagate_values", "upper_rows"]


def fuse_first_state(
    x: np.ndarray, p: np.ndarray, z: float, r: float
) -> tuple[np.ndarray, np.ndarray]:
    """(x+, P+) after the measurement z of x[0] with variance r (see the module doc)."""
    x_new, sym = fuse_first_state_values(x.tolist(), p.tolist(), z, r)
    return np.array(x_new), np.array(sym)


def fuse_first_state_values(xs: list, rows: list, z: float, r: float) -> tuple[list, list]:
    """`fuse_first_state` on Python lists (x, and P by rows): for updates in a row."""
    if len(xs) == 2:
        return _fuse2(xs, rows, z, r)
    if len(xs) == 3:
        return _fuse3(xs, rows, z, r)
    return _fuse(xs, rows, z, r)


def _fuse(xs: list, rows: list, z: float, r: float) -> tuple[list, list]:
    """Any number of states: the update of the module doc, element by element."""
    s = rows[0][0] + r
    gain = [row[0] / s for row in rows]
    innovation = z - xs[0]
    x_new = [xi + ki * innovation for xi, ki in zip(xs, gain, strict=True)]
    top = rows[0]
    q = [
        [v - ki * t for v, t in zip(row, top, strict=True)]
        for row, ki in zip(rows, gain, strict=True)
    ]
    n = len(q)
    return x_new, [[0.5 * (q[i][j] + q[j][i]) for j in range(n)] for i in range(n)]


def _fuse2(xs: list, rows: list, z: float, r: float) -> tuple[list, list]:
    """`_fuse` written out for two states (the same operations in the same order)."""
    x0, x1 = xs
    (p00, p01), (p10, p11) = rows
    s = p00 + r
    k0, k1 = p00 / s, p10 / s
    e = z - x0
    q00, q01 = p00 - k0 * p00, p01 - k0 * p01
    q10, q11 = p10 - k1 * p00, p11 - k1 * p01
    c01 = 0.5 * (q01 + q10)
    return [x0 + k0 * e, x1 + k1 * e], [[0.5 * (q00 + q00), c01], [c01, 0.5 * (q11 + q11)]]


def _fuse3(xs: list, rows: list, z: float, r: float) -> tuple[list, list]:
    """`_fuse` written out for three states (the same operations in the same order)."""
    x0, x1, x2 = xs
    (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = rows
    s = p00 + r
    k0, k1, k2 = p00 / s, p10 / s, p20 / s
    e = z - x0
    q00, q01, q02 = p00 - k0 * p00, p01 - k0 * p01, p02 - k0 * p02
    q10, q11, q12 = p10 - k1 * p00, p11 - k1 * p01, p12 - k1 * p02
    q20, q21, q22 = p20 - k2 * p00, p21 - k2 * p01, p22 - k2 * p02
    c01, c02, c12 = 0.5 * (q01 + q10), 0.5 * (q02 + q20), 0.5 * (q12 + q21)
    x_new = [x0 + k0 * e, x1 + k1 * e, x2 + k2 * e]
    return x_new, [
        [0.5 * (q00 + q00), c01, c02],
        [c01, 0.5 * (q11 + q11), c12],
        [c02, c12, 0.5 * (q22 + q22)],
    ]


def upper_rows(a: np.ndarray) -> list[list[float]]:
    """A (2x2 or 3x3, upper triangular) by rows as floats, for `propagate_values`; ValueError
    if it is not upper triangular or not of that size."""
    if a.shape not in ((2, 2), (3, 3)) or np.any(np.tril(a, -1) != 0.0):
        raise ValueError(f"the transition matrix must be 2x2 or 3x3 upper triangular, got {a!r}")
    return a.tolist()


def propagate_values(a: list, x: list, p: list, q: list) -> tuple[list, list]:
    """(A x, A P A^T + Q) for an upper-triangular A (`upper_rows`) and symmetric P, Q, all
    Python lists by rows (see the module doc)."""
    if len(x) == 3:
        return _propagate3(a, x, p, q)
    return _propagate2(a, x, p, q)


def _propagate2(a: list, x: list, p: list, q: list) -> tuple[list, list]:
    (a00, a01), (_, a11) = a
    (p00, p01), (_, p11) = p
    (q00, q01), (_, q11) = q
    x0, x1 = x
    m00, m01, m11 = a00 * p00 + a01 * p01, a00 * p01 + a01 * p11, a11 * p11  # A P
    n01 = m01 * a11 + q01
    return [a00 * x0 + a01 * x1, a11 * x1], [
        [m00 * a00 + m01 * a01 + q00, n01],
        [n01, m11 * a11 + q11],
    ]


def _propagate3(a: list, x: list, p: list, q: list) -> tuple[list, list]:
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = a
    (p00, p01, p02), (_, p11, p12), (_, _, p22) = p
    (q00, q01, q02), (_, q11, q12), (_, _, q22) = q
    x0, x1, x2 = x
    # the upper rows of A P that A P A^T's upper triangle needs
    m00 = a00 * p00 + a01 * p01 + a02 * p02
    m01 = a00 * p01 + a01 * p11 + a02 * p12
    m02 = a00 * p02 + a01 * p12 + a02 * p22
    m11 = a11 * p11 + a12 * p12
    m12 = a11 * p12 + a12 * p22
    m22 = a22 * p22
    n01 = m01 * a11 + m02 * a12 + q01
    n02 = m02 * a22 + q02
    n12 = m12 * a22 + q12
    return [a00 * x0 + a01 * x1 + a02 * x2, a11 * x1 + a12 * x2, a22 * x2], [
        [m00 * a00 + m01 * a01 + m02 * a02 + q00, n01, n02],
        [n01, m11 * a11 + m12 * a12 + q11, n12],
        [n02, n12, m22 * a22 + q22],
    ]
