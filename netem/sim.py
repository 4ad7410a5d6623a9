"""The deterministic simulator (§III): the live system's composition on a virtual clock.

`simulate` runs one scenario through `wavedrive.netem.world.World`: the
vehicle node (`wavedrive.vehicle.process.VehicleNode`, the 3-DOF plant as its
actuator backend) and the operator node (`wavedrive.operator.process.OperatorNode`,
the paper's scripted PI driver as its input device) over netem's scheduler core
(`wavedrive.netem.core.Scheduler`: the same delay, loss and ordering policies
and seeding as `wavedrive netem`), stepped one 20 ms period at a time. The
modes, arming, the watchdog, the delay-aware speed limit, the sequence
filters and the passivity strategies' energy exchange run as they do live;
authentication is off (it changes nothing a simulation can observe). What
differs from a live run is only the clock (virtual), the bus (in memory,
messages passed as objects), the backend (the plant) and the link (netem's
core on the virtual clock).

A run (`simulate`):
 1. warm-up: the operator hears the vehicle and arms it, waves flow both ways
    with the plant held at the scenario's start (the steady state the paper's
    runs begin from);
 2. both clocks start at one instant (`World.start`): the vehicle's scenario
    (plant, disturbances, a fresh reference and controller) and the driver's
    script;
 3. ``scenario.duration / dt`` periods, recorded by an observer (`World`'s hook).

Per period the operator receives the newest backward wave and the newest
state (the driver's camera view), the driver gives x_l, the leader u_l; the
vehicle measures, takes the newest forward wave, runs the mode machine, the
wave follower, trajectory module and controller, applies the command (held
when the controller overran the period, as the paper does), and sends w_f and
its state. Nothing here reads a clock except the controller's execution time
t_E, its CPU time (``time.thread_time_ns``), so a loaded machine cannot change
a run unless a controller really needs more than the period. On Linux that
clock is a system call, read twice a period (its cost beside the wall clock's:
`wavedrive bench sim`, ``clock_call_us``); it stays, because the overrun hold
makes a run's result depend on t_E, and a wall-clock t_E would let a process
held off the CPU inside a step hold a command and change the run.

Delivery: FIFO (netem's default, the one order both worlds use: a sample never
overtakes an earlier one, as on a TCP link or a cellular bearer), the
receivers keep the newest by sequence number.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wavedrive.common.delay import DelayModel, parse_delay
from wavedrive.common.driver import DriverGains, base_gains, gains_for_delay
from wavedrive.common.loss import LossModel, parse_loss
from wavedrive.common.metrics import LATERAL_BAND_M, SPEED_BAND_KMH, max_dev, max_dev_after_entry, percentile, settling_time
from wavedrive.common.params import VehicleParams, preset
from wavedrive.common.passivity import BalanceMonitor, PassivityConfig
from wavedrive.common.passivity import config as passivity_config
from wavedrive.common.runtime import config as cfg_mod
from wavedrive.common.scenario import Scenario
from wavedrive.vehicle.controllers.base import tracking_errors

DT = 0.02

#: Traces recorded besides the metric ones, for the dashboard's entity paths:
#: desired yaw psi_d [rad], the forward/backward delay drawn for this period's
#: sample T1/T2 [s], the held command F_c [N]/delta_c [rad], the wave channels'
#: energy in at the leader and out at the follower [J-equiv.] and the powers
#: x_l.y_l and x_f.y_f [W-equiv.] (equ:wv, equ:wvdecode; channel 2's y is φ [rad]
#: or r [rad/s], the lateral channel's output).
EXTRA_TRACES = ("psid", "T1", "T2", "F_c", "delta_c", "E_in", "E_out", "P_in", "P_out")
#: The traces the metrics read (`scenario_metrics`, ``e2_max_m``), all that ``record="metrics"`` keeps (a sweep's rows are metrics).
METRIC_TRACES = ("v", "X", "Y", "psi", "F", "delta", "e2")
TRACES = ("v", "vd", "X", "Y", "psi", "Xd", "Yd", "F", "delta", "e1", "e2", "e3", "tE_us",
          "v_l", "energy", "F_l", "dd_l", "energy1", "energy2", "te1", "tde1", "te2", "te3")
#: The simulated test track's blind-plus-stopping margin [m] for the delay-aware
#: speed limit: room enough for the paper's scenarios (120 km/h over a 0.6 s round
#: trip needs 121 m), so the limit runs but does not cap them.
TRACK_STOP_MARGIN_M = 200.0


@dataclass
class SimResult:
    """Traces (numpy arrays, one entry per period) and the scenario's metrics."""

    scenario: Scenario
    controller: str
    seed: int
    t: np.ndarray
    traces: dict[str, np.ndarray]
    metrics: dict[str, Any] = field(default_factory=dict)
    #: The vehicle's mode changes, each {"t": s since the vehicle node started (the warm-up
    #: included), "mode", "reason"}: why a run that ended STOPPED stopped.
    transitions: list[dict] = field(default_factory=list)


