"""`wavedrive sim SCENARIO`: one scenario in the deterministic simulator."""

from __future__ import annotations

import argparse
import json
import math
import sys

from wavedrive.common.delay import DelaySpecError, parse_delay
from wavedrive.common.link import DEFAULT_LATERAL, LATERAL_CHANNELS
from wavedrive.common.loss import LossSpecError, parse_loss
from wavedrive.common.metrics import LATERAL_BAND_M, SPEED_BAND_KMH
from wavedrive.common.passivity import STRATEGIES
from wavedrive.common.runtime import config

SCENARIOS = ("longitudinal", "lateral", "dlc", "track")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", choices=SCENARIOS,
                   help="which of the paper's scenarios to run: " + ", ".join(SCENARIOS) + " (track: the scale car's "
                        "closed-track driving, its speed set by --track-test)")
    p.add_argument("--speed", type=float, default=None, metavar="KMH",
                   help="target speed in km/h (default 60; track: none, the test sets it)")
    from wavedrive.vehicle.controllers.base import REGISTRY

    choices = sorted(REGISTRY) + ["direct"]
    p.add_argument("--controller", default="rbfn", choices=choices, metavar="NAME",
                   help=f"tracking controller: {', '.join(choices)} (direct: the operator's commands straight to the "
                        "actuators, no wave channel or tracking controller; default rbfn)")
    p.add_argument("--preset", choices=("full", "scale"), default=None,
                   help="vehicle parameter preset (default full; track: scale)")
    from wavedrive.common.scenario import TRACK_TESTS

    p.add_argument("--track-test", choices=TRACK_TESTS, default="idle",
                   help="track: idle (0.65 m/s; with --controller direct the vehicle's PID holds it) or variable "
                        "(a desired speed swaying 0.9-1.2 m/s); default idle")
    p.add_argument("--delay", default="gev", metavar="SPEC",
                   help="forward delay: const:MS | gev | gev:xi=..,mu=..,sigma=.. (ms) | uniform:LO,HI | trace:FILE (default gev, median "
                        "60 ms)")
    p.add_argument("--delay-back", default=None, metavar="SPEC", help="backward delay (default: same model as --delay, drawn "
                                                                      "independently)")
    p.add_argument("--loss", default="none", metavar="SPEC",
                   help="forward wave-message loss: none | bernoulli:P | ge:p=..,r=..[,k=..][,h=..] (probabilities, 0.05 or 5%%; default "
                        "none)")
    p.add_argument("--loss-back", default=None, metavar="SPEC", help="backward wave-message loss (default: same model as --loss, drawn "
                                                                     "independently)")
    p.add_argument("--passivity", choices=STRATEGIES, default="none",
                   help="how the wave channels stay passive under varying delay and loss (default none)")
    from wavedrive.common.dlc_plan import CONVENTIONS

    p.add_argument("--dlc-convention", choices=CONVENTIONS, default="chrono",
                   help="dlc: how the ISO 3888-1 lateral offset of 3.5 m is read: chrono (lane 1's centre to lane 3's "
                        "near border, Project Chrono) or centreline (lane centrelines 3.5 m apart, MathWorks); default chrono")
    p.add_argument("--lateral-channel", choices=LATERAL_CHANNELS, default=DEFAULT_LATERAL,
                   help=f"wave channel 2's output: phi (the yaw angle, the paper's pair) or r (the yaw rate) (default {DEFAULT_LATERAL})")
    p.add_argument("--predictive", choices=("off", "overlay", "warp"), default="off",
                   help="the operator's predictive display: the driver steers by the car's predicted pose when the command now sent "
                        "acts (overlay and warp differ only in what a person sees; default off)")
    p.add_argument("--no-disturbance", action="store_true", help="no slope/wind/bank step")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="simulated seconds (default: the scenario's)")
    config.add_plant_argument(p)
    p.add_argument("--config", metavar="FILE",
                   help="a configuration (TOML) whose [plant] section sets the simulated plant and its parameters "
                        "(--plant overrides its model; the other sections are the flags' business here)")
    p.add_argument("--seed", type=int, default=0)
    config.add_sensors_argument(p)
    p.add_argument("--json", action="store_true", help="print one JSON object with the metrics")
    p.add_argument("--rrd", metavar="FILE", help="also write the run to this rerun .rrd file (the dashboard's entity paths)")
    p.add_argument("--recording-id", metavar="ID", help="with --rrd: write the run under sim/ into the recording with this id (a live "
                                                        "dashboard's --recording-id), to overlay it")


