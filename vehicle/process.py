"""`wavedrive vehicle`: the vehicle process.

A 50 Hz loop on the monotonic clock, absolute deadlines (no drift):

    measure -> newest valid forward wave u_f -> mode machine -> VehicleCore
    (wave follower, trajectory module, tracking controller) -> mode gate ->
    actuator backend; publish the backward wave w_f, state telemetry, events.

The camera runs in a process of its own (`wavedrive.vehicle.camera_process`,
spawned, watched and restarted by `CameraSupervisor`, niced below the loop):
capture and encoding never share this process's CPU time or GIL, and a camera
that dies is a published notice, never a control fault.

`VehicleNode` is the logic of one period (given a bus, a backend, a core and
a clock, so tests can drive it); `main(cfg, ...)` is the shell: Zenoh session,
signals, sd_notify, the timed loop, a JSON summary at exit.

Seams for other issues: `wavedrive.vehicle.modes.ModeMachine` (safety:
watchdog, arming, e-stop), `VehicleNode.on_forward` (safety: MAC/replay
checks before a wave is used), ``ActuatorBackend`` (vesc), `sdnotify` calls
in `main` (deploy), the ``[network]`` publish/subscribe prefixes (netem).
"""

from __future__ import annotations

import argparse
import secrets
import sys
import threading
import time
from typing import Callable

from wavedrive.common.runtime import bus as bus_mod
from wavedrive.common.runtime import config, keys, sdnotify, wire
from wavedrive.common.runtime.clocksync import ClockSync
from wavedrive.common.signals import Command, Measurement
from wavedrive.common.stats import Samples, rss_mb, write_summary
from wavedrive.vehicle.controllers.base import tracking_errors
from wavedrive.vehicle.modes import ModeMachine
from wavedrive.vehicle.safety import RttMonitor, speed_limit_for

#: Periods excluded from the period-error statistics: the first second runs
#: lazy imports, publisher declarations and the controller's first steps.
WARMUP_TICKS = 50
_INF = float("inf")


# Finiteness is tested inline as ``x - x == 0.0`` (0 for a finite float, NaN for NaN and the infinities).


class _Note:
    """An event the vehicle publishes in its current mode (not a transition): a re-anchored reference."""

    __slots__ = ("t_ns", "mode", "reason")

    def __init__(self, t_ns: int, mode: wire.Mode, reason: str) -> None:
        self.t_ns, self.mode, self.reason = t_ns, mode, reason


