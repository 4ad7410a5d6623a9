"""The one typed configuration tree, decoded from TOML, plus command-line overrides.

Every process reads the same file layout (one Struct per section; unknown keys
are errors that name the file and the key)::

    vehicle_id = "car1"

    [network]      # Zenoh session: mode, endpoints, scouting, key spaces, TLS/auth
    [vehicle]      # control loop, actuator backend, link timeout
    [controller]   # tracking controller choice
    [camera]       # capture or synthetic render, JPEG size/quality/rate
    [operator]     # input device, scripted driver, window
    [operator.mapping]  # wheel/pedal axes (written by `wavedrive operator --calibrate`)
    [netem]        # delay injector: key spaces, default delay/loss/order, seed
    [netem.forward]          # operator -> vehicle (keys with origin `op`)
    [netem.forward.waves]    # per stream: waves, camera, telemetry, events
    [netem.backward]         # vehicle -> operator (keys with origin `veh`)
    [netem.up]               # the link every backward stream shares (the car's uplink): rate, queue, priority
    [netem.down]             # the same for the forward direction
    [safety]       # link-loss watchdog, speed limit, command authentication keys
    [link]         # what both ends must agree on: wave impedances, lateral channel
    [sensors]      # the car's sensors (ideal, realistic) and its state estimate
    [plant]        # the simulated plant: ideal, or realistic actuators and sensors

    [dashboard]    # telemetry to rerun: viewer, web viewer, .rrd, raw log

Sections for other parts (netem, safety, vesc) are added here, one
Struct each, with defaults so an old file stays valid.

Every process takes the same flags: ``--config FILE --vehicle-id ID --listen EP
--connect EP --mode peer|client`` (`add_common_arguments`, `from_args`).
"""

from __future__ import annotations

import argparse
import pathlib
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from wavedrive.common.link import LinkConfig
from wavedrive.common.passivity import PassivityConfig
from wavedrive.common.plant_params import PLANT_MODELS, REALISTIC_FULL, RealisticParams
from wavedrive.common.runtime import keys as keys_mod
from wavedrive.common.vesc_config import VescConfig


class ConfigError(ValueError):
    """A configuration file or override is invalid; the message names the file
    (or flag), the key and what was expected."""


class _Section(msgspec.Struct, forbid_unknown_fields=True, kw_only=True, frozen=True):
    pass


class TlsConfig(_Section):
    """Zenoh TLS: paths to PEM files. ``enabled`` sets Zenoh's
    ``transport/link/tls`` to these files (`wavedrive.common.runtime.bus`); use
    ``tls/`` endpoints with it. Off by default.
    """

    enabled: bool = False
    root_ca_certificate: str = ""
    listen_certificate: str = ""
    listen_private_key: str = ""
    connect_certificate: str = ""
    connect_private_key: str = ""
    enable_mtls: bool = False


class AuthConfig(_Section):
    """Zenoh user/password authentication of the session (``transport/auth/usrpwd``,
    set when ``user`` is not empty): the password is read from ``password_file``
    (never put it in the config)."""

    user: str = ""
    password_file: str = ""


Endpoint = Annotated[str, Meta(pattern=r"^(tcp|udp|tls|quic|ws|unixsock-stream)/.+$")]
Prefix = Annotated[str, Meta(pattern=r"^[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*$")]


class NetworkConfig(_Section):
    """The Zenoh session.

    ``mode``: ``peer`` (one LAN or one machine, explicit endpoints) or
    ``client`` (through a `wavedrive router` over 4G). ``listen``/``connect``:
    Zenoh endpoints such as ``tcp/127.0.0.1:7447``. ``multicast_scouting``:
    off by default (explicit endpoints only). ``gossip``: peer gossip
    scouting (harmless with netem, whose key spaces are disjoint).
    ``zenoh_config``: a Zenoh JSON5 file used as the base session config
    (the router's TLS, user/password dictionary and ACL:
    ``deploy/zenoh/router-secure.json5``); the keys above override it, the
    endpoints only when given. ``connect_timeout_ms``: how long a client keeps
    trying to reach its router at open (-1: for ever, so a service started
    before its router comes up by itself; a finite value makes a refused or
    unreachable router an error at open).
    ``publish_prefix``/``subscribe_prefix``: the key spaces (see
    `wavedrive.common.runtime.keys`); equal unless a delay injector bridges them.
    """

    mode: Literal["peer", "client"] = "peer"
    listen: list[Endpoint] = []
    connect: list[Endpoint] = []
    multicast_scouting: bool = False
    gossip: bool = True
    publish_prefix: Prefix = keys_mod.DEFAULT_PREFIX
    subscribe_prefix: Prefix = keys_mod.DEFAULT_PREFIX
    tls: TlsConfig = TlsConfig()
    auth: AuthConfig = AuthConfig()
    zenoh_config: str = ""
    connect_timeout_ms: Annotated[int, Meta(ge=-1, le=3_600_000)] = -1