def _spec(model) -> str:
    return model if isinstance(model, str) else model.spec()


def simulate(scenario: Scenario, controller: str = "rbfn", params: VehicleParams | None = None,
             delay: str | DelayModel = "gev", delay_back: str | DelayModel | None = None,
             seed: int = 0, dt: float = DT, driver_gains: DriverGains | None = None,
             controller_options: dict | None = None, direct: bool = False,
             record: bool | str = True, loss: str | LossModel = "none", loss_back: str | LossModel | None = None,
             passivity: str | PassivityConfig = "none", hold_on_overrun: bool = True,
             delay_steps: list[tuple[float, str]] = (), wheel_return_s: float | None = None,
             observer=None, lateral_channel: str | None = None, k: tuple[float, float] | None = None,
             predictive: str = "off", sensors: str | dict = "ideal", plant="ideal") -> SimResult:
    """Run one scenario in closed loop and compute its metrics.

    ``delay``/``delay_back``: delay specs or models for every stream of each
    direction (``delay_back`` None: the same model, its own draws); ``delay_steps``:
    [(t [s], spec), ...] changes of both directions' delay at scenario times, as
    `wavedrive netem set` makes them live. ``loss``/``loss_back``: loss specs
    (common/loss.py) for the forward and backward wave messages. ``passivity``:
    strategy name or :class:`PassivityConfig` (common/passivity.py); each wave
    message carries its sender's energy counters. Energy metrics [J]:
    ``energy_min_J`` (``_ch`` per channel) the lowest balance S of a channel over
    the scenario, counting the steady waves each receiver used before the first
    real one as the channel's initial storage (:class:`BalanceMonitor`);
    ``passivity_violations`` channel-periods with S < 0; ``wave_energy_min_J``
    the sum over both channels counted from the scenario's start.

    ``direct=True`` is direct teleoperation: the operator's commands go straight to
    the actuators (F_c = F_l, δ_c = ∫δ̇_l, delayed by T1), no wave channel, no tracking
    controller; where the scenario names an idle speed (``extra["idle_speed_ms"]``, the
    track's idle-speed test) the vehicle's PID holds it instead of F_l. ``hold_on_overrun=False`` applies every command however long its
    step took (the overruns are still counted): a run is then a pure function of
    its arguments and seed even on a loaded machine. ``driver_gains``: the driver's
    gains (None: the scenario's base gains with the preview for the delay models'
    median round trip). ``wheel_return_s``: the trajectory module's pull to the
    operator's wheel (None: the configured default; 0: off). ``observer``: called
    ``observer(world)`` after every period of the scenario. ``lateral_channel``:
    channel 2's output, ``phi`` or ``r`` (``[link] lateral_channel``, None: the
    default, `wavedrive.common.link.DEFAULT_LATERAL`); ``k``: the impedances
    (k1, k2) both ends use (None: the defaults for the preset and channel).
    ``predictive``: the operator's predictive display (``[operator] predictive``:
    off, overlay, warp); on, the scripted driver steers by the predicted view
    (overlay and warp differ only in what a person sees, so here they are the
    same run). ``plant``: ``ideal`` (the 3-DOF model, force and sensors ideal) or
    ``realistic`` (:class:`wavedrive.common.plant.RealisticPlant`: powertrain and
    brake lags, a force rate limit, wheel-speed and gyro readings seeded from
    ``seed``; the actuators start at the resistance force of the initial speed);
    the traces and metrics score the true state, not the readings; a ``[plant]``
    section (`config.PlantConfig`, or its dict) sets the realistic plant's
    parameters too. Its sensors' seed is ``seed`` unless the section sets one.
    ``record``: True, every trace (`TRACES`, `EXTRA_TRACES`) and the scenario's
    metrics; ``"metrics"``, only the traces those metrics read (`METRIC_TRACES`),
    the same metrics (what a sweep's row needs, for less work a period); False, no
    trace and no scenario metric (the link's and the controller's figures only).
    """
    from wavedrive.common.plant_params import PLANT_MODELS
    from wavedrive.netem.world import World, netem_config
    from wavedrive.operator.core import DirectLeader, OperatorCore
    from wavedrive.operator.inputs import ScriptedDevice
    from wavedrive.vehicle.core import DirectCore, VehicleCore

    if isinstance(plant, cfg_mod.PlantConfig):
        plant = msgspec_builtins(plant)
    plant_sec = {"model": plant} if isinstance(plant, str) else dict(plant)
    model = plant_sec.get("model", "ideal")
    if model not in PLANT_MODELS:
        raise ValueError(f"plant {model!r}: expected one of {', '.join(PLANT_MODELS)}")
    p = params or preset("full")
    if model == "realistic" and p.name != "full":
        raise ValueError(f"plant 'realistic' is the full-size car's (RealisticParams); preset {p.name!r} has none")
    fwd_model = parse_delay(delay) if isinstance(delay, str) else delay
    back_model = fwd_model if delay_back is None else (parse_delay(delay_back) if isinstance(delay_back, str) else delay_back)
    pcfg = passivity_config(passivity) if isinstance(passivity, str) else passivity
    lf = loss if isinstance(loss, str) else loss.spec()
    lb = lf if loss_back is None else (loss_back if isinstance(loss_back, str) else loss_back.spec())
    parse_loss(lf), parse_loss(lb)
    ctl_name = "direct" if direct else controller
    cfg = cfg_mod.merge(cfg_mod.Config(), {
        "vehicle": {"preset": p.name, "rate_hz": 1.0 / dt, **({"wheel_return_s": wheel_return_s}
                                                              if wheel_return_s is not None else {})},
        "operator": {"driver": "scripted", "preset": p.name, "rate_hz": 1.0 / dt, "predictive": predictive},
        "controller": {"name": ctl_name},
        "passivity": msgspec_builtins(pcfg),
        "safety": {"stop_margin_m": TRACK_STOP_MARGIN_M},
        "link": {**({"lateral_channel": lateral_channel} if lateral_channel is not None else {}),
                 **({"k1": float(k[0]), "k2": float(k[1])} if k is not None else {})},
        "sensors": {"preset": sensors} if isinstance(sensors, str) else sensors,
        "plant": plant_sec,
    }, source="simulate")
    netem = netem_config(_spec(fwd_model) if isinstance(delay, str) else "const:0",
                         _spec(back_model) if isinstance(delay_back, str) or delay_back is None and isinstance(delay, str)
                         else "const:0", loss=lf, loss_back=lb, seed=seed, waves_loss_only=True)
    if driver_gains is None:
        driver_gains = gains_for_delay((fwd_model.median_ms() + back_model.median_ms()) / 1000.0, base_gains(scenario))
    device = ScriptedDevice(scenario, scenario.speed * 3.6, p, dt, gains=driver_gains)
    pas = pcfg if pcfg.strategy != "none" else None
    if direct:
        vcore, ocore = DirectCore(p, dt, idle_speed=scenario.extra.get("idle_speed_ms")), DirectLeader(p, dt)
    else:
        from wavedrive.common.link import LinkParams

        lp = LinkParams.of(cfg.link, p, pcfg.strategy, 1.0 / dt)
        vcore = VehicleCore(p, controller, dt, k=lp.k, timer=time.thread_time_ns, controller_options=controller_options,
                            passivity=pas, wheel_return_s=cfg.vehicle.wheel_return_s, lateral_channel=lp.lateral_channel)
        ocore = OperatorCore(p, k=lp.k, dt=dt, passivity=pas, lateral_channel=lp.lateral_channel)
    world = World(cfg, device, netem, scenario=scenario, params=p, vehicle_core=vcore, operator_core=ocore,
                  live_start=False, hold_on_overrun=hold_on_overrun)
    if not isinstance(delay, str) or (delay_back is not None and not isinstance(delay_back, str)):
        for name, pol in world.link.scheduler.policies.items():  # delay models given as objects
            pol.delay = fwd_model if name.startswith("forward") else back_model
    rec = _Recorder(world, scenario, int(round(scenario.duration / dt)), record, direct, dt)
    world.observer = rec  # from the first period: the energy balance counts the warm-up's initial waves too
    world.warm_up()
    steps = sorted(delay_steps)
    world.start()
    rec.start()
    n = rec.n
    for k in range(n):
        t = k * dt
        while steps and t >= steps[0][0] - 1e-9:
            world.link.apply("", "", steps.pop(0)[1], "", "")
        world.step()
        if observer is not None:
            observer(world)
    world.close()
    rec.finish()
    res = SimResult(scenario, "direct" if direct else controller, seed, np.arange(n) * dt, rec.traces)
    res.metrics = scenario_metrics(res) if record else {}
    if record:  # the largest distance from the lane [m] (a car that drifted off its lane shows it here)
        res.metrics["e2_max_m"] = float(np.abs(res.traces["e2"]).max()) if n else 0.0
    veh, op = world.vehicle, world.operator
    res.transitions = list(veh.transitions)
    sched = world.link.scheduler
    lost = sum(sched.count.lost_by_policy.get(k, 0) for k in ("forward/waves", "backward/waves"))
    corr = lambda c: getattr(c, "corrections", 0)  # noqa: E731 (plain channels have none)
    dis = lambda c: getattr(c, "dissipated", 0.0)  # noqa: E731
    och = () if direct else (op.core.ch1, op.core.ch2)
    vch = () if direct else (veh.core.ch1, veh.core.ch2)
    res.metrics.update({
        "tE_ms": float(np.median(rec.tE)) / 1000.0,
        "tE_p99_ms": percentile(rec.tE, 99) / 1000.0,
        "overruns": veh.overruns,
        "wave_energy_min_J": rec.energy_min,
        "delay_fwd_ms_p50": percentile(rec.T1, 50) * 1000.0,
        "delay_back_ms_p50": percentile(rec.T2, 50) * 1000.0,
        "late_dropped": veh.fwd.stale + op.back.stale,
        "passivity": pcfg.strategy,
        "energy_min_J": min(rec.bal[0].minimum, rec.bal[1].minimum) if rec.bal else 0.0,
        "energy_min_J_ch": [b.minimum for b in rec.bal] if rec.bal else [0.0, 0.0],
        "passivity_violations": sum(b.violations for b in rec.bal),
        "energy_created_J_ch": [b.created_max for b in rec.bal] if rec.bal else [0.0, 0.0],
        "passivity_corrections": sum(corr(c) for c in och + vch),
        "passivity_corrections_leader_follower": [sum(corr(c) for c in och), sum(corr(c) for c in vch)],
        "passivity_dissipated_J": sum(dis(c) for c in och + vch),
        "loss": parse_loss(lf).spec(),
        "loss_back": parse_loss(lb).spec(),
        "lost": lost,
        "seed": seed,
        "controller": res.controller,
        "preset": p.name,
        "lateral_channel": "direct" if direct else vcore.lateral_channel,
        "k2": 0.0 if direct else vcore.ch2.k,
        "reanchors": veh.core.reanchors,
        "mode_at_end": veh.mode.mode.value,
        "predictive": predictive,
        "plant": model,
    })
    if rec.sensed:
        res.metrics.update(estimate_metrics(rec.est_pos, rec.est_psi))
        res.metrics["sensors"] = world.cfg.sensors.preset
    return res


