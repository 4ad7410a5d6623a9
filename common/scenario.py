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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from wavedrive.common.signals import Environment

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

    def env(self, t: float) -> Environment:
        """Road and wind at time t."""
        if not self.disturbance or t < self.t_dist:
            return CALM
        a = min(1.0, (t - self.t_dist) / self.ramp) if self.ramp > 0 else 1.0
        return Environment(slope=a * self.slope, wind=a * self.wind, bank=a * self.bank)

    def target_speed(self, t: float) -> float:
        """The speed the driver wants at time t."""
        return self.speed if t >= self.t_ref else self.v0

    def target_y(self, X: float) -> float:
        return self.path(X) if self.path is not None else 0.0

    def lane_lines(self, x0: float, x1: float) -> list[list[tuple[float, float]]]:
        """Lane border polylines between x0 and x1 (for the camera and dashboard)."""
        w = self.lane_width
        offsets = sorted({-w / 2, w / 2, self.lane_offset - w / 2, self.lane_offset + w / 2})
        return [[(x0, y), (x1, y)] for y in offsets]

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


BUILDERS: dict[str, Callable[..., Scenario]] = {"longitudinal": longitudinal, "lateral": lateral}


def build(kind: str, speed_kmh: float, **kw) -> Scenario:
    try:
        return BUILDERS[kind](speed_kmh, **kw)
    except KeyError:
        raise ValueError(f"unknown scenario {kind!r}; expected one of {sorted(BUILDERS)}") from None