class VehicleNode:
    """One vehicle: call `tick(now_ns)` once per period.

    ``cfg``: the `Config`. ``bus``: a `Bus`. ``backend``: an `ActuatorBackend`.
    ``core``: a `VehicleCore`. ``params``: the `VehicleParams`. ``clock``:
    monotonic ns (the same clock the bus stamps arrivals with).
    """

    def __init__(self, cfg: config.Config, bus, backend, core, params, clock: Callable[[], int] = time.monotonic_ns,
                 scenario=None, verifier=None, session: int = 0, start_on_arm: bool = True,
                 hold_on_overrun: bool = True, link=None, sealer=None) -> None:
        """``start_on_arm``: the first arming starts the scenario clock (live); False: the
        composition calls `start_scenario`. ``hold_on_overrun``: hold the previous
        command when the controller overran the period. ``link``: the `LinkParams`
        this vehicle uses (default: from ``cfg``); forward waves built with others are
        refused and arming with them too. ``sealer``: a `auth.Sealer` under the drive key:
        the backward waves, state and events go out sealed (the operator verifies them), bound
        to this session and echoing the newest authenticated forward wave's send time."""
        from wavedrive.common.link import LinkParams

        self.cfg, self.bus, self.backend, self.core, self.params = cfg, bus, backend, core, params
        self.start_on_arm, self.hold_on_overrun = start_on_arm, hold_on_overrun
        self.link = link or LinkParams.of(cfg.link, params, cfg.passivity.strategy, cfg.vehicle.rate_hz)
        if not core.direct and core.lateral_channel != self.link.lateral_channel:
            raise ValueError(f"the vehicle core's lateral channel is {core.lateral_channel!r} but its link says "
                             f"{self.link.lateral_channel!r} ([link] lateral_channel): build the core from the same link")
        self.link_mismatch = ""  # what the newest refused forward wave disagreed on
        self._link_ok = None  # the newest spec that agreed
        self.link_refused = 0
        self.period_ns = int(round(1e9 / cfg.vehicle.rate_hz))
        self.overruns = 0
        self.held_cmd = Command(0.0, 0.0)
        self.last_meas: Measurement | None = None
        self.last_step = None
        self.last_applied: Command | None = None
        self.scenario = scenario  # a wavedrive.common.scenario.Scenario, or None
        self.clock = clock
        self.keys = cfg.keys()
        self._k_back, self._k_state = self.keys.pub(keys.BACK), self.keys.pub(keys.STATE)
        self.rejects = wire.RejectCounter()
        self._lock = threading.Lock()
        # With authentication the verifier enforces strict sequence order, so the
        # slot's own filter (which lets a restarted sender back in) is off.
        self.verifier = verifier  # a wavedrive.common.runtime.auth.Verifier, or None (auth off)
        self.session = session
        self.sealer = sealer
        self._seal_lock = threading.Lock()
        self.op_session: int | None = None  # the operator's session (ForwardWave.session) in use
        self.energy_resets = 0
        self.fwd = bus_mod.MessageSlot(wire.ForwardWave, self.rejects, self._lock, seq_filter=verifier is None)
        self.events = bus_mod.MessageQueue(wire.ModeEvent, self.rejects, self._lock)
        self.estops = bus_mod.MessageQueue(wire.ModeEvent, self.rejects, self._lock)
        self._subs = [
            bus.subscribe(self.keys.sub(s), self._gate(s, h))
            for s, h in ((keys.FWD, self.fwd), (keys.OP_EVENT, self.events), (keys.ESTOP, self.estops))
        ]
        sc = cfg.safety
        self.mode = ModeMachine(sc.hold_s, sc.brake_after_s, brake_force=params.F_min)
        self.rtt = RttMonitor(default_s=sc.rtt_default_s)
        self.limit = speed_limit_for(sc, params) if sc.speed_limit else None
        self.v_limit = float("inf")
        self._rtt_now: tuple[int | None, int] = (None, 0)  # (period, round trip [ns]) the speed limit read
        self.t0 = clock()
        self.u_f: tuple[float, float] | None = None  # None: the core holds its steady state
        self.t_sc0: int | None = None  # scenario clock origin: first arming
        self.max_path_err = 0.0
        self.max_target_speed_err = 0.0
        self.last_fwd: tuple[wire.ForwardWave, int] | None = None
        self.sync = ClockSync()
        self.pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.seq_back = 0
        self.seq_state = 0
        self.arms = 0  # transitions to ARMED in this session (on every state)
        self.seq_event = 0
        self.ticks = 0
        self.nonfinite = 0
        self.back_sent = 0
        self.state_sent = 0
        self.frames_sent = 0  # the camera process's (the summary adds them)
        self.fwd_used = 0
        self.controller_us = Samples()
        self.delay_fwd_ms = Samples()
        self.delay_fwd_raw_ms = Samples()
        self.max_e_lat = 0.0
        self.max_e_v = 0.0
        self.transitions: list[dict] = []
        self.refusals: list[dict] = []
        self._state_every = max(1, round(cfg.vehicle.rate_hz / cfg.vehicle.state_rate_hz))
        self._core_reset = False
        self.last_state: wire.VehicleState | None = None
        self.last_delay_fwd_ms = -1.0  # newest forward one-way delay estimate (telemetry)
        self.reanchors = 0
        self._last_reanchor_event = -(1 << 62)
        self.trace: list[tuple] | None = None  # a list to collect every state sent (`write_trace`), or None
        self.notes: list[dict] = []
        self._event_lock = threading.Lock()
        self.camera_notes: list[dict] = []
        # the state estimate (`wavedrive.vehicle.estimation.Estimation`) of a backend whose sensors are not ideal
        self.estimation = getattr(backend, "estimation", None)
        self._last_overrun_event = -(1 << 62)
        # the plant's exact state, where the backend knows it (simulated or emulated car): scored, published
        # on veh/truth for tests and the dashboard, never given to a controller
        self._truth = getattr(backend, "truth", None) if self.estimation is not None else None
        self.est_pos_err = Samples()
        self.est_psi_err = Samples()
        self.true_max_path_err = 0.0
        self.seq_truth = 0
        self.poses_received = 0
        self.poses_refused = 0
        self.poses = None  # external poses (veh/pose_ext), for an estimating backend
        if self.estimation is not None and cfg.sensors.pose_source == "zenoh":
            self.poses = bus_mod.MessageQueue(wire.ExternalPose, self.rejects, self._lock, maxlen=512)
            self._subs.append(bus.subscribe(self.keys.sub(keys.POSE_EXT), self._gate(keys.POSE_EXT, self.poses)))

    def _gate(self, stream, handler):
        if self.verifier is None:
            return handler
        from wavedrive.common.runtime.auth import AuthGate

        return AuthGate(self.verifier, stream.suffix, handler, self.rejects, self._lock)

    # --- inputs ---------------------------------------------------------------

    def on_forward(self, msg: wire.ForwardWave, t_recv_ns: int) -> bool:
        """Accept a new forward wave (the safety issue adds MAC/replay/age checks
        here); returns whether it is used."""
        u0, u1 = msg.u
        if u0 - u0 != 0.0 or u1 - u1 != 0.0:  # not finite (cannot happen after wire validation; belt and braces)
            return False
        lk = msg.link
        if lk is not None and lk != self._link_ok:
            why = self.link.mismatch(lk)
            if why:
                self.link_refused += 1
                self.rejects.add(self.keys.sub(keys.FWD), wire.Rejected("link_mismatch", why))
                if why != self.link_mismatch or self.link_refused % 250 == 1:  # said once, then every 5 s
                    self.publish_event(self.mode.mode, f"forward waves refused: link mismatch: {why}", record=None)
                self.link_mismatch = why
                return False
            self._link_ok = lk  # agrees: the next wave with this spec needs no check
        self.link_mismatch = ""
        if msg.session != self.op_session:
            if self.op_session is not None:
                # a restarted operator counts its energy from zero: so must we, or the passivity
                # check would compare its fresh counters with our old, larger ones
                reset_energy(self.core)
                self.energy_resets += 1
                self.publish_event(self.mode.mode, f"operator session changed ({self.op_session:x} -> {msg.session:x}): "
                                                   f"wave energy counters reset", record=None)
            self.op_session = msg.session
        self.u_f = (float(u0), float(u1))
        self.core.take_energy(msg.energy)  # the leader's counters, for the passivity check
        self.last_fwd = (msg, t_recv_ns)
        self.fwd_used += 1
        if msg.echo_seq >= 0 and msg.echo_t_send_ns:
            ex = self.sync.add(msg.echo_t_send_ns, msg.echo_t_recv_ns, msg.t_send_ns, t_recv_ns)
            if ex is not None:
                # Vehicle is "local" here: the operator->vehicle leg is this exchange's backward leg.
                self.last_delay_fwd_ms = d = ex.backward_ns / 1e6
                self.delay_fwd_ms.add(d)
                self.rtt.add(t_recv_ns, ex.rtt_ns)
        self.delay_fwd_raw_ms.add((t_recv_ns - msg.t_send_ns) / 1e6)
        return True

    def on_pose(self, msg: wire.ExternalPose, t_recv_ns: int) -> bool:
        """An external pose: dated at the receive time minus its age at publication
        (both of the publisher's stamps, so no clock sync is needed) on the backend's
        sensor time line, then given to the estimator, whose input checks (too old,
        from the future, out of bounds, bad covariance) count what they refuse; a
        refused pose is counted here too, under ``veh/pose_ext`` ``pose_refused``."""
        from wavedrive.common.sensors import PoseReading

        self.poses_received += 1
        age_s = (msg.t_send_ns - msg.t_meas_ns) / 1e9
        t = self.backend.sensor_time(t_recv_ns) - age_s
        cov = tuple(msg.cov) if msg.cov is not None else None
        ok = self.estimation.ingest_pose(PoseReading(t, float(msg.X), float(msg.Y),
                                                     None if msg.psi is None else float(msg.psi), cov))
        if not ok:
            self.poses_refused += 1
            c = self.estimation.est.counters
            self.rejects.add(self.keys.sub(keys.POSE_EXT), wire.Rejected(
                "pose_refused", f"age {age_s * 1e3:.0f} ms; counts: too old {c.pose_too_old}, future {c.pose_future}, "
                                f"out of bounds {c.pose_out_of_bounds}, covariance {c.pose_bad_covariance}"))
        return ok

    def link_age_ns(self, now_ns: int) -> int | None:
        """Age of the newest valid forward wave on this clock. A wave can arrive (in
        the subscriber's thread) after this period's clock reading: it is then as
        fresh as can be, age 0, never negative."""
        return None if self.last_fwd is None else max(0, now_ns - self.last_fwd[1])

    # --- one period -----------------------------------------------------------

    def tick(self, now_ns: int) -> None:
        """One control period, in named steps: measure, receive the newest forward
        wave, the mode machine (requests, watchdog), control (limits, core, overrun
        hold, mode gate), actuate, publish the backward wave, account, publish
        state and events."""
        if self.poses is not None:
            for msg, t_recv in self.poses.drain():
                self.on_pose(msg, t_recv)
        meas = self.backend.measure()
        self.last_meas = meas
        arrived = self.receive(now_ns)
        age = self.link_age_ns(now_ns)
        fault = self.backend.faulted()
        fault = (fault if isinstance(fault, str) else "backend fault") if fault else None
        trans = self.run_modes(now_ns, meas, age, fault)
        t_sc = None if self.t_sc0 is None else (now_ns - self.t_sc0) / 1e9
        if self.scenario is not None and t_sc is not None:
            self.backend.set_env(self.scenario.env(t_sc))
        step, cmd, ctrl_us = self.control(now_ns, meas, trans)
        if self.estimation is not None:
            for why in self.estimation.drain_notes():
                trans.append(_Note(now_ns, self.mode.mode, why))
        # "fresh": a valid operator command arrived this very period. Only then may the
        # backend send its keep-alive (COMM_ALIVE on a VESC); a keep-alive sent on
        # anything less would defeat the firmware's own timeout.
        applied = self.actuate(cmd, arrived and self.mode.link_fresh(age))
        self.publish_back(step)
        e = self.account(meas, step, t_sc)
        if self._truth is not None:
            self.score_truth(now_ns, meas, t_sc)
        if self.ticks % self._state_every == 0:
            self.publish_state(now_ns, meas, step, applied, e, ctrl_us, age, t_sc)
        self.publish_events(trans)
        self.ticks += 1

    def receive(self, now_ns: int) -> bool:
        """Take the newest forward wave; whether a valid one arrived this period."""
        item = self.fwd.take()
        return item is not None and self.on_forward(*item)

    def run_modes(self, now_ns: int, meas: Measurement, age: int | None, fault: str | None) -> list:
        """E-stops, operator requests and the watchdog; a transition to ARMED (re)starts
        the reference (and the scenario clock, `start_on_arm`), one away from ARMED stops."""
        trans = []
        two_way = self.last_fwd is not None and self.last_fwd[0].echo_seq >= 0
        for ev, _t in self.estops.drain():
            if ev.mode != wire.Mode.STOPPED:  # the e-stop stream can only stop
                self.rejects.add(self.keys.sub(keys.ESTOP), wire.Rejected("forbidden", f"{ev.mode.value} on the e-stop stream"))
                continue
            trans += self.mode.request(now_ns, ev.mode, f"{ev.origin[:64]}: {ev.reason}", age, fault)
        for ev, _t in self.events.drain():
            if ev.mode == wire.Mode.ARMED and self.link_mismatch and not self.mode.armed:
                trans.append(self.mode.refuse(now_ns, f"arm refused: link mismatch: {self.link_mismatch}"))
                continue
            trans += self.mode.request(now_ns, ev.mode, ev.reason, age, fault, two_way, ev.pedals_at_rest)
        trans += self.mode.update(now_ns, age, fault, two_way)
        for tr in trans:
            if tr.old == tr.new:  # a refused request: published below, changes nothing
                continue
            if tr.new == wire.Mode.ARMED:
                self.arms += 1
                if self.t_sc0 is None and self.start_on_arm:
                    self.start_scenario(now_ns, meas)
                self.core.reset(meas)
                self.backend.release()
            elif tr.old == wire.Mode.ARMED:
                self.backend.safe_stop()
        if not self._core_reset:
            self.core.reset(meas)
            self._core_reset = True
        return trans

    def start_scenario(self, now_ns: int, meas: Measurement | None = None) -> None:
        """Start the scenario clock (its disturbances) and the backend now; the reference
        starts afresh at the car. The live vehicle does this at its first arming; a
        composition that starts both ends together (the simulator) calls it itself."""
        self.t_sc0 = now_ns
        self.backend.start()
        self.core.reset(meas if meas is not None else self.backend.measure())

    def control(self, now_ns: int, meas: Measurement, trans: list):
        """The speed limit, the core's step and the command the mode allows:
        (step, command, controller time [µs]). A step whose controller overran the
        period holds the previous command (as the paper's experiments do), counted."""
        F_cap = _INF
        limit = self.limit
        if limit is not None:
            self._rtt_now = (now_ns, rtt_ns := self.rtt.value_ns(now_ns))
            self.v_limit = limit.allowed(rtt_ns / 1e9)
            vx = meas.vx
            F_cap = limit.force_cap(vx, self.v_limit) if vx - vx == 0.0 else self.params.F_min
        if not (self.mode.armed and self.t_sc0 is not None):
            self.core.anchor(meas)  # the reference waits at the car: no motion is asked while it may not move
        last = self.last_fwd
        wheel = last[0].wheel if last is not None else None
        t_c = time.perf_counter_ns()
        step = self.core.step(self.u_f, meas, self.v_limit, wheel)
        ctrl_us = (time.perf_counter_ns() - t_c) / 1e3
        if step.controller_us:
            ctrl_us = float(step.controller_us)  # the controller alone, timed by the core
        self.controller_us.add(ctrl_us)
        self.last_step = step
        if step.reanchored and self.mode.armed:
            self.reanchors += 1
            if now_ns - self._last_reanchor_event >= 1_000_000_000:  # one event a second at most
                self._last_reanchor_event = now_ns
                trans.append(_Note(now_ns, self.mode.mode, step.reanchored))
        want = step.cmd
        if step.controller_us * 1000.0 > self.period_ns:
            self.overruns += 1
            if self.hold_on_overrun:
                want = self.held_cmd
                if now_ns - self._last_overrun_event >= 1_000_000_000:  # one event a second at most
                    self._last_overrun_event = now_ns
                    trans.append(_Note(now_ns, self.mode.mode, f"controller overran the period ({step.controller_us:.0f} us > "
                                                               f"{self.period_ns / 1e3:.0f} us): previous command held "
                                                               f"({self.overruns} so far)"))
        self.held_cmd = want
        cmd = self.mode.command(want, F_cap)
        F, d = cmd.F, cmd.delta
        if F - F != 0.0 or d - d != 0.0:  # not finite
            self.nonfinite += 1
            cmd = Command(F=self.params.F_min, delta=0.0)
        return step, cmd, ctrl_us

    def actuate(self, cmd: Command, fresh: bool) -> Command:
        """Send the command to the backend while ARMED, else the safe stop; what was applied."""
        if self.mode.armed:
            applied = self.backend.apply(cmd, fresh) or cmd
        else:
            self.backend.safe_stop()
            applied = cmd
        self.last_applied = applied
        return applied

    def publish_back(self, step) -> None:
        w0, w1 = step.w_f
        if w0 - w0 != 0.0 or w1 - w1 != 0.0:  # not finite
            self.nonfinite += 1
            w0 = w1 = 0.0
        last = self.last_fwd
        back = wire.BackwardWave(
            seq=self.seq_back, t_send_ns=self.clock(), w=(float(w0), float(w1)),
            echo_seq=last[0].seq if last else -1,
            echo_t_send_ns=last[0].t_send_ns if last else 0,
            echo_t_recv_ns=last[1] if last else 0, session=self.session,
            energy=self.core.energy_report(),
        )
        self.bus.publish(self._k_back, back if self.sealer is None else self._sealed(keys.BACK, back), keys.BACK)
        self.seq_back += 1
        self.back_sent += 1

    def account(self, meas: Measurement, step, t_sc: float | None) -> tuple[float, float, float]:
        """Tracking errors (e_lat, e_v, e_yaw; the core's, when it computed them) and the run's worst
        ones while ARMED."""
        e1, de1, e_lat, _, e_yaw, _ = step.errors or tracking_errors(step.ref, meas)
        e_v = de1
        if self.mode.armed and e_lat - e_lat == 0.0 and e_v - e_v == 0.0:  # finite
            # the run's worst: max(worst, |e|) as a comparison (the builtin costs ~250 ns a call on 3.11)
            if (a := abs(e_lat)) > self.max_e_lat:
                self.max_e_lat = a
            if (a := abs(e_v)) > self.max_e_v:
                self.max_e_v = a
            if self.scenario is not None and t_sc is not None:
                if (a := abs(meas.Y - self.scenario.target_y(meas.X))) > self.max_path_err:
                    self.max_path_err = a
                if (a := abs(meas.vx - self.scenario.target_speed(t_sc))) > self.max_target_speed_err:
                    self.max_target_speed_err = a
        self.pose = (meas.X, meas.Y, meas.psi)
        return e_lat, e_v, e_yaw

    def score_truth(self, now_ns: int, meas: Measurement, t_sc: float | None) -> None:
        """The estimate against the plant's exact state (position [m], heading [rad] error), the
        true distance from the scenario's path while ARMED, and the truth on ``veh/truth``."""
        import math

        tr = self._truth()
        if tr is None:
            return
        self.est_pos_err.add(math.hypot(meas.X - tr.X, meas.Y - tr.Y))
        self.est_psi_err.add(abs(math.remainder(meas.psi - tr.psi, 2.0 * math.pi)))
        if self.mode.armed and self.scenario is not None and t_sc is not None:
            self.true_max_path_err = max(self.true_max_path_err, abs(tr.Y - self.scenario.target_y(tr.X)))
        if self.ticks % self._state_every == 0:
            msg = wire.TruePose(seq=self.seq_truth, t_send_ns=self.clock(), t=(now_ns - self.t0) / 1e9,
                                X=_bounded(tr.X, 1e7), Y=_bounded(tr.Y, 1e7), psi=_bounded(tr.psi, 1e4),
                                v=_bounded(tr.vx, 1e3), r=_bounded(tr.r, 1e3))
            self.bus.publish(self.keys.pub(keys.TRUTH), msg, keys.TRUTH)
            self.seq_truth += 1

    def publish_state(self, now_ns: int, meas: Measurement, step, applied: Command, e, ctrl_us: float,
                      age: int | None, t_sc: float | None) -> None:
        ref, x_f, cmd = step.ref, step.x_f, step.cmd
        # Telemetry must encode: ``float(x) if -1e6 < x < 1e6 else 0.0`` ("clean": a non-finite or
        # huge diagnostic becomes 0, NaN compares false; the command path has its own check, this is
        # only what is shown), and ``bounded(x, lim)``: clamped into the wire's bound, 0 if not
        # finite (`_bounded`). Both written out field by field: a helper's call a field would cost
        # a tenth of a simulated period's Python calls, a comprehension twice the bytecodes.
        lim = 1e9
        st = wire.VehicleState(
            seq=self.seq_state, t_send_ns=self.clock(), t=(now_ns - self.t0) / 1e9,
            x=meas.X, y=meas.Y, yaw=meas.psi, v=meas.vx, yaw_rate=meas.r, vy=meas.vy,
            F_cmd=float(x) if -1e6 < (x := cmd.F) < 1e6 else 0.0,  # clean
            delta_cmd=float(x) if -1e6 < (x := cmd.delta) < 1e6 else 0.0,
            F_applied=float(x) if -1e6 < (x := applied.F) < 1e6 else 0.0,
            delta_applied=float(x) if -1e6 < (x := applied.delta) < 1e6 else 0.0,
            v_ref=float(x) if -1e6 < (x := ref.v_xd) < 1e6 else 0.0,
            x_ref=float(x) if -1e6 < (x := ref.X_d) < 1e6 else 0.0,
            y_ref=float(x) if -1e6 < (x := ref.Y_d) < 1e6 else 0.0,
            e_lat=float(x) if -1e6 < (x := e[0]) < 1e6 else 0.0,
            e_v=float(x) if -1e6 < (x := e[1]) < 1e6 else 0.0,
            e_yaw=float(x) if -1e6 < (x := e[2]) < 1e6 else 0.0,
            controller_us=lim if ctrl_us > lim else ctrl_us, mode=self.mode.mode,  # min(ctrl_us, 1e9)
            # A wave that arrived after this period's clock reading has age < 0: it is fresh.
            link_age_ms=-1.0 if age is None else (0.0 if age < 0 else (lim if (x := age / 1e6) > lim else x)),
            t_scenario=-1.0 if t_sc is None else t_sc,
            # The dashboard's extra fields: desired yaw, the decoded x_f, the follower's energy out
            # and power x_f . y_f (equ:wvdecode), the forward delay estimate (bounded).
            yaw_ref=float(x) if -1e4 <= (x := ref.psi_d) <= 1e4 else _bounded(x, 1e4),
            F_f=float(x) if -1e6 <= (x := x_f[0]) <= 1e6 else _bounded(x, 1e6),
            ddelta_f=float(x) if -1e3 <= (x := x_f[1]) <= 1e3 else _bounded(x, 1e3),
            E_out=float(x) if -1e12 <= (x := self.core.energy_out()) <= 1e12 else _bounded(x, 1e12),
            P_out=float(x) if -lim <= (x := x_f[0] * step.y_f[0] + x_f[1] * step.y_f[1]) <= lim else _bounded(x, lim),
            # max(-1.0, bounded(delay, 1e9))
            delay_fwd_ms=(-1.0 if x < -1.0 else float(x)) if -lim <= (x := self.last_delay_fwd_ms) <= lim else
            max(-1.0, _bounded(x, lim)),
            session=self.session,
            v_limit=(float(x) if -1e6 < (x := self.v_limit) < 1e6 else 0.0) if self.limit is not None else 0.0,
            rtt_ms=self._rtt_ns(now_ns) / 1e6 if self.rtt.measured() else -1.0,
            overruns_held=self.overruns if self.hold_on_overrun else 0, arms=self.arms,
        )
        est = self.estimation
        if est is not None and est.last_diag is not None:
            st.estimate = "dead_reckoning" if est.dead_reckoning or not est.has_pose else "fused"
            st.est_pos_std_m = min(est.last_diag.position_std_m, 1e9)
        self.bus.publish(self._k_state, st if self.sealer is None else self._sealed(keys.STATE, st), keys.STATE)
        self.seq_state += 1
        self.state_sent += 1
        self.last_state = st
        if self.trace is not None and len(self.trace) < TRACE_MAX_ROWS:
            self.trace.append((st.t_send_ns, st.x, st.y, st.yaw, st.v, st.yaw_rate, st.v_ref, st.v_limit,
                               st.e_lat, st.mode.value))

    def _rtt_ns(self, now_ns: int) -> int:
        """The round trip [ns] in force at ``now_ns``: the one this period's control read, if it read one."""
        t, v = self._rtt_now
        return v if t == now_ns else self.rtt.value_ns(now_ns)

    def publish_events(self, trans: list) -> None:
        for tr in trans:
            if isinstance(tr, _Note):
                self.notes.append({"t": round((tr.t_ns - self.t0) / 1e9, 3), "reason": tr.reason})
                self.publish_event(tr.mode, tr.reason, tr.t_ns, record=None)
            else:
                self.publish_event(tr.new, tr.reason, tr.t_ns, record=tr.old != tr.new)

    def publish_event(self, mode: wire.Mode, reason: str, t_ns: int | None = None, record: bool | None = True) -> None:
        """Publish a mode event (``record``: True a transition, kept for the summary;
        False a refusal, in ``refusals``; None a note in the current mode, kept by the caller).
        Thread-safe (the camera supervisor publishes its notices from its own thread)."""
        with self._event_lock:
            ev = wire.ModeEvent(seq=self.seq_event, t_send_ns=self.clock(), origin="vehicle", mode=mode, reason=reason[:256])
            self.seq_event += 1
            entry = {"t": round(((t_ns or self.clock()) - self.t0) / 1e9, 3), "mode": mode.value, "reason": reason}
            if record is not None:
                (self.transitions if record else self.refusals).append(entry)
            self.bus.publish(self.keys.pub(keys.VEH_EVENT), self._sealed(keys.VEH_EVENT, ev), keys.VEH_EVENT)

    def _sealed(self, stream, msg):
        """``msg`` as published: itself, or sealed (drive key, this session, the echo of the newest
        authenticated forward wave's operator-clock send time; 0 before one)."""
        if self.sealer is None:
            return msg
        last = self.last_fwd
        with self._seal_lock:  # one sequence for every stream, and the camera supervisor publishes events too
            return self.sealer.seal(stream.suffix, wire.encode(msg), msg.t_send_ns, session=self.session,
                                    echo_ns=last[0].t_send_ns if last is not None else 0)

    def camera_notice(self, reason: str) -> None:
        """A camera fault or restart: printed, published as a note in the current mode (the HUD and
        the dashboard show it), kept for the summary. Never a mode change: video is not a control dependency."""
        print(f"wavedrive vehicle: {reason}", file=sys.stderr, flush=True)
        self.camera_notes.append({"t": round((self.clock() - self.t0) / 1e9, 3), "reason": reason})
        self.publish_event(self.mode.mode, reason, record=None)

    def summary(self) -> dict:
        d = {
            "ticks": self.ticks,
            "mode": self.mode.mode.value,
            "control_msgs_received": self.fwd.accepted,
            "control_msgs_used": self.fwd_used,
            "control_msgs_stale": self.fwd.stale,
            "back_msgs_sent": self.back_sent,
            "state_msgs_sent": self.state_sent,
            "frames_sent": self.frames_sent,
            "nonfinite_commands": self.nonfinite,
            "rejected": self.rejects.as_dict(),
            "rejected_last": self.rejects.last_as_dict(),  # what each count was for: its last detail
            "rejected_total": self.rejects.total(),
            "max_tracking_lateral_error_m": round(self.max_e_lat, 4),
            "max_tracking_speed_error_kmh": round(self.max_e_v * 3.6, 4),
            "scenario_start_s": None if self.t_sc0 is None else round((self.t_sc0 - self.t0) / 1e9, 4),
            "scenario_s": None if self.t_sc0 is None or self.last_state is None
            else round(self.last_state.t - (self.t_sc0 - self.t0) / 1e9, 3),
            "clock_offset_ms": round(self.sync.offset_ns / 1e6, 4),
            "transitions": self.transitions,
            "refusals": self.refusals[-20:],
            "reanchors": self.reanchors,
            "overruns_held": self.overruns if self.hold_on_overrun else 0,
            "controller_overruns": self.overruns,
            "link": self.link.describe(),
            "link_refused": self.link_refused,
            "notes": self.notes[-20:],
            "v_ref_capped_periods": self.core.traj.capped_v,
            "sensors": self.cfg.sensors.preset,
            "estimate": None if self.estimation is None else {"poses_lost": self.estimation.poses_lost,
                                                              "pose_ext_received": self.poses_received,
                                                              "pose_ext_refused": self.poses_refused,
                                                              "fault": self.estimation.fault(),
                                                              **self.estimation.counters()},
            "auth": self.verifier is not None,
            "auth_rejected": dict(self.verifier.counts) if self.verifier is not None else {},
            "auth_accepted": self.verifier.accepted if self.verifier is not None else 0,
            "auth_max_age_ms": round(self.verifier.freshness.limit_ns(self.clock()) / 1e6, 1) if self.verifier else None,
            "auth_echo_age_ms_max": round(self.verifier.freshness.max_age_seen_ns / 1e6, 1) if self.verifier else None,
            "auth_last_too_old_ms": [round(x / 1e6, 1) for x in self.verifier.last_too_old]
            if self.verifier is not None and self.verifier.last_too_old else None,
            "session": f"{self.session:016x}",
            "telemetry_sealed": self.sealer is not None,
            "energy_resets": self.energy_resets,
        }
        d.update(self.controller_us.summary("controller_us", digits=1))
        d.update(self.delay_fwd_ms.summary("delay_fwd_ms"))
        d.update(self.delay_fwd_raw_ms.summary("delay_fwd_raw_ms"))
        if self._truth is not None and self.est_pos_err.values:
            for name, smp in (("est_pos_err", self.est_pos_err), ("est_psi_err", self.est_psi_err)):
                unit = "m" if name == "est_pos_err" else "rad"
                for q in (50, 95):
                    d[f"{name}_p{q}_{unit}"] = round(smp.pct(q), 5)
                d[f"{name}_max_{unit}"] = round(smp.max(), 5)
            if self.scenario is not None and self.scenario.scored:
                d["true_max_lateral_error_m"] = round(self.true_max_path_err, 4)
        if self.scenario is not None and self.scenario.scored:
            # The deterministic simulator's definitions: distance from the scenario's
            # target path, and speed against the scenario's target speed.
            d["max_lateral_error_m"] = round(self.max_path_err, 4)
            d["max_speed_error_kmh"] = round(self.max_target_speed_err * 3.6, 4)
        else:
            d["max_lateral_error_m"] = d["max_tracking_lateral_error_m"]
            d["max_speed_error_kmh"] = d["max_tracking_speed_error_kmh"]
        if self.last_state is not None:
            s = self.last_state
            d["final"] = {"t": round(s.t, 3), "x": s.x, "y": s.y, "yaw": s.yaw, "v": s.v}
        return d

    def write_trace(self, path: str) -> int:
        """Write the collected states as CSV (`TRACE_COLUMNS`); returns the rows written."""
        import csv

        rows = self.trace or []
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(TRACE_COLUMNS)
            w.writerows(rows)
        return len(rows)

    def close(self) -> None:
        for s in self._subs:
            try:
                s.close()
            except Exception:
                pass


