"""The actuator seam: what the vehicle loop drives, simulated or real.

`ActuatorBackend` is the one interface between the 50 Hz loop and the car.
`SimBackend` is the 3-DOF plant (`wavedrive.common.plant.Plant`) stepped in
real time on an injected monotonic clock; the VESC backend (its own issue)
implements the same Protocol over a serial port.

Call order per period: ``measure()`` (the state now), then ``apply(cmd,
fresh)`` with the gated command. ``fresh`` says whether the command follows a
fresh forward wave (a real backend may refuse to hold a stale command).
"""

from __future__ import annotations

import math
import time
from typing import Callable, Protocol, runtime_checkable

from wavedrive.common.signals import Command, Environment, Measurement


@runtime_checkable
class ActuatorBackend(Protocol):
    def apply(self, cmd: Command, fresh: bool) -> Command | None:
        """Send F [N] and delta [rad] to the actuators; returns what was actually
        applied after limits (None if the backend cannot tell). Non-finite
        values must never reach hardware: a backend replaces them by a stop."""
        ...

    def measure(self) -> Measurement:
        """The vehicle state now (pose, body velocities, yaw rate, steering angle)."""
        ...

    def safe_stop(self) -> None:
        """Brake to a stop with the steering centred (idempotent; also on close)."""
        ...

    def faulted(self) -> str | None:
        """A reason string while the backend is faulted (lost serial link, over
        temperature...), else None."""
        ...

    def close(self) -> None:
        """Stop and release the hardware."""
        ...

    def start(self) -> None:
        """The drive begins (the first arming, or a simulated scenario's start): a
        simulated plant starts integrating; hardware has nothing to do."""
        ...

    def release(self) -> None:
        """Leave the safe stop after a re-arm (a VESC drops its own disarmed latch)."""
        ...

    def set_env(self, env: Environment) -> None:
        """The road and weather now (a simulated plant feels them; a real car ignores this)."""
        ...


