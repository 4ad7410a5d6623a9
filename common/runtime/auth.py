"""Who may drive: HMAC-SHA256 authenticated commands under a per-vehicle pre-shared key.

Every command towards the vehicle (``op/fwd`` forward waves, ``op/event``
arming/disarming/e-stop requests, ``op/estop``) travels inside a
`wire.Sealed` envelope when ``[safety] key_file`` is set. The design choice
(envelope, not an appended ``mac`` field): the MAC covers the *exact bytes*
of the inner message, so schema evolution of the inner message (fields
appended by a newer sender, dropped by an older receiver) can never break
verification, and a verifier never has to re-encode anything.

MAC input (`mac_input`): the MessagePack encoding of the array
``["wavedrive-auth-v1", vehicle_id, stream, kid, session, echo_ns, seq,
t_send_ns, body]``. Binding the vehicle id and the stream means a message
sealed for car1's forward stream is useless on car2, or replayed as an
arming request. HMAC-SHA256 (RFC 2104, FIPS 198-1), compared in constant time.

Checks on the vehicle, in this order (each failure counted by its reason):

``unauthenticated``  not a Sealed envelope (a plain message while auth is on)
``malformed``/``invalid``  the envelope does not decode
``unknown_key``      ``kid`` is not a key this vehicle holds
``forbidden``        that key may not use this stream (the e-stop key may
                     only e-stop)
``bad_mac``          MAC mismatch (wrong key, altered bytes, other vehicle)
``wrong_session``    ``session`` is not this vehicle process's session id: a
                     command recorded before the vehicle restarted
``too_old``          the vehicle-clock time it echoes is older than the
                     freshness limit (or in the future): a command recorded and
                     released later, even in the same session
``replay``           a ``seq`` already accepted (within the last `WINDOW`)
``out_of_order``     a ``seq`` older than the newest accepted, never seen

Freshness is judged on the vehicle's own clock only: the envelope echoes the
vehicle's timestamp (``echo_ns``), which the MAC protects, so no clock
synchronisation between machines is needed. The age of an honest command is
one round trip plus up to a period at each end, so a fixed limit either locks
out a slow link (at 500 ms each way every command is about 1.04 s old) or
leaves a wide window on a fast one. The limit therefore follows the link
(`FreshnessLimit`): 1.5 times the largest echo age of the authentic
(MAC-valid, this-session) commands of the last 10 s plus 0.25 s, never below
the floor (``max_age_floor_s``, default 1 s) nor above the ceiling
(``max_age_ceiling_s``, default 3 s); ``max_age_s`` > 0 fixes it instead. An
attacker who can only delay packets can widen the window up to the ceiling,
never beyond it, and cannot replay a command already accepted. E-stop requests (mode STOPPED) are
exempt from the freshness check (stopping is always safe, and an e-stop client
may not hear the vehicle in time), not from the MAC, session and sequence
checks (see "What a replayed e-stop can and cannot do" below).

Sequence numbers: a `Sealer` starts at its wall clock in microseconds and
counts up by one per message, so a restarted operator starts above anything
it sent before (at 50 Hz the counter grows 20,000 times slower than the
clock), while the vehicle never accepts a number twice.

The other way round (vehicle -> operator). With a key, the vehicle seals its
backward waves, state and events (``veh/back``, ``veh/state``, ``veh/event``)
with the same drive key (`Sealer`, kid "drive"; the stream in the MAC input
keeps them from being passed off as commands, and commands as telemetry). Its
envelope carries the vehicle's session and echoes the operator-clock send time
of the newest authenticated forward wave it used (0 before it has one). The
operator (`TelemetryVerifier`) checks the MAC, freshness on its own clock (the
echo's age within the same adaptive limit: an old one is ``too_old``; none
yet, ``unechoed``: what the vehicle sealed before it heard an authenticated
forward wave, about one round trip of its messages at start-up: 51-52 backward
waves and as many states at 500 ms each way, `wavedrive demo --delay const:500
--json`) and the sequence per vehicle session (``replay``, ``out_of_order``);
what it rejects it counts and never uses, so forged or replayed telemetry
cannot move the HUD, the wave channel or the arming logic,
and an operator with a key never arms over a link whose telemetry it cannot
authenticate. A MAC-valid message still teaches the operator the vehicle's
current session (the newest it has seen) even when stale, so that its forward
waves can be bound to it: that breaks the start-up circle (neither end can be
fresh before the other has heard it); a replayed old message can at worst make
the operator address a session that is gone, which the next real message
corrects (a nuisance, not control).

What a replayed e-stop can and cannot do. An e-stop (STOPPED on ``op/estop``
or ``op/event``) is sealed and bound to the vehicle's session like every
command: a recording from an earlier session is refused (``wrong_session``) and
one already accepted is refused again (``replay``), so recorded e-stops cannot
stop a restarted vehicle or stop the car twice. It is exempt from the
*freshness* check only: stopping is always safe, and an e-stop client may be
on a path that cannot hear the vehicle's echo in time; an e-stop-only key
(``estop``) may therefore stop the car at any time of the current session. So
an attacker who captured an e-stop that was never delivered (held back from
the vehicle) can release it later in the same session: the car stops, which
is the one thing that e-stop could do anyway. An e-stop cannot arm, drive or
un-latch anything: ``op/estop`` accepts nothing but STOPPED, and leaving
STOPPED needs a fresh, authenticated arming request from the operator.

Keys: a file holding the key in hex (at least 16 bytes; `write_key` makes 32
random bytes), named by the config, refused if group- or world-accessible.
The key is never logged or put in an exception message.
"""

