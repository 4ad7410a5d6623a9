"""Every message that crosses the network, as msgspec Structs encoded as MessagePack.

One tagged union (`Message`, tag field ``"type"``); the encoder and decoder are
built once at import. Plain floats, ints, strings and bytes on the wire; numpy
never leaves a process.

Schema evolution (msgspec ``docs/schema-evolution.rst``): messages are encoded
as maps, so a field may only ever be *appended* with a default value; a newer
sender's extra fields are ignored by an older receiver, an older sender's
missing fields take their defaults. Never rename, re-type or remove a field.
Energy accounting and similar additions arrive this way.

Authentication does *not* append a field: a command is wrapped whole in a
`Sealed` envelope (see `wavedrive.common.runtime.auth`) whose MAC covers the exact
bytes of the inner message. Re-encoding a decoded message is not guaranteed to
reproduce the sender's bytes (a newer sender's extra fields are dropped), so a
MAC over a re-encoding would break schema evolution; a MAC over an opaque
``body`` cannot.

Validation: every physical float is bounded with `Meta` (``ge``/``le``), which
also rejects NaN and the infinities, so nothing non-finite gets through
`decode`. Bounds are generous sanity limits, not operating limits (the
controllers and the safety layer clamp to the vehicle's real limits).

Times: ``*_ns`` fields are integer nanoseconds on the *sender's* monotonic clock
(``time.monotonic_ns``). They are never compared with the receiver's clock
directly; the round-trip echo fields let the receiver estimate the offset
(`wavedrive.common.runtime.clocksync`, NTP-style).
"""

from __future__ import annotations

import enum
import re
from collections import Counter
from typing import Annotated, Literal, Union

import msgspec
from msgspec import Meta

# --- bounded scalar types -----------------------------------------------------

#: A finite wave variable, sqrt(N*m/s) or sqrt(rad*rad/s)-like units (equ:wv).
Wave = Annotated[float, Meta(ge=-1e6, le=1e6)]
#: A position in metres.
Metres = Annotated[float, Meta(ge=-1e7, le=1e7)]
#: An angle in radians (yaw is not wrapped by the plant, so allow many turns).
Radians = Annotated[float, Meta(ge=-1e4, le=1e4)]
#: A speed in m/s (or rad/s for rates).
Speed = Annotated[float, Meta(ge=-1e3, le=1e3)]
#: A force in newtons.
Newtons = Annotated[float, Meta(ge=-1e6, le=1e6)]
#: A time of day or run time in seconds.
Seconds = Annotated[float, Meta(ge=-1e9, le=1e9)]
#: A duration in microseconds.
Micros = Annotated[float, Meta(ge=0.0, le=1e9)]
#: A non-negative sequence number.
Seq = Annotated[int, Meta(ge=0, le=2**63 - 1)]
#: A monotonic timestamp in nanoseconds.
Nanos = Annotated[int, Meta(ge=0, le=2**63 - 1)]
#: A unit-interval or normalised input axis, [-1, 1] with a little slack.
Axis = Annotated[float, Meta(ge=-1.5, le=1.5)]
#: A 63-bit nonce (the vehicle process's session id; msgspec bounds are int64).
Nonce = Annotated[int, Meta(ge=0, le=2**63 - 1)]
#: Free text with a length limit.
Text = Annotated[str, Meta(max_length=256)]
Pair = tuple[Wave, Wave]
#: A wave-channel energy sum [J-equivalent] (power conjugates summed over both channels).
Energy = Annotated[float, Meta(ge=-1e12, le=1e12)]
#: A wave-channel power [W-equivalent].
Power = Annotated[float, Meta(ge=-1e9, le=1e9)]
#: A one-way delay estimate in milliseconds (-1: none yet).
DelayMs = Annotated[float, Meta(ge=-1.0, le=1e9)]
#: Energy counters [J] of one wave channel: (e_in, e_out, wave_sent), sums that only grow.
Joules = Annotated[float, Meta(ge=0.0, le=1e15)]
Energy3 = tuple[Joules, Joules, Joules]
#: Both channels' counters (wavedrive.common.passivity.report); zeros from a plain channel.
EnergyPair = tuple[Energy3, Energy3]
ZERO_ENERGY: EnergyPair = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


