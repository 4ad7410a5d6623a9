"""Scripted driver models: the paper's PI operator (§III), a simplified human.

The driver sees only what reaches the operator station: the wave channel's
decoded y_l = (v_l, r_l) and a delayed view of the vehicle (the camera picture,
here its pose), and produces x_l = (F_l [N], δ̇_l [rad/s]).

Speed: a PI law on the speed error, F_l = K_v (v* - v_l) + K_i ∫(v* - v_l), with
K_v = M/τ_v (τ_v = 1.2 s) and K_i = K_v/T_i (T_i = 60 s).

Steering: a preview (pursuit) law. The driver aims at the target path a preview
distance ℓ = v T_p ahead of where it sees the car (camera pose X, Y, ψ) and wants
the wheel at δ* = K_p α + K_i ∫α, α = (heading to the aim point) - (course of the car), with the
pure-pursuit gain K_p = 2L/ℓ; the hands move the wheel at
δ̇_l = (δ* - δ_l)/τ_h - K_r (r_l - r_w), where r_w = v tan δ_l / L is the yaw rate the
wheel asks for and r_l the one the wave channel reports: the driver's feel for a
car that turns more or less than the wheel says. K_r = L/(v_ref τ_r): the yaw-rate
loop through the driver then has the bandwidth 1/τ_r at v_ref (τ_r = 1 s keeps it
well below the lags of the vehicle's own tracking).

With the lateral channel ``phi`` (the paper's (δ̇, φ): the channel reports the
yaw angle φ_l) the feel term compares headings instead:
δ̇_l = (δ* - δ_l)/τ_h - K_φ (φ_l - φ_s), where φ_s is the heading the driver
sees in the camera view, taken onto the branch of the channel's previous
decode φ_l' (φ_s = φ_l' + wrap(ψ_view - φ_l'); the first period: the steady
wave's output -sqrt(2 k2) w_l), so a car that has turned round, or a view
that reports ψ in [-π, π), does not make it jump by 2π. (The heading the
wheel asks for, ∫ v tan δ_l / L dt, is not a usable φ_s: against a bank or
a cross-wind the wheel is held off centre while the heading stays, and that
integral grows without bound.) K_φ = L/(v_ref τ_φ²)
[(rad/s)/rad]: the heading loop δ̇ = -K_φ φ, φ̇ = v δ / L has the characteristic
s² + K_φ v/L, natural frequency 1/τ_φ at v_ref (τ_φ = 1 s), and k2 = 1/K_φ is
the matched impedance (`wavedrive.common.link.default_impedances`). Either
way the law is affine in y_l: x_2 = a_2 - K_2 y_2 with a_2 = (δ* - δ_l)/τ_h +
K_r r_w (``r``) or + K_φ φ_s (``phi``; φ_s does not depend on this period's
y_l, so the closed form below still holds).

Anticipation (``ff_lead`` set: the double lane change's planned path). A
driver who has planned the path steers ahead of it (the anticipatory level of
E. Donges, "A two-level model of driver steering behavior", Human Factors
20(6), 1978): the wheel goes to the path's own steering angle
δ_ff = atan(L κ(X + v T_ff)), κ = Y''(X) the path's curvature [1/m] a lead
T_ff ahead of where the car is seen (T_ff = ``ff_lead`` + the round trip:
the hands' and the reference's lags and the delays it makes up for), and the
preview law acts on the car's deviation from the path only (the compensatory
level): α is measured against the aim heading a car on the path would have,
α_path = atan((Y(X+ℓ) - Y(X))/ℓ) - atan Y'(X). On a closed track
(`Scenario.track`) the same laws run along its centreline's arc length s
(the point nearest to the car seen): the aim point is ℓ further along it,
κ is its curvature at s + v T_ff and α_path its chord angle over ℓ. The pursuit law alone
already commands the curvature of a circle it is on; with the feedforward it
would command it twice.

Both laws are affine in what the driver reads from the wave channel,
x = a - K y. At the wave leader y_l = k x_l - sqrt(2k) w_l contains the driver's own
command, an algebraic loop (Simulink solves it in the paper's model). We solve it
in closed form, x = (a - K b)/(1 + K k) with b = -sqrt(2k) w_l, then apply the
pedal and wheel limits. A reaction time delays the camera view the driver steers by.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from math import atan2, cos, isfinite, pi, sqrt, tan

from wavedrive.common.params import VehicleParams
from wavedrive.common.scenario import Scenario
from wavedrive.common.signals import Measurement, on_branch

#: 2π, as `wavedrive.common.signals.wrap` computes it
_TWO_PI = 2.0 * math.pi


@dataclass
class DriverGains:
    tau_v: float = 1.2  # s, speed response time constant
    ti_v: float = 60.0  # s, speed integral time (K_i = K_v / ti_v)
    T_p: float = 1.2  # s, preview time
    preview_min: float = 0.0  # m, minimum preview distance (0: 3 wheelbases)
    ki_lat: float = 0.05  # 1/s, integral of the heading error
    tau_h: float = 0.15  # s, hand (wheel) time constant
    reaction: float = 0.0  # s, reaction time on the camera view
    tau_r: float = 1.0  # s, time constant of the driver's yaw-rate feel loop (lateral channel r)
    tau_phi: float = 1.0  # s, 1/(natural frequency) of the driver's heading feel loop (lateral channel phi)
    v_ref: float = 0.0  # m/s, speed at which the yaw-rate feel is matched (0: preset default)
    ff_lead: float | None = None  # s, lead of the path-curvature feedforward (None: pursuit alone)


def gains_for_delay(rtt_s: float, base: DriverGains | None = None) -> DriverGains:
    """A driver who knows the link's round-trip delay looks further ahead: T_p + 2 RTT.

    Preview time is how human drivers cope with lag (they anticipate more); the
    HUD shows the measured delay, so the scripted driver may use it too. A
    curvature feedforward (``ff_lead``) leads by the round trip more.
    """
    from dataclasses import replace

    b = base or DriverGains()
    rtt = max(0.0, rtt_s)
    return replace(b, T_p=b.T_p + 2.0 * rtt, ff_lead=None if b.ff_lead is None else b.ff_lead + rtt)


def speed_gain(params: VehicleParams, gains: DriverGains | None = None) -> float:
    """K_v [N/(m/s)], the driver's proportional speed gain."""
    return params.m / (gains or DriverGains()).tau_v


