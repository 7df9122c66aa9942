"""The Kalman measurement update with one scalar measurement of the first state, shared by the
clutch-torque filter on (4)/(16b) (`firmware_sim.tcu.estimator`) and the wheel-speed observer
on (5) (`firmware_sim.tcu.wheel_observer`).

With H = [1, 0, ...]: K = P[:, 0] / (P[0, 0] + r), x+ = x + K (z - x[0]), P+ = P - K P[0, :],
symmetrised as (P+ + P+^T) / 2. All elementwise, so it is done in Python floats (the same
IEEE-double operations in the same order as the numpy form, without its per-call overhead on
2x2 and 3x3 arrays).
"""

from __future__ import annotations

import numpy as np

__all__ = ["fuse_first_state", "fuse_first_state_values"]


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
