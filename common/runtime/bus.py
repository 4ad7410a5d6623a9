"""The bus seam: publish and subscribe, a Zenoh implementation and an in-memory one.

A `Bus` has one method to publish a payload on a key with a stream's delivery
semantics, and one to subscribe a handler to a key expression. A payload is
encoded bytes or a wire message (`wire.Message`): the Zenoh bus encodes a
message before it sends it; the in-memory buses hand it over as it is (the
deterministic simulator does not pay for MessagePack on either side), and the
node-side slots accept either, validating bytes on arrival and checking a
message's type. Handlers are
called with ``(key, payload, t_recv_ns)``, where ``t_recv_ns`` is the bus's own
monotonic clock at arrival (so delay measurements do not include the time a
sample waited for the control loop to poll it). Node logic wraps handlers in
`Latest` (latest-value slot, the semantics of ``zenoh.handlers.RingChannel(1)``
plus an arrival stamp) or `Fifo` (every sample, bounded).

`ZenohBus` is the real transport (a session built from ``[network]``;
multicast scouting off unless configured; always closed: a context manager,
and `install_signal_handlers` turns SIGTERM/SIGINT into a clean stop).
`MemoryBus` delivers synchronously in-process, on an injected clock, for the
deterministic simulator and unit tests of node logic.
"""

from __future__ import annotations

import collections
import json
import signal
import threading
import time
from typing import Callable, Protocol

from wavedrive.common.runtime import keys as keys_mod
from wavedrive.common.runtime import wire
from wavedrive.common.runtime.config import NetworkConfig

Handler = Callable[[str, bytes, int], None]


class Closeable(Protocol):
    def close(self) -> None: ...


class Bus(Protocol):
    """The transport seam (publish, subscribe)."""

    def publish(self, key: str, payload: bytes, stream: keys_mod.Stream | None = None) -> None:
        """Send ``payload`` on ``key`` with ``stream``'s priority/congestion control
        (None: the stream is looked up from the key, default QoS if unknown)."""
        ...

    def subscribe(self, key_expr: str, handler: Handler) -> Closeable:
        """Call ``handler(key, payload, t_recv_ns)`` for every sample matching ``key_expr``."""
        ...


# --- node-side receive helpers -------------------------------------------------