def estimate_metrics(pos_err, psi_err) -> dict[str, float]:
    """p50, p95 and max of the estimate's position error [m] and heading error [rad]."""
    out: dict[str, float] = {}
    for name, unit, v in (("pos", "m", pos_err), ("psi", "rad", psi_err)):
        a = np.asarray(v, dtype=float)
        if a.size == 0:
            continue
        out[f"est_{name}_err_p50_{unit}"] = float(np.percentile(a, 50))
        out[f"est_{name}_err_p95_{unit}"] = float(np.percentile(a, 95))
        out[f"est_{name}_err_max_{unit}"] = float(a.max())
    return out


def msgspec_builtins(struct) -> dict:
    import msgspec

    return msgspec.to_builtins(struct)


class _Recorder:
    """The simulator's observer: the traces of every period, the delays drawn, the
    controller times and the wave channels' energy balance."""

    def __init__(self, world, scenario: Scenario, n: int, record: bool, direct: bool, dt: float) -> None:
        self.world, self.sc, self.n, self.record, self.direct, self.dt = world, scenario, n, record, direct, dt
        self.k = 0
        if record not in (True, False, "metrics"):
            raise ValueError(f"record must be True, False or 'metrics', got {record!r}")
        self._metrics_only = record == "metrics"
        names = METRIC_TRACES if self._metrics_only else TRACES + EXTRA_TRACES
        self.tr = {c: np.zeros(n) for c in names} if record else {}
        # The metric traces (``record="metrics"``) and the timing of every run are kept as one tuple a
        # period and made arrays at the end (`finish`): an append costs a tenth of ten array stores.
        self._metric_rows: list[tuple[float, ...]] = []
        self._timing: list[tuple[float, float, float]] = []  # (t_E [µs], T1 [s], T2 [s])
        # decided once: the plant behind the backend, whether it keeps a noise-free state beside its readings
        # (the realistic plant), and the wave policies whose draws are traced
        self._plant = world.backend.plant
        self._last_true = hasattr(self._plant, "last_true")
        self._policies = (world.link.scheduler.policies["forward/waves"], world.link.scheduler.policies["backward/waves"])
        self.tE = self.T1 = self.T2 = np.zeros(0)  # made by `finish`
        op, veh = world.operator, world.vehicle
        self.bal = [] if direct else [BalanceMonitor(op.core.ch1, veh.core.ch1), BalanceMonitor(op.core.ch2, veh.core.ch2)]
        # the steady waves each end uses before a real one arrives: the channels' initial storage
        self._u0 = None if direct else veh.core.steady_u(world.backend.plant.measurement())
        self._w0 = None if direct else op.w_l
        self._E0 = None
        self.energy_min = 0.0
        self.active = False  # recording: from the scenario's start
        self._track = scenario.track
        self.sensed = world.backend.estimation is not None
        self.est_pos: list[float] = []  # the estimate's position [m] and heading [rad] error, every period
        self.est_psi: list[float] = []

    def start(self) -> None:
        """The scenario starts: from the next period on, record and count the balance's minimum."""
        self.active = True
        for b in self.bal:
            b.minimum, b.violations, b.created_max = math.inf, 0, -math.inf

    @property
    def traces(self) -> dict[str, np.ndarray]:
        return self.tr

    def finish(self) -> None:
        """After the last period: the timing arrays ``tE``, ``T1``, ``T2`` and (``record="metrics"``)
        the metric traces from the rows kept (periods not run stay 0, as in the traces)."""
        k = len(self._timing)
        cols = np.zeros((self.n, 3))
        cols[:k] = self._timing
        self.tE, self.T1, self.T2 = cols[:, 0].copy(), cols[:, 1].copy(), cols[:, 2].copy()
        if self._metrics_only and self._metric_rows:
            rows = np.asarray(self._metric_rows, dtype=float)
            for i, c in enumerate(METRIC_TRACES):
                self.tr[c][:len(rows)] = rows[:, i]

    def _credit(self, veh, op) -> None:
        """While a receiver still uses the steady initial wave (none real has arrived yet),
        its energy is the channel's initial storage."""
        if not self.bal:
            return
        dt = self.dt
        if veh.last_fwd is None:
            for b, u in zip(self.bal, self._u0):
                b.credit(0.5 * dt * u * u)
        if op.last_back is None:
            for b, w in zip(self.bal, self._w0):
                b.credit(0.5 * dt * w * w)

    def __call__(self, world) -> None:
        veh, op = world.vehicle, world.operator
        if not self.active:  # warm-up: only the initial storage is counted
            self._credit(veh, op)
            for b in self.bal:
                b.update()
            return
        k = self.k
        if k >= self.n:
            return
        self.k = k + 1
        step, meas = veh.last_step, veh.last_meas
        measured = meas  # what the controller was given
        if self.sensed:  # the controllers saw the estimate; score the plant's true state
            est, meas = meas, world.backend.truth()
            self.est_pos.append(math.hypot(est.X - meas.X, est.Y - meas.Y))
            self.est_psi.append(abs(math.remainder(est.psi - meas.psi, 2.0 * math.pi)))
        elif self._last_true:
            # the realistic plant's noise-free state of the instant the vehicle measured (the metrics score the truth)
            meas = self._plant.last_true
        us = step.controller_us
        link = self._policies
        T1, T2 = link[0].last_drawn_ns / 1e9, link[1].last_drawn_ns / 1e9
        self._timing.append((us, T1, T2))
        stored = s1 = s2 = 0.0
        bal = self.bal
        if bal:
            if veh.last_fwd is None or op.last_back is None:
                self._credit(veh, op)
            s1, s2 = bal[0].update(), bal[1].update()
            if self._E0 is None:
                self._E0 = s1 + s2
            stored = s1 + s2 - self._E0
            if stored < self.energy_min:
                self.energy_min = stored
        if not self.record:
            return
        applied = veh.last_applied
        F, delta = self._plant.saturate(applied)
        e2 = meas.Y - self.sc.target_y(meas.X) if self._track is None else self._track.project(meas.X, meas.Y)[1]
        if self._metrics_only:
            self._metric_rows.append((meas.vx, meas.X, meas.Y, meas.psi, F, delta, e2))  # METRIC_TRACES' order
            return
        tr = self.tr
        traj = veh.core.traj
        x_l, y_l = op.last_x_l, op.y_l
        tr["v"][k] = meas.vx
        tr["vd"][k] = traj.v
        tr["X"][k], tr["Y"][k], tr["psi"][k] = meas.X, meas.Y, meas.psi
        tr["Xd"][k], tr["Yd"][k] = traj.X, traj.Y
        tr["F"][k], tr["delta"][k] = F, delta
        tr["e2"][k] = e2
        tr["tE_us"][k] = us
        tr["v_l"][k] = y_l[0]
        tr["energy"][k] = stored
        if bal:
            tr["energy1"][k], tr["energy2"][k] = s1, s2  # this period's balances (one update a period)
        tr["F_l"][k], tr["dd_l"][k] = x_l
        if not self.direct:
            # the core's own errors when it scored the same measurement (the ideal plant's) against this reference
            te = step.errors if meas is measured and step.errors is not None else tracking_errors(step.ref, meas)
            tr["te1"][k], tr["tde1"][k], tr["te2"][k], tr["te3"][k] = te[0], te[1], te[2], te[4]
            tr["P_out"][k] = step.x_f[0] * step.y_f[0] + step.x_f[1] * step.y_f[1]
            tr["E_in"][k] = op.core.energy_in()
            tr["E_out"][k] = veh.core.energy_out()
        tr["psid"][k] = traj.psi
        tr["T1"][k], tr["T2"][k] = T1, T2
        tr["F_c"][k], tr["delta_c"][k] = applied.F, applied.delta
        tr["P_in"][k] = x_l[0] * y_l[0] + x_l[1] * y_l[1]