#: Columns of ``--trace``: the vehicle's monotonic clock at send [ns], pose [m, m, rad],
#: speed [m/s], yaw rate [rad/s], desired speed and speed limit [m/s], cross-track error [m], mode.
TRACE_COLUMNS = ("t_ns", "x", "y", "yaw", "v", "yaw_rate", "v_ref", "v_limit", "e_lat", "mode")
#: At most this many rows are kept (an hour at 50 Hz).
TRACE_MAX_ROWS = 180_000


def reset_energy(core) -> None:
    """Zero the wave channels' energy counters of a core (a direct core has none)."""
    for ch in (getattr(core, "ch1", None), getattr(core, "ch2", None)):
        if ch is not None:
            ch.reset_energy()


def _bounded(x: float, lim: float) -> float:
    """A finite value clamped into a wire bound (so the message always decodes); 0 if not finite."""
    if -lim <= x <= lim:
        return float(x)
    return 0.0 if x - x != 0.0 else (lim if x > 0.0 else -lim)


# --- the shell -------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    config.add_common_arguments(p)
    p.add_argument("--backend", choices=("sim", "vesc", "vesc-emulator"), help="actuator backend (overrides vehicle.backend)")
    p.add_argument("--serial", metavar="PORT", help="vesc backend: the VESC's serial device (overrides vesc.port)")
    p.add_argument("--preset", choices=("full", "scale"), help="vehicle parameters (overrides vehicle.preset)")
    p.add_argument("--controller", metavar="NAME", help="tracking controller (overrides controller.name)")
    p.add_argument("--scenario", metavar="NAME", help="scenario: its road for the synthetic camera, its start and disturbances for the "
                                                      "sim plant (overrides vehicle.scenario)")
    p.add_argument("--speed", type=float, metavar="KMH", help="scenario speed [km/h] (overrides vehicle.speed_kmh)")
    config.add_lateral_argument(p)
    p.add_argument("--no-camera", action="store_true", help="do not stream camera frames")
    p.add_argument("--camera-source", metavar="SRC", help="OpenCV VideoCapture device index or URL (overrides camera.source)")
    p.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S seconds (0: run until SIGTERM/SIGINT)")
    p.add_argument("--summary", metavar="FILE", help="write a JSON summary here at exit ('-': stdout)")
    p.add_argument("--trace", metavar="FILE.csv", help="write every state sent (pose, speed, yaw rate, desired speed, "
                   "speed limit, tracking error, mode) to this CSV at exit")
    p.add_argument("--initial-speed", type=float, default=None, metavar="M/S", help="sim backend: start driving straight at this speed")
    config.add_sensors_argument(p)
    config.add_plant_argument(p)
    p.add_argument("--insecure-no-auth", action="store_true",
                   help="backend vesc: drive a real car without command authentication ([safety] key_file unset); "
                        "anyone on the Zenoh network could then drive it. Never on a car that can hurt anyone")
    p.add_argument("--safe-stop", action="store_true", help="one shot: put the actuators in their safe state (brake, servo centred) and "
                                                            "exit; no Zenoh session (systemd runs this after the service stops or fails)")


