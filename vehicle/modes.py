"""The vehicle's mode machine: the one place that decides whether the car may move.

Pure: times are passed in (monotonic ns), nothing is read or published here;
the process publishes the `Transition` events this returns.

Current policy (lab default; the safety issue replaces it with the graded
watchdog, explicit arming, authenticated e-stop):

- boot in DISARMED; with ``auto_arm`` the first fresh forward wave that
  echoes a backward wave arms (the link works both ways: the operator hears
  the car, and its driver clock starts on that same period);
- ARMED -> STOPPED (latched) when the newest forward wave is older than
  ``link_timeout_s`` on the vehicle's own clock;
- an operator ModeEvent requesting ARMED re-arms from DISARMED/STOPPED if the
  link is fresh; one requesting STOPPED is an e-stop;
- any backend fault -> FAULT (latched until re-armed with the fault gone).

While not ARMED, `gate` replaces the controller's command by a braking
command with the steering centred.
"""

from __future__ import annotations

from dataclasses import dataclass

from wavedrive.common.signals import Command
from wavedrive.common.wire import Mode


@dataclass(frozen=True, slots=True)
class Transition:
    t_ns: int
    old: Mode
    new: Mode
    reason: str


class ModeMachine:
    """``link_timeout_s``: forward-wave age that stops the car. ``brake_force``
    [N, negative]: the stopping force applied while not ARMED."""

    def __init__(self, link_timeout_s: float, brake_force: float, auto_arm: bool = True) -> None:
        self.mode = Mode.DISARMED
        self.link_timeout_ns = int(link_timeout_s * 1e9)
        self.brake_force = brake_force
        self.auto_arm = auto_arm
        self._pending: list[Transition] = []
        self.fault_reason: str | None = None

    def _go(self, t_ns: int, new: Mode, reason: str) -> None:
        if new != self.mode:
            self._pending.append(Transition(t_ns, self.mode, new, reason))
            self.mode = new

    def link_fresh(self, link_age_ns: int | None) -> bool:
        return link_age_ns is not None and link_age_ns <= self.link_timeout_ns

    def update(self, t_ns: int, link_age_ns: int | None, fault: str | None, two_way: bool = True) -> list[Transition]:
        """One period: ``link_age_ns`` of the newest valid forward wave (None: none
        yet), ``fault``: the backend's fault reason, ``two_way``: that wave
        echoes one of ours. Returns the transitions."""
        if fault:
            self.fault_reason = fault
            self._go(t_ns, Mode.FAULT, f"backend fault: {fault}")
        elif self.mode == Mode.ARMED and not self.link_fresh(link_age_ns):
            self._go(t_ns, Mode.STOPPED, "link timeout: no forward wave for "
                     f"{(link_age_ns or 0) / 1e6:.0f} ms")
        elif self.mode == Mode.DISARMED and self.auto_arm and two_way and self.link_fresh(link_age_ns):
            self._go(t_ns, Mode.ARMED, "auto-arm: link up both ways")
        out, self._pending = self._pending, []
        return out

    def request(self, t_ns: int, mode: Mode, reason: str, link_age_ns: int | None, fault: str | None) -> list[Transition]:
        """An operator request (arm, e-stop). Returns the transitions."""
        if mode == Mode.STOPPED:
            self._go(t_ns, Mode.STOPPED, f"e-stop: {reason}" if reason else "e-stop")
        elif mode == Mode.ARMED and self.mode != Mode.ARMED:
            if fault:
                pass  # cannot arm a faulted car
            elif self.link_fresh(link_age_ns):
                self._go(t_ns, Mode.ARMED, f"armed by operator{': ' + reason if reason else ''}")
        elif mode == Mode.DISARMED:
            self._go(t_ns, Mode.DISARMED, f"disarmed by operator{': ' + reason if reason else ''}")
        out, self._pending = self._pending, []
        return out

    @property
    def armed(self) -> bool:
        return self.mode == Mode.ARMED

    def gate(self, cmd: Command) -> Command:
        """The command allowed to reach the actuators in the current mode."""
        if self.mode == Mode.ARMED:
            return cmd
        return Command(F=self.brake_force, delta=0.0)