class Mode(str, enum.Enum):
    """The vehicle's operating mode (the safety issue owns the transitions).

    DISARMED: boot and after any fault; never moves. ARMED: follows the
    operator. STOPPED: latched safe stop (link loss, e-stop); needs a re-arm.
    FAULT: an actuator or internal fault.
    """

    DISARMED = "DISARMED"
    ARMED = "ARMED"
    STOPPED = "STOPPED"
    FAULT = "FAULT"


#: The reason a `ModeEvent` STOPPED request gives when the operator shuts down
#: (the vehicle stops and latches as for an e-stop, and reports it as a stop).
SHUTDOWN_REASON = "operator shutdown"


class _Msg(msgspec.Struct, tag_field="type", forbid_unknown_fields=False, kw_only=True):
    """Base of every wire message (map-encoded so fields can be appended)."""


class ForwardWave(_Msg, tag="fwd"):
    """Operator -> vehicle: the leader's wave variables u_l (equ:wv).

    ``u = (u_F, u_delta)``: the (force, speed) channel and the (steering rate,
    lateral output) channel, the output the yaw rate or the yaw angle as ``link``
    says (see `wavedrive.operator.core`). ``seq`` increases by one per control period.
    ``t_send_ns``: operator monotonic clock at send. ``echo_*``: the last
    backward wave the operator had received (its seq, its send time on the
    vehicle clock, and its arrival time on the operator clock), so the
    vehicle can estimate clock offset and both one-way delays from round trips.
    """

    seq: Seq
    t_send_ns: Nanos
    u: Pair
    echo_seq: int = -1
    echo_t_send_ns: Nanos = 0
    echo_t_recv_ns: Nanos = 0
    #: the leader's energy counters per channel, for the follower's passivity check
    energy: EnergyPair = ZERO_ENERGY
    #: the operator's wheel angle at road-wheel scale [rad] (None: not sent); the
    #: vehicle's trajectory module pulls its steering angle towards it
    #: (`wavedrive.vehicle.trajectory`), so wave-channel distortion cannot leave
    #: the car turning with the wheel centred
    wheel: Annotated[float, Meta(ge=-4.0, le=4.0)] | None = None
    #: the link the operator's leader uses (impedances, period, passivity, lateral
    #: channel); a vehicle whose own differs refuses these waves and arming (None: not sent)
    link: LinkSpec | None = None
    #: the operator process's random session id (new at every start; 0: not sent). When it
    #: changes the vehicle resets its passivity energy counters (a restarted operator's start
    #: from zero), as the operator does when the vehicle's (`BackwardWave.session`) changes
    session: Nonce = 0


class LinkSpec(msgspec.Struct, array_like=True, frozen=True):
    """What both ends of the wave link must agree on (`wavedrive.common.link.LinkParams`):
    the wave impedances ``k1``, ``k2``, the control period ``dt`` [s], the passivity
    strategy and the lateral channel's output (``phi``: the yaw angle, ``r``: the yaw
    rate; anything else is refused as invalid)."""

    k1: Annotated[float, Meta(gt=0.0, le=1e6)]
    k2: Annotated[float, Meta(gt=0.0, le=1e6)]
    dt: Annotated[float, Meta(gt=0.0, le=10.0)]
    passivity: Annotated[str, Meta(max_length=32)] = "none"
    lateral_channel: Literal["phi", "r"] = "r"  # an older peer's waves (before the field) mean "r"

    @classmethod
    def of(cls, link) -> "LinkSpec":
        """The wire form of a `wavedrive.common.link.LinkParams`."""
        return cls(link.k1, link.k2, link.dt, link.passivity, link.lateral_channel)


class BackwardWave(_Msg, tag="back"):
    """Vehicle -> operator: the follower's wave variables w_f (equ:wvdecode).

    ``w = (w_F, w_delta)``. The echo fields refer to the last forward wave the
    vehicle used: its seq, its send time (operator clock) and its arrival time
    (vehicle clock). With ``t_send_ns`` (vehicle clock) and the arrival time on
    the operator clock, that is the four timestamps of one NTP exchange.
    ``session``: the vehicle process's random session id (new at every start);
    authenticated commands must carry it back (`wavedrive.common.runtime.auth`).
    """

    seq: Seq
    t_send_ns: Nanos
    w: Pair
    echo_seq: int = -1
    echo_t_send_ns: Nanos = 0
    echo_t_recv_ns: Nanos = 0
    #: the follower's energy counters per channel, for the leader's passivity check
    energy: EnergyPair = ZERO_ENERGY
    session: Nonce = 0


