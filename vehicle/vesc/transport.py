"""A serial link to a VESC: framed writes under a lock, a reader thread that
decodes frames, a fault state when the port disappears, and reconnection.

The reader thread owns the port: it opens it, reads with a short timeout,
feeds :class:`~.protocol.FrameDecoder`, hands each payload to ``on_payload``
and, when a read or write fails (``serial.SerialException`` / ``OSError``: a
USB cable pulled, a pty closed), closes the port, records the reason in
:meth:`SerialTransport.fault` and retries opening every
``reconnect_interval_s``. A successful reopen after a fault clears the fault,
increments ``connections`` and sets the flag read by :meth:`take_reconnected`,
so the caller can come back disarmed. The transport never writes anything on
its own: every byte on the wire is the caller's.

``clock`` [s, monotonic] times the stale-frame and reconnect logic.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import serial

from . import protocol as p

SerialFactory = Callable[..., serial.Serial]


class SerialTransport:
    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        on_payload: Callable[[bytes, float], None],
        clock: Callable[[], float] = time.monotonic,
        read_timeout_s: float = 0.01,
        write_timeout_s: float = 0.1,
        stale_frame_s: float = 0.05,
        reconnect_interval_s: float = 0.2,
        serial_factory: SerialFactory = serial.Serial,
    ) -> None:
        self.port = port
        self.baud = baud
        self._on_payload = on_payload
        self._clock = clock
        self._read_timeout = read_timeout_s
        self._write_timeout = write_timeout_s
        self._stale = stale_frame_s
        self._reconnect = reconnect_interval_s
        self._factory = serial_factory
        self.decoder = p.FrameDecoder()
        self._ser: serial.Serial | None = None
        self._write_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._broken: str | None = None
        self._fault: str | None = "not connected yet"
        self._had_fault = False
        self._lost_reason: str | None = None
        self._reconnected = False
        self._thread: threading.Thread | None = None
        #: successful opens of the port
        self.connections = 0
        #: ports lost (read/write failures), and why (the most recent ones)
        self.losses = 0
        self.loss_reasons: list[str] = []
        self.bytes_in = 0
        self.bytes_out = 0
        self.callback_errors = 0
        self.write_timeouts = 0

    # ----------------------------------------------------------- lifecycle
    def start(self, wait_s: float = 1.0) -> bool:
        """Start the reader thread; wait up to ``wait_s`` for the first open. True if open."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"vesc-serial {self.port}", daemon=True)
            self._thread.start()
        return self._connected.wait(wait_s)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close_port()

    # --------------------------------------------------------------- state
    def fault(self) -> str | None:
        """None while the port is open and working, else why not."""
        with self._state_lock:
            return self._fault

    def connected(self) -> bool:
        return self._connected.is_set()

    def take_reconnected(self) -> bool:
        """True once after the port came back following a fault."""
        with self._state_lock:
            r, self._reconnected = self._reconnected, False
            return r

    def wait_connected(self, timeout_s: float) -> bool:
        return self._connected.wait(timeout_s)

    # ---------------------------------------------------------------- send
    def send(self, payload: bytes) -> bool:
        """Frame and write ``payload``. False (nothing written) while faulted."""
        data = p.frame(payload)
        with self._write_lock:
            ser = self._ser
            if ser is None or not self._connected.is_set():
                return False
            try:
                n = ser.write(data)
            except serial.SerialTimeoutException:
                # The other end is not draining the line (or this thread was
                # descheduled past the timeout). Not a lost port: count it; a
                # silent VESC shows up as the backend's reply timeout.
                self.write_timeouts += 1
                return False
            except (serial.SerialException, OSError) as exc:
                self._mark_broken(f"write to {self.port} failed: {exc}")
                return False
        self.bytes_out += n or 0
        return True

    # ------------------------------------------------------------ internals
    def _mark_broken(self, reason: str) -> None:
        with self._state_lock:
            if self._broken is None:
                self._broken = reason
            self._fault = reason
        self._connected.clear()

    def _close_port(self) -> None:
        with self._write_lock:
            ser, self._ser = self._ser, None
        self._connected.clear()
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass

    def _try_open(self) -> bool:
        try:
            ser = self._factory(self.port, self.baud, timeout=self._read_timeout, write_timeout=self._write_timeout)
            ser.reset_input_buffer()
        except (serial.SerialException, OSError, ValueError) as exc:
            with self._state_lock:
                lost = f"{self._lost_reason}; " if self._lost_reason else ""
                self._fault = f"{lost}cannot open {self.port}: {exc}"
            return False
        self.decoder.flush()
        with self._write_lock:
            self._ser = ser
        with self._state_lock:
            self._broken = None
            self._fault = None
            self._lost_reason = None
            if self._had_fault:
                self._reconnected = True
        self.connections += 1
        self._connected.set()
        return True

    def _run(self) -> None:
        last_rx = self._clock()
        while not self._stop.is_set():
            if self._ser is None:
                if not self._try_open():
                    self._stop.wait(self._reconnect)
                    continue
                last_rx = self._clock()
            with self._state_lock:
                broken = self._broken
            if broken is not None:
                self._lose(broken)
                continue
            ser = self._ser
            try:
                n = ser.in_waiting if ser is not None else 0
                data = ser.read(max(1, n)) if ser is not None else b""
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                # TypeError/AttributeError: pyserial after its fd vanished under it
                self._lose(f"serial port {self.port} lost: {exc}")
                continue
            now = self._clock()
            if data:
                self.bytes_in += len(data)
                last_rx = now
                payloads = self.decoder.feed(data)
            elif self.decoder.pending and now - last_rx > self._stale:
                payloads = self.decoder.flush()
            else:
                payloads = []
            for pl in payloads:
                try:
                    self._on_payload(pl, now)
                except Exception:  # a consumer bug must not kill the reader
                    self.callback_errors += 1

    def _lose(self, reason: str) -> None:
        self.losses += 1
        self.loss_reasons.append(reason)
        with self._state_lock:
            self._fault = reason
            self._lost_reason = reason
            self._had_fault = True
        self._close_port()