class VehicleConfig(_Section):
    """The vehicle process.

    ``backend``: ``sim`` (the 3-DOF plant in real time), ``vesc`` (a VESC on
    the ``[vesc]`` section's serial port) or ``vesc-emulator`` (the VESC
    backend against an emulated VESC on a pty, in this process).
    ``preset``: vehicle parameter preset ``full`` or ``scale``.
    ``rate_hz``: control rate (the paper's 20 ms period is 50 Hz).
    (The link watchdog and arming live in ``[safety]``: arming is always an
    explicit, authenticated operator request.)
    ``scenario``, ``speed_kmh``: the scenario (`wavedrive.common.scenario`)
    whose road the synthetic camera draws; with the sim backend and
    ``scenario_plant`` the plant also starts at the scenario's initial speed,
    waits for the first arming, and feels its disturbances (slope, wind, bank)
    on the scenario's clock, as in the deterministic simulator.
    ``state_rate_hz``: state telemetry rate (at most ``rate_hz``).
    ``wheel_return_s``: time constant [s] with which the trajectory module pulls
    its steering angle to the operator's wheel angle (`wavedrive.vehicle.trajectory`;
    0: no pull, the steering angle is the wave channel's rate integrated alone).
    """

    backend: Literal["sim", "vesc", "vesc-emulator"] = "sim"
    preset: Literal["full", "scale"] = "full"
    rate_hz: Annotated[float, Meta(gt=0, le=1000)] = 50.0
    scenario: str = "lateral"
    speed_kmh: Annotated[float, Meta(ge=0, le=300)] = 60.0
    scenario_plant: bool = True
    state_rate_hz: Annotated[float, Meta(gt=0, le=1000)] = 50.0
    wheel_return_s: Annotated[float, Meta(ge=0, le=10)] = 0.15


class ControllerConfig(_Section):
    """``name``: tracking controller (``rbfn`` default; ``pid``, ``lqr``, ``mpc``, ``nmpc``, ``nmpc-ipopt``, ``nmpc-sqp``), or
    ``direct``: direct teleoperation, the operator's commands straight to the actuators (both ends)."""

    name: str = "rbfn"


class CameraConfig(_Section):
    """Camera capture and streaming.

    ``source``: empty for the synthetic camera (renders the scenario's road
    from the car's pose), a device index ("0") or a URL for OpenCV
    VideoCapture, or a video file path. ``width``/``height`` [px], ``fps``, JPEG ``quality`` (1-100).
    ``fov_deg``: horizontal field of view of the synthetic camera.

    The camera runs as its own process (`wavedrive camera`, spawned and restarted by the
    vehicle). ``codec``: "h264" (PyAV/libx264, `wavedrive.common.runtime.video`) or "jpeg".
    ``bitrate_bps``: the H.264 start target [bit/s]; ``min_bps``, ``max_bps``: the rate
    controller's bounds (`wavedrive.common.ratecontrol.RateParams`). ``keyint`` [frames]:
    a key frame every ``keyint`` frames (0: only on request); ``intra_refresh``: a moving
    intra column over ``keyint`` frames instead of whole key frames. ``rate_control``:
    adapt bitrate and the resolution/fps ladder to the operator's receiver reports.
    ``nice``: the camera process's nice increment (below the control loop). ``restart_s``
    [s]: the first restart back-off after the camera process died (doubles up to 30 s,
    back to this after 30 s of running). ``max_age_ms``: the operator drops frames older
    on arrival than the link's measured delay back plus this. ``feedback_hz``: receiver reports per second.
    ``keyframe_request_s``: at least this long between two key-frame requests.
    ``qdelay_target_ms``: the rate controller's queueing-delay target (`RateParams`: no
    increase above it, a drain cut above twice it); 50 ms, a third of GCC-with-guard's
    150 ms default, because the video shares the uplink with the backward waves
    (`wavedrive bench video-link` measures what it buys). ``rate_window_ms``: the window
    of the received rate R the decreases scale (GCC's 500 ms lags a capacity drop by
    half of it), ``drain_s``: how fast the guard drains a standing queue. With 250 ms and
    0.5 s instead of 500 ms and 1 s (``wavedrive bench video-link --json`` against
    ``--rate-window-ms 500 --drain-s 1``, 640x480, FIFO), the 3 -> 1 -> 3 Mbit/s step left
    the queue over 200 ms for 3.7 % of the run instead of 5.5 %, and the LTE-like trace
    (mean 1.7 Mbit/s) over 100 ms for 2.2 % instead of 5.0 %.
    """

    enabled: bool = True
    source: str = ""
    width: Annotated[int, Meta(ge=16, le=4096)] = 640
    height: Annotated[int, Meta(ge=16, le=4096)] = 480
    fps: Annotated[float, Meta(gt=0, le=240)] = 30.0
    quality: Annotated[int, Meta(ge=1, le=100)] = 80
    fov_deg: Annotated[float, Meta(gt=10, lt=170)] = 90.0
    codec: Literal["h264", "jpeg"] = "h264"
    bitrate_bps: Annotated[int, Meta(ge=10_000, le=100_000_000)] = 1_000_000
    min_bps: Annotated[int, Meta(ge=10_000, le=100_000_000)] = 150_000
    max_bps: Annotated[int, Meta(ge=10_000, le=100_000_000)] = 4_000_000
    keyint: Annotated[int, Meta(ge=0, le=10_000)] = 30
    intra_refresh: bool = False
    rate_control: bool = True
    nice: Annotated[int, Meta(ge=0, le=19)] = 10
    restart_s: Annotated[float, Meta(gt=0, le=60)] = 1.0
    max_age_ms: Annotated[float, Meta(gt=0, le=60_000)] = 500.0
    feedback_hz: Annotated[float, Meta(gt=0, le=100)] = 10.0
    keyframe_request_s: Annotated[float, Meta(ge=0, le=10)] = 0.25
    qdelay_target_ms: Annotated[float, Meta(gt=0, le=10_000)] = 50.0
    rate_window_ms: Annotated[float, Meta(ge=50, le=5_000)] = 250.0
    drain_s: Annotated[float, Meta(gt=0, le=60)] = 0.5


