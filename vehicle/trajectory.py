"""The trajectory module: decoded operator commands -> desired trajectory (§II-B).

The follower's decoded wave outputs x_f = (F_f, δ̇_f) drive a kinematic bicycle
model referenced at the centre of gravity (Rajamani 2012, §2.2)::

    v̇_d = F_f / m                     (clipped so that v_d >= 0)
    δ̇_d = clip(δ̇_f, ±ddelta_max),    |δ_d| <= delta_max
    β   = atan(lr tan δ_d / L)
    Ẋ_d = v_d cos(ψ_d + β),  Ẏ_d = v_d sin(ψ_d + β),  ψ̇_d = r_d = v_d cos β tan δ_d / L

It yields X_d, Y_d, ψ_d (φ_d in the paper), v_xd = v_d cos β, v_yd = v_d sin β,
r_d, and the accelerations the controllers need: a_xd = v̇_xd, a_yd = v̇_yd and
ṙ_d, all in closed form from the same inputs. Pure code.
"""

from __future__ import annotations

import math

from wavedrive.common.params import VehicleParams
from wavedrive.common.signals import Measurement, Reference


class Trajectory:
    """Integrates the kinematic bicycle model one control period at a time."""

    __slots__ = ("p", "X", "Y", "psi", "v", "delta", "rejected")

    def __init__(self, params: VehicleParams) -> None:
        self.p = params
        self.X = self.Y = self.psi = self.v = self.delta = 0.0
        self.rejected = 0  # non-finite inputs replaced by zero

    def reset(self, meas: Measurement) -> None:
        """Start the desired trajectory at the vehicle's current pose and speed."""
        self.X, self.Y, self.psi = meas.X, meas.Y, meas.psi
        self.v = max(0.0, math.hypot(meas.vx, meas.vy))
        self.delta = min(max(meas.delta, -self.p.delta_max), self.p.delta_max)

    def reference(self, F: float = 0.0, ddelta: float = 0.0) -> Reference:
        """The reference at the current state for inputs (F [N], δ̇ [rad/s])."""
        p = self.p
        L = p.L
        k = p.lr / L
        v, d = self.v, self.delta
        if self.v <= 0.0 and F < 0.0:
            F = 0.0
        vdot = F / p.m
        td = math.tan(d)
        beta = math.atan(k * td)
        cb, sb = math.cos(beta), math.sin(beta)
        sec2 = 1.0 + td * td
        bdot = k * sec2 * ddelta / (1.0 + (k * td) ** 2)
        r = v * cb * td / L
        rdot = (vdot * cb * td - v * sb * bdot * td + v * cb * sec2 * ddelta) / L
        return Reference(
            X_d=self.X, Y_d=self.Y, psi_d=self.psi, v_d=v,
            v_xd=v * cb, v_yd=v * sb, r_d=r,
            a_xd=vdot * cb - v * sb * bdot, a_yd=vdot * sb + v * cb * bdot,
            rdot_d=rdot, delta_d=d,
        )

    def step(self, F_f: float, ddelta_f: float, dt: float) -> Reference:
        """Return the reference now (for inputs F_f [N], δ̇_f [rad/s]), then advance by dt.

        The controller compares this reference with the measurement taken at the
        same instant. Non-finite inputs are replaced by zero (counted in ``rejected``).
        """
        p = self.p
        if not math.isfinite(F_f):
            F_f = 0.0
            self.rejected += 1
        if not math.isfinite(ddelta_f):
            ddelta_f = 0.0
            self.rejected += 1
        dmax, ddmax = p.delta_max, p.ddelta_max
        dd = ddmax if ddelta_f > ddmax else (-ddmax if ddelta_f < -ddmax else ddelta_f)
        v0, d0 = self.v, self.delta
        v1 = v0 + F_f / p.m * dt
        if v1 < 0.0:
            v1 = 0.0
        d1 = d0 + dd * dt
        d1 = dmax if d1 > dmax else (-dmax if d1 < -dmax else d1)
        F_eff = (v1 - v0) / dt * p.m if dt > 0 else 0.0
        dd_eff = (d1 - d0) / dt if dt > 0 else 0.0
        ref = self.reference(F_eff, dd_eff)
        # Midpoint integration of the pose with the speed and steering at mid-step.
        vm, dm = 0.5 * (v0 + v1), 0.5 * (d0 + d1)
        beta = math.atan(p.lr / p.L * math.tan(dm))
        r = vm * math.cos(beta) * math.tan(dm) / p.L
        psim = self.psi + 0.5 * r * dt
        self.X += vm * math.cos(psim + beta) * dt
        self.Y += vm * math.sin(psim + beta) * dt
        self.psi += r * dt
        self.v, self.delta = v1, d1
        return ref