def scenario_metrics(res: SimResult) -> dict[str, Any]:
    sc = res.scenario
    t, tr = res.t, res.traces
    end = sc.duration + 1.0
    if sc.kind == "longitudinal":
        err = (tr["v"] - sc.speed) * 3.6
        band = SPEED_BAND_KMH
        return {
            "t1_s": settling_time(t, err, sc.t_ref, sc.t_dist, band),
            "h1_kmh": max_dev_after_entry(t, err, sc.t_ref, sc.t_dist, band),
            "t2_s": settling_time(t, err, sc.t_dist, end, band),
            "h2_kmh": max_dev(t, err, sc.t_dist, end),
            "speed_kmh": sc.speed * 3.6,
        }
    if sc.kind == "lateral":
        err = tr["Y"] - sc.lane_offset
        band = LATERAL_BAND_M
        return {
            "t1_s": settling_time(t, err, sc.t_ref, sc.t_dist, band),
            "l1_m": max_dev_after_entry(t, err, sc.t_ref, sc.t_dist, band),
            "t2_s": settling_time(t, err, sc.t_dist, end, band),
            "l2_m": max_dev(t, err, sc.t_dist, end),
            "max_speed_error_kmh": float(np.abs(tr["v"] - sc.speed).max() * 3.6),
            "speed_kmh": sc.speed * 3.6,
        }
    if sc.kind == "dlc":
        return dlc_metrics(sc, tr)
    if sc.kind == "speed_hold":
        m = t >= sc.t_ref
        return {"max_speed_dev_ms": float(np.abs(tr["v"][m] - sc.speed).max()), "speed_ms": sc.speed}
    if sc.kind == "lane_stop":
        return lane_stop_metrics(sc, tr)
    if sc.kind == "track":
        return track_metrics(sc, t, tr)
    return {}