def config_from_args(args: argparse.Namespace) -> config.Config:
    cfg = config.from_args(args)
    patch: dict = {"vehicle": {}, "camera": {}, "controller": {}, "vesc": {}}
    if args.backend:
        patch["vehicle"]["backend"] = args.backend
    if args.serial:
        patch["vesc"]["port"] = args.serial
    if args.preset:
        patch["vehicle"]["preset"] = args.preset
    if args.scenario:
        patch["vehicle"]["scenario"] = args.scenario
    if args.speed is not None:
        patch["vehicle"]["speed_kmh"] = args.speed
    if args.controller:
        patch["controller"]["name"] = args.controller
    if args.no_camera:
        patch["camera"]["enabled"] = False
    if args.camera_source is not None:
        patch["camera"]["source"] = args.camera_source
    patch.update(config.lateral_overrides(args))
    if getattr(args, "sensors", None):
        patch["sensors"] = {"preset": args.sensors}
    patch.update(config.plant_overrides(args))
    return config.merge(cfg, patch, source="command line")


def load_scenario(cfg: config.Config):
    """The configured scenario, or None if the name is not a known scenario."""
    try:
        from wavedrive.common.scenario import build
    except ImportError:
        return None
    try:
        return build(cfg.vehicle.scenario, cfg.vehicle.speed_kmh)
    except ValueError:
        return None


