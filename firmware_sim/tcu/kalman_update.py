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

__all__ = ["fuse_first_state"]


def fuse_first_state(
    x: np.ndarray, p: np.ndarray, z: float, r: float
) -> tuple[np.ndarray, np.ndarray]:
    """(x+, P+) after the measurement z of x[0] with variance r (see the module doc)."""
    xs, rows = x.tolist(), p.tolist()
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
    sym = [[0.5 * (q[i][j] + q[j][i]) for j in range(n)] for i in range(n)]
    return np.array(x_new), np.array(sym)