class InputMapping(_Section):
    """Wheel/pedal mapping (SDL joystick indices; G29 defaults on Linux).

    ``steer_axis``: wheel axis, -1 full left .. +1 full right. ``throttle_axis``,
    ``brake_axis``: pedals, +1 released .. -1 pressed (SDL convention of the
    G29; set ``pedals_inverted`` for devices reading -1 released).
    ``wheel_range_deg``: lock-to-lock steering-wheel rotation (G29: 900).
    ``steering_ratio``: steering-wheel angle / road-wheel angle.
    ``pedal_rest_tolerance``: how close to "released" a pedal must read before
    driving is allowed. ``estop_button``, ``arm_button``: button indices (-1 none).
    ``stuck_s`` [s]: a pedal reading pressed with the very same raw value this
    long is taken as stuck (the throttle is then ignored until it moves; 0: never).
    """

    steer_axis: int = 0
    throttle_axis: int = 2
    brake_axis: int = 3
    pedals_inverted: bool = False
    steer_inverted: bool = False
    wheel_range_deg: Annotated[float, Meta(gt=0, le=3600)] = 900.0
    steering_ratio: Annotated[float, Meta(gt=0, le=100)] = 15.0
    pedal_rest_tolerance: Annotated[float, Meta(gt=0, lt=1)] = 0.05
    estop_button: int = -1
    arm_button: int = -1
    stuck_s: Annotated[float, Meta(ge=0, le=3600)] = 30.0


class OperatorConfig(_Section):
    """The operator process.

    ``driver``: ``joystick`` (G29 or any joystick), ``keyboard`` or
    ``scripted`` (the driver model drives ``scenario`` at ``speed_kmh``).
    ``headless``: no window. ``window_width``/``window_height`` [px].
    ``max_force_n``: accelerator fully pressed -> this F_l [N] (0: from the
    preset). ``max_brake_n``: brake pedal fully pressed -> -this F_l (0: from preset).
    ``preset``: vehicle preset the operator side assumes (impedances, limits).
    ``predictive``: the predictive display (`wavedrive.operator.predictive`):
    ``off``, ``overlay`` (the predicted pose drawn into the camera view) or
    ``warp`` (the frame moved to the predicted pose); with either on, the
    scripted driver steers by the predicted view.
    """

    driver: Literal["joystick", "keyboard", "scripted"] = "keyboard"
    scenario: str = "lateral"
    speed_kmh: Annotated[float, Meta(ge=0, le=300)] = 60.0
    headless: bool = False
    preset: Literal["full", "scale"] = "full"
    window_width: Annotated[int, Meta(ge=64, le=8192)] = 640
    window_height: Annotated[int, Meta(ge=64, le=8192)] = 480
    max_force_n: Annotated[float, Meta(ge=0, le=1e6)] = 0.0
    max_brake_n: Annotated[float, Meta(ge=0, le=1e6)] = 0.0
    rate_hz: Annotated[float, Meta(gt=0, le=1000)] = 50.0
    mapping: InputMapping = InputMapping()
    predictive: Literal["off", "overlay", "warp"] = "off"


NetemOrder = Literal["fifo", "independent"]


class NetemStreamConfig(_Section):
    """One stream class of one direction of the delay injector.

    Unset fields inherit from the direction, then from ``[netem]``.
    ``delay``: a delay spec (`wavedrive.common.delay`: ``const:MS``, ``gev``,
    ``gev:xi=..,mu=..,sigma=..``, ``uniform:LO,HI``, ``trace:FILE``).
    ``loss``: a loss spec (`wavedrive.common.loss`: ``none``, ``bernoulli:P``,
    ``ge:p=..,r=..``). ``order``: ``fifo`` (a later sample never overtakes an
    earlier one) or ``independent``. ``bandwidth_bytes_s``: removed (the
    per-stream cap is replaced by each direction's shared link,
    `NetemLinkConfig`); only 0, its old "unlimited", is accepted, any other
    value is an error naming the key and the replacement.
    """

    delay: str | None = None
    loss: str | None = None
    order: NetemOrder | None = None
    bandwidth_bytes_s: Annotated[float, Meta(ge=0, le=1e12)] | None = None


class NetemDirectionConfig(NetemStreamConfig):
    """One direction: its own defaults and per-stream overrides (``waves``:
    forward/backward waves; ``camera``; ``telemetry``: state, operator input
    and any key not in the stream table; ``events``: mode events)."""

    waves: NetemStreamConfig = NetemStreamConfig()
    camera: NetemStreamConfig = NetemStreamConfig()
    telemetry: NetemStreamConfig = NetemStreamConfig()
    events: NetemStreamConfig = NetemStreamConfig()


class NetemLinkConfig(_Section):
    """The link one direction's streams share, as a modem's uplink or downlink
    (`wavedrive.netem.bottleneck`), applied after the delay model.

    ``rate``: "" (no link), a constant rate in tc's units (``3mbit``,
    ``500kbit``: bits/s; ``2mbps``: BYTES/s, as tc) or ``trace:FILE``, a
    mahimahi capacity trace (one 1500-byte delivery opportunity per line, time
    in ms, repeating). ``queue``: drop-tail limit, ``none``, bytes (``64kB``)
    or the wait a sample would face (``200ms``). ``priority``: strict priority
    waves > events > telemetry > camera (each class its own queue of that
    limit) instead of one FIFO. A queue or priority without a rate is an error.
    """

    rate: str = ""
    queue: str = "none"
    priority: bool = False


