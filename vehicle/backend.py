"""The actuator-backend seam between the vehicle process and whatever moves the car.

One period of the vehicle loop calls ``measure()`` for the state the wave
follower and the controller need, then ``apply(cmd, fresh)`` with the
controller's output; on loss of commands or shutdown it calls ``safe_stop()``
(every period while stopped) and finally ``close()``. ``faulted()`` is polled
each period; a non-None reason means the actuator cannot be trusted and the
vehicle must report it and stay disarmed.

Implementations: the simulated plant (the vehicle process) and
:class:`wavedrive.vehicle.vesc.backend.VescBackend` (a VESC over serial).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from wavedrive.common.signals import Command, Measurement


@runtime_checkable
class ActuatorBackend(Protocol):
    def apply(self, cmd: Command, fresh: bool) -> None:
        """Send the controller's output. ``fresh`` is True only in a period in
        which a fresh operator command has just arrived; only then may a
        backend send its keep-alive (never from a free-running thread)."""
        ...

    def measure(self) -> Measurement:
        """The latest measured state (SI units, see Measurement)."""
        ...

    def safe_stop(self) -> None:
        """Brake, then release; steering driven to centre explicitly.
        Call every period while stopped."""
        ...

    def faulted(self) -> str | None:
        """None when healthy, else the reason (port gone, no replies, ...)."""
        ...

    def close(self) -> None:
        ...


@runtime_checkable
class Rearmable(Protocol):
    """Optional: a backend whose link can drop and come back (the VESC).

    After the link comes back the backend stays disarmed (it only sends safe
    commands) until ``arm()`` is called; ``reconnected()`` is True once after
    each comeback so the vehicle can report it and require a fresh arming.
    """

    def reconnected(self) -> bool: ...

    def arm(self) -> None: ...

    def armed(self) -> bool: ...