def make_core(cfg: config.Config, params, timer=time.perf_counter_ns, controller_options: dict | None = None):
    """The vehicle's core for ``cfg``: a `VehicleCore` (``timer``: the controller's step
    timer, None: not timed; impedances from ``[link]``), or with ``[controller] name =
    "direct"`` the direct-teleoperation `DirectCore`."""
    from wavedrive.common.link import LinkParams
    from wavedrive.vehicle.core import DirectCore, VehicleCore

    dt = 1.0 / cfg.vehicle.rate_hz
    if cfg.controller.name == "direct":
        return DirectCore(params, dt)
    pas = cfg.passivity if cfg.passivity.strategy != "none" else None
    link = LinkParams.of(cfg.link, params, cfg.passivity.strategy, cfg.vehicle.rate_hz)
    return VehicleCore(params, controller_name=cfg.controller.name, dt=dt, k=link.k, timer=timer, passivity=pas,
                       controller_options=controller_options, wheel_return_s=cfg.vehicle.wheel_return_s,
                       lateral_channel=link.lateral_channel)


def start_camera(cfg: config.Config, node: VehicleNode, summary_dir: str):
    """The camera process under its supervisor (started; restarted with a back-off when it dies)."""
    from wavedrive.vehicle.camera_process import CameraSupervisor

    sup = CameraSupervisor(cfg, node.session, node.camera_notice, summary_dir)
    sup.start()
    return sup