class NetemConfig(_Section):
    """The delay injector (`wavedrive netem`).

    ``from_prefix``/``to_prefix``: netem subscribes to ``from_prefix/**`` and
    republishes each sample under ``to_prefix`` (`keys.NETEM_IN`/`keys.NETEM_OUT`
    by default; a vehicle id may be appended to bridge one car only).
    ``delay``, ``loss``, ``order``: the defaults of every stream (see
    `NetemStreamConfig`; ``bandwidth_bytes_s`` is kept only to name its
    replacement). ``forward``: operator -> vehicle (keys
    whose origin chunk is ``op``); ``backward``: vehicle -> operator (``veh``).
    ``seed``: seeds every stream's delay and loss draws. ``trace_csv``: write
    every forwarded sample's delays here (a CSV that ``trace:`` replays).
    ``stats_period_s``: how often the realized delays are published on
    ``<vehicle_id>``'s netem stats key. ``max_queue``: samples held at most
    (beyond it new samples are dropped and counted). ``realtime_priority``:
    SCHED_FIFO priority (1-99) of the process, so that the timer thread is not
    held up by other load on the machine (0: normal scheduling; needs
    CAP_SYS_NICE). ``up``: the link every backward stream shares (the car's
    uplink, carrying its video); ``down``: the forward one (`NetemLinkConfig`).
    """

    from_prefix: Prefix = keys_mod.NETEM_IN
    to_prefix: Prefix = keys_mod.NETEM_OUT
    delay: str = "gev"
    loss: str = "none"
    order: NetemOrder = "fifo"
    bandwidth_bytes_s: Annotated[float, Meta(ge=0, le=1e12)] = 0.0
    seed: Annotated[int, Meta(ge=0, le=2**63 - 1)] = 0
    trace_csv: str = ""
    stats_period_s: Annotated[float, Meta(gt=0, le=3600)] = 0.1
    max_queue: Annotated[int, Meta(ge=1, le=10_000_000)] = 100_000
    realtime_priority: Annotated[int, Meta(ge=0, le=99)] = 0
    forward: NetemDirectionConfig = NetemDirectionConfig()
    backward: NetemDirectionConfig = NetemDirectionConfig()
    up: NetemLinkConfig = NetemLinkConfig()
    down: NetemLinkConfig = NetemLinkConfig()


KeyExpr = Annotated[str, Meta(pattern=r"^[A-Za-z0-9_.\-*$]+(/[A-Za-z0-9_.\-*$]+)*$", max_length=256)]


class DashboardConfig(_Section):
    """The dashboard process (`wavedrive dashboard`): telemetry to rerun.

    Sinks (any combination): ``connect`` a running viewer's gRPC URL (e.g.
    ``rerun+http://127.0.0.1:9876/proxy``); ``spawn`` a local native viewer;
    ``web`` serve a web viewer from this machine on ``web_bind`` (loopback by
    default), HTTP port ``web_port``, gRPC port ``grpc_port``; ``save`` an
    .rrd file; ``raw_log`` the raw message log (`wavedrive.common.telemetry.rawlog`);
    in both, ``{time}`` becomes the start time (a restarted service starts a
    new file) and missing directories are created.
    ``extra_keys``: key expressions subscribed besides the vehicle's own tree
    and netem's statistics (``wavedrive/<id>/netem/**``); a MessagePack map
    that is no wavedrive message is logged field by field.
    ``flush_hz``: how often buffered rows are sent (`rr.send_columns`; each
    batch is one chunk per series, ~1.5 kB of .rrd overhead each, so this
    trades viewer latency against file size).
    ``camera_fps``: most camera frames per second passed on to rerun (the raw
    log keeps every frame). ``histogram_max_ms``/``histogram_bins``: the delay histogram.
    ``nice``: scheduling niceness added at start, so that on a shared host the
    dashboard yields the CPU to the vehicle's and operator's control loops.
    """

    connect: str = ""
    spawn: bool = False
    web: bool = False
    web_bind: str = "127.0.0.1"
    web_port: Annotated[int, Meta(ge=0, le=65535)] = 9090
    grpc_port: Annotated[int, Meta(ge=0, le=65535)] = 9876
    save: str = ""
    raw_log: str = ""
    extra_keys: list[KeyExpr] = []
    flush_hz: Annotated[float, Meta(gt=0, le=100)] = 5.0
    camera_fps: Annotated[float, Meta(gt=0, le=240)] = 15.0
    histogram_max_ms: Annotated[float, Meta(gt=0, le=1e5)] = 400.0
    histogram_bins: Annotated[int, Meta(ge=2, le=1000)] = 80
    nice: Annotated[int, Meta(ge=0, le=19)] = 10
