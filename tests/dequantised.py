"""The platform node's de-quantised setpoint trajectory, for tests that compare its legs with it.

:func:`smoothed` is :func:`hil.platform.limits.smooth_target` written out with numpy: the
triangular FIR of ``SMOOTH_TICKS`` over the trajectory's samples from the tick the node started
tracking it, its history before that tick filled with that tick's sample.
"""

from __future__ import annotations

import numpy as np

from hil.platform.limits import SMOOTH_TICKS


def smoothed(x: np.ndarray, k0: int = 0) -> np.ndarray:
    """The node's target for the per-tick trajectory ``x`` (n, 6), m, tracked from tick ``k0``
    on (rows before ``k0`` are returned as they are)."""
    x = np.asarray(x, dtype=float)
    m = SMOOTH_TICKS
    w = np.array([m - abs(j - (m - 1)) for j in range(2 * m - 1)], dtype=float) / (m * m)
    padded = np.vstack([np.repeat(x[k0:k0 + 1], 2 * m - 2, axis=0), x[k0:]])
    out = x.copy()
    for i in range(x.shape[1]):
        out[k0:, i] = np.convolve(padded[:, i], w, mode="valid")
    return out