def watch_video(node: VehicleNode, bus) -> dict:
    """Subscribe to the camera's `wire.VideoStatus` (its own process publishes it): the newest
    status of each camera process (by pid), for the summary's counts. Not per-period work."""
    seen: dict[int, wire.VideoStatus] = {}

    def on_status(key: str, payload, t_recv_ns: int) -> None:
        msg = wire.accept(payload, wire.VideoStatus)
        if isinstance(msg, wire.VideoStatus):
            seen[msg.pid] = msg

    node._subs.append(bus.subscribe(node.keys.pub(keys.VIDEO_STATUS), on_status))
    return seen


def camera_summary_of(camera, final: dict | None, seen: dict, notes: list) -> dict:
    """The vehicle summary's camera keys: starts, exits, the rate changes of every camera process
    (the last one's own summary, the statuses of those that died), its CPU per frame."""
    final = final or {}
    last_pid = final.get("pid")
    died = sum(st.changes for pid, st in seen.items() if pid != last_pid)
    died_frames = sum(st.frames for pid, st in seen.items() if pid != last_pid)
    out = {
        "frames_sent": died_frames + int(final.get("frames_sent") or 0),
        "camera_process": True,
        "camera_starts": camera.starts,
        "camera_exits": camera.exits,
        "camera_notes": notes[-20:],
        "camera_rate_changes": died + int(final.get("rate_changes", 0)),
        "camera_frames_sent": final.get("frames_sent"),
        "camera_failed": final.get("frames_failed"),
        "camera_cpu_ms_per_frame": final.get("cpu_ms_per_frame"),
        "camera_keyframes_requested": final.get("keyframes_requested"),
        "camera_encoder_reopens": final.get("encoder_reopens"),
        "camera_feedback_rejected": final.get("feedback_rejected"),
        "camera_codec": final.get("codec"),
        "camera_bitrate_bps": final.get("bitrate_bps"),
        "camera_rung": final.get("rung"),
        "camera_changes": final.get("changes", []),
    }
    for k in ("encode_ms_p50", "encode_ms_p99", "encode_ms_max", "grab_ms_p50", "grab_ms_p99"):
        out["camera_" + k] = final.get(k)
    return out