def yaw_rate_gain(params: VehicleParams, gains: DriverGains | None = None) -> float:
    """K_r [(rad/s)/(rad/s)], the driver's yaw-rate feel gain L/(v_ref τ_r)."""
    g = gains or DriverGains()
    v_ref = g.v_ref or params.design.v_nom
    return params.L / (v_ref * g.tau_r)


def heading_gain(params: VehicleParams, gains: DriverGains | None = None) -> float:
    """K_φ [(rad/s)/rad], the driver's heading feel gain L/(v_ref τ_φ²): the loop
    δ̇ = -K_φ φ, φ̇ = v δ / L has the characteristic s² + K_φ v / L, natural
    frequency 1/τ_φ at v_ref."""
    g = gains or DriverGains()
    v_ref = g.v_ref or params.design.v_nom
    return params.L / (v_ref * g.tau_phi * g.tau_phi)


def lateral_gain(params: VehicleParams, gains: DriverGains | None, lateral_channel: str) -> float:
    """The driver's gain on channel 2's output: `heading_gain` for ``phi``, `yaw_rate_gain` for ``r``."""
    return heading_gain(params, gains) if lateral_channel == "phi" else yaw_rate_gain(params, gains)


class ScriptedDriver:
    """Drives a :class:`Scenario`: speed holding always, path following when it has a path."""

    def __init__(self, scenario: Scenario, params: VehicleParams, dt: float = 0.02,
                 gains: DriverGains | None = None, steer: bool | None = None) -> None:
        self.sc, self.p, self.dt = scenario, params, dt
        self._L = params.L  # the wheelbase [m], read a few times a period
        self.g = gains or DriverGains()
        self.Kv = speed_gain(params, self.g)
        self.Ki = self.Kv / self.g.ti_v
        self.Kr = yaw_rate_gain(params, self.g)
        self.Kphi = heading_gain(params, self.g)
        self.phi_s = 0.0  # the seen heading on the channel's branch [rad] (lateral channel phi)
        self._phi_l: float | None = None  # the previous decoded φ_l [rad]
        self.steer = (scenario.path is not None or scenario.track is not None) if steer is None else steer
        self.int_v = 0.0
        self.int_a = 0.0
        self.delta = 0.0  # the wheel, at road-wheel scale
        n = max(0, int(round(self.g.reaction / dt)))
        self._seen: deque = deque(maxlen=n + 1)
        self._delayed = n > 0  # the wave step keeps the views only with a reaction time

    def affine(self, t: float, view: Measurement | None, v_hint: float,
               phi: bool = False) -> tuple[tuple[float, float], tuple[float, float], float]:
        """The driver's law as x_i = a_i - K_i y_i for both channels, and the aim heading;
        ``phi``: channel 2 reports the yaw angle (else the yaw rate; module docstring)."""
        a1, a2, K2, alpha = self._law(self.sc.target_speed(t), view, v_hint, phi)
        return (a1, a2), (self.Kv, K2), alpha

    def _law(self, v_t: float, view: Measurement | None, v_hint: float,
             phi: bool) -> tuple[float, float, float, float]:
        """`affine` as (a_1, a_2, K_2, aim) (K_1 is always ``Kv``), given the target speed
        ``v_t`` = target_speed(t), which the step reuses for the speed integrator.

        Per-period code: the builtins min and max cost ~170 ns a call on Python 3.11, so
        the clips below are written as comparisons (max(a, c) is ``c if a < c else a``,
        the same value for every input, NaN and signed zeros included)."""
        a1 = self.Kv * v_t + self.Ki * self.int_v
        if not self.steer or view is None:
            return a1, 0.0, 0.0, 0.0
        g, L = self.g, self._L
        v = abs(v_hint)
        if v < 0.5:  # max(|v_hint|, 0.5)
            v = 0.5
        ell = v * g.T_p
        ell_min = g.preview_min or 3.0 * L
        if ell < ell_min:  # max(v T_p, ell_min)
            ell = ell_min
        Kp = 2.0 * L / ell
        track = self.sc.track
        if track is None:
            Xa = view.X + ell * cos(view.psi)
            Ya = self.sc.target_y(Xa)
        else:  # a closed track: aim at its centreline ell further along from where the car is seen
            s = track.project(view.X, view.Y)[0]
            Xa, Ya = track.point(s + ell)
        aim = atan2(Ya - view.Y, Xa - view.X)
        # The driver judges where the car is going from the picture (its course,
        # the direction of travel), not from where its nose points: on a banked
        # road or in a cross-wind the car crabs.
        course = view.psi + atan2(view.vy, 0.1 if view.vx < 0.1 else view.vx)  # max(vx, 0.1)
        alpha = (aim - course + pi) % _TWO_PI - pi  # wrap(aim - course), written out
        delta_ff = 0.0
        if g.ff_lead is not None:
            if track is None:
                alpha -= self._path_alpha(view.X, ell)
                kappa = self._curvature(view.X + v * g.ff_lead)
            else:
                alpha -= track.chord_angle(s, ell)
                kappa = track.curvature(s + v * g.ff_lead)
            delta_ff = math.atan(L * kappa)
        delta = self.delta
        a2 = (delta_ff + Kp * alpha + g.ki_lat * self.int_a - delta) / g.tau_h
        if phi:
            K2 = self.Kphi
            return a1, a2 + K2 * self.phi_s, K2, alpha
        K2 = self.Kr
        return a1, a2 + K2 * (v * tan(delta) / L), K2, alpha  # K_r r_w, r_w = v tan δ_l / L

    #: m, the step of the finite differences on the target path (the planned path's grid is 0.5 m)
    PATH_DX = 1.0

    def _curvature(self, X: float) -> float:
        """Y''(X) [1/m] of the target path (central second difference over PATH_DX)."""
        h, y = self.PATH_DX, self.sc.target_y
        return (y(X - h) - 2.0 * y(X) + y(X + h)) / (h * h)

    def _path_alpha(self, X: float, ell: float) -> float:
        """The aim angle [rad] of a car on the path at X, heading along it, previewing ``ell`` [m]."""
        h, y = self.PATH_DX, self.sc.target_y
        heading = math.atan((y(X + h) - y(X - h)) / (2.0 * h))
        return math.atan2(y(X + ell) - y(X), ell) - heading

    def step_direct(self, t: float, y: tuple[float, float], view: Measurement | None) -> tuple[float, float]:
        """One period without a wave channel: the driver reads y = (v, φ) from the camera view."""
        self._seen.append((y, view))
        y, view = self._seen[0]
        p = self.p
        v_t = self.sc.target_speed(t)
        a1, a2, K2, aim = self._law(v_t, view, y[0], False)
        F = a1 - self.Kv * y[0]
        F_sat = min(max(F, p.F_min), p.F_max)
        dd = min(max(a2 - K2 * y[1], -p.ddelta_max), p.ddelta_max) if K2 else 0.0
        self._integrate(v_t, F == F_sat, y[0], aim, dd)
        return F_sat, dd

    def _integrate(self, v_t: float, unsaturated: bool, v_seen: float, aim: float, dd: float) -> None:
        """The speed and heading integrators and the wheel, after a period's commands:
        ``v_t`` the target speed, ``v_seen`` the speed the driver read (comparisons for
        min and max, as in `_law`)."""
        dt = self.dt
        if unsaturated:
            self.int_v += (v_t - v_seen) * dt
        if self.steer:
            g, L, delta_max = self.g, self._L, self.p.delta_max
            v = abs(v_seen)
            if v < 0.5:  # max(|v_seen|, 0.5)
                v = 0.5
            ell = v * g.T_p
            ell_min = g.preview_min or 3.0 * L
            if ell < ell_min:
                ell = ell_min
            delta = self.delta
            if abs(delta) < delta_max:
                self.int_a += aim * dt * 2.0 * L / ell
            delta = delta + dd * dt  # clipped to ±delta_max
            if delta < -delta_max:
                delta = -delta_max
            self.delta = delta_max if delta > delta_max else delta

    def step_wave(self, t: float, leader, w_l: tuple[float, float], view: Measurement | None,
                  v_hint: float) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """One period at a wave leader (an :class:`~wavedrive.operator.core.OperatorCore`;
        its ``lateral_channel`` says what channel 2 reports).

        Returns (x_l, u_l, y_l). ``v_hint`` is the driver's current speed estimate
        (it sets the preview distance).
        """
        if self._delayed:  # a reaction time: the view of ``reaction`` ago (else this one)
            self._seen.append(view)
            view = self._seen[0]
        p = self.p
        w1, w2 = w_l
        phi = leader.lateral_channel == "phi"
        if phi:
            ref = self._phi_l if self._phi_l is not None else -sqrt(2.0 * leader.ch2.k) * w2
            self.phi_s = on_branch(view.psi, ref) if view is not None else ref
        v_t = self.sc.target_speed(t)
        a1, a2, K2, aim = self._law(v_t, view, v_hint, phi)
        # The leader's commands (`OperatorCore.commands`: `wavedrive.common.wave.affine_command`
        # on each channel, written out), then the pedal and steering-rate limits.
        Kv, k = self.Kv, leader.ch1.k
        F = (a1 + Kv * sqrt(2.0 * k) * w1) / (1.0 + Kv * k)
        F_sat = p.F_min if F < p.F_min else F
        if F_sat > p.F_max:
            F_sat = p.F_max
        if K2:
            k = leader.ch2.k
            dd = (a2 + K2 * sqrt(2.0 * k) * w2) / (1.0 + K2 * k)
            ddmax = p.ddelta_max
            if dd < -ddmax:
                dd = -ddmax
            if dd > ddmax:
                dd = ddmax
        else:
            dd = 0.0
        x_l = (F_sat, dd)
        u_l, y_l = leader.step(x_l, w_l)
        if phi and isfinite(y_l[1]):
            self._phi_l = y_l[1]
        self._integrate(v_t, F == F_sat, y_l[0], aim, dd)  # the integrators see what the driver saw
        return x_l, u_l, y_l