class CameraFrame(_Msg, tag="frame"):
    """Vehicle -> operator: one encoded camera frame (JPEG, or H.264 with ``codec``).

    ``frame``: frame number. ``t_capture_ns``: vehicle monotonic clock when the
    image was captured (or rendered). ``t_send_ns``: after encoding.
    ``width``, ``height`` [px]. ``jpeg``: the JPEG bytes.
    """

    frame: Seq
    t_capture_ns: Nanos
    t_send_ns: Nanos
    width: Annotated[int, Meta(ge=1, le=8192)]
    height: Annotated[int, Meta(ge=1, le=8192)]
    jpeg: Annotated[bytes, Meta(max_length=16_000_000)]
    # Appended for H.264 and the separate camera process (older peers ignore them; an older
    # sender's frames read as JPEG key frames without a car state):
    #: ``codec``: "jpeg" or "h264" (`wavedrive.common.runtime.video.Codec`); ``jpeg`` then holds
    #: the H.264 Annex B access unit. ``key``: decodable on its own. ``bitrate_bps``: the
    #: encoder's target when it was encoded (0: none, JPEG).
    codec: Annotated[str, Meta(max_length=8)] = "jpeg"
    key: bool = True
    bitrate_bps: Annotated[int, Meta(ge=0, le=1_000_000_000)] = 0
    #: The car's state at capture: the newest `VehicleState` the camera had. ``state_seq``
    #: its seq (-1: none yet), ``state_t_ns`` its ``t_send_ns`` (vehicle clock; the render of
    #: the synthetic camera shows the car as it was then), pose ``x``, ``y`` [m], ``yaw``
    #: [rad], speed ``v`` [m/s], ``yaw_rate`` [rad/s].
    state_seq: Annotated[int, Meta(ge=-1, le=2**63 - 1)] = -1
    state_t_ns: Nanos = 0
    x: Metres = 0.0
    y: Metres = 0.0
    yaw: Radians = 0.0
    v: Speed = 0.0
    yaw_rate: Speed = 0.0


class VideoFeedback(_Msg, tag="video_fb"):
    """Operator -> camera: a receiver report and, when set, a key-frame request.

    ``seq``; ``t_send_ns`` (operator clock). ``interval_ns``: what the report covers.
    ``arrivals``: (frame seq, bytes, frame ``t_send_ns`` on the vehicle clock, arrival
    on the operator clock [ns]) of each frame received in the interval, in arrival
    order (`wavedrive.common.ratecontrol.FrameTiming`). ``expected``, ``lost``: frames
    by sequence numbers. ``keyframe``: the decoder needs a key frame (joined, a gap, a
    decode error); ``reason`` says which. ``offset_ns``: the operator's clock-sync
    offset (vehicle minus operator; 0: none yet), ``owd_ms``: the newest frame's one-way
    delay with it (-1: none) and ``owd_trend_ms_s``: its slope over the report [ms/s].
    """

    seq: Seq
    t_send_ns: Nanos
    interval_ns: Annotated[int, Meta(ge=0, le=2**63 - 1)] = 0
    arrivals: Annotated[list[tuple[Seq, Annotated[int, Meta(ge=0, le=16_000_000)], Nanos, Nanos]],
                        Meta(max_length=1024)] = []
    expected: Annotated[int, Meta(ge=0, le=1_000_000)] = 0
    lost: Annotated[int, Meta(ge=0, le=1_000_000)] = 0
    keyframe: bool = False
    reason: Text = ""
    offset_ns: Annotated[int, Meta(ge=-(2**62), le=2**62)] = 0
    owd_ms: DelayMs = -1.0
    owd_trend_ms_s: Annotated[float, Meta(ge=-1e9, le=1e9)] = 0.0