class Latest:
    """A latest-value slot: keeps only the newest sample (RingChannel(1) semantics).

    Use as a bus handler; `take` returns ``(key, payload, t_recv_ns)`` of the
    newest sample not taken yet, or None. ``arrived`` counts every sample.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._item: tuple[str, bytes, int] | None = None
        self.arrived = 0
        self.overwritten = 0
        self._event = threading.Event()

    def __call__(self, key: str, payload: bytes, t_recv_ns: int) -> None:
        with self._lock:
            if self._item is not None:
                self.overwritten += 1
            self._item = (key, payload, t_recv_ns)
            self.arrived += 1
        self._event.set()

    def take(self) -> tuple[str, bytes, int] | None:
        with self._lock:
            item, self._item = self._item, None
            self._event.clear()
        return item

    def wait(self, timeout: float | None) -> bool:
        """Block until a sample is waiting (or timeout); True if one is."""
        return self._event.wait(timeout)


class Fifo:
    """Every sample in order, bounded at ``maxlen`` (oldest dropped and counted)."""

    def __init__(self, maxlen: int = 1024) -> None:
        self._q: collections.deque[tuple[str, bytes, int]] = collections.deque()
        self._lock = threading.Lock()
        self._cv = threading.Condition(self._lock)
        self.maxlen = maxlen
        self.arrived = 0
        self.dropped = 0

    def __call__(self, key: str, payload: bytes, t_recv_ns: int) -> None:
        with self._cv:
            if len(self._q) >= self.maxlen:
                self._q.popleft()
                self.dropped += 1
            self._q.append((key, payload, t_recv_ns))
            self.arrived += 1
            self._cv.notify_all()

    def drain(self) -> list[tuple[str, bytes, int]]:
        with self._lock:
            out = list(self._q)
            self._q.clear()
        return out

    def get(self, timeout: float | None = None) -> tuple[str, bytes, int] | None:
        with self._cv:
            if not self._q:
                self._cv.wait(timeout)
            return self._q.popleft() if self._q else None


# --- in-memory ---------------------------------------------------------------


def keyexpr_matches(pattern: str, key: str) -> bool:
    """Zenoh key-expression match of a concrete ``key`` against ``pattern``
    (``*`` one chunk, ``**`` zero or more chunks; no ``$*`` DSL)."""
    p, k = pattern.split("/"), key.split("/")

    def m(i: int, j: int) -> bool:
        if i == len(p):
            return j == len(k)
        if p[i] == "**":
            return any(m(i + 1, jj) for jj in range(j, len(k) + 1))
        if j == len(k):
            return False
        return (p[i] == "*" or p[i] == k[j]) and m(i + 1, j + 1)

    return m(0, 0)


class MemoryBus:
    """In-process bus: `publish` calls matching handlers synchronously.

    ``clock``: returns monotonic nanoseconds (virtual in the simulator).
    """

    def __init__(self, clock: Callable[[], int] = time.monotonic_ns) -> None:
        self.clock = clock
        self._subs: list[tuple[str, Handler]] = []
        self._routes: dict[str, list[Handler]] = {}  # key -> matching handlers (cleared on (un)subscribe)
        self.published: collections.Counter[str] = collections.Counter()

    def publish(self, key: str, payload, stream: keys_mod.Stream | None = None) -> None:
        self.deliver(key, payload, None)

    def deliver(self, key: str, payload, t_recv_ns: int | None) -> None:
        """`publish`, received at ``t_recv_ns`` (None: the clock now); a caller that
        hands over several samples in one instant reads the clock once."""
        self.published[key] += 1
        handlers = self._routes.get(key)
        if handlers is None:
            handlers = self._routes[key] = [h for pattern, h in self._subs if keyexpr_matches(pattern, key)]
        if not handlers:
            return
        now = self.clock() if t_recv_ns is None else t_recv_ns
        if type(payload) is not bytes and isinstance(payload, (bytearray, memoryview)):
            payload = bytes(payload)
        for h in handlers:
            h(key, payload, now)

    def subscribe(self, key_expr: str, handler: Handler) -> Closeable:
        # This module's slots and queues are called through their bound method: calling an
        # instance goes through its type's __call__ slot, about twice the cost.
        call = handler.__call__ if type(handler) in (MessageSlot, MessageQueue) else handler
        entry = (key_expr, call)
        self._subs.append(entry)
        self._routes.clear()
        bus = self

        class _Sub:
            def close(self) -> None:
                if entry in bus._subs:
                    bus._subs.remove(entry)
                    bus._routes.clear()

        return _Sub()

    def close(self) -> None:
        self._subs.clear()
        self._routes.clear()

    def __enter__(self) -> "MemoryBus":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- Zenoh ---------------------------------------------------------------------


def zenoh_config(net: NetworkConfig, *, router: bool = False):
    """A zenoh.Config from ``[network]`` (JSON5 values, see the zenoh 1.x schema)."""
    import zenoh

    # ``zenoh_config``: a Zenoh JSON5 file (e.g. the router's TLS/auth/ACL set-up)
    # as the base; the settings below override it, endpoints only when given.
    conf = zenoh.Config.from_file(net.zenoh_config) if net.zenoh_config else zenoh.Config()
    if net.zenoh_config and router:
        return conf if not net.listen else _endpoints(conf, net)
    conf.insert_json5("mode", json.dumps("router" if router else net.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(net.multicast_scouting))
    if not router:
        conf.insert_json5("scouting/gossip/enabled", json.dumps(net.gossip))
    if net.listen or not net.zenoh_config:
        conf.insert_json5("listen/endpoints", json.dumps(list(net.listen)))
    if net.connect or not net.zenoh_config:
        conf.insert_json5("connect/endpoints", json.dumps(list(net.connect)))
    if net.mode == "client" and not router:
        # Keep trying to reach the router: after a router restart a client
        # must come back on its own (safety issue's fault test).
        conf.insert_json5("connect/timeout_ms", json.dumps(net.connect_timeout_ms))
    if net.tls.enabled:
        tls = {"root_ca_certificate": net.tls.root_ca_certificate, "enable_mtls": net.tls.enable_mtls}
        for name in ("listen_certificate", "listen_private_key", "connect_certificate", "connect_private_key"):
            value = getattr(net.tls, name)
            if value:
                tls[name] = value
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    if net.auth.user:
        with open(net.auth.password_file, encoding="utf-8") as f:
            password = f.read().strip()
        conf.insert_json5(
            "transport/auth/usrpwd", json.dumps({"user": net.auth.user, "password": password})
        )
    return conf


def _endpoints(conf, net: NetworkConfig):
    conf.insert_json5("listen/endpoints", json.dumps(list(net.listen)))
    if net.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(net.connect)))
    return conf


class ZenohBus:
    """The bus over a Zenoh session. Publishers are declared once per key with
    the stream's priority, congestion control and express flag.

    Use as a context manager; `close` is idempotent.
    """

    def __init__(self, net: NetworkConfig, clock: Callable[[], int] = time.monotonic_ns, *, router: bool = False) -> None:
        import zenoh

        self._zenoh = zenoh
        self.clock = clock
        self.session = zenoh.open(zenoh_config(net, router=router))
        self._pubs: dict[str, object] = {}
        self._subs: list[object] = []
        self._lock = threading.Lock()
        self._closed = False

    def _publisher(self, key: str, stream: keys_mod.Stream | None):
        pub = self._pubs.get(key)
        if pub is None:
            z = self._zenoh
            stream = stream or keys_mod.stream_of(key)
            kwargs = {}
            if stream is not None:
                kwargs = dict(
                    priority=getattr(z.Priority, stream.priority),
                    congestion_control=getattr(z.CongestionControl, stream.congestion),
                    express=stream.express,
                )
            with self._lock:
                pub = self._pubs.get(key)
                if pub is None:
                    pub = self.session.declare_publisher(key, **kwargs)
                    self._pubs[key] = pub
        return pub

    def publish(self, key: str, payload, stream: keys_mod.Stream | None = None) -> None:
        if self._closed:
            return
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            payload = _wire().encode(payload)
        self._publisher(key, stream).put(payload)

    def declare_publisher(self, key: str, stream: keys_mod.Stream | None = None) -> None:
        """Declare ``key``'s publisher now, so its first `publish` is not slowed
        by the declaration (netem does this on a key's first arrival)."""
        if not self._closed:
            self._publisher(key, stream)

    def subscribe(self, key_expr: str, handler: Handler) -> Closeable:
        clock = self.clock

        def on_sample(sample) -> None:
            t = clock()
            try:
                handler(str(sample.key_expr), sample.payload.to_bytes(), t)
            except Exception as e:  # a handler bug must not kill zenoh's thread silently
                import sys

                print(f"wavedrive: subscriber handler for {key_expr} failed: {e!r}", file=sys.stderr)

        sub = self.session.declare_subscriber(key_expr, on_sample)
        self._subs.append(sub)
        return sub

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        for pub in self._pubs.values():
            try:
                pub.undeclare()
            except Exception:
                pass
        self.session.close()

    def __enter__(self) -> "ZenohBus":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class StopFlag:
    """Set by SIGTERM/SIGINT (see `install_signal_handlers`); loops poll it or wait on it."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signal: int | None = None

    def set(self, signum: int | None = None) -> None:
        self.signal = signum
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float | None) -> bool:
        return self._event.wait(timeout)


def install_signal_handlers(stop: StopFlag) -> None:
    """SIGTERM and SIGINT set ``stop`` (the loop then closes its session and
    brakes); a second SIGINT raises KeyboardInterrupt as usual."""

    def handler(signum, frame):
        if stop.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        stop.set(signum)

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


# --- validated receive slots ---------------------------------------------------


def _wire():
    from wavedrive.common.runtime import wire

    return wire


class MessageSlot:
    """A latest-value subscription of one message type, validated on arrival.

    As a bus handler it decodes each payload at once (so a malformed sample is
    counted even if a valid one follows within the same period, and can never
    displace the newest valid sample), drops samples whose ``seq`` is not newer
    (`wire.SeqFilter`), and keeps the newest ``(msg, t_recv_ns)``.
    ``rejects``: a shared `wire.RejectCounter` (thread-safe use: one lock).
    """

    def __init__(self, expected: type, rejects: "wire.RejectCounter", lock: threading.Lock | None = None,
                 seq_filter: bool = True, seq_attr: str = "seq") -> None:
        from wavedrive.common.runtime import wire as _wire

        self._wire = _wire
        self._rejected = _wire.Rejected
        self.seq_attr = seq_attr
        self.expected = expected
        self.rejects = rejects
        self._lock = lock or threading.Lock()
        self._filter = _wire.SeqFilter() if seq_filter else None
        self._new: tuple[object, int] | None = None
        self.newest: tuple[object, int] | None = None  # last accepted, kept after take()
        self.accepted = 0
        self.stale = 0
        self._event: threading.Event | None = None  # made by the first `wait` (a loop that only polls needs none)

    def __call__(self, key: str, payload, t_recv_ns: int) -> None:
        # A message object of the expected type (an in-process bus) needs no decoding.
        msg = payload if type(payload) is self.expected else self._wire.accept(payload, self.expected)
        with self._lock:
            if type(msg) is self._rejected:
                self.rejects.add(key, msg)
                return
            f = self._filter
            if f is not None:
                seq = getattr(msg, self.seq_attr)
                if seq > f.last:  # `SeqFilter.accept`'s newer case, written out (once a sample, every sample)
                    f.last = seq
                    f.older_run = 0
                elif not f.accept(seq):
                    self.stale += 1
                    return
            self._new = self.newest = (msg, t_recv_ns)
            self.accepted += 1
            ev = self._event
        if ev is not None:
            ev.set()

    def take(self) -> tuple[object, int] | None:
        """The newest accepted sample not taken yet, or None."""
        with self._lock:
            item, self._new = self._new, None
            if self._event is not None:
                self._event.clear()
        return item

    def wait(self, timeout: float | None) -> bool:
        """Block until an accepted sample is waiting (or timeout); True if one is."""
        with self._lock:
            if self._event is None:
                self._event = threading.Event()
                if self._new is not None:
                    self._event.set()
            ev = self._event
        return ev.wait(timeout)


class MessageQueue:
    """A reliable (FIFO) subscription of one message type, validated on arrival."""

    def __init__(self, expected: type, rejects: "wire.RejectCounter", lock: threading.Lock | None = None,
                 maxlen: int = 256) -> None:
        from wavedrive.common.runtime import wire as _wire

        self._wire = _wire
        self.expected = expected
        self.rejects = rejects
        self._lock = lock or threading.Lock()
        self._q: collections.deque[tuple[object, int]] = collections.deque(maxlen=maxlen)
        self.accepted = 0

    def __call__(self, key: str, payload, t_recv_ns: int) -> None:
        msg = self._wire.accept(payload, self.expected)
        with self._lock:
            if isinstance(msg, self._wire.Rejected):
                self.rejects.add(key, msg)
                return
            self._q.append((msg, t_recv_ns))
            self.accepted += 1

    def drain(self) -> list[tuple[object, int]]:
        if not self._q:  # nothing queued (len of a deque is atomic): no lock to take
            return []
        with self._lock:
            out = list(self._q)
            self._q.clear()
        return out