class SafetyConfig(_Section):
    """Safe behaviour on the vehicle and who may command it (`wavedrive.vehicle.safety`,
    `wavedrive.common.runtime.auth`).

    Link-loss watchdog, on the age of the newest *valid* forward wave on the
    vehicle's own monotonic clock: up to ``hold_s`` [s] the last command is
    held (the follower keeps running on the last wave); then the car coasts
    (zero drive force) with the steering held; after ``brake_after_s`` [s] it
    brakes to a stop with the steering centred and latches STOPPED. Defaults:
    150 ms is 7.5 periods at 50 Hz and 46 ms above the default 4G model's p99
    one-way delay (104 ms); the chance that a 50 Hz stream over that model
    shows a gap above 150 ms is about 1e-17 per wave without loss, 5e-12 with
    1 % random loss and 5e-7 with 10 % (`wavedrive bench safety`), so a
    spurious coast is rare even on a lossy link, while a real outage is
    acted on within 8 periods. 300 ms bounds the blind coast to 150 ms more
    (the same gap probability at 300 ms with 10 % loss is 1.5e-14).

    ``key_file``: the per-vehicle pre-shared drive key (hex), shared by the
    operator and the vehicle; empty: authentication OFF (a lab on one
    machine; the vehicle warns at start-up). The file must not be readable by
    group or others. ``estop_key_file``: an optional second key that can only
    e-stop (for a safety observer). Freshness: an authenticated command whose
    newest vehicle timestamp it echoes is older than the limit on the
    vehicle's clock is rejected as too old. ``max_age_s`` > 0 fixes the limit;
    0 (default) makes it follow the link: 1.5 x the largest echo age of the
    last 10 s + 0.25 s, between ``max_age_floor_s`` and ``max_age_ceiling_s``
    (`wavedrive.common.runtime.auth.FreshnessLimit`; at 500 ms each way the age is
    about 1.04 s, so a fixed 1 s would refuse every command).

    Delay-aware speed limit (``speed_limit``): the allowed speed v satisfies
    v (rtt + brake_after_s) + v^2 / (2 a) <= ``stop_margin_m`` [m] (0: the
    preset's default, 40 m full-size, 2 m scale), with a = ``brake_decel_mps2``
    (0: 0.8 |F_min| / m) and rtt the measured round-trip delay
    (``rtt_default_s`` until one is measured).
    """

    hold_s: Annotated[float, Meta(gt=0, le=10)] = 0.15
    brake_after_s: Annotated[float, Meta(gt=0, le=20)] = 0.30
    key_file: str = ""
    estop_key_file: str = ""
    max_age_s: Annotated[float, Meta(ge=0, le=60)] = 0.0
    max_age_floor_s: Annotated[float, Meta(gt=0, le=60)] = 1.0
    max_age_ceiling_s: Annotated[float, Meta(gt=0, le=60)] = 3.0
    speed_limit: bool = True
    stop_margin_m: Annotated[float, Meta(ge=0, le=10000)] = 0.0
    brake_decel_mps2: Annotated[float, Meta(ge=0, le=50)] = 0.0
    rtt_default_s: Annotated[float, Meta(ge=0, le=60)] = 0.25

    def __post_init__(self) -> None:
        if self.brake_after_s <= self.hold_s:
            raise ValueError(f"brake_after_s ({self.brake_after_s}) must be greater than hold_s ({self.hold_s})")
        if self.max_age_ceiling_s < self.max_age_floor_s:
            raise ValueError(f"max_age_ceiling_s ({self.max_age_ceiling_s}) must be >= max_age_floor_s ({self.max_age_floor_s})")


def _convert_section(typ, data: dict, where: str):
    """``data`` as a ``typ`` record; a ValueError naming ``where`` and the key otherwise."""
    try:
        return msgspec.convert(data, type=typ)
    except msgspec.ValidationError as e:
        msg = str(e)
        if " - at `$." in msg:
            what, key = msg.rsplit(" - at `$.", 1)
            raise ValueError(f"[{where}] {key.rstrip('`')}: {what}") from None
        raise ValueError(f"[{where}] {msg.replace('Object contains unknown field', 'unknown key')}") from None


SensorPreset = Literal["ideal", "realistic", "realistic_uwb"]
#: an override of one field of a sensor preset's sub-record: a number or a flag
_Override = dict[str, float | int | bool]


class SensorsConfig(_Section):
    """What the car's sensors report and how the vehicle estimates its state
    (`wavedrive.common.sensors`, `wavedrive.common.estimator`).

    ``preset``: ``ideal`` (the controllers see the plant's exact state; no
    estimator, nothing per period), ``realistic`` (VESC 6 ERPM and BMI160 IMU,
    a motion-capture pose) or ``realistic_uwb`` (the same with a UWB tag).
    ``wheel``, ``imu``, ``pose``: overrides of the preset's fields (the keys of
    `sensors.WheelSpeedConfig`, `ImuConfig`, `PoseSourceConfig`), e.g.
    ``[sensors.pose] enabled = false`` for dead reckoning. ``estimator``: the
    filter's tuning (`estimator.EstimatorConfig`). ``seed``: the sensor noise
    seed; -1 (default) takes the run's seed (``[netem] seed``, or ``--seed``).
    ``divergence_fault``: an estimate that diverged (every pose beyond the gate
    for ``estimator.divergence_time_s``) is a backend fault (FAULT: the car
    stops). ``pose_source``: where the external pose comes from: ``model``
    (the simulated source of the preset), ``zenoh`` (``veh/pose_ext``, a
    motion-capture bridge, GNSS-RTK or UWB) or ``none``.
    """

    preset: SensorPreset = "ideal"
    wheel: _Override = {}
    imu: _Override = {}
    pose: _Override = {}
    estimator: dict[str, float | int | bool] = {}
    seed: Annotated[int, Meta(ge=-1, le=2**63 - 1)] = -1
    divergence_fault: bool = True
    pose_source: Literal["model", "zenoh", "none"] = "model"

    def __post_init__(self) -> None:
        # The default section (ideal, nothing overridden) is valid by construction: checking it
        # would import the sensor models (numba, scipy) into every process that reads a config.
        if self.preset != "ideal" or self.wheel or self.imu or self.pose:
            self.resolve()
        if self.estimator:
            self.estimator_config()

    def resolve(self):
        """The `sensors.SensorConfig` of the preset with the overrides (ValueError naming a bad key)."""
        from wavedrive.common import sensors as sens

        base = sens.preset(self.preset)
        subs = {}
        for name in ("wheel", "imu", "pose"):
            over = getattr(self, name)
            sub = getattr(base, name)
            if over:
                sub = _convert_section(type(sub), {**msgspec.to_builtins(sub), **over}, f"sensors.{name}")
            subs[name] = sub
        exact = base.exact and not (self.wheel or self.imu or self.pose)  # overriding an ideal sensor makes it real
        return msgspec.structs.replace(base, exact=exact, **subs)

    def estimator_config(self):
        """The `estimator.EstimatorConfig` with the ``estimator`` overrides."""
        from wavedrive.common.estimator import EstimatorConfig

        return _convert_section(EstimatorConfig, dict(self.estimator), "sensors.estimator")

    @property
    def ideal(self) -> bool:
        """The controllers see the exact state: no sensor model, no estimator."""
        return self.preset == "ideal" and not (self.wheel or self.imu or self.pose)

    def seed_for(self, run_seed: int) -> int:
        """The sensor noise seed: ``seed``, or the run's when -1."""
        return run_seed if self.seed < 0 else self.seed