class VideoStatus(_Msg, tag="video_status"):
    """Camera -> anyone: the camera process's state, on every rate change and once a second.

    ``seq``; ``t_send_ns`` (vehicle clock). ``codec``; ``bitrate_bps`` (encoder target);
    ``width``, ``height`` [px], ``fps`` (the ladder rung in use); ``rc_state``,
    ``rc_signal`` (`wavedrive.common.ratecontrol.RcState`, `Signal`); ``reason``: the
    newest change's reason, ``changes``: changes so far, ``last_change_ns`` (vehicle clock,
    0: none). ``frames``: frames sent; ``keyframes_requested``; ``cpu_ms_per_frame``: the
    process's CPU time (user + system) per frame since the previous status; ``encode_ms``:
    the newest frame's encode time; ``pid``.
    """

    seq: Seq
    t_send_ns: Nanos
    codec: Annotated[str, Meta(max_length=8)] = "h264"
    bitrate_bps: Annotated[int, Meta(ge=0, le=1_000_000_000)] = 0
    width: Annotated[int, Meta(ge=0, le=8192)] = 0
    height: Annotated[int, Meta(ge=0, le=8192)] = 0
    fps: Annotated[float, Meta(ge=0.0, le=1000.0)] = 0.0
    rc_state: Annotated[str, Meta(max_length=16)] = ""
    rc_signal: Annotated[str, Meta(max_length=16)] = ""
    reason: Text = ""
    changes: Annotated[int, Meta(ge=0)] = 0
    last_change_ns: Nanos = 0
    frames: Annotated[int, Meta(ge=0)] = 0
    keyframes_requested: Annotated[int, Meta(ge=0)] = 0
    cpu_ms_per_frame: Annotated[float, Meta(ge=0.0, le=1e9)] = 0.0
    encode_ms: Annotated[float, Meta(ge=0.0, le=1e9)] = 0.0
    pid: Annotated[int, Meta(ge=0)] = 0


class VehicleState(_Msg, tag="state"):
    """Vehicle -> anyone: state telemetry, one per control period.

    ``t`` [s] since the vehicle process started. ``x``, ``y`` [m], ``yaw`` [rad]:
    pose. ``v`` [m/s]: forward speed. ``yaw_rate`` [rad/s]. ``F_cmd``/``F_applied``
    [N] and ``delta_cmd``/``delta_applied`` [rad]: controller output and what the
    backend actually applied (after mode gating and limits). ``v_ref`` [m/s]:
    the trajectory module's desired speed. ``e_lat`` [m]: cross-track error to
    the desired trajectory (positive: left of it). ``e_v`` [m/s]: v - v_ref.
    ``e_yaw`` [rad]. ``controller_us``: the tracking controller's step time.
    ``mode``: the current `Mode`. ``link_age_ms``: age of the newest forward wave
    on the vehicle clock when this period started (-1: none yet).

    Appended for the dashboard: ``yaw_ref`` [rad] the desired yaw
    psi_d; ``F_f`` [N] and ``ddelta_f`` [rad/s] the follower's decoded x_f
    (equ:wvdecode); ``E_out`` [J-equiv.] the energy that has left the wave
    channels at the follower, summed over both channels (sum of x_f y_f dt);
    ``P_out`` [W-equiv.] this period's x_f . y_f; ``delay_fwd_ms`` the newest
    forward (operator -> vehicle) one-way delay estimate from clock sync;
    ``t_scenario`` [s] time since the first arming, the deterministic
    simulator's t (-1: not armed yet).
    ``session``: the vehicle's session id (see `BackwardWave`). ``v_limit``
    [m/s]: the delay-aware speed limit in force. ``rtt_ms``: the round-trip
    delay it was computed from (-1: none measured yet).
    ``overruns_held``: periods whose controller overran the period, so the
    previous command was held (since the start). ``estimate``: where the pose
    comes from: "exact" (ideal sensors), "fused" (the state estimate with an
    external pose), "dead_reckoning" (the estimate without one: a pose source
    that was lost, or none configured). ``est_pos_std_m``: the estimate's
    position standard deviation [m] (-1: exact). ``arms``: how many times this
    vehicle session has armed: an operator whose arm request was acted on learns
    it from any later state, even when it never heard the car ARMED (a link lost
    at that moment), and does not arm it again by itself.
    """

    seq: Seq
    t_send_ns: Nanos
    t: Seconds
    x: Metres
    y: Metres
    yaw: Radians
    v: Speed
    yaw_rate: Speed
    vy: Speed = 0.0
    F_cmd: Newtons = 0.0
    delta_cmd: Radians = 0.0
    F_applied: Newtons = 0.0
    delta_applied: Radians = 0.0
    v_ref: Speed = 0.0
    x_ref: Metres = 0.0
    y_ref: Metres = 0.0
    e_lat: Metres = 0.0
    e_v: Speed = 0.0
    e_yaw: Radians = 0.0
    controller_us: Micros = 0.0
    mode: Mode = Mode.DISARMED
    link_age_ms: Annotated[float, Meta(ge=-1.0, le=1e9)] = -1.0
    yaw_ref: Radians = 0.0
    F_f: Newtons = 0.0
    ddelta_f: Speed = 0.0
    E_out: Energy = 0.0
    P_out: Power = 0.0
    delay_fwd_ms: DelayMs = -1.0
    t_scenario: Seconds = -1.0
    session: Nonce = 0
    v_limit: Speed = 0.0
    rtt_ms: Annotated[float, Meta(ge=-1.0, le=1e9)] = -1.0
    overruns_held: Seq = 0
    estimate: Literal["exact", "fused", "dead_reckoning"] = "exact"
    est_pos_std_m: Annotated[float, Meta(ge=-1.0, le=1e9)] = -1.0
    arms: Seq = 0