def make_verifier(cfg: config.Config, session: int):
    """The command verifier for ``[safety]`` (None: authentication off).
    Raises `auth.KeyFileError` naming the file for a bad or exposed key."""
    from wavedrive.common.runtime import auth

    sc = cfg.safety
    if not sc.key_file:
        return None
    drive = auth.load_key(sc.key_file, "safety.key_file")
    estop = auth.load_key(sc.estop_key_file, "safety.estop_key_file") if sc.estop_key_file else None
    return auth.vehicle_verifier(cfg.vehicle_id, session, sc.max_age_s, drive, estop,
                                 streams=(keys.FWD.suffix, keys.OP_EVENT.suffix, keys.ESTOP.suffix),
                                 drive_only=(keys.POSE_EXT.suffix,),
                                 floor_s=sc.max_age_floor_s, ceiling_s=sc.max_age_ceiling_s)


#: Backends that drive real actuators: they refuse to start without a command key.
REAL_ACTUATORS = ("vesc",)


class InsecureStart(ValueError):
    """A real actuator backend asked to start without command authentication."""


def check_auth(cfg: config.Config, insecure_no_auth: bool) -> None:
    """A real car (`REAL_ACTUATORS`) needs ``[safety] key_file`` unless ``--insecure-no-auth``:
    `InsecureStart` says so, naming the key. The simulator and the emulator keep running
    without one (a warning), as a lab on one machine does."""
    if cfg.vehicle.backend in REAL_ACTUATORS and not cfg.safety.key_file and not insecure_no_auth:
        raise InsecureStart(f"backend {cfg.vehicle.backend!r} drives a real car: refusing to start without command "
                            f"authentication; set [safety] key_file (write one with `wavedrive keygen FILE`, the same file "
                            f"on the operator), or pass --insecure-no-auth to drive it unauthenticated")


