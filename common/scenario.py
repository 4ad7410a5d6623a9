"""Scenario definitions: targets for the driver, disturbances for the road, geometry for the camera.

Pure data and pure functions of time or position. The road runs along +X;
lane centres are at Y = 0 (start lane) and Y = lane_offset (target lane).

Longitudinal (§III-B): cruise at 90 % of the target speed, step the target at
``t_ref``, then at ``t_dist`` ramp the road slope to 8° and the head wind to
10 m/s over ``ramp`` seconds.

Lateral (§III-B): hold the speed, change lanes by ``lane_offset`` within 3 s
starting at ``t_ref`` (a cosine lane-change path, whose peak lateral
acceleration is π² w v² / (2 ℓ²) for offset w over length ℓ = 3 v), then at
``t_dist`` ramp the bank angle to 8°.

Double lane change (ISO 3888-1): the course and the operator's planned path
through it are `wavedrive.common.dlc_plan`'s.

Track driving (§IV-B-2, scale car): laps of a closed stadium track
(`wavedrive.common.track`) at an idle speed or a varying desired speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Callable

from wavedrive.common.signals import Environment

if TYPE_CHECKING:
    from wavedrive.common.dlc_plan import PlanConfig
    from wavedrive.common.track import Track

KMH = 1.0 / 3.6
CALM = Environment()  # shared, never mutated


@dataclass(frozen=True)
class Scenario:
    """A driving scenario.

    kind: "longitudinal" | "lateral" | "dlc" (or another registered kind).
    speed [m/s]: target speed. v0 [m/s]: initial speed. duration, t_ref, t_dist [s].
    slope, wind, bank: disturbance levels reached after ``t_dist`` (+ ``ramp``).
    lane_offset [m]: lateral offset of the target lane. lane_width [m].
    path: Y_target(X) for the driver (None: straight ahead at Y = 0).
    track: a closed track whose centreline the driver follows instead (`wavedrive.common.track`).
    """

    kind: str
    speed: float
    v0: float
    duration: float
    t_ref: float
    t_dist: float
    ramp: float = 1.0
    slope: float = 0.0
    wind: float = 0.0
    bank: float = 0.0
    lane_offset: float = 0.0
    lane_width: float = 3.5
    lane_change_time: float = 3.0
    disturbance: bool = True
    path: Callable[[float], float] | None = field(default=None, compare=False)
    extra: dict = field(default_factory=dict, compare=False)
    env_fn: Callable[[float], Environment] | None = field(default=None, compare=False)
    speed_fn: Callable[[float], float] | None = field(default=None, compare=False)
    #: whether the scenario has a target to score against (its path and speed); free driving has none
    scored: bool = True
    track: "Track | None" = field(default=None, compare=False)

    def env(self, t: float) -> Environment:
        """Road and wind at time t (``env_fn`` overrides the step-and-ramp disturbance)."""
        if self.env_fn is not None:
            return self.env_fn(t)
        if not self.disturbance or t < self.t_dist:
            return CALM
        a = min(1.0, (t - self.t_dist) / self.ramp) if self.ramp > 0 else 1.0
        return Environment(slope=a * self.slope, wind=a * self.wind, bank=a * self.bank)

    def target_speed(self, t: float) -> float:
        """The speed the driver wants at time t (``speed_fn`` overrides the single step)."""
        if self.speed_fn is not None:
            return self.speed_fn(t)
        return self.speed if t >= self.t_ref else self.v0

    def target_y(self, X: float) -> float:
        return self.path(X) if self.path is not None else 0.0

    def lane_lines(self, x0: float, x1: float) -> list[list[tuple[float, float]]]:
        """Lane border polylines between x0 and x1 (for the camera and dashboard)."""
        if self.track is not None:
            return [b.tolist() for b in self.track.borders()]
        w = self.lane_width
        offsets = sorted({-w / 2, w / 2, self.lane_offset - w / 2, self.lane_offset + w / 2})
        return [[(x0, y), (x1, y)] for y in offsets]

    def target_line(self, x0: float, x1: float, n: int = 600) -> list[list[float]]:
        """The target path as a polyline [[X, Y], ...] between x0 and x1 (a track: its whole centreline)."""
        if self.track is not None:
            L = self.track.length
            return [list(self.track.point(L * k / n)) for k in range(n + 1)]
        return [[x0 + (x1 - x0) * k / (n - 1), self.target_y(x0 + (x1 - x0) * k / (n - 1))] for k in range(n)]

    def cones(self) -> list[tuple[float, float]]:
        return list(self.extra.get("cones", []))


def _cosine_lane_change(x_start: float, length: float, offset: float) -> Callable[[float], float]:
    def y(X: float) -> float:
        if X <= x_start:
            return 0.0
        if X >= x_start + length:
            return offset
        return 0.5 * offset * (1.0 - math.cos(math.pi * (X - x_start) / length))

    return y


def longitudinal(speed_kmh: float, disturbance: bool = True, duration: float = 90.0) -> Scenario:
    v = speed_kmh * KMH
    return Scenario(kind="longitudinal", speed=v, v0=0.9 * v, duration=duration, t_ref=2.0, t_dist=30.0,
                    slope=math.radians(8.0), wind=10.0, disturbance=disturbance)


def lateral(speed_kmh: float, disturbance: bool = True, duration: float = 60.0, offset: float = 3.5,
            lane_change_time: float = 3.0, bank_deg: float = 8.0) -> Scenario:
    v = speed_kmh * KMH
    t_ref = 2.0
    path = _cosine_lane_change(v * t_ref, v * lane_change_time, offset)
    return Scenario(kind="lateral", speed=v, v0=v, duration=duration, t_ref=t_ref, t_dist=30.0,
                    bank=math.radians(bank_deg), lane_offset=offset, lane_change_time=lane_change_time,
                    disturbance=disturbance, path=path)


def dlc_approach(speed_kmh: float, approach: float | None = None) -> float:
    """Where lane 1 starts [m]: ``approach``, or 2 s of travel at the test speed, at least 30 m."""
    return approach if approach is not None else max(30.0, 2.0 * speed_kmh * KMH)


def dlc_duration(speed_kmh: float, approach: float | None = None) -> float:
    """The double lane change's default run time [s]: to 20 m past the course's end, plus 1 s."""
    from wavedrive.common.dlc_plan import SECTION_LENGTHS

    return (dlc_approach(speed_kmh, approach) + sum(SECTION_LENGTHS) + 20.0) / (speed_kmh * KMH) + 1.0


#: The double lane change's driver: preview T_p [s] and curvature lead ff_lead [s] (see :func:`dlc`).
DLC_DRIVER = MappingProxyType({"T_p": 0.4, "ff_lead": 0.2})
#: The curvature lead [s] of a driver who has practised the course with each car (tracking controller,
#: or direct teleoperation): each car answers the wheel with its own lag. With the RBFN's 0.2 s for
#: every car, LQR, MPC, NMPC and NMPC-SQP touch 17, 15, 18 and 25 of 72 cones in the sweep below,
#: with their own lead 6, 1, 4 and 6. Chosen per car, T_p = 0.4 s, by ``wavedrive experiment tune
#: dlc-driver --with NAME --leads 0,0.05,0.1,0.15,0.2,0.25 --previews 0.4 --seeds 1`` (fewest cones
#: touched at 80 and 100 km/h in both conventions, then the largest worst clearance); the RBFN's is
#: DLC_DRIVER's (its own sweep, all previews and seeds 0-2).
DLC_LEAD_S = MappingProxyType({"rbfn": 0.2, "pid": 0.25, "lqr": 0.1, "mpc": 0.15, "nmpc": 0.1, "nmpc-ipopt": 0.1, "nmpc-sqp": 0.1,
                               "direct": 0.2})


def dlc(speed_kmh: float, disturbance: bool = True, duration: float | None = None,
        vehicle_width: float = 1.80, approach: float | None = None, convention: str = "chrono",
        vehicle_length: float = 4.60, mu: float = 1.0, plan_config: "PlanConfig | None" = None) -> Scenario:
    """ISO 3888-1:2018 severe double lane change (closed loop, constant speed, no disturbance).

    The course and its two readings of the standard's 3.5 m offset
    (``convention`` "chrono" or "centreline", each with its source) are
    `wavedrive.common.dlc_plan`'s. The car (``vehicle_width`` x
    ``vehicle_length`` [m], road friction ``mu``) enters at the test speed
    after an approach of ``approach`` metres (default 2 s of travel, at least
    30 m). Cones stand at the start, middle and end of lanes 1, 3 and 5 on both
    borders (``extra["cones"]``, with the side of each in ``extra["cone_sides"]``).

    The driver aims at a planned path (`dlc_plan.plan`): the smallest peak
    lateral acceleration through the lanes, less half the car's width and the
    plan's margin, within the 0.85 μ g the reference may use
    (`wavedrive.common.params.friction_steer_cap`); ``extra["plan"]`` holds its
    figures (required accelerations in g for the CG, the body and the scenario's
    cone box; the path's own peak; feasibility). Having planned the path, the
    driver steers ahead of it (`wavedrive.common.driver`, ``ff_lead``: the
    path's curvature 0.2 s plus the round trip ahead) and corrects the car's
    deviation from it with a preview of T_p = 0.4 s (plus twice the round
    trip, as everywhere) instead of the default 1.2 s, which spans a whole
    lane section. Both were chosen by ``wavedrive experiment tune dlc-driver``
    (the RBFN at 80 and 100 km/h, both conventions, seeds 0-2: the fewest
    cones touched by the body, 6 of 216, then the largest worst-case clearance,
    -0.08 m; ``extra["driver_gains"]``). ``disturbance`` is accepted for a
    uniform builder signature; the test has none.
    """
    from wavedrive.common import dlc_plan as D
    from wavedrive.common.params import FRICTION_USE, G

    if not (math.isfinite(speed_kmh) and speed_kmh > 0):
        raise ValueError(f"dlc: speed must be finite and > 0 km/h, got {speed_kmh!r}")
    v = speed_kmh * KMH
    course = D.iso3888_1(vehicle_width, vehicle_length, dlc_approach(speed_kmh, approach), convention)
    path = D.plan_cached(course, v, FRICTION_USE * mu * G, plan_config or D.PlanConfig())
    cones = [(c.x, c.y) for c in course.cones]
    sides = [c.side for c in course.cones]
    if duration is None:
        duration = dlc_duration(speed_kmh, approach)
    sections = {ln.name: (ln.x0, ln.x1, ln.y, ln.width) for ln in course.lanes}
    lane1, lane3 = course.lane("lane1"), course.lane("lane3")
    return Scenario(kind="dlc", speed=v, v0=v, duration=duration, t_ref=0.0, t_dist=math.inf,
                    lane_offset=lane3.y, lane_width=lane1.width, disturbance=False, path=path,
                    extra={"driver_gains": dict(DLC_DRIVER),
                           "driver_gains_by_controller": {c: {**DLC_DRIVER, "ff_lead": lead} for c, lead in DLC_LEAD_S.items()},
                           "cones": cones, "cone_sides": sides, "sections": sections,
                           "vehicle_width": vehicle_width, "vehicle_length": vehicle_length, "course": course,
                           "convention": course.convention.value, "plan": path.summary(),
                           "source": f"ISO 3888-1:2018 Table 1; offset convention {course.convention.value} "
                                     "(wavedrive.common.dlc_plan cites its source)"})


class _GradeProfile:
    """A random road-grade profile over distance: a sum of sinusoids (picklable, seeded).

    grade(s) = Σ a_i sin(2π s/λ_i + φ_i) with wavelengths λ_i log-spaced from
    ``lam_min`` to ``lam_max`` [m], random phases, amplitudes scaled so the RMS
    grade is ``rms`` [rad]. Evaluated at s = v t (the car holds its speed).
    """

    def __init__(self, seed: int, v: float, rms: float, wind: float, lam_min: float = 1.0, lam_max: float = 8.0,
                 n: int = 6) -> None:
        import numpy as np

        rng = np.random.default_rng(seed)
        self.lam = np.geomspace(lam_min, lam_max, n)
        self.phi = rng.uniform(0.0, 2.0 * math.pi, n)
        a = rng.uniform(0.5, 1.0, n)
        self.a = a * rms * math.sqrt(2.0) / math.sqrt(float(np.sum(a * a)))
        self.v, self.wind = v, wind

    def grade(self, s: float) -> float:
        return float(sum(a * math.sin(2.0 * math.pi * s / lam + ph) for a, lam, ph in zip(self.a, self.lam, self.phi)))

    def __call__(self, t: float) -> Environment:
        return Environment(slope=self.grade(self.v * t), wind=self.wind)


class _Bank:
    def __init__(self, bank: float) -> None:
        self.bank = bank

    def __call__(self, t: float) -> Environment:
        return Environment(bank=self.bank)


class _StopAt:
    def __init__(self, v: float, t_stop: float) -> None:
        self.v, self.t_stop = v, t_stop

    def __call__(self, t: float) -> float:
        return self.v if t < self.t_stop else 0.0


def speed_hold(speed_ms: float, outside: bool = False, seed: int = 0, duration: float = 40.0,
               wind: float = 5.0, grade_rms_deg: float = 2.0) -> Scenario:
    """The scale-car speed-holding test (§IV-B-1): hold ``speed_ms`` [m/s] (the car starts at it).

    Lab: flat road, still air. Outside: a 5 m/s head wind and uneven terrain as
    a random grade profile (RMS 2°, wavelengths 1-8 m, seeded by ``seed``).
    Metric: the maximum speed deviation after the response has settled
    (t >= t_ref = 10 s).
    """
    env_fn = _GradeProfile(1000 + seed, speed_ms, math.radians(grade_rms_deg), wind) if outside else None
    return Scenario(kind="speed_hold", speed=speed_ms, v0=speed_ms, duration=duration, t_ref=10.0,
                    t_dist=0.0, disturbance=outside, env_fn=env_fn,
                    extra={"setting": "outside" if outside else "lab"})


def lane_stop(speed_ms: float, bank_deg: float = 0.0, lane_width: float = 0.96, duration: float | None = None,
              lane_change_time: float = 3.0) -> Scenario:
    """The scale-car lane-change test (§IV-B-1): change one lane to the left, then stop.

    Lane width 0.96 m = the car's width (0.31 m) + 0.65 m, so that a car centred
    in its lane has W_l = W_r = 0.325 m (the paper's lab values sum to ≈ 0.65 m).
    The lane change (cosine path, one lane width to the left) starts 2 s in and
    takes ``lane_change_time``; the driver keeps the speed for 4 s more and then
    stops (target speed 0). ``bank_deg`` tilts the whole road: negative pushes
    the car to the left (we read the paper's "Up" as the bank pushing the car
    towards its left lane border, W_l shrinking, as in its table), positive to
    the right ("Down"). Metrics W_l, W_r: distances from the left / right wheels
    to the target lane's borders once stopped.
    """
    v = speed_ms
    t_ref = 2.0
    path = _cosine_lane_change(v * t_ref, v * lane_change_time, lane_width)
    t_stop = t_ref + lane_change_time + 4.0
    if duration is None:
        duration = t_stop + 8.0
    return Scenario(kind="lane_stop", speed=v, v0=v, duration=duration, t_ref=t_ref, t_dist=0.0,
                    bank=math.radians(bank_deg), lane_offset=lane_width, lane_width=lane_width,
                    lane_change_time=lane_change_time, disturbance=bank_deg != 0.0, path=path,
                    env_fn=_Bank(math.radians(bank_deg)), speed_fn=_StopAt(v, t_stop),
                    extra={"t_stop": t_stop})


def drive(speed_kmh: float = 0.0, disturbance: bool = False, duration: float = 3600.0, lanes: int = 2,
          lane_width: float = 3.5) -> Scenario:
    """Free driving for a person: a straight road of ``lanes`` lanes along +X
    (the car starts at rest in the right lane, centred on Y = 0; further lanes
    to the left), no target path, no disturbance. ``speed_kmh`` is the speed a
    scripted driver would hold (the car starts at rest whatever it is)."""
    return Scenario(kind="drive", speed=speed_kmh * KMH, v0=0.0, duration=duration, t_ref=0.0, t_dist=math.inf,
                    lane_offset=(lanes - 1) * lane_width, lane_width=lane_width, disturbance=False,
                    extra={"lanes": lanes}, scored=False)


class _Sway:
    """A desired speed swaying between ``lo`` and ``hi`` [m/s] with period ``period`` [s], starting at ``lo``."""

    def __init__(self, lo: float, hi: float, period: float) -> None:
        self.lo, self.hi, self.period = lo, hi, period

    def __call__(self, t: float) -> float:
        return self.lo + 0.5 * (self.hi - self.lo) * (1.0 - math.cos(2.0 * math.pi * t / self.period))


#: The two track tests (§IV-B-2): the idle speed [m/s], and the variable test's range [m/s] and period [s].
TRACK_IDLE_MS = 0.65
TRACK_RANGE_MS = (0.9, 1.2)
TRACK_SWAY_S = 20.0
TRACK_TESTS = ("idle", "variable")
#: s, the track driver's reaction time on the camera view (as in the other scale-car runs of
#: ``wavedrive experiment tables``, netem/studies/experiments.py REACTION_S)
TRACK_REACTION_S = 0.2


def track(speed_kmh: float | None = None, test: str = "idle", duration: float = 80.0, straight: float = 6.0,
          radius: float = 2.0, lane_width: float = 0.96, disturbance: bool = False) -> Scenario:
    """The scale car's closed-track driving (§IV-B-2): laps of a stadium track, counter-clockwise.

    Geometry (`wavedrive.common.track.Track`). The paper's track figures carry
    no dimensions, so it is chosen for the 1/10-scale car: lane width 0.96 m
    (as `lane_stop`: the car's 0.31 m plus the ≈ 0.65 m that the paper's
    W_l + W_r sum to); curve radius 2 m (at 1.2 m/s a lateral acceleration
    of 0.72 m/s², and a steady steering angle atan(L/R) = 0.16 rad within the
    car's 0.42 rad lock, whose tightest circle is 0.74 m); straights 6 m (5 s
    at 1.2 m/s between curves), a 10 m x 5 m loop of 24.6 m that fits a lab.

    Tests (``test``): "idle", the car at its idle speed of 0.65 m/s, the
    operator steering (without the system the vehicle's PID holds the idle
    speed: ``extra["idle_speed_ms"]``, `wavedrive.netem.sim.simulate`); and
    "variable", a desired speed swaying between 0.9 and 1.2 m/s over 20 s
    (starting at 0.9) that the operator holds while steering. The car starts
    on the centreline at the start speed; scored from ``t_ref`` = 5 s.
    ``speed_kmh`` is accepted for the builders' uniform signature and must
    be None or the test's own start speed; ``disturbance`` likewise (none).
    The driver follows the centreline with the double lane change's
    anticipation (``DLC_DRIVER``: curvature feedforward ``ff_lead`` 0.2 s,
    preview T_p = 0.4 s; the curves' curvature steps need it) and a reaction
    time of 0.2 s on the camera view, which it anticipates as it does the
    link's round trip (`wavedrive.common.driver.gains_for_delay`: T_p + 2 x
    0.2 s, ff_lead + 0.2 s).
    """
    from wavedrive.common.track import Track

    if test not in TRACK_TESTS:
        raise ValueError(f"track: test must be one of {TRACK_TESTS}, got {test!r}")
    v0 = TRACK_IDLE_MS if test == "idle" else TRACK_RANGE_MS[0]
    if speed_kmh is not None and abs(speed_kmh - v0 * 3.6) > 1e-6:
        raise ValueError(f"track: the {test} test sets its own speed ({v0 * 3.6:g} km/h); got speed {speed_kmh!r} km/h")
    if not (math.isfinite(duration) and duration > 5.0):
        raise ValueError(f"track: duration must be finite and > 5 s (the runs are scored from t = 5 s), got {duration!r}")
    tr = Track(straight, radius, lane_width)
    r = TRACK_REACTION_S
    extra = {"test": test, "driver_gains": {"T_p": DLC_DRIVER["T_p"] + 2.0 * r, "ff_lead": DLC_DRIVER["ff_lead"] + r,
                                            "reaction": r}}
    if test == "idle":
        extra["idle_speed_ms"] = TRACK_IDLE_MS
        speed_fn = None
    else:
        speed_fn = _Sway(*TRACK_RANGE_MS, TRACK_SWAY_S)
    return Scenario(kind="track", speed=v0, v0=v0, duration=duration, t_ref=5.0, t_dist=math.inf,
                    lane_width=lane_width, disturbance=False, speed_fn=speed_fn, track=tr, extra=extra)


def road_edges(sc: Scenario) -> tuple[float, float]:
    """(right, left) edges [m] of the tarmac across the road (Y), for a road along +X."""
    w = sc.lane_width
    return min(-w / 2, sc.lane_offset - w / 2), max(w / 2, sc.lane_offset + w / 2)


BUILDERS: dict[str, Callable[..., Scenario]] = {"longitudinal": longitudinal, "lateral": lateral, "dlc": dlc,
                                                "drive": drive, "track": track}


def build(kind: str, speed_kmh: float, **kw) -> Scenario:
    try:
        return BUILDERS[kind](speed_kmh, **kw)
    except KeyError:
        raise ValueError(f"unknown scenario {kind!r}; expected one of {sorted(BUILDERS)}") from None