from __future__ import annotations

import collections
import hashlib
import hmac
import os
import secrets
import stat
from dataclasses import dataclass, field

import msgspec

from wavedrive.common.runtime import wire

DOMAIN = "wavedrive-auth-v1"
#: How many recently accepted sequence numbers are remembered to name a replay.
WINDOW = 4096
#: Rejection reasons of `Verifier.open`, each counted.
REASONS = ("unauthenticated", "malformed", "invalid", "unknown_key", "forbidden", "bad_mac",
           "wrong_session", "too_old", "replay", "out_of_order")
#: Rejection reasons of `TelemetryVerifier.open` (the operator's), each counted.
TELEMETRY_REASONS = ("unauthenticated", "malformed", "invalid", "unknown_key", "bad_mac", "unechoed", "too_old",
                     "replay", "out_of_order")
DRIVE = "drive"
ESTOP = "estop"
MIN_KEY_BYTES = 16


class KeyFileError(ValueError):
    """A key file is missing, unreadable, too permissive or not a key; the
    message names the file and the fix, never the key."""


def load_key(path: str, what: str = "safety.key_file") -> bytes:
    """Read a hex key from ``path`` (``~`` expanded); refuse group/world-accessible files."""
    path = os.path.expanduser(path)
    try:
        st = os.stat(path)
    except OSError as e:
        raise KeyFileError(f"{what} = {path!r}: cannot read: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"{what} = {path!r}: not a regular file")
    if st.st_mode & 0o077:
        raise KeyFileError(f"{what} = {path!r}: mode {stat.S_IMODE(st.st_mode):04o} lets group or others access the key;"
                           f" run `chmod 600 {path}`")
    try:
        with open(path, "rb") as f:
            text = f.read(4096)
    except OSError as e:
        raise KeyFileError(f"{what} = {path!r}: cannot read: {e.strerror}") from None
    try:
        key = bytes.fromhex(text.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        raise KeyFileError(f"{what} = {path!r}: expected the key as hex digits on one line"
                           " (make one with `wavedrive keygen FILE`)") from None
    if len(key) < MIN_KEY_BYTES:
        raise KeyFileError(f"{what} = {path!r}: key has {len(key)} bytes, expected at least {MIN_KEY_BYTES}")
    return key


def write_key(path: str, nbytes: int = 32) -> None:
    """Create ``path`` (mode 0600, must not exist) holding ``nbytes`` random bytes in hex."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(nbytes) + "\n")


_enc = msgspec.msgpack.Encoder()


def mac_input(vehicle_id: str, stream: str, kid: str, session: int, echo_ns: int, seq: int, t_send_ns: int,
              body: bytes) -> bytes:
    """The bytes the MAC covers (see the module docstring)."""
    return _enc.encode([DOMAIN, vehicle_id, stream, kid, session, echo_ns, seq, t_send_ns, body])


def compute_mac(key: bytes, data: bytes) -> bytes:
    return hmac.new(key, data, hashlib.sha256).digest()


class Sealer:
    """Seals messages for one vehicle under one key (the sending side; pure).

    ``seq0``: the first sequence number (the shell passes its wall clock in
    microseconds, see the module docstring)."""

    def __init__(self, key: bytes, vehicle_id: str, kid: str = DRIVE, seq0: int = 0) -> None:
        self._key = key
        self.vehicle_id, self.kid = vehicle_id, kid
        self.seq = seq0

    def __repr__(self) -> str:  # never show the key
        return f"Sealer(kid={self.kid!r}, vehicle_id={self.vehicle_id!r}, seq={self.seq})"

    def seal(self, stream: str, body: bytes, t_send_ns: int, session: int = 0, echo_ns: int = 0) -> bytes:
        """The encoded `wire.Sealed` envelope of ``body`` (an encoded message) for ``stream`` (a key suffix)."""
        seq = self.seq
        self.seq += 1
        mac = compute_mac(self._key, mac_input(self.vehicle_id, stream, self.kid, session, echo_ns, seq, t_send_ns, body))
        return wire.encode(wire.Sealed(kid=self.kid, session=session, echo_ns=echo_ns, seq=seq, t_send_ns=t_send_ns,
                                       body=body, mac=mac))


class FreshnessLimit:
    """The freshness limit on the echo age of authenticated commands (module docstring).

    ``fixed_ns`` > 0: a constant limit. Else adaptive between ``floor_ns`` and
    ``ceiling_ns``: `observe` each authentic command's age at ``now_ns``;
    `limit_ns` is 1.5 x the largest age seen in the last ``window_ns`` + 0.25 s,
    clamped. Pure (times are arguments).
    """

    def __init__(self, fixed_ns: int = 0, floor_ns: int = 1_000_000_000, ceiling_ns: int = 3_000_000_000,
                 window_ns: int = 10_000_000_000) -> None:
        if not (0 < floor_ns <= ceiling_ns):
            raise ValueError(f"need 0 < floor <= ceiling, got {floor_ns} ns, {ceiling_ns} ns")
        self.fixed_ns, self.floor_ns, self.ceiling_ns, self.window_ns = fixed_ns, floor_ns, ceiling_ns, window_ns
        self._ages: collections.deque[tuple[int, int]] = collections.deque()  # (t, age), age decreasing
        self.max_age_seen_ns = 0

    def observe(self, now_ns: int, age_ns: int) -> None:
        if age_ns < 0 or age_ns > self.ceiling_ns:
            return
        self.max_age_seen_ns = max(self.max_age_seen_ns, age_ns)
        q = self._ages
        while q and q[-1][1] <= age_ns:
            q.pop()
        q.append((now_ns, age_ns))

    def limit_ns(self, now_ns: int) -> int:
        if self.fixed_ns > 0:
            return self.fixed_ns
        q = self._ages
        while q and now_ns - q[0][0] > self.window_ns:
            q.popleft()
        recent = q[0][1] if q else 0
        return min(self.ceiling_ns, max(self.floor_ns, int(1.5 * recent) + 250_000_000))


def _sequenced(verifier, tr: "_Track", env: wire.Sealed) -> tuple[bytes, wire.Sealed] | wire.Rejected:
    """The sequence check both verifiers share: ``env.seq`` must be above the newest accepted
    on its track (``replay`` if already accepted within `WINDOW`, else ``out_of_order``)."""
    if env.seq <= tr.last:
        if env.seq in tr.seen:
            return verifier._reject("replay", f"seq {env.seq} already accepted")
        return verifier._reject("out_of_order", f"seq {env.seq} < newest {tr.last}")
    tr.last = env.seq
    tr.seen[env.seq] = None
    if len(tr.seen) > WINDOW:
        tr.seen.popitem(last=False)
    verifier.accepted += 1
    return env.body, env


@dataclass
class _Track:
    last: int = -1
    seen: collections.OrderedDict = field(default_factory=collections.OrderedDict)


@dataclass(frozen=True)
class KeySpec:
    """One key the vehicle accepts: its bytes and the streams it may use."""

    key: bytes = field(repr=False)
    streams: frozenset[str]


class Verifier:
    """Opens sealed envelopes on the vehicle (pure: times are passed in).

    ``keys``: kid -> `KeySpec`. ``session``: this vehicle process's session
    id. ``max_age_ns``: freshness bound on the echoed vehicle time, an int
    (fixed) or a `FreshnessLimit`.
    ``exempt``: called with (stream, inner bytes) -> True if the message is an
    e-stop (exempt from the freshness check; bound to the session like every command). Counts every
    rejection in ``counts`` by reason.
    """

    def __init__(self, keys: dict[str, KeySpec], vehicle_id: str, session: int, max_age_ns: "int | FreshnessLimit",
                 exempt=None) -> None:
        self._keys = keys
        self.vehicle_id, self.session = vehicle_id, session
        self.freshness = max_age_ns if isinstance(max_age_ns, FreshnessLimit) else FreshnessLimit(fixed_ns=int(max_age_ns))
        self.last_too_old: tuple[int, int] | None = None  # (age, limit) of the newest too-old command [ns]
        self.exempt = exempt or (lambda stream, body: False)
        self._tracks: dict[tuple[str, str], _Track] = {}
        self.counts: collections.Counter[str] = collections.Counter()
        self.accepted = 0

    def __repr__(self) -> str:
        return f"Verifier(kids={sorted(self._keys)}, vehicle_id={self.vehicle_id!r})"

    def _reject(self, reason: str, detail: str) -> wire.Rejected:
        self.counts[reason] += 1
        return wire.Rejected(reason, detail)

    def open(self, stream: str, payload: bytes, now_ns: int) -> tuple[bytes, wire.Sealed] | wire.Rejected:
        """Verify one payload received on ``stream`` at vehicle time ``now_ns``;
        returns (inner bytes, envelope) or a counted `wire.Rejected`."""
        env = wire.accept(payload, wire.Sealed)
        if isinstance(env, wire.Rejected):
            reason = "unauthenticated" if env.reason == "wrong_type" else env.reason
            return self._reject(reason, env.detail)
        spec = self._keys.get(env.kid)
        if spec is None:
            return self._reject("unknown_key", f"kid {env.kid[:32]!r}")
        if stream not in spec.streams:
            return self._reject("forbidden", f"key {env.kid!r} may not publish on {stream}")
        want = compute_mac(spec.key, mac_input(self.vehicle_id, stream, env.kid, env.session, env.echo_ns, env.seq,
                                               env.t_send_ns, env.body))
        if not hmac.compare_digest(want, env.mac):
            return self._reject("bad_mac", f"kid {env.kid!r} seq {env.seq}")
        if env.session != self.session:
            return self._reject("wrong_session", f"session {env.session:x} is not this vehicle's")
        if not self.exempt(stream, env.body):
            age = now_ns - env.echo_ns
            if env.echo_ns:
                self.freshness.observe(now_ns, age)
            limit = self.freshness.limit_ns(now_ns)
            if env.echo_ns == 0 or age > limit or age < 0:
                self.last_too_old = (age, limit)
                return self._reject("too_old", f"echoes a vehicle time {age / 1e6:.0f} ms old (limit {limit / 1e6:.0f} ms)")
        return _sequenced(self, self._tracks.setdefault((env.kid, stream), _Track()), env)


class TelemetryVerifier:
    """Opens the vehicle's sealed telemetry on the operator (pure: times are passed in).

    ``key``: the drive key. ``max_age_ns``: the freshness bound on the echoed
    operator time (int or `FreshnessLimit`). ``session``: the newest vehicle
    session a MAC-valid message carried (None before one); the sequence is
    tracked per (session, stream), so a restarted vehicle starts afresh.
    Counts every rejection in ``counts`` by reason (`TELEMETRY_REASONS`)."""

    def __init__(self, key: bytes, vehicle_id: str, max_age_ns: "int | FreshnessLimit") -> None:
        self._key = key
        self.vehicle_id = vehicle_id
        self.freshness = max_age_ns if isinstance(max_age_ns, FreshnessLimit) else FreshnessLimit(fixed_ns=int(max_age_ns))
        self.session: int | None = None
        self.vehicle_t_ns = 0  # the vehicle-clock send time of the newest MAC-valid message
        self._tracks: dict[tuple[int, str], _Track] = {}
        self.counts: collections.Counter[str] = collections.Counter()
        self.accepted = 0

    def __repr__(self) -> str:  # never show the key
        return f"TelemetryVerifier(vehicle_id={self.vehicle_id!r}, session={self.session})"

    def _reject(self, reason: str, detail: str) -> wire.Rejected:
        self.counts[reason] += 1
        return wire.Rejected(reason, detail)

    def open(self, stream: str, payload: bytes, now_ns: int) -> tuple[bytes, wire.Sealed] | wire.Rejected:
        """Verify one payload received on ``stream`` at operator time ``now_ns``."""
        env = wire.accept(payload, wire.Sealed)
        if isinstance(env, wire.Rejected):
            reason = "unauthenticated" if env.reason == "wrong_type" else env.reason
            return self._reject(reason, env.detail)
        if env.kid != DRIVE:
            return self._reject("unknown_key", f"kid {env.kid[:32]!r} (the vehicle seals with the drive key)")
        want = compute_mac(self._key, mac_input(self.vehicle_id, stream, env.kid, env.session, env.echo_ns, env.seq,
                                                env.t_send_ns, env.body))
        if not hmac.compare_digest(want, env.mac):
            return self._reject("bad_mac", f"seq {env.seq}")
        self.session = env.session  # authentic: the session to bind commands to (see the module docstring)
        self.vehicle_t_ns = env.t_send_ns  # and a vehicle time to echo, so the vehicle finds them fresh
        if env.echo_ns == 0:
            return self._reject("unechoed", "echoes no operator time yet: sealed before the vehicle heard an "
                                            "authenticated forward wave")
        age = now_ns - env.echo_ns
        self.freshness.observe(now_ns, age)
        limit = self.freshness.limit_ns(now_ns)
        if age > limit or age < 0:
            return self._reject("too_old", f"echoes an operator time {age / 1e6:.0f} ms old (limit {limit / 1e6:.0f} ms)")
        return _sequenced(self, self._tracks.setdefault((env.session, stream), _Track()), env)


class Unsealed:
    """A bus handler for readers that hold no key (display tools, the e-stop client):
    a sealed payload's inner message is handed on *unverified*, a plain one as it is.
    Never for anything that acts on what it reads, beyond display and confirmation."""

    def __init__(self, inner) -> None:
        self.inner = inner

    def __call__(self, key: str, payload, t_recv_ns: int) -> None:
        if isinstance(payload, (bytes, bytearray, memoryview)):
            env = wire.decode(payload, wire.Sealed)
            if isinstance(env, wire.Sealed):
                payload = env.body
        self.inner(key, payload, t_recv_ns)


def is_estop(body: bytes) -> bool:
    """Whether an inner payload is a ModeEvent requesting STOPPED (exempt from freshness)."""
    msg = wire.decode(body, wire.ModeEvent)
    return isinstance(msg, wire.ModeEvent) and msg.mode == wire.Mode.STOPPED


def vehicle_verifier(vehicle_id: str, session: int, max_age_s: float, drive_key: bytes,
                     estop_key: bytes | None = None, streams: tuple[str, str, str] = ("op/fwd", "op/event", "op/estop"),
                     floor_s: float = 1.0, ceiling_s: float = 3.0, drive_only: tuple[str, ...] = ()) -> Verifier:
    """The vehicle's verifier: the drive key on every command stream, the
    e-stop key (if any) on ``op/estop`` only. ``max_age_s`` > 0: a fixed
    freshness limit; 0: adaptive between ``floor_s`` and ``ceiling_s``.
    ``drive_only``: further streams only the drive key may seal (``veh/pose_ext``:
    a pose source holds the drive key, since a forged pose steers the car)."""
    fwd, event, estop = streams
    keys = {DRIVE: KeySpec(drive_key, frozenset({fwd, event, estop, *drive_only}))}
    if estop_key is not None:
        keys[ESTOP] = KeySpec(estop_key, frozenset({estop}))
    fresh = FreshnessLimit(int(max_age_s * 1e9), int(floor_s * 1e9), int(ceiling_s * 1e9))
    return Verifier(keys, vehicle_id, session, fresh, exempt=lambda s, b: is_estop(b))


class AuthGate:
    """A bus handler that verifies each sample and hands the inner payload to
    ``inner`` (a `bus.MessageSlot`/`MessageQueue`); rejections go to the
    shared ``rejects`` counter under the key they arrived on, so they show in
    the same summary as decoding rejections. ``lock`` serialises with the
    loop (the verifier state is shared by several subscriptions)."""

    def __init__(self, verifier: Verifier, stream: str, inner, rejects: wire.RejectCounter, lock) -> None:
        self.verifier, self.stream, self.inner, self.rejects, self._lock = verifier, stream, inner, rejects, lock

    def __call__(self, key: str, payload: bytes, t_recv_ns: int) -> None:
        with self._lock:
            res = self.verifier.open(self.stream, payload, t_recv_ns)
            if isinstance(res, wire.Rejected):
                self.rejects.add(key, res)
                return
        self.inner(key, res[0], t_recv_ns)