def main(cfg: config.Config, *, duration_s: float = 0.0, summary_path: str | None = None, trace_path: str | None = None,
         initial_speed: float | None = None, stop: bus_mod.StopFlag | None = None, insecure_no_auth: bool = False) -> int:
    from wavedrive.common.params import preset
    from wavedrive.vehicle.backend import make_backend

    check_auth(cfg, insecure_no_auth)
    params = preset(cfg.vehicle.preset)
    session = secrets.randbits(63) or 1
    verifier = make_verifier(cfg, session)  # key-file errors stop the start-up here
    sealer = None
    if verifier is not None:
        from wavedrive.common.runtime import auth

        # the telemetry's sequence starts at the wall clock in microseconds, above any earlier run's
        sealer = auth.Sealer(auth.load_key(cfg.safety.key_file, "safety.key_file"), cfg.vehicle_id,
                             seq0=time.time_ns() // 1000)
    if verifier is None:
        print("wavedrive vehicle: WARNING: command authentication is OFF ([safety] key_file not set);"
              " anyone on this Zenoh network can drive the car", file=sys.stderr, flush=True)
    stop = stop or bus_mod.StopFlag()
    notifier = sdnotify.Notifier()
    clock = time.monotonic_ns
    scenario = load_scenario(cfg)
    kwargs: dict = {}
    if cfg.vehicle.backend == "sim":
        v0 = initial_speed
        if v0 is None and scenario is not None and cfg.vehicle.scenario_plant:
            v0 = scenario.v0
        if v0:
            kwargs["state"] = (0.0, 0.0, 0.0, float(v0), 0.0, 0.0, 0.0)
        kwargs["paused"] = scenario is not None and cfg.vehicle.scenario_plant
        kwargs["clock"] = clock
        from wavedrive.vehicle import estimation

        x0 = Measurement(*kwargs.get("state", (0.0,) * 7))
        kwargs["sensors"], kwargs["estimation"] = estimation.make(cfg.sensors, params, x0=x0, seed=cfg.netem.seed)
        kwargs["plant"] = cfg.plant.build(params, kwargs.get("state"), cfg.netem.seed, 1.0 / cfg.vehicle.rate_hz)
    elif cfg.vehicle.backend in ("vesc", "vesc-emulator"):
        kwargs["cfg"] = cfg.vesc
        if not cfg.sensors.ideal:
            from wavedrive.vehicle import estimation

            if cfg.vehicle.backend == "vesc" and cfg.sensors.pose_source == "model":
                # a real car has no simulated pose source: its pose, if any, comes over Zenoh
                cfg = config.merge(cfg, {"sensors": {"pose_source": "zenoh"}}, source="backend vesc")
            model_cfg, est_cfg = estimation.split(cfg.sensors, params)
            kwargs["estimation"] = estimation.Estimation(params, est_cfg, cfg.sensors.estimator_config(),
                                                         divergence_fault=cfg.sensors.divergence_fault)
            if cfg.vehicle.backend == "vesc-emulator":
                kwargs["sensors"], kwargs["sensor_seed"] = model_cfg, cfg.sensors.seed_for(cfg.netem.seed)
    backend = make_backend(cfg.vehicle.backend, params, **kwargs)
    core = make_core(cfg, params)
    period_ns = int(round(1e9 / cfg.vehicle.rate_hz))
    period_err = Samples()
    late_ticks: list[tuple[int, float]] = []
    overruns = 0
    camera = None
    camera_summary = None
    video_seen: dict = {}
    import tempfile

    camera_dir = tempfile.TemporaryDirectory(prefix="wavedrive-camera-")
    node = None
    try:
        with bus_mod.ZenohBus(cfg.network, clock=clock) as bus:
            node = VehicleNode(cfg, bus, backend, core, params, clock,
                               scenario=scenario if cfg.vehicle.scenario_plant else None,
                               verifier=verifier, session=session, hold_on_overrun=True, sealer=sealer)
            if trace_path:
                node.trace = []
            node.publish_event(node.mode.mode, "boot")
            if cfg.camera.enabled:
                video_seen = watch_video(node, bus)
                camera = start_camera(cfg, node, camera_dir.name)
            notifier.ready(f"vehicle {cfg.vehicle_id} {cfg.vehicle.backend}")
            wd_every = max(1, int((notifier.watchdog_interval_s() or 0.5) * cfg.vehicle.rate_hz / 2))
            t_end = clock() + int(duration_s * 1e9) if duration_s > 0 else None
            next_t = clock()
            while not stop.is_set():
                now = clock()
                if now < next_t:
                    time.sleep((next_t - now) / 1e9)
                    now = clock()
                err_ms = (now - next_t) / 1e6
                if node.ticks >= WARMUP_TICKS:
                    period_err.add(err_ms)
                if err_ms > 2.0 and len(late_ticks) < 20:
                    late_ticks.append((node.ticks, round(err_ms, 2)))
                try:
                    node.tick(now)
                except Exception as e:  # a bug in one period must brake the car, not kill the loop
                    backend.safe_stop()
                    print(f"wavedrive vehicle: period failed: {e!r}", file=sys.stderr)
                next_t += period_ns
                late = clock() - next_t
                if late > period_ns:  # overran by more than a period: re-phase, do not burst
                    overruns += 1
                    next_t += (late // period_ns + 1) * period_ns
                if node.ticks % wd_every == 0:
                    notifier.watchdog()
                if t_end is not None and now >= t_end:
                    break
            notifier.stopping()
            backend.safe_stop()
            node.publish_event(wire.Mode.STOPPED if node.mode.mode == wire.Mode.ARMED else node.mode.mode, "shutdown")
            if camera is not None:
                camera_summary = camera.stop()
            node.close()
    finally:
        try:
            backend.close()
        except Exception:
            pass
        if camera is not None and camera.is_alive():
            camera.stop()
        camera_dir.cleanup()
    if node is not None:
        summ = node.summary()
        if cfg.vehicle.backend == "sim":
            summ["plant"] = backend.plant.model
        summ.update(period_err.summary("loop_period_error_ms"))
        summ["loop_overruns"] = overruns
        summ["loop_late_ticks"] = late_ticks  # (tick, ms late) of the first periods more than 2 ms late
        summ["loop_warmup_ticks"] = WARMUP_TICKS
        summ["rss_mb"] = round(rss_mb(), 1)
        if camera is not None:
            summ.update(camera_summary_of(camera, camera_summary, video_seen, node.camera_notes))
        if trace_path:
            summ["trace_rows"] = node.write_trace(trace_path)
        if summary_path:
            write_summary(summary_path, summ)
    return 0


def safe_stop_once(cfg: config.Config) -> int:
    """`wavedrive vehicle --safe-stop`: open the configured actuator backend,
    call its ``safe_stop()`` (brake, servo centred), close it, exit.

    systemd runs it after the vehicle service has stopped for any reason
    (``ExecStopPost=``, so also after a crash or a watchdog kill, before the
    restart) and once more when the service has failed for good
    (``OnFailure=wavedrive-vehicle-safe.service``). No Zenoh session is
    opened: it must work with the network down. Returns 0 when the safe
    state was commanded, 1 when the backend could not be opened.
    """
    from wavedrive.common.params import preset
    from wavedrive.vehicle.backend import make_backend

    name = cfg.vehicle.backend
    if name == "sim":  # nothing to command: not even the plant is built (it loads the compiled kernels)
        print("wavedrive vehicle --safe-stop: backend 'sim' drives no hardware; nothing to stop", flush=True)
        return 0
    try:
        backend = make_backend(name, preset(cfg.vehicle.preset))
    except Exception as e:  # a missing port, a missing build: say so, and let systemd record the failure
        print(f"wavedrive vehicle --safe-stop: cannot open backend {name!r}: {e}", file=sys.stderr)
        return 1
    try:
        backend.safe_stop()
    finally:
        backend.close()
    print(f"wavedrive vehicle --safe-stop: backend {name!r}: brake applied, steering centred", flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    try:
        cfg = config_from_args(args)
    except config.ConfigError as e:
        print(f"wavedrive vehicle: {e}", file=sys.stderr)
        return 2
    if args.safe_stop:
        return safe_stop_once(cfg)
    stop = bus_mod.StopFlag()
    bus_mod.install_signal_handlers(stop)
    try:
        return main(cfg, duration_s=args.duration, summary_path=args.summary, initial_speed=args.initial_speed, stop=stop,
                    trace_path=args.trace, insecure_no_auth=args.insecure_no_auth)
    except ValueError as e:
        print(f"wavedrive vehicle: {e}", file=sys.stderr)
        return 2