class ModeEvent(_Msg, tag="event"):
    """A mode change or status event, published reliably.

    ``origin``: "vehicle" or "operator" (or an e-stop client's name).
    ``mode``: the mode after the event (from the vehicle), or the mode
    requested (to the vehicle: ARMED = arm, STOPPED = e-stop, DISARMED).
    ``reason``: why (e.g. "link lost", "armed by operator").
    ``pedals_at_rest``: an arming request asserts both pedals are released.
    """

    seq: Seq
    t_send_ns: Nanos
    origin: Text
    mode: Mode
    reason: Text = ""
    pedals_at_rest: bool = False


class OperatorInput(_Msg, tag="input"):
    """Operator -> anyone: what the input device produced, for telemetry.

    ``F_l`` [N] and ``ddelta_l`` [rad/s]: the leader's x_l. ``steer``,
    ``throttle``, ``brake``: normalised device readings (steer in [-1, 1],
    pedals in [0, 1], 1 = fully pressed). ``v_l`` [m/s], ``r_l``: the
    leader's decoded y_l (speed; channel 2's output, the yaw rate [rad/s] with
    the lateral channel ``r``, the unwrapped yaw angle [rad] with ``phi``). ``ready``: both
    pedals seen at rest.

    Appended for the dashboard: ``E_in`` [J-equiv.] the energy that
    has entered the wave channels at the leader, both channels summed (sum of
    x_l y_l dt); ``P_in`` [W-equiv.] the latest x_l . y_l; ``delay_fwd_ms`` and
    ``delay_back_ms`` the operator's newest one-way delay estimates (clock
    sync, -1: none yet).

    Appended for the predictive display: ``pred_x``, ``pred_y`` [m],
    ``pred_yaw`` [rad] the predicted pose for when the command now sent acts
    (`wavedrive.common.predict`), ``pred_horizon_s`` [s] how far ahead of the
    car's state at capture (-1: prediction off or refused).
    """

    seq: Seq
    t_send_ns: Nanos
    F_l: Newtons
    ddelta_l: Speed
    steer: Axis = 0.0
    throttle: Axis = 0.0
    brake: Axis = 0.0
    v_l: Speed = 0.0
    r_l: Speed = 0.0
    device: Text = ""
    ready: bool = False
    E_in: Energy = 0.0
    P_in: Power = 0.0
    delay_fwd_ms: DelayMs = -1.0
    delay_back_ms: DelayMs = -1.0
    pred_x: Metres = 0.0
    pred_y: Metres = 0.0
    pred_yaw: Radians = 0.0
    pred_horizon_s: Seconds = -1.0


# --- delay injector (netem) ---------------------------------------------------

#: A duration in milliseconds (realized and scheduled delays).
Millis = Annotated[float, Meta(ge=-1e9, le=1e9)]