_R = REALISTIC_FULL
_Pos = Meta(gt=0, le=1e9)
_NonNeg = Meta(ge=0, le=1e9)


class PlantConfig(_Section):
    """The simulated plant behind the ``sim`` backend (`wavedrive vehicle`, `wavedrive demo`)
    and the deterministic simulator (`wavedrive sim`, the studies): `wavedrive.common.plant`.

    ``model``: ``ideal`` (the 3-DOF model: the force acts at once, speed and yaw
    rate exact) or ``realistic`` (`RealisticPlant`, the full-size car only:
    powertrain and brake lags, a force rate limit, an ABS tone wheel's M/T speed
    and a MEMS gyro's yaw rate). The other keys are the realistic plant's
    parameters (`RealisticParams`, which cites the defaults), in SI units:
    ``tau_e`` [s] powertrain lag, ``dF_max`` [N/s] drive-force rate limit,
    ``tau_b`` [s] brake lag, ``brake_delay`` [s] brake dead time, ``teeth`` of
    the tone wheel, ``timer_hz`` [Hz] its edge timer, ``pitch_error`` [-] r.m.s.
    tooth-pitch error, ``gyro_noise_density`` [rad/s/√Hz], ``gyro_bias``
    [rad/s] (3σ of the zero-rate offset), ``gyro_bias_instability`` [rad/s],
    ``gyro_bias_tau`` [s]. ``seed``: the sensors' seed; -1 (default) takes the
    run's (``[netem] seed``, or ``--seed``). The ideal model ignores all but ``model``.
    """

    model: Literal[PLANT_MODELS] = "ideal"
    tau_e: Annotated[float, _Pos] = _R.tau_e
    dF_max: Annotated[float, _Pos] = _R.dF_max
    tau_b: Annotated[float, _Pos] = _R.tau_b
    brake_delay: Annotated[float, Meta(ge=0, le=10)] = _R.brake_delay
    teeth: Annotated[int, Meta(ge=1, le=10_000)] = _R.teeth
    timer_hz: Annotated[float, _Pos] = _R.timer_hz
    pitch_error: Annotated[float, Meta(ge=0, lt=1)] = _R.pitch_error
    gyro_noise_density: Annotated[float, _NonNeg] = _R.gyro_noise_density
    gyro_bias: Annotated[float, _NonNeg] = _R.gyro_bias
    gyro_bias_instability: Annotated[float, _NonNeg] = _R.gyro_bias_instability
    gyro_bias_tau: Annotated[float, _Pos] = _R.gyro_bias_tau
    seed: Annotated[int, Meta(ge=-1, le=2**63 - 1)] = -1

    def realistic(self) -> RealisticParams:
        """The `RealisticParams` these keys give (the defaults: `REALISTIC_FULL`, with its source)."""
        over = {f: getattr(self, f) for f in _REALISTIC_KEYS if getattr(self, f) != getattr(_R, f)}
        if not over:
            return _R
        return RealisticParams(**over, source=_R.source + "; overridden in [plant]: " + ", ".join(sorted(over)))

    def seed_for(self, run_seed: int) -> int:
        """The sensors' seed: ``seed``, or the run's when -1."""
        return run_seed if self.seed < 0 else self.seed

    def build(self, params, state=None, run_seed: int = 0, dt: float = 0.02):
        """The `Plant` of this section (`wavedrive.common.plant.make_plant`) for the `VehicleParams`
        ``params`` at ``state``, control period ``dt`` [s]; ``run_seed``: the run's seed."""
        from wavedrive.common.plant import make_plant

        return make_plant(self.model, params, state, seed=self.seed_for(run_seed), dt=dt, rp=self.realistic())


_REALISTIC_KEYS = tuple(f for f in PlantConfig.__struct_fields__ if f not in ("model", "seed"))
assert all(hasattr(_R, f) for f in _REALISTIC_KEYS), "[plant] keys must be RealisticParams fields"


VehicleId = Annotated[str, Meta(pattern=r"^[A-Za-z0-9_.\-]+$", max_length=64)]


