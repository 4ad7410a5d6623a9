"""The kinematic bicycle step both ends integrate (Rajamani 2012, §2.2). Pure code.

One period of the model the vehicle's trajectory module integrates
(`wavedrive.vehicle.trajectory.Trajectory`) and the operator's predictive
display rolls forward (`wavedrive.common.predict`), referenced at the centre
of gravity::

    v̇ = F / m                          (0 <= v <= v_cap; a lowered cap is met at ``decel``)
    δ̇ = clip(δ̇_c + (δ_w - δ)/τ_w, ±ddelta_max),    |δ| <= δ_cap(v)
    β = atan(lr tan δ / L)
    Ẋ = v cos(ψ + β),  Ẏ = v sin(ψ + β),  ψ̇ = v cos β tan δ / L

Speed and steering are advanced first (explicit, with the caps), the pose by
the midpoint rule with the speed and steering at mid-step. δ_cap(v) is
`wavedrive.common.params.friction_steer_cap` (written out in `step`). Units: m, rad, m/s, N, s.
"""

from __future__ import annotations

import math
from math import atan, cos, sin, tan
from typing import NamedTuple

from wavedrive.common.params import G, VehicleParams

#: Share of the brakes' force assumed when the speed cap drops below v (decel = BRAKE_SHARE |F_min| / m).
BRAKE_SHARE = 0.8


class KinStep(NamedTuple):
    """The state after one step, and which caps held during it."""

    X: float  # m
    Y: float  # m
    psi: float  # rad
    v: float  # m/s, speed along the path (>= 0)
    delta: float  # rad, front-wheel steering angle
    capped_v: bool  # the speed cap held v
    capped_delta: bool  # the friction cap held δ


_tuple_new = tuple.__new__


def step(p: VehicleParams, X: float, Y: float, psi: float, v0: float, d0: float, F: float, ddelta: float, dt: float,
         v_cap: float, decel: float, friction_use: float, wheel: float | None = None,
         wheel_return_s: float = 0.0) -> KinStep:
    """Advance the bicycle by ``dt`` [s] under drive force ``F`` [N] and steering rate
    ``ddelta`` [rad/s], pulled towards the wheel angle ``wheel`` [rad] with time
    constant ``wheel_return_s`` [s] (None or 0: no pull). ``v_cap`` [m/s] caps the
    speed, ``decel`` [m/s²] is the braking rate at which a lowered cap is met,
    ``friction_use`` the share of μ g the steering cap allows. Inputs must be finite
    (the callers replace non-finite commands)."""
    if wheel is not None and wheel_return_s > 0.0:
        ddelta += (wheel - d0) / wheel_return_s
    ddmax = p.ddelta_max
    dd = ddmax if ddelta > ddmax else (-ddmax if ddelta < -ddmax else ddelta)
    v1 = v0 + F / p.m * dt
    capped_v = False
    if v1 > v_cap:
        v1 = max(v_cap, min(v1, v0 - decel * dt))  # a lowered cap is met at the braking rate
        capped_v = True
    if v1 < 0.0:
        v1 = 0.0
    d1 = d0 + dd * dt
    L = p.lf + p.lr  # p.L, the property written out (a Python call fewer)
    # The friction cap δ_cap(v1): `friction_steer_cap` written out (one Python call and the
    # builtin min fewer a period; min(a, b) is b only when b < a).
    v2 = v1 * v1
    lim = p.delta_max
    if v2 > 0.0:  # else at rest (or a speed whose square underflows): the steering limit
        lim_mu = atan(friction_use * p.mu * G * L / v2)
        if lim_mu < lim:
            lim = lim_mu
    capped_delta = False
    if d1 > lim or d1 < -lim:
        capped_delta = True
        mag = max(lim, min(abs(d1), abs(d0) - ddmax * dt))
        d1 = math.copysign(mag, d1)
    # Midpoint integration of the pose with the speed and steering at mid-step.
    vm, dm = 0.5 * (v0 + v1), 0.5 * (d0 + d1)
    tan_dm = tan(dm)
    beta = atan(p.lr / L * tan_dm)
    r = vm * cos(beta) * tan_dm / L
    psim = psi + 0.5 * r * dt
    X += vm * cos(psim + beta) * dt
    Y += vm * sin(psim + beta) * dt
    psi += r * dt
    # KinStep(...) without the Python-level __new__ a NamedTuple has (the same tuple)
    return _tuple_new(KinStep, (X, Y, psi, v1, d1, capped_v, capped_delta))


def slip(p: VehicleParams, delta: float) -> float:
    """The kinematic sideslip angle β [rad] at the centre of gravity for steering angle ``delta`` [rad]."""
    return math.atan(p.lr / p.L * math.tan(delta))


def yaw_rate(p: VehicleParams, v: float, delta: float) -> float:
    """The kinematic yaw rate [rad/s] at speed ``v`` [m/s] and steering angle ``delta`` [rad]."""
    return v * math.cos(slip(p, delta)) * math.tan(delta) / p.L


def steer_for_yaw_rate(p: VehicleParams, v: float, r: float) -> float:
    """The steering angle [rad] at which the kinematic bicycle at speed ``v`` [m/s] turns at
    ``r`` [rad/s]: tan δ = L r / (v cos β) solved with cos β = 1/√(1 + (lr tan δ / L)²),
    i.e. tan δ = L r / √(v² - (lr r)²) (|lr r| < v). v must be > 0."""
    q = v * v - (p.lr * r) ** 2
    if not (q > 0.0):
        return math.copysign(p.delta_max, r)
    return math.atan(p.L * r / math.sqrt(q))