class SimBackend:
    """The plant, advanced in real time: ``measure()`` integrates from the last
    call to ``clock()`` with the last applied command (RK4 inside `Plant`).

    ``params``: a `VehicleParams` preset. ``state``: initial plant state
    (default at rest at the origin). ``env``: road/weather. ``clock``: monotonic
    ns. ``max_gap_s``: a stall longer than this (a debugger, a suspended
    process) is not integrated in one go; the plant advances by at most this
    much per call so a hiccup cannot blow up the integrator. ``paused``: hold
    the initial state until `start` (a scenario run starts its clock when the
    car is first armed, as the deterministic simulator starts at t = 0).
    ``env`` may be reassigned every period (scenario disturbances).

    ``sensors``/``estimation``: the car's sensors as they are (a
    `wavedrive.common.sensors.SensorModel` over the plant's truth, fed every
    plant step) and the vehicle's state estimate from them
    (`wavedrive.vehicle.estimation.Estimation`): ``measure()`` then returns the
    estimate, ``faulted()`` its fault, and `truth` the plant's exact state
    (what a run is scored on). None (the ``ideal`` preset): ``measure()`` is
    the plant's exact state and nothing runs per step. The sensors' time line
    [s] starts when the plant starts integrating.

    ``plant``: the plant to step (a `Plant`, e.g. `make_plant` of ``[plant]``:
    the realistic plant's readings are then what ``measure()`` returns when no
    estimator runs); None: the ideal `Plant(params, state)`.
    """

    def __init__(self, params, state=None, env: Environment | None = None,
                 clock: Callable[[], int] = time.monotonic_ns, max_gap_s: float = 0.1,
                 paused: bool = False, sensors=None, estimation=None, plant=None) -> None:
        from wavedrive.common.plant import Plant

        self.params = params
        self.plant = plant if plant is not None else Plant(params, state)
        self.env = env or Environment()
        self.clock = clock
        self.max_gap_s = max_gap_s
        self._t = clock()
        self._cmd = Command(0.0, 0.0)
        self._stopping = False
        self.paused = paused
        if (sensors is None) != (estimation is None):
            raise ValueError("SimBackend: sensors and estimation go together (both or neither)")
        self.sensors, self.estimation = sensors, estimation
        self._ts = 0.0  # the sensors' time [s]
        self._sensing = False
        if sensors is not None and not paused:
            self._sense_start()

    def _sense_start(self) -> None:
        from wavedrive.common.sensors import truth_of

        self._sensing = True
        self.estimation.ingest(self.sensors.step(truth_of(self.plant, 0.0, self._cmd, self.env)))

    def start(self) -> None:
        """Begin integrating (from now) if `paused`."""
        if self.paused:
            self.paused = False
            self._t = self.clock()
            if self.sensors is not None:
                self._sense_start()

    def _advance(self) -> None:
        now = self.clock()
        if self.paused:
            self._t = now
            return
        dt = (now - self._t) * 1e-9
        self._t = now
        if dt <= 0:
            return
        if dt > self.max_gap_s:  # min(dt, max_gap_s) and min(dt, 0.02) below as comparisons (the builtin
            dt = self.max_gap_s  # costs ~250 ns a call on Python 3.11; this runs every simulated period)
        if self.sensors is not None:
            self._advance_sensed(dt)
            return
        while dt > 1e-9:
            h = 0.02 if dt > 0.02 else dt
            self.plant.step(self._cmd, self.env, h)
            dt -= h

    def _advance_sensed(self, dt: float) -> None:
        from wavedrive.common.sensors import truth_of

        plant, model, est = self.plant, self.sensors, self.estimation
        while dt > 1e-9:
            h = min(dt, 0.02)
            F, d = plant.step(self._cmd, self.env, h)
            self._ts += h
            est.ingest(model.step(truth_of(plant, self._ts, Command(F, d), self.env)))
            dt -= h

    def measure(self) -> Measurement:
        self._advance()
        if self.estimation is None or not self._sensing:
            return self.plant.measurement()
        return self.estimation.measurement(self._ts)

    def sensor_time(self, t_ns: int) -> float:
        """The sensors' time line [s] at monotonic time ``t_ns`` (an external pose is dated on it)."""
        return self._ts + (t_ns - self._t) * 1e-9

    def truth(self) -> Measurement:
        """The plant's exact state now (the estimate's reference; what runs are scored on)."""
        return self.plant.truth()

    def apply(self, cmd: Command, fresh: bool) -> Command:
        self._advance()
        if self._stopping:
            cmd = self._stop_command()
        elif not (math.isfinite(cmd.F) and math.isfinite(cmd.delta)):
            cmd = self._stop_command()
        F, d = self.plant.saturate(cmd)
        self._cmd = Command(F, d)
        return self._cmd

    def _stop_command(self) -> Command:
        return Command(F=self.params.F_min, delta=0.0)

    def safe_stop(self) -> None:
        self._advance()
        self._stopping = True
        self._cmd = Command(*self.plant.saturate(self._stop_command()))

    def release(self) -> None:
        """Leave the safe stop (after a re-arm)."""
        self._stopping = False

    def set_env(self, env: Environment) -> None:
        self.env = env

    def faulted(self) -> str | None:
        return None if self.estimation is None else self.estimation.fault()

    def close(self) -> None:
        self.safe_stop()


@runtime_checkable
class Rearmable(Protocol):
    """Optional: a backend whose link can drop and come back (the VESC).

    After its link comes back the backend stays disarmed (only safe commands
    go out) until ``release()`` (the vehicle's re-arm) or ``arm()``;
    ``reconnected()`` is True once after each comeback.
    """

    def reconnected(self) -> bool: ...

    def arm(self) -> None: ...

    def armed(self) -> bool: ...


def make_backend(name: str, params, **kwargs) -> ActuatorBackend:
    """``sim``, ``vesc`` (a VESC on a serial port) or ``vesc-emulator`` (the VESC
    backend driving an emulated VESC on a pty in this process)."""
    if name == "sim":
        return SimBackend(params, **kwargs)
    if name in ("vesc", "vesc-emulator"):
        from wavedrive.vehicle import vesc

        return vesc.make_backend(params, emulator=name == "vesc-emulator", **kwargs)
    raise ValueError(f"unknown backend {name!r}; expected 'sim', 'vesc' or 'vesc-emulator'")