class DelayRecord(msgspec.Struct, array_like=True, frozen=True):
    """One sample netem forwarded (encoded as an array, it is sent by the hundred).

    ``seq``: netem's arrival counter over all keys. ``key_seq``: arrival index
    on this key. ``key``: the input key. ``t_in_ns``: arrival (netem's monotonic
    clock). ``drawn_ms``: the delay model's draw. ``scheduled_ms``: the delay it
    was scheduled for (draw + FIFO hold + time in its direction's link).
    ``realized_ms``: the delay at which it was handed to Zenoh. ``queue_ms``
    (appended): its time in its direction's shared link, waiting behind other
    samples plus its own transmission (-1: the direction has no link, or an
    older netem).
    """

    seq: Seq
    key_seq: Seq
    key: Annotated[str, Meta(max_length=1024)]
    t_in_ns: Nanos
    drawn_ms: Millis
    scheduled_ms: Millis
    realized_ms: Millis
    queue_ms: Millis = -1.0


class NetemLink(msgspec.Struct, kw_only=True, frozen=True):
    """One of netem's shared links as it stands (in `NetemStats.links`).

    ``name``: ``up`` (vehicle -> operator, the car's uplink) or ``down``.
    ``spec``: its rate or trace, queue limit and discipline. ``held``,
    ``backlog_bytes``: samples and bytes in it now; ``oldest_ms``: how long the
    oldest of them has been in it (-1: empty). ``departed``, ``bytes_out``,
    ``dropped`` (at the queue limit): totals since start.
    """

    name: Text
    spec: Text = ""
    held: Seq = 0
    backlog_bytes: Seq = 0
    oldest_ms: Millis = -1.0
    departed: Seq = 0
    bytes_out: Seq = 0
    dropped: Seq = 0


class NetemStats(_Msg, tag="netem_stats"):
    """netem -> anyone: the samples forwarded since the last stats message, and counters.

    ``records``: one `DelayRecord` per forwarded sample. ``received``,
    ``forwarded``, ``lost`` (by the loss model), ``overflow`` (queue full),
    ``queued`` (held now): totals since start. ``policies``: one line per
    (direction, stream class): ``forward/waves delay=... loss=... order=...``.
    Appended: ``links``, one `NetemLink` per shared link; ``link_dropped``:
    samples dropped at a link's queue limit since start.
    """

    seq: Seq
    t_send_ns: Nanos
    records: list[DelayRecord] = []
    received: Seq = 0
    forwarded: Seq = 0
    lost: Seq = 0
    overflow: Seq = 0
    queued: Seq = 0
    policies: list[Text] = []
    links: list[NetemLink] = []
    link_dropped: Seq = 0


class NetemControl(_Msg, tag="netem_control"):
    """A change of netem's models while it runs (a query on its control key).

    ``direction``: ``forward``, ``backward`` or "" (both). ``stream``:
    ``waves``, ``camera``, ``telemetry``, ``events`` or "" (all). ``delay``,
    ``loss``: specs ("" keeps the current one). ``order``: ``fifo``,
    ``independent`` or "" (keep). ``bandwidth_bytes_s``: negative (keep); the
    per-stream cap it once set was removed (each direction has one link, set at
    start), so netem refuses any other value with an error. ``reason``: logged
    with the change.
    """

    seq: Seq = 0
    direction: Text = ""
    stream: Text = ""
    delay: Text = ""
    loss: Text = ""
    order: Text = ""
    bandwidth_bytes_s: Annotated[float, Meta(ge=-1.0, le=1e12)] = -1.0
    reason: Text = ""


class NetemControlReply(_Msg, tag="netem_reply"):
    """netem's answer to a `NetemControl`: ``ok``, the ``error`` if not, and the
    ``policies`` in force afterwards (the lines of `NetemStats.policies`)."""

    seq: Seq = 0
    ok: bool = False
    error: Annotated[str, Meta(max_length=4096)] = ""
    policies: list[Text] = []


