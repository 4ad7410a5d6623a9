"""A VESC motor controller as the actuator of a 1/10-scale car.

``protocol``  the VESC UART protocol (framing, CRC, command encoders, reply decoders)
``transport`` a pyserial transport with a reader thread, fault state and reconnect
``mapping``   controller outputs (F [N], delta [rad]) to VESC commands and back
``emulator``  the firmware side over a pseudo-terminal, with a scale-car model
``backend``   :class:`VescBackend`, the actuator backend the vehicle process uses
"""

from __future__ import annotations


def make_backend(params=None, *, cfg=None, emulator: bool = False, **kwargs):
    """The vehicle process's entry point (``wavedrive.vehicle.backend.make_backend``).

    ``cfg``: a :class:`~.mapping.VescConfig` (the ``[vesc]`` config section).
    ``emulator``: start a :class:`~.emulator.VescEmulator` on a pty in this
    process and drive it (``--backend vesc-emulator``); closing the backend
    closes the emulator. ``params`` (the vehicle preset) is not needed: the
    VESC's own limits and the mapping's configuration apply.
    """
    from .backend import EmulatedVescBackend, VescBackend
    from .mapping import VescConfig

    cfg = cfg or VescConfig()
    if emulator:
        return EmulatedVescBackend(cfg, **kwargs)
    return VescBackend(cfg, **kwargs)
