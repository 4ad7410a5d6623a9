"""A VESC motor controller as the actuator of a 1/10-scale car.

``protocol``  the VESC UART protocol (framing, CRC, command encoders, reply decoders)
``transport`` a pyserial transport with a reader thread, fault state and reconnect
``mapping``   controller outputs (F [N], delta [rad]) to VESC commands and back
``emulator``  the firmware side over a pseudo-terminal, with a scale-car model
``backend``   :class:`VescBackend`, the actuator backend the vehicle process uses
"""