class Sealed(_Msg, tag="sealed"):
    """An authenticated envelope around one encoded message (`wavedrive.common.runtime.auth`).

    ``kid``: which pre-shared key sealed it ("drive": the operator; "estop":
    an e-stop-only credential). ``session``: the vehicle session id the
    sender last heard (0: none). ``echo_ns``: the vehicle-clock send time of
    the newest vehicle message the sender had received (0: none); the vehicle
    judges freshness on its own clock from it. ``seq``: strictly increasing
    per (kid, stream). ``t_send_ns``: sender monotonic clock. ``body``: the
    encoded inner message. ``mac``: HMAC-SHA256 over all of the above, the
    vehicle id and the stream (`auth.mac_input`).
    """

    kid: Annotated[str, Meta(max_length=32)]
    session: Nonce
    echo_ns: Nanos
    seq: Seq
    t_send_ns: Nanos
    body: Annotated[bytes, Meta(max_length=65536)]
    mac: Annotated[bytes, Meta(min_length=32, max_length=32)]


class ExternalPose(_Msg, tag="pose_ext"):
    """A pose source -> the vehicle: the car's pose from outside (a motion-capture
    bridge, GNSS-RTK, UWB), on ``veh/pose_ext``.

    ``X``, ``Y`` [m] the car's CG in the world frame the estimator uses, ``psi``
    [rad] its yaw, or None for a position-only source (one UWB tag). ``cov``:
    its covariance, row-major 3x3 over (X, Y, psi), 2x2 over (X, Y) without
    psi; None: the configured noise (``[sensors.pose]``). Time stamps, both on
    the *publisher's* monotonic clock [ns]: ``t_meas_ns`` when the pose was
    measured, ``t_send_ns`` when it was published; the vehicle dates the pose
    at its own receive time minus (t_send_ns - t_meas_ns), so no clock
    synchronisation is needed (the LAN hop is not counted). ``source``: what
    produced it ("mocap", "gnss-rtk", "uwb", "csv", ...).
    """

    seq: Seq
    t_send_ns: Nanos
    t_meas_ns: Nanos
    X: Metres
    Y: Metres
    psi: Radians | None = None
    cov: Annotated[tuple[Annotated[float, Meta(ge=-1e6, le=1e6)], ...], Meta(max_length=9)] | None = None
    source: Annotated[str, Meta(max_length=32)] = ""


class TruePose(_Msg, tag="truth"):
    """The emulated car's true state (the plant's), on ``veh/truth``: only tests
    and the dashboard read it; no controller ever sees it. ``t`` [s] on the
    emulator's time line; pose [m, m, rad], ``v`` [m/s] forward speed, ``r`` [rad/s]."""

    seq: Seq
    t_send_ns: Nanos
    t: Seconds
    X: Metres
    Y: Metres
    psi: Radians
    v: Speed = 0.0
    r: Speed = 0.0


Message = Union[ForwardWave, BackwardWave, CameraFrame, VehicleState, ModeEvent, OperatorInput,
                NetemStats, NetemControl, NetemControlReply, Sealed, VideoFeedback, VideoStatus,
                ExternalPose, TruePose]
MESSAGE_TYPES: tuple[type, ...] = (ForwardWave, BackwardWave, CameraFrame, VehicleState, ModeEvent, OperatorInput,
                                   NetemStats, NetemControl, NetemControlReply, Sealed, VideoFeedback, VideoStatus,
                                   ExternalPose, TruePose)

_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(Message)

#: Largest payload `decode` will look at (a camera frame at 8K with slack).
MAX_PAYLOAD = 16_500_000


def encode(msg: Message) -> bytes:
    """MessagePack bytes of one message (the encoder is built once)."""
    return _encoder.encode(msg)


class Rejected(msgspec.Struct, frozen=True):
    """Why a payload was not accepted. ``reason`` is one of `REASONS`;
    ``detail`` is msgspec's message (names the offending field)."""

    reason: str
    detail: str = ""


#: Rejection reasons, each counted separately.
REASONS = ("oversize", "malformed", "invalid", "wrong_type")


#: A ``link`` field's position in msgspec's error path -> its name (`LinkSpec` travels as an array).
_LINK_PATH = re.compile(r"\$\.link\[(\d+)\]")


def _named(detail: str) -> str:
    """msgspec's message with a `LinkSpec` field's array position replaced by its name."""
    fields = LinkSpec.__struct_fields__
    return _LINK_PATH.sub(lambda m: f"$.link.{fields[int(m[1])]}" if int(m[1]) < len(fields) else m[0], detail)


