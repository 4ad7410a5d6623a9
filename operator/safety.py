"""Operator-side safety logic (pure; one call per control period).

Decides, from the input device's reading and what the operator knows about
the link and the vehicle, whether to send drive commands this period and
which requests (arm, e-stop) to send:

- Input device lost (wheel unplugged): stop sending forward waves at once
  and send one e-stop ("input device lost"); the vehicle's watchdog would
  stop the car anyway, the e-stop makes it immediate and latched.
- E-stop button/key: one e-stop request per press (rising edge).
- Arm button/key: one arming request per press, only with both pedals at
  rest (within ``rest_tolerance``) and a link that works both ways (the
  vehicle has echoed one of our forward waves). The request asserts the
  pedals are at rest; the vehicle checks the rest itself. A press that comes
  before the link works both ways (at 500 ms each way that takes a second
  after the vehicle is first heard) is kept for ``pending_s`` and sent as
  soon as it does, if the pedals are still at rest.
- ``auto_arm`` (the scripted driver, whose script is the operator's explicit
  action): arm once at the start of the drive (the first period that hears
  the vehicle, which is when the script's clock starts), retrying every
  ``retry_s`` until the vehicle reports ARMED; never re-arm by itself after
  the vehicle has stopped. The start is over as soon as a vehicle state
  reports more arms (`VehicleState.arms`) than when the first request went
  out, even if ARMED itself was never heard: a link lost just as the car
  armed latches it STOPPED, and the retries must not arm it again when the
  link comes back.
"""

from __future__ import annotations

import msgspec

from wavedrive.common.runtime.wire import Mode

#: The armed mode's name, read once (an enum member's ``.value`` is a descriptor call).
_ARMED = Mode.ARMED.value

class Decision(msgspec.Struct):
    """``send_fwd``: publish this period's forward wave. ``requests``: (mode, reason, pedals_at_rest)."""

    send_fwd: bool = True
    requests: list[tuple[Mode, str, bool]] = msgspec.field(default_factory=list)


class OperatorSafety:
    def __init__(self, auto_arm: bool = False, rest_tolerance: float = 0.05, retry_s: float = 0.5,
                 pending_s: float = 10.0) -> None:
        self.auto_arm = auto_arm
        self.tol = rest_tolerance
        self.retry_ns = int(retry_s * 1e9)
        self._estop_prev = False
        self._arm_prev = False
        self.device_lost = False
        self._was_armed = False
        self._last_auto: int | None = None
        self._arms0 = 0  # the vehicle's arm count when the scripted start first asked
        self.last_refusal = ""
        self.pending_ns = int(pending_s * 1e9)
        self._arm_pending_since: int | None = None

    def pedals_at_rest(self, reading) -> bool:
        return bool(reading.ready) and reading.throttle <= self.tol and reading.brake <= self.tol

    def step(self, now_ns: int, reading, two_way: bool, vehicle_mode: str, heard: bool | None = None,
             arms: int | None = None) -> Decision:
        """``reading``: the device's `Reading`. ``two_way``: the vehicle echoes
        our forward waves. ``vehicle_mode``: the mode last reported ("?" unknown).
        ``heard``: a backward wave has arrived (default: ``two_way``); the
        scripted start arms on the first one, as this period's forward wave
        echoes it (the vehicle checks the two-way link itself). ``arms``: the
        newest vehicle state's arm count (None: no state heard yet)."""
        heard = two_way if heard is None else heard
        d = Decision()
        if not self._was_armed and (vehicle_mode == _ARMED or (self._last_auto is not None and arms is not None
                                                               and arms > self._arms0)):
            self._was_armed = True  # (never cleared)
        if not reading.connected:
            d.send_fwd = False
            if not self.device_lost:
                self.device_lost = True
                d.requests.append((Mode.STOPPED, "input device lost", False))
            return d
        if self.device_lost:  # never drive again on a device that came and went
            d.send_fwd = False
            return d
        if reading.estop and not self._estop_prev:
            d.requests.append((Mode.STOPPED, "operator e-stop", False))
        # The pedals' rest is read only where a decision needs it (not in a plain driving period).
        if reading.arm and not self._arm_prev:
            if not self.pedals_at_rest(reading):
                self.last_refusal = "release both pedals to arm"
                self._arm_pending_since = None
            elif not two_way:
                self.last_refusal = "arming as soon as the link is up both ways"
                self._arm_pending_since = now_ns
            else:
                self.last_refusal = ""
                d.requests.append((Mode.ARMED, "operator arm", True))
        elif self._arm_pending_since is not None:
            if now_ns - self._arm_pending_since > self.pending_ns:
                self._arm_pending_since = None
                self.last_refusal = "link not up both ways: press arm again"
            elif not self.pedals_at_rest(reading):
                self._arm_pending_since = None
                self.last_refusal = "release both pedals to arm"
            elif two_way:
                self._arm_pending_since = None
                self.last_refusal = ""
                d.requests.append((Mode.ARMED, "operator arm", True))
        self._estop_prev, self._arm_prev = bool(reading.estop), bool(reading.arm)
        if (self.auto_arm and not self._was_armed and heard and self.pedals_at_rest(reading)
                and (self._last_auto is None or now_ns - self._last_auto >= self.retry_ns)):
            if self._last_auto is None:
                self._arms0 = arms or 0
            self._last_auto = now_ns
            d.requests.append((Mode.ARMED, "scripted driver start", True))
        return d
