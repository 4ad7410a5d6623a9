"""Operator input devices: G29 wheel/pedals (or any joystick), keyboard, scripted driver.

Each device turns what the human (or the driver model) does into the wave
leader's input x_l = (F_l [N], ddelta_l [rad/s]) (ARCHITECTURE data flow).

Wheel and pedals (SDL through pygame): the steering axis reads -1 full left to
+1 full right; the G29's pedals read +1 released and -1 fully pressed (set
``pedals_inverted`` for devices that read -1 released). The road-wheel angle is
the steering-wheel angle over the steering ratio (positive left, the plant's
convention), and ddelta_l is its rate. F_l = throttle * max_force - brake *
max_brake. A device is not `ready` (and drives nothing) until both pedals
have been seen at rest: a pedal stuck down at start-up, or a wheel plugged in
with the brake axis at -1, must not launch the car.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from wavedrive.common.config import InputMapping


@dataclass(slots=True)
class Reading:
    """One sample of the operator's input. ``F_l`` [N], ``ddelta_l`` [rad/s];
    ``steer`` in [-1, 1] (+ right), ``throttle``/``brake`` in [0, 1] pressed;
    ``ready``: both pedals seen at rest; ``connected``: the device is present;
    ``estop``/``arm``: buttons pressed this sample."""

    F_l: float = 0.0
    ddelta_l: float = 0.0
    steer: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0
    ready: bool = False
    connected: bool = True
    estop: bool = False
    arm: bool = False

    @property
    def x_l(self) -> tuple[float, float]:
        if not (self.ready and self.connected):
            return (0.0, 0.0)
        return (self.F_l, self.ddelta_l)


class Device(Protocol):
    name: str

    def read(self, t: float, dt: float, y_l: tuple[float, float], view) -> Reading:
        """Sample the device at operator time ``t`` [s], ``dt`` [s] since the last read;
        ``y_l`` = (v_l, phi_l) decoded by the leader; ``view``: the latest
        vehicle state seen (a `Measurement`, or None)."""
        ...


def pedal_pressed(raw: float, inverted: bool) -> float:
    """Pressed fraction in [0, 1] of a pedal axis (+1 released, -1 pressed, unless inverted)."""
    p = (1.0 + raw) / 2.0 if inverted else (1.0 - raw) / 2.0
    return min(max(p, 0.0), 1.0)


class WheelMapper:
    """Pure mapping of raw axes to a `Reading` (testable without a device).

    ``delta_max`` [rad], ``ddelta_max`` [rad/s]: the vehicle's steering limits;
    ``max_force``, ``max_brake`` [N] (positive numbers).
    """

    def __init__(self, mapping: InputMapping, delta_max: float, ddelta_max: float, max_force: float, max_brake: float) -> None:
        self.m = mapping
        self.delta_max, self.ddelta_max = delta_max, ddelta_max
        self.max_force, self.max_brake = max_force, max_brake
        self._throttle_rest = False
        self._brake_rest = False
        self._delta: float | None = None

    @property
    def ready(self) -> bool:
        return self._throttle_rest and self._brake_rest

    def delta_of(self, steer_raw: float) -> float:
        s = -steer_raw if self.m.steer_inverted else steer_raw
        wheel_deg = s * self.m.wheel_range_deg / 2.0
        delta = -math.radians(wheel_deg) / self.m.steering_ratio  # wheel right -> delta negative
        return min(max(delta, -self.delta_max), self.delta_max)

    def map(self, steer_raw: float, throttle_raw: float, brake_raw: float, dt: float) -> Reading:
        thr = pedal_pressed(throttle_raw, self.m.pedals_inverted)
        brk = pedal_pressed(brake_raw, self.m.pedals_inverted)
        tol = self.m.pedal_rest_tolerance
        if thr <= tol:
            self._throttle_rest = True
        if brk <= tol:
            self._brake_rest = True
        delta = self.delta_of(steer_raw)
        if self._delta is None or dt <= 0:
            rate = 0.0
        else:
            rate = (delta - self._delta) / dt
        self._delta = delta
        rate = min(max(rate, -self.ddelta_max), self.ddelta_max)
        F = thr * self.max_force - brk * self.max_brake
        steer = min(max(steer_raw, -1.0), 1.0)
        return Reading(F_l=F, ddelta_l=rate, steer=steer, throttle=thr, brake=brk, ready=self.ready)


class JoystickDevice:
    """A pygame joystick (G29 or any other) through `WheelMapper`. pygame must be
    initialised; events are pumped by the caller (the display loop)."""

    def __init__(self, mapping: InputMapping, params, max_force: float, max_brake: float, index: int = 0) -> None:
        import pygame

        pygame.joystick.init()
        if pygame.joystick.get_count() <= index:
            raise ValueError(f"no joystick #{index} found ({pygame.joystick.get_count()} connected)")
        self.js = pygame.joystick.Joystick(index)
        self.js.init()
        self.name = f"joystick:{self.js.get_name()}"
        self.mapping = mapping
        n = self.js.get_numaxes()
        for ax in (mapping.steer_axis, mapping.throttle_axis, mapping.brake_axis):
            if ax >= n:
                raise ValueError(f"operator.mapping: axis {ax} does not exist on {self.js.get_name()!r} ({n} axes)")
        self.mapper = WheelMapper(mapping, params.delta_max, params.ddelta_max, max_force, max_brake)
        self._instance = self.js.get_instance_id()

    def _button(self, idx: int) -> bool:
        return 0 <= idx < self.js.get_numbuttons() and bool(self.js.get_button(idx))

    def read(self, t: float, dt: float, y_l, view) -> Reading:
        import pygame

        connected = any(pygame.joystick.Joystick(i).get_instance_id() == self._instance for i in range(pygame.joystick.get_count()))
        if not connected:
            return Reading(connected=False)
        m = self.mapping
        r = self.mapper.map(self.js.get_axis(m.steer_axis), self.js.get_axis(m.throttle_axis), self.js.get_axis(m.brake_axis), dt)
        r.estop = self._button(m.estop_button)
        r.arm = self._button(m.arm_button)
        return r


class KeyboardDevice:
    """Arrow keys or WASD: up/W accelerate, down/S brake, left/right (A/D)
    steer at ``steer_rate`` [rad/s] while held and return to centre when
    released. Needs a pygame window (key state comes from its events)."""

    name = "keyboard"

    def __init__(self, params, max_force: float, max_brake: float, steer_rate: float | None = None) -> None:
        self.delta_max = params.delta_max
        self.rate = steer_rate if steer_rate is not None else 0.5 * params.ddelta_max
        self.max_force, self.max_brake = max_force, max_brake
        self.delta = 0.0
        self._seen_rest = False

    def read(self, t: float, dt: float, y_l, view) -> Reading:
        import pygame

        k = pygame.key.get_pressed()
        up = k[pygame.K_UP] or k[pygame.K_w]
        down = k[pygame.K_DOWN] or k[pygame.K_s]
        left = k[pygame.K_LEFT] or k[pygame.K_a]
        right = k[pygame.K_RIGHT] or k[pygame.K_d]
        if not up and not down:
            self._seen_rest = True
        target_rate = self.rate * ((1 if left else 0) - (1 if right else 0))
        if target_rate == 0.0:  # self-centring
            target_rate = -math.copysign(min(self.rate, abs(self.delta) / dt if dt > 0 else 0.0), self.delta) if self.delta else 0.0
        new = min(max(self.delta + target_rate * dt, -self.delta_max), self.delta_max)
        rate = (new - self.delta) / dt if dt > 0 else 0.0
        self.delta = new
        F = (self.max_force if up else 0.0) - (self.max_brake if down else 0.0)
        return Reading(F_l=F, ddelta_l=rate, steer=-new / self.delta_max, throttle=float(up), brake=float(down),
                       ready=self._seen_rest, estop=bool(k[pygame.K_SPACE]), arm=bool(k[pygame.K_RETURN]))


class ScriptedDevice:
    """The core's driver model (`wavedrive.operator.driver_model`) driving
    ``scenario`` at ``speed_kmh``; always ready.

    The driver law is affine in the leader's decoded y_l, which itself
    contains the driver's command (an algebraic loop); the model solves it in
    closed form and runs the leader itself (`lead`), exactly as the
    deterministic simulator does.
    """

    def __init__(self, scenario: str, speed_kmh: float, params, dt: float = 0.02) -> None:
        from wavedrive.operator.driver_model import make_driver

        self.driver = make_driver(scenario, speed_kmh, params, dt)
        self.scenario = self.driver.sc
        self.name = f"scripted:{scenario}@{speed_kmh:g}km/h"

    def initial_outputs(self) -> tuple[float, float]:
        """y at the scenario's start (driving straight at v0)."""
        return (self.scenario.v0, 0.0)

    def lead(self, t: float, core, w_l, view, v_hint: float):
        """One period at the wave leader: returns (Reading, u_l, y_l)."""
        x_l, u_l, y_l = self.driver.step_wave(t, core, w_l, view, v_hint)
        return Reading(F_l=float(x_l[0]), ddelta_l=float(x_l[1]), ready=True), u_l, y_l

    def read(self, t: float, dt: float, y_l, view) -> Reading:
        F, dd = self.driver.step_direct(t, y_l, view)
        if not (math.isfinite(F) and math.isfinite(dd)):
            return Reading(ready=True)
        return Reading(F_l=float(F), ddelta_l=float(dd), ready=True)


def make_device(kind: str, cfg, params) -> Device:
    """``joystick``, ``keyboard`` or ``scripted`` from the ``[operator]`` section."""
    o = cfg.operator
    max_force = o.max_force_n or params.F_max
    max_brake = o.max_brake_n or -params.F_min
    if kind == "joystick":
        return JoystickDevice(o.mapping, params, max_force, max_brake)
    if kind == "keyboard":
        return KeyboardDevice(params, max_force, max_brake)
    if kind == "scripted":
        return ScriptedDevice(o.scenario, o.speed_kmh, params, 1.0 / o.rate_hz)
    raise ValueError(f"unknown driver {kind!r}; expected joystick, keyboard or scripted")