def track_metrics(sc: Scenario, t: np.ndarray, tr: dict[str, np.ndarray], p: VehicleParams | None = None) -> dict[str, Any]:
    """Closed-track driving (§IV-B-2), scored from ``sc.t_ref``.

    speed_dev_max_ms / speed_dev_rms_ms [m/s]: |v - v*(t)| (the test's target speed, idle or swaying);
    lat_dev_max_m / lat_dev_rms_m [m]: the CG's offset from the centreline; W_l_min_m / W_r_min_m [m]:
    the least distance over the run from the left (right) wheels to the lane's left (right) border
    (the paper's W_l, W_r, here during the drive; wheels at the body's corners, negative: over the
    border); left_track: a wheel crossed a border; laps: laps driven (`wavedrive.common.track.laps`).
    """
    from wavedrive.common.track import laps

    p = p or preset(sc.extra.get("preset", "scale"))
    track = sc.track
    m = t >= sc.t_ref
    v_star = np.array([sc.target_speed(float(x)) for x in t[m]])
    dv = tr["v"][m] - v_star
    X, Y, psi = tr["X"][m], tr["Y"][m], tr["psi"][m]
    c, s = np.cos(psi), np.sin(psi)
    half, w2 = 0.5 * p.width, 0.5 * sc.lane_width
    _, n = track.project_many(X, Y)
    left = right = np.inf
    for a in (p.lf, -p.lr):  # the wheels at the body's corners, each projected onto the track
        _, nl = track.project_many(X + c * a - s * half, Y + s * a + c * half)
        _, nr = track.project_many(X + c * a + s * half, Y + s * a - c * half)
        left, right = min(left, float((w2 - nl).min())), min(right, float((nr + w2).min()))
    return {"speed_dev_max_ms": float(np.abs(dv).max()), "speed_dev_rms_ms": float(np.sqrt(np.mean(dv * dv))),
            "lat_dev_max_m": float(np.abs(n).max()), "lat_dev_rms_m": float(np.sqrt(np.mean(n * n))),
            "W_l_min_m": left, "W_r_min_m": right, "left_track": bool(min(left, right) < 0.0),
            "laps": laps(track, tr["X"], tr["Y"]), "test": sc.extra.get("test"), "speed_ms": sc.speed}