def _f(v, fmt: str = ".2f") -> str:
    """A metric for the text report ("n/a" when the run ended before it applies)."""
    return "n/a" if v is None else format(v, fmt)


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def plant_config(args: argparse.Namespace) -> config.PlantConfig:
    """The ``[plant]`` section of ``--config`` (defaults without one) with ``--plant`` over its model
    (a `config.ConfigError` naming the file or the flag)."""
    cfg = config.load(getattr(args, "config", None))
    return config.merge(cfg, config.plant_overrides(args), source="--plant").plant


def run(args: argparse.Namespace) -> int:
    from wavedrive.common import scenario as S
    from wavedrive.common.driver import scenario_gains
    from wavedrive.common.metrics import supplementary
    from wavedrive.common.params import preset
    from wavedrive.netem.sim import simulate
    from wavedrive.vehicle.controllers import names

    try:
        fwd = parse_delay(args.delay)
        back = parse_delay(args.delay_back) if args.delay_back else parse_delay(args.delay)
        loss = parse_loss(args.loss)
        loss_back = parse_loss(args.loss_back) if args.loss_back else parse_loss(args.loss)
    except (DelaySpecError, LossSpecError) as e:
        print(f"wavedrive sim: {e}", file=sys.stderr)
        return 2
    try:
        plant_cfg = plant_config(args)
    except config.ConfigError as e:
        print(f"wavedrive sim: {e}", file=sys.stderr)
        return 2
    if args.controller not in names() and args.controller != "direct":
        print(f"wavedrive sim: unknown controller {args.controller!r}; expected one of {names() + ['direct']}", file=sys.stderr)
        return 2
    track = args.scenario == "track"
    if track and args.speed is not None:
        print("wavedrive sim: track sets its own speed (--track-test); drop --speed", file=sys.stderr)
        return 2
    if track and args.preset == "full":
        print("wavedrive sim: track is the scale car's test (a 24.6 m loop of 2 m curves); use --preset scale", file=sys.stderr)
        return 2
    if args.preset is None:
        args.preset = "scale" if track else "full"
    if plant_cfg.model == "realistic" and args.preset != "full":
        print(f"wavedrive sim: the realistic plant is the full-size car's; preset {args.preset!r} has none "
              "(use --preset full, or --plant ideal)", file=sys.stderr)
        return 2
    if args.speed is None:
        args.speed = 60.0
    if not track and not (math.isfinite(args.speed) and 0 < args.speed <= 250):
        print(f"wavedrive sim: --speed must be in (0, 250] km/h, got {args.speed}", file=sys.stderr)
        return 2
    kw = {"disturbance": not args.no_disturbance}
    if args.duration:
        kw["duration"] = args.duration
    if args.scenario == "dlc":
        pp = preset(args.preset)
        kw.update(vehicle_width=pp.width, vehicle_length=pp.length, mu=pp.mu, convention=args.dlc_convention)
    if track:
        kw = {"test": args.track_test, **({"duration": args.duration} if args.duration else {})}
        try:
            sc = S.track(**kw)
        except ValueError as e:
            print(f"wavedrive sim: {e}", file=sys.stderr)
            return 2
    else:
        sc = S.build(args.scenario, args.speed, **kw)
    gains = scenario_gains(sc, args.controller, (fwd.median_ms() + back.median_ms()) / 1000.0)
    res = simulate(sc, controller=args.controller if args.controller != "direct" else "rbfn",
                   params=preset(args.preset), delay=fwd, delay_back=back, seed=args.seed, driver_gains=gains,
                   direct=args.controller == "direct", loss=loss, loss_back=loss_back, passivity=args.passivity,
                   lateral_channel=args.lateral_channel,
                   predictive=args.predictive, sensors=args.sensors or "ideal", plant=plant_cfg)
    m = {k: _clean(v) for k, v in res.metrics.items()}
    m.update({k: _clean(v) for k, v in supplementary(sc, res.t, res.traces).items()})
    m["scenario"] = args.scenario
    m["delay"] = fwd.spec()
    m["delay_back"] = back.spec()
    if args.rrd:
        from wavedrive.common.telemetry import rrlog

        try:
            rrlog.record_sim(res, args.rrd, info=m, recording_id=args.recording_id)
        except OSError as e:
            print(f"wavedrive sim: --rrd {args.rrd}: {e}", file=sys.stderr)
            return 2
    if args.json:
        print(json.dumps({**m, "mode_changes": res.transitions}))
        return 0
    if args.scenario == "dlc":
        pl = m["plan"]
        print(f"ISO 3888-1 double lane change at {args.speed:g} km/h ({m['convention']} offset convention), controller "
              f"{m['controller']}, preset {m['preset']}, delay {m['delay']} / {m['delay_back']}, seed {args.seed}")
        print(f"  the course needs a peak lateral acceleration of {pl['required_cg_g']:.2f} g (CG in the lanes), "
              f"{pl['required_body_g']:.2f} g (body clear of the cones), {pl['required_box_g']:.2f} g (body's "
              f"box clear of the cones, the cone count's test); the reference may use {pl['a_limit_g']:.2f} g")
        c = pl["planned_clearance_m"]
        fit = (f"keeps its {pl['margin_m']:.2f} m margin" if pl["feasible"] else
               f"keeps only {c:.2f} m of its {pl['margin_m']:.2f} m margin (the tyres' limit)" if c >= 0 else
               f"crosses the lane bounds by {-c:.2f} m (what the tyres allow)")
        print(f"  planned path: planned for the {pl['planned_for']} bound, peak {pl['path_peak_g']:.2f} g; it {fit}")
        print(f"  cones hit {m['cones_hit']}/{m['cones_total']} (box count), touched by the body {m['cones_touched']} "
              f"(least clearance {_f(m['body_clearance_min_m'], '+.2f')} m); deviation from the planned path l1 "
              f"{_f(m['l1_path_m'])} m (lane 3), l2 {_f(m['l2_path_m'])} m (lane 5); from the lane centres l1 "
              f"{_f(m['l1_m'])} m, l2 {_f(m['l2_m'])} m; max |delta| {m['max_abs_delta_rad']:.2f} rad")
        print(f"  controller step t_E: median {m['tE_ms'] * 1000:.1f} us, p99 {m['tE_p99_ms'] * 1000:.1f} us; overruns {m['overruns']}")
        _ending(m, res)
        return 0
    if track:
        print(f"track, {args.track_test} test, controller {m['controller']}, preset {m['preset']}, delay {m['delay']} / "
              f"{m['delay_back']}, seed {args.seed}")
        print(f"  speed deviation max {m['speed_dev_max_ms']:.3f} m/s, RMS {m['speed_dev_rms_ms']:.3f} m/s; lateral "
              f"deviation from the centreline max {m['lat_dev_max_m']:.3f} m, RMS {m['lat_dev_rms_m']:.3f} m")
        print(f"  least wheel-to-border distance W_l {m['W_l_min_m']:.2f} m, W_r {m['W_r_min_m']:.2f} m; laps "
              f"{m['laps']:.2f}; {'a wheel left the lane' if m['left_track'] else 'stayed on the lane'}")
        _ending(m, res)
        return 0
    unit, h = ("km/h", "h") if args.scenario == "longitudinal" else ("m", "l")
    key1, key2 = (f"{h}1_kmh", f"{h}2_kmh") if h == "h" else ("l1_m", "l2_m")

    def s(v):
        return "not settled" if v is None else f"{v:.2f} s"

    print(f"{args.scenario} at {args.speed:g} km/h, controller {m['controller']}, preset {m['preset']}, "
          f"lateral channel {m['lateral_channel']}, delay {m['delay']} / {m['delay_back']}, seed {args.seed}")
    dev1 = f"< {SPEED_BAND_KMH if h == 'h' else LATERAL_BAND_M:g} {unit} (never past the target: the band bounds it)" \
        if m.get(f"{key1}_band_only") else f"{_f(m[key1])} {unit}"
    print(f"  before the disturbance: settling t1 = {s(m['t1_s'])}, max deviation after reaching the target {h}1 = {dev1}")
    print(f"  after  the disturbance: settling t2 = {s(m['t2_s'])}, max deviation {h}2 = {_f(m[key2])} {unit}")
    print(f"  controller step t_E: median {m['tE_ms'] * 1000:.1f} us, p99 {m['tE_p99_ms'] * 1000:.1f} us; overruns {m['overruns']}")
    print(f"  realized delay p50: forward {m['delay_fwd_ms_p50']:.1f} ms, backward {m['delay_back_ms_p50']:.1f} ms; "
          f"wave energy balance from t = 0 min {m['wave_energy_min_J']:.1f} J")
    e1, e2 = m["energy_min_J_ch"]
    print(f"  loss {m['loss']} / {m['loss_back']} ({m['lost']} lost); passivity {m['passivity']}: "
          f"channel balance (with initial storage) min {e1:.3g} / {e2:.3g} J, {m['passivity_violations']} violations, "
          f"{m['passivity_corrections']} corrections dissipating {m['passivity_dissipated_J']:.3g} J")
    _ending(m, res)
    return 0


def _ending(m: dict, res) -> None:
    """A run that did not end ARMED says how it ended and why (the vehicle's last mode change)."""
    if m["mode_at_end"] != "ARMED" and res.transitions:
        last = res.transitions[-1]
        print(f"  ended {m['mode_at_end']}: {last['reason']} (at {last['t']:.2f} s on the vehicle's clock, "
              f"the warm-up included)")
