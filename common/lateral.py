"""Linear lateral models shared by the controllers (nominal parameters, no disturbances).

Body-frame lateral dynamics, the paper's equ:latdyn (with the (1,2) entry of H
read as ``-v_x - ...``: the printed ``-M v_x`` is dimensionally inconsistent;
Rajamani 2012 eq. 2.31 has ``-v_x``)::

    [v̇_y; ṙ] = H [v_y; r] + D δ + [F_β; 0]

Error model in path coordinates (Rajamani 2012 eq. 2.45), state
E2 = [e2, ė2, e3, ė3] (lateral and heading error)::

    Ė2 = A(v_x) E2 + B1 δ + B2 ψ̇_des

Cornering stiffnesses are per axle (the paper's 2C_f, 2C_r).
"""

from __future__ import annotations

import numpy as np

from wavedrive.common.params import VehicleParams


def H_matrix(p: VehicleParams, vx: float) -> np.ndarray:
    """equ:aaaaaa1 at longitudinal speed vx [m/s] (floored at v_slip_min)."""
    v = max(vx, p.v_slip_min)
    Cf, Cr = p.C_af, p.C_ar
    return np.array([
        [-(Cf + Cr) / (p.m * v), -v - (Cf * p.lf - Cr * p.lr) / (p.m * v)],
        [-(Cf * p.lf - Cr * p.lr) / (p.Iz * v), -(Cf * p.lf**2 + Cr * p.lr**2) / (p.Iz * v)],
    ])


def D_vector(p: VehicleParams) -> np.ndarray:
    """equ:ddddd: [2C_f/M, 2C_f l_f/I_z]."""
    return np.array([p.C_af / p.m, p.C_af * p.lf / p.Iz])


def error_model(p: VehicleParams, vx: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B1, B2) of the path-coordinate lateral error model at speed vx."""
    v = max(vx, p.v_slip_min)
    Cf, Cr, m, Iz, lf, lr = p.C_af, p.C_ar, p.m, p.Iz, p.lf, p.lr
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [0.0, -(Cf + Cr) / (m * v), (Cf + Cr) / m, (-Cf * lf + Cr * lr) / (m * v)],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, -(Cf * lf - Cr * lr) / (Iz * v), (Cf * lf - Cr * lr) / Iz, -(Cf * lf**2 + Cr * lr**2) / (Iz * v)],
    ])
    B1 = np.array([0.0, Cf / m, 0.0, Cf * lf / Iz])
    B2 = np.array([0.0, (-Cf * lf + Cr * lr) / (m * v) - v, 0.0, -(Cf * lf**2 + Cr * lr**2) / (Iz * v)])
    return A, B1, B2