def lane_stop_metrics(sc: Scenario, tr: dict[str, np.ndarray], p: VehicleParams | None = None) -> dict[str, Any]:
    """W_l, W_r [m]: distance from the left (right) wheels to the target lane's left (right) border at the end.

    Wheels at the body corners (±w/2 across, +lf / -lr along the car); negative
    means a wheel is over the border. Also the final speed, to check the car stopped.
    """
    p = p or preset(sc.extra.get("preset", "scale"))
    X, Y, psi = float(tr["X"][-1]), float(tr["Y"][-1]), float(tr["psi"][-1])
    c, s = math.cos(psi), math.sin(psi)
    half = 0.5 * p.width
    ys_left = [Y + s * a + c * half for a in (p.lf, -p.lr)]
    ys_right = [Y + s * a - c * half for a in (p.lf, -p.lr)]
    yc = sc.target_y(X)
    return {"W_l_m": float(yc + 0.5 * sc.lane_width - max(ys_left)),
            "W_r_m": float(min(ys_right) - (yc - 0.5 * sc.lane_width)),
            "final_speed_ms": float(tr["v"][-1]), "speed_ms": sc.speed}


def dlc_metrics(sc: Scenario, tr: dict[str, np.ndarray], length: float | None = None) -> dict[str, Any]:
    """ISO 3888-1 metrics from the CG path.

    l1_m: max |Y - lane-3 centre| while the CG is in section 3 (after the first
    lane change); l2_m: max |Y - lane-5 centre| while the CG is in sections 5-6
    (after the second). cones_hit: cones whose position lies inside the
    vehicle's lateral extent as the CG passes them, the extent being
    Y ± (w/2 |cos ψ| + ℓ/2 |sin ψ|) for body width w and length ℓ (the
    footprint's half-extent across the road).
    """
    X, Y, psi = tr["X"], tr["Y"], tr["psi"]
    secs = sc.extra["sections"]
    w = sc.extra.get("vehicle_width", 1.8)
    ell = length if length is not None else sc.extra.get("vehicle_length", 4.6)

    def dev(name: str) -> float:
        a, b, yc, _ = secs[name]
        m = (X >= a) & (X <= b)
        return float(np.abs(Y[m] - yc).max()) if m.any() else float("nan")

    hit = 0
    for (xc, yc), side in zip(sc.extra["cones"], sc.extra["cone_sides"]):
        if X[-1] < xc:
            hit += 1  # never reached: the run failed before this cone
            continue
        y = float(np.interp(xc, X, Y))
        ps = float(np.interp(xc, X, psi))
        ext = 0.5 * w * abs(math.cos(ps)) + 0.5 * ell * abs(math.sin(ps))
        if (side == "L" and y + ext > yc) or (side == "R" and y - ext < yc):
            hit += 1
    return {"l1_m": dev("lane3"), "l2_m": dev("lane5"), "cones_hit": hit, "cones_total": len(sc.extra["cones"]),
            "max_abs_delta_rad": float(np.abs(tr["delta"]).max()), "speed_kmh": sc.speed * 3.6,
            "min_speed_kmh": float(tr["v"].min() * 3.6)}
