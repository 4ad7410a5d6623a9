"""The 3-DOF nonlinear vehicle plant: longitudinal, lateral and yaw motion.

State vector layout (a 7-tuple of floats)::

    (X, Y, psi, vx, vy, r, delta)

X, Y [m] CG position in the world frame; psi [rad] yaw; vx, vy [m/s] body-frame
velocity; r [rad/s] yaw rate; delta [rad] actual road-wheel steering angle.

Input: :class:`~wavedrive.common.signals.Command` (F [N] total drive force,
split equally between the axles as in the paper's equ:longdyna, and
delta [rad] the commanded steering angle). Disturbances:
:class:`~wavedrive.common.signals.Environment` (slope, head wind, bank).

Model (single-track, Rajamani 2012 ch. 2 and 4; Mitschke 1972)::

    m (vx' - vy r) = F/2 (1 + cos δ) - F_yf sin δ - F_res
    m (vy' + vx r) = F_yf cos δ + F_yr + F/2 sin δ - m g sin(bank)
    Iz r'          = lf (F_yf cos δ + F/2 sin δ) - lr F_yr
    F_res = f_r m g cos(slope) tanh(vx/v_eps) + ½ ρ CdA (vx + wind)|vx + wind| + m g sin(slope)

The first line is the paper's equ:longdyna. Lateral tyre forces follow Pacejka's
magic formula (Pacejka 2005, eq. 4.49) per axle with static loads (no load
transfer)::

    F_y = D sin(C atan(B α - E (B α - atan(B α)))),   D = μ F_z,  B = C_α / (C D)

Steering: a first-order actuator with time constant tau_steer, rate-limited to
ddelta_max, and the command clipped to ±delta_max. The drive force is clipped to
[F_min, F_max]. Positive bank tilts the road down to the right: gravity pulls the
car towards -y (to the right of its heading).

Integration: classic RK4 at ``params.substep`` inside each control period.
Everything here is pure: no clock, no I/O.
"""

from __future__ import annotations

import math

from wavedrive.common.params import G, RHO_AIR, VehicleParams
from wavedrive.common.signals import Command, Environment, Measurement

State = tuple[float, float, float, float, float, float, float]

V_EPS = 0.05  # m/s, smooths the sign of rolling resistance through standstill


def _pacejka(alpha: float, B: float, C: float, D: float, E: float) -> float:
    Ba = B * alpha
    return D * math.sin(C * math.atan(Ba - E * (Ba - math.atan(Ba))))


class Plant:
    """The vehicle plant: holds the state, steps it with RK4.

    ``Plant.step`` saturates the command, integrates one period ``dt`` in fixed
    substeps, and returns the applied (saturated) command.
    """

    __slots__ = ("p", "state", "_c", "_sub", "_n")

    def __init__(self, params: VehicleParams, state: State | None = None) -> None:
        self.p = params
        self.state: State = state if state is not None else (0.0,) * 7
        p = params
        Df = p.mu * p.Fz_f
        Dr = p.mu * p.Fz_r
        # Constants of the derivative, precomputed once (the loop runs at 500x real time).
        self._c = (
            p.m, p.Iz, p.lf, p.lr,
            p.C_af / (p.pac_C * Df), p.pac_C, Df, p.pac_E,
            p.C_ar / (p.pac_C * Dr), Dr,
            0.5 * RHO_AIR * p.CdA, p.f_roll * p.m * G, p.m * G,
            1.0 / p.tau_steer, p.ddelta_max, p.v_slip_min,
        )
        self._sub = 0.0
        self._n = 0

    @classmethod
    def at_speed(cls, params: VehicleParams, v: float, X: float = 0.0, Y: float = 0.0, psi: float = 0.0) -> "Plant":
        """A plant driving straight at speed ``v`` [m/s]."""
        return cls(params, (X, Y, psi, v, 0.0, 0.0, 0.0))

    def derivative(self, s: State, F: float, delta_c: float, env: Environment) -> State:
        """d(state)/dt for force F [N] and steering command delta_c [rad] (both already saturated)."""
        (m, Iz, lf, lr, Bf, C, Df, E, Br, Dr, kaero, kroll, mg, ks, ddmax, vmin) = self._c
        _, _, psi, vx, vy, r, delta = s
        cpsi = math.cos(psi)
        spsi = math.sin(psi)
        vden = vx if vx > vmin else vmin
        alpha_f = delta - math.atan2(vy + lf * r, vden)
        alpha_r = -math.atan2(vy - lr * r, vden)
        Fyf = _pacejka(alpha_f, Bf, C, Df, E)
        Fyr = _pacejka(alpha_r, Br, C, Dr, E)
        cd = math.cos(delta)
        sd = math.sin(delta)
        vrel = vx + env.wind
        F_res = (kroll * math.cos(env.slope) * math.tanh(vx / V_EPS)
                 + kaero * vrel * abs(vrel) + mg * math.sin(env.slope))
        half = 0.5 * F
        lat_f = Fyf * cd + half * sd
        dvx = (half * (1.0 + cd) - Fyf * sd - F_res) / m + vy * r
        dvy = (lat_f + Fyr - mg * math.sin(env.bank)) / m - vx * r
        dr = (lf * lat_f - lr * Fyr) / Iz
        ddelta = ks * (delta_c - delta)
        if ddelta > ddmax:
            ddelta = ddmax
        elif ddelta < -ddmax:
            ddelta = -ddmax
        return (vx * cpsi - vy * spsi, vx * spsi + vy * cpsi, r, dvx, dvy, dr, ddelta)

    def saturate(self, cmd: Command) -> tuple[float, float]:
        """The command the actuators can apply: finite, within force and steering limits.

        A non-finite force or steering command is replaced by zero (coast,
        straight) so it can never reach the integrator.
        """
        p = self.p
        F = cmd.F if math.isfinite(cmd.F) else 0.0
        d = cmd.delta if math.isfinite(cmd.delta) else 0.0
        F = min(max(F, p.F_min), p.F_max)
        d = min(max(d, -p.delta_max), p.delta_max)
        return F, d

    def step(self, cmd: Command, env: Environment, dt: float) -> tuple[float, float]:
        """Advance the state by ``dt`` seconds; return the applied (F, delta_c)."""
        F, dc = self.saturate(cmd)
        if dt != self._sub:
            self._n = max(1, int(math.ceil(dt / self.p.substep - 1e-9)))
            self._sub = dt
        n = self._n
        h = dt / n
        f = self.derivative
        s = self.state
        for _ in range(n):
            k1 = f(s, F, dc, env)
            s2 = tuple(a + 0.5 * h * b for a, b in zip(s, k1))
            k2 = f(s2, F, dc, env)
            s3 = tuple(a + 0.5 * h * b for a, b in zip(s, k2))
            k3 = f(s3, F, dc, env)
            s4 = tuple(a + h * b for a, b in zip(s, k3))
            k4 = f(s4, F, dc, env)
            s = tuple(a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                      for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
        if s[3] < 0.0 and F <= 0.0:
            # Brakes and rolling resistance stop a car; they never drive it backwards.
            s = (s[0], s[1], s[2], 0.0, s[4], s[5], s[6])
        self.state = s  # type: ignore[assignment]
        return F, dc

    def measurement(self) -> Measurement:
        X, Y, psi, vx, vy, r, delta = self.state
        return Measurement(X=X, Y=Y, psi=psi, vx=vx, vy=vy, r=r, delta=delta)