class Config(_Section):
    """The whole tree. ``vehicle_id`` namespaces every key (``wavedrive/<id>/...``)."""

    vehicle_id: VehicleId = "car1"
    network: NetworkConfig = NetworkConfig()
    vehicle: VehicleConfig = VehicleConfig()
    controller: ControllerConfig = ControllerConfig()
    camera: CameraConfig = CameraConfig()
    operator: OperatorConfig = OperatorConfig()
    netem: NetemConfig = NetemConfig()
    dashboard: DashboardConfig = DashboardConfig()
    #: the VESC backend: serial port, drivetrain, steering map (common/vesc_config.py)
    vesc: VescConfig = VescConfig()
    #: how both ends keep the wave channels passive under jitter and loss (common/passivity.py);
    #: the operator and the vehicle must use the same strategy
    passivity: PassivityConfig = PassivityConfig()
    safety: SafetyConfig = SafetyConfig()
    #: what both ends of the wave link must agree on: impedances, lateral channel (common/link.py)
    link: LinkConfig = LinkConfig()
    #: the car's sensors and its state estimate (ideal: the exact state)
    sensors: SensorsConfig = SensorsConfig()
    #: the simulated plant (sim backend, simulator): ideal, or realistic actuators and sensors
    plant: PlantConfig = PlantConfig()

    def __post_init__(self) -> None:
        if self.plant.model == "realistic" and self.vehicle.backend == "sim" and self.vehicle.preset != "full":
            raise ValueError(f"[plant] model = \"realistic\" is the full-size car's (RealisticParams); [vehicle] "
                             f"preset is {self.vehicle.preset!r}: expected \"full\", or [plant] model = \"ideal\"")

    def keys(self) -> keys_mod.Keys:
        """The publish/subscribe keys this configuration selects."""
        return keys_mod.Keys(self.vehicle_id, self.network.publish_prefix, self.network.subscribe_prefix)


def loads(text: str | bytes, source: str = "<string>") -> Config:
    """Decode and validate TOML text; errors name ``source``, the key and the expectation."""
    try:
        return msgspec.toml.decode(text, type=Config)
    except msgspec.ValidationError as e:
        raise ConfigError(f"{source}: {_explain(str(e))}") from None
    except msgspec.DecodeError as e:
        raise ConfigError(f"{source}: not valid TOML: {e}") from None


def _explain(msg: str) -> str:
    # msgspec says "... - at `$.camera.width`"; speak of TOML keys instead.
    if " - at `$." in msg:
        what, where = msg.rsplit(" - at `$.", 1)
        where = where.rstrip('`')
        choices = _choices(where) if what.startswith("Invalid enum value") else None
        return f"key `{where}`: {what}" + (f"; expected one of {', '.join(map(repr, choices))}" if choices else "")
    if msg.startswith("Object contains unknown field"):
        return "top level: " + msg.replace("Object contains", "unknown key").replace("unknown field ", "")
    return msg


def _choices(where: str) -> tuple | None:
    """The values a Literal key at ``where`` (``plant.model``) allows, or None."""
    import typing

    t = Config
    try:
        for part in where.split("."):
            t = typing.get_type_hints(t)[part]
    except (KeyError, TypeError, NameError):
        return None
    return typing.get_args(t) if typing.get_origin(t) is Literal else None


def load(path: str | pathlib.Path | None) -> Config:
    """Read a config file (None: all defaults)."""
    if path is None:
        return Config()
    p = pathlib.Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read: {e.strerror}") from None
    return loads(data, str(p))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return msgspec.json.encode(v).decode()  # a JSON string is a valid TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def dumps_dict(d: dict, path: tuple[str, ...] = ()) -> str:
    """TOML text of a nested dict of scalars/lists (tables after scalars)."""
    lines: list[str] = []
    if path:
        lines.append("[" + ".".join(path) + "]")
    for k, v in d.items():
        if v is None:
            continue  # TOML has no null: an unset optional key is simply absent
        if not isinstance(v, dict):
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in d.items():
        if isinstance(v, dict):
            out += "\n" + dumps_dict(v, path + (k,))
    return out


def dumps(cfg: Config) -> str:
    """TOML text of a configuration (round-trips through `loads`)."""
    return dumps_dict(msgspec.to_builtins(cfg))


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags every wavedrive process shares."""
    g = parser.add_argument_group("common")
    g.add_argument("--config", metavar="FILE", help="TOML configuration file (unknown keys are errors)")
    g.add_argument("--vehicle-id", metavar="ID", help="vehicle id namespacing every key (overrides vehicle_id)")
    g.add_argument("--listen", metavar="ENDPOINT", action="append", help="Zenoh listen endpoint, e.g. tcp/127.0.0.1:7447 (repeatable; "
                                                                         "replaces network.listen)")
    g.add_argument("--connect", metavar="ENDPOINT", action="append", help="Zenoh endpoint to connect to (repeatable; replaces "
                                                                          "network.connect)")
    g.add_argument("--mode", choices=("peer", "client"), help="Zenoh session mode (overrides network.mode)")


def add_lateral_argument(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    """``--lateral-channel phi|r``: channel 2's output (``[link] lateral_channel``, which both
    ends must share); ``default`` None: the file's (or the built-in) value."""
    from wavedrive.common.link import LATERAL_CHANNELS

    parser.add_argument("--lateral-channel", choices=LATERAL_CHANNELS, default=default,
                        help="what wave channel 2 pairs with the steering rate: phi (the yaw angle, the paper's pair) or r "
                             "(the yaw rate); both ends must use the same (overrides link.lateral_channel)")


def lateral_overrides(args: argparse.Namespace) -> dict:
    """The ``[link]`` patch of `add_lateral_argument`'s flag (empty when not given)."""
    ch = getattr(args, "lateral_channel", None)
    return {"link": {"lateral_channel": ch}} if ch else {}


