"""Tracking metrics shared by the simulator, the live experiments and the tables.

Settling time: the time after ``t0`` of the last sample outside the band
(0 if the error is inside the band from ``t0`` on; None if it is still outside at
the end of the window). Maximum deviation before the disturbance (h1, l1): the
largest |error| from the first time the error enters the band after the
reference change until the disturbance onset (overshoot and ripple, not the
reference step itself). After the disturbance (h2, l2): the largest |error| from
the onset to the end of the run.

Bands (defined once, stated in the README): speed ±0.5 km/h; lateral ±0.05 m.
"""

from __future__ import annotations

import numpy as np

SPEED_BAND_KMH = 0.5
LATERAL_BAND_M = 0.05


def settling_time(t: np.ndarray, err: np.ndarray, t0: float, t1: float, band: float) -> float | None:
    """Time from t0 until |err| stays within band (window [t0, t1))."""
    m = (t >= t0) & (t < t1)
    tt, ee = t[m], np.abs(err[m])
    if tt.size == 0:
        return None
    out = np.nonzero(ee > band)[0]
    if out.size == 0:
        return 0.0
    last = out[-1]
    if last == tt.size - 1:
        return None
    return float(tt[last + 1] - t0)


def max_dev_after_entry(t: np.ndarray, err: np.ndarray, t0: float, t1: float, band: float) -> float:
    """max |err| on [first entry into the band after t0, t1)."""
    m = (t >= t0) & (t < t1)
    ee = np.abs(err[m])
    if ee.size == 0:
        return float("nan")
    inside = np.nonzero(ee <= band)[0]
    if inside.size == 0:
        return float(ee.max())
    return float(ee[inside[0]:].max())


def max_dev(t: np.ndarray, err: np.ndarray, t0: float, t1: float) -> float:
    m = (t >= t0) & (t < t1)
    return float(np.abs(err[m]).max()) if m.any() else float("nan")


def percentile(x, q: float) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.percentile(x, q)) if x.size else float("nan")