def base_gains(scenario: Scenario, controller: str | None = None) -> DriverGains:
    """The driver's gains before any link delay: the defaults, or the scenario's own
    (``extra["driver_gains"]``, e.g. the double lane change's shorter preview), or, given the car's
    ``controller`` ("direct" for direct teleoperation), those the scenario has for it
    (``extra["driver_gains_by_controller"]``: a driver who has practised with that car)."""
    by = scenario.extra.get("driver_gains_by_controller", {})
    if controller is not None and controller in by:
        return DriverGains(**by[controller])
    return DriverGains(**scenario.extra["driver_gains"]) if "driver_gains" in scenario.extra else DriverGains()


def scenario_gains(scenario: Scenario, controller: str | None, rtt_s: float) -> DriverGains:
    """The gains the simulator's driver uses for ``scenario`` with the car's ``controller`` over a
    link of round trip ``rtt_s`` [s]: `base_gains` for that car, then `gains_for_delay`."""
    return gains_for_delay(rtt_s, base_gains(scenario, controller))


def make_driver(scenario: str | Scenario, speed_kmh: float, params: VehicleParams, dt: float = 0.02,
                gains: DriverGains | None = None) -> ScriptedDriver:
    """A scripted driver for a scenario name (built at ``speed_kmh``) or a Scenario
    (``gains`` None: `base_gains` of the scenario)."""
    from wavedrive.common.scenario import build

    sc = build(scenario, speed_kmh) if isinstance(scenario, str) else scenario
    return ScriptedDriver(sc, params, dt, gains or base_gains(sc))