def add_link_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of netem's shared links (`NetemLinkConfig`), for every command that
    starts a netem (``wavedrive netem``, ``demo``, ``experiment live``); see `link_overrides`."""
    g = parser.add_argument_group("netem's shared links")
    g.add_argument("--link-up", metavar="RATE|trace:FILE",
                   help="one link for everything the car sends (its uplink: video, backward waves, state, events), "
                        "after the delay: 3mbit, 500kbit (bits/s), 2mbps (BYTES/s, as tc) or trace:FILE, a mahimahi "
                        "capacity trace (netem.up.rate)")
    g.add_argument("--link-down", metavar="RATE|trace:FILE", help="the same for operator -> vehicle (netem.down.rate)")
    g.add_argument("--link-queue", metavar="SIZE|TIME",
                   help="drop-tail limit of every link: none (default), a size (64kB) or the wait a sample would face "
                        "(200ms) (netem.up.queue, netem.down.queue)")
    g.add_argument("--link-priority", action="store_true",
                   help="strict priority on every link: waves, then events, telemetry, camera, instead of one FIFO "
                        "(netem.up.priority, netem.down.priority)")


def add_plant_argument(parser: argparse.ArgumentParser) -> None:
    """``--plant MODEL``: the ``[plant] model`` (every command that simulates a plant); see `plant_overrides`."""
    parser.add_argument("--plant", choices=PLANT_MODELS, default=None,
                        help="the simulated plant: ideal (the force acts at once, exact speed and yaw rate) or "
                             "realistic (the full-size car's powertrain and brake lags, force rate limit, ABS "
                             "tone-wheel speed and MEMS gyro; parameters in [plant]) (overrides plant.model)")


def add_plant_config_argument(parser: argparse.ArgumentParser) -> None:
    """``--config FILE`` for a study or the simulator: only its ``[plant]`` section is read (`plant_params`)."""
    parser.add_argument("--config", metavar="FILE",
                        help="a configuration (TOML) whose [plant] section sets the realistic plant's parameters "
                             "(the plant model is this command's --plant)")


def plant_params(args: argparse.Namespace) -> dict:
    """The ``[plant]`` section of ``--config`` (`add_plant_config_argument`) as a dict without its model, for
    `simulate(plant={**params, "model": ...})` (empty without a file); a `ConfigError` names the file and key."""
    path = getattr(args, "config", None)
    if path is None:
        return {}
    sec = msgspec.to_builtins(load(path).plant)
    sec.pop("model")
    return sec


def plant_overrides(args: argparse.Namespace) -> dict:
    """The ``[plant]`` patch of `add_plant_argument`'s flag (empty when not given)."""
    m = getattr(args, "plant", None)
    return {"plant": {"model": m}} if m else {}


def add_sensors_argument(parser: argparse.ArgumentParser) -> None:
    """``--sensors PRESET``: the ``[sensors] preset`` (every command that runs a vehicle)."""
    parser.add_argument("--sensors", choices=("ideal", "realistic", "realistic_uwb"),
                        help="the car's sensors: ideal (the exact state), realistic (VESC ERPM, BMI160 IMU, motion "
                             "capture), realistic_uwb (the same with a UWB tag); the controllers see the state estimate "
                             "unless ideal (overrides sensors.preset)")


def link_argv(args: argparse.Namespace) -> list[str]:
    """`add_link_arguments`' flags as given, to pass on to a ``wavedrive netem`` child."""
    out: list[str] = []
    for flag in ("up", "down", "queue"):
        v = getattr(args, f"link_{flag}", None)
        if v is not None:
            out += [f"--link-{flag}", v]
    if getattr(args, "link_priority", False):
        out.append("--link-priority")
    return out


def link_overrides(netem: NetemConfig, args: argparse.Namespace) -> dict:
    """The ``[netem]`` overrides of `add_link_arguments`' flags over ``netem``:
    ``--link-up``/``--link-down`` set a rate, ``--link-queue``/``--link-priority``
    every direction that then has one (an error if none has)."""
    out: dict = {}
    for name in ("up", "down"):
        v = getattr(args, f"link_{name}", None)
        if v is not None:
            out[name] = {"rate": v}
    queue, priority = getattr(args, "link_queue", None), bool(getattr(args, "link_priority", False))
    if queue is not None or priority:
        having = [name for name in ("up", "down") if (out.get(name, {}).get("rate") or getattr(netem, name).rate).strip()]
        if not having:
            raise ConfigError("--link-queue/--link-priority: no link to apply them to; give --link-up or "
                              "--link-down RATE (or [netem.up] rate in the file)")
        for name in having:
            out.setdefault(name, {})
            if queue is not None:
                out[name]["queue"] = queue
            if priority:
                out[name]["priority"] = True
    return out


def apply_overrides(cfg: Config, args: argparse.Namespace) -> Config:
    """Merge the common flags into ``cfg``, re-validating the result."""
    net: dict = {}
    if getattr(args, "listen", None):
        net["listen"] = list(args.listen)
    if getattr(args, "connect", None):
        net["connect"] = list(args.connect)
    if getattr(args, "mode", None):
        net["mode"] = args.mode
    top: dict = {}
    if getattr(args, "vehicle_id", None):
        top["vehicle_id"] = args.vehicle_id
    if net:
        top["network"] = net
    return merge(cfg, top, source="command line")


def merge(cfg: Config, patch: dict, source: str = "override") -> Config:
    """Deep-merge a dict of overrides into ``cfg`` and validate (the same
    checks as the file, so a bad flag is reported like a bad key)."""
    base = msgspec.to_builtins(cfg)

    def deep(a: dict, b: dict) -> dict:
        for k, v in b.items():
            if isinstance(v, dict) and isinstance(a.get(k), dict):
                deep(a[k], v)
            else:
                a[k] = v
        return a

    merged = deep(base, patch)
    try:
        return msgspec.convert(merged, type=Config)
    except msgspec.ValidationError as e:
        raise ConfigError(f"{source}: {_explain(str(e))}") from None


def from_args(args: argparse.Namespace) -> Config:
    """Load ``--config`` and apply the common flags."""
    return apply_overrides(load(getattr(args, "config", None)), args)