def decode(payload: bytes | bytearray | memoryview, expected: type | tuple[type, ...] | None = None) -> Message | Rejected:
    """Decode one payload; never raises on bad input.

    Returns the message, or `Rejected` with reason ``oversize`` (larger than
    `MAX_PAYLOAD`), ``malformed`` (not MessagePack, truncated), ``invalid``
    (MessagePack but not a known message, or a field missing, of the wrong
    type, or out of range, NaN and infinities included) or ``wrong_type`` (a
    valid message, but not the type(s) ``expected`` on this key).
    """
    if len(payload) > MAX_PAYLOAD:
        return Rejected("oversize", f"{len(payload)} bytes > {MAX_PAYLOAD}")
    try:
        msg = _decoder.decode(payload)
    except msgspec.ValidationError as e:
        return Rejected("invalid", _named(str(e)))
    except msgspec.DecodeError as e:
        return Rejected("malformed", str(e))
    if expected is not None and not isinstance(msg, expected):
        names = expected.__name__ if isinstance(expected, type) else "|".join(t.__name__ for t in expected)
        return Rejected("wrong_type", f"got {type(msg).__name__}, expected {names}")
    return msg


def accept(payload, expected: type | tuple[type, ...]) -> Message | Rejected:
    """A payload as a message of type(s) ``expected``: bytes are decoded and validated
    (`decode`); a message object (an in-process bus hands them over as built) is
    checked for its type. Returns the message or a `Rejected`."""
    if isinstance(payload, (bytes, bytearray, memoryview)):
        return decode(payload, expected)
    if isinstance(payload, expected):
        return payload
    names = expected.__name__ if isinstance(expected, type) else "|".join(t.__name__ for t in expected)
    return Rejected("wrong_type", f"got {type(payload).__name__}, expected {names}")


class RejectCounter:
    """Counts rejections per (key, reason); keeps the last detail for logs."""

    def __init__(self) -> None:
        self.counts: Counter[tuple[str, str]] = Counter()
        self.last: dict[tuple[str, str], str] = {}

    def add(self, key: str, rej: Rejected) -> int:
        """Count one rejection; returns the new count for that (key, reason)."""
        k = (key, rej.reason)
        self.counts[k] += 1
        self.last[k] = rej.detail
        return self.counts[k]

    def total(self) -> int:
        return sum(self.counts.values())

    def by_reason(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for (_, reason), n in self.counts.items():
            out[reason] = out.get(reason, 0) + n
        return out

    def as_dict(self) -> dict[str, dict[str, int]]:
        """{key: {reason: count}} (for JSON summaries)."""
        out: dict[str, dict[str, int]] = {}
        for (key, reason), n in self.counts.items():
            out.setdefault(key, {})[reason] = n
        return out

    def last_as_dict(self) -> dict[str, dict[str, str]]:
        """{key: {reason: the last rejection's detail}} (for JSON summaries: what a count was for)."""
        out: dict[str, dict[str, str]] = {}
        for (key, reason), detail in self.last.items():
            out.setdefault(key, {})[reason] = detail
        return out


def to_builtins(msg: Message) -> dict:
    """A JSON-ready dict of a message (bytes become their length, for `echo`)."""
    d = msgspec.to_builtins(msg, enc_hook=None, builtin_types=(bytes,))
    for k, v in list(d.items()):
        if isinstance(v, (bytes, bytearray)):
            d[k] = {"bytes": len(v)}
    return d


class SeqFilter:
    """Latest-value delivery: accept a sample only if its seq is newer than any
    already accepted (late or duplicated samples are dropped and counted).

    A sender restart (seq starting again from 0) is accepted after
    ``restart_after`` consecutive older samples, so a restarted operator is not
    locked out forever; the safety layer decides whether to trust it.
    ``last``: the newest seq accepted; ``older_run``: older samples in a row since
    (a caller may take the newer case itself: ``last = seq; older_run = 0``).
    """

    def __init__(self, restart_after: int = 25) -> None:
        self.last = -1
        self.dropped = 0
        self.older_run = 0
        self.restart_after = restart_after

    def accept(self, seq: int) -> bool:
        if seq > self.last:
            self.last = seq
            self.older_run = 0
            return True
        self.dropped += 1
        self.older_run += 1
        if self.older_run >= self.restart_after:
            self.last = seq
            self.older_run = 0
            return True
        return False
