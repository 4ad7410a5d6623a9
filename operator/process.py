"""`wavedrive operator`: input device, wave leader, camera view and HUD.

The loop runs at 50 Hz on absolute monotonic deadlines; between deadlines it
sleeps on the camera subscription, so a frame is decoded and shown as soon as
it arrives (capture-to-display latency is not quantised by the control period).
Every frame is decoded in arrival order (H.264 or JPEG, `wavedrive.operator.video`),
the newest young enough is shown, and receiver reports and key-frame requests go
back to the camera on ``op/video`` (`OperatorNode.send_video_feedback`).

Per period: newest backward wave w_l (clock sync from its echo fields) ->
input device x_l (zero until the pedals have been seen at rest) ->
`OperatorCore.step(x_l, w_l)` -> (u_l, y_l) -> publish the forward wave.

`OperatorNode` is the logic (bus, core, device and clock injected);
`main(cfg, ...)` is the shell. ``--calibrate`` runs `calibrate.run`.
"""

from __future__ import annotations

import argparse
import math
import secrets
import sys
import threading
import time
from math import isfinite
from typing import Callable

from wavedrive.common.runtime import bus as bus_mod
from wavedrive.common.runtime import config, keys, sdnotify, wire
from wavedrive.common.runtime.clocksync import ClockSync
from wavedrive.common.signals import Measurement
from wavedrive.common.stats import Samples, write_summary
from wavedrive.operator.inputs import Reading, seen_speed

#: Round trips measured before the scripted driver sets its preview from their median.
RTT_SAMPLES_FOR_DRIVER = 25


#: Read once: an enum member looked up on its class is a descriptor call (slow on Python 3.11).
_ARMED = wire.Mode.ARMED
#: Read once for the per-period code (a module global instead of a global and an attribute).
_ForwardWave = wire.ForwardWave
_FWD = keys.FWD

class OperatorNode:
    """One operator station: `tick(now_ns)` once per period, `on_frame` for camera frames."""

    def __init__(self, cfg: config.Config, bus, core, device, clock: Callable[[], int] = time.monotonic_ns,
                 decode_frames: bool = True, sealer=None, params=None, window_keys=None,
                 start_on_heard: bool = True, telemetry=None, session: int = 0) -> None:
        """``params``: the `VehicleParams` the operator assumes (pedal and steering-rate
        limits; default: the ``[operator] preset``). ``window_keys``: the window's
        `KeyState` (Enter arms and Space e-stops whatever the device), or None.
        ``start_on_heard``: the drive clock starts on the first backward wave (live);
        False: the composition calls `start_drive`. ``telemetry``: an
        `auth.TelemetryVerifier` (with a key): the vehicle's backward waves, state and
        events are used only when authentic, fresh and not replayed (the others are
        counted under their key), so the operator never arms over a link it cannot
        authenticate. ``session``: this operator's session id, sent in every forward wave."""
        from wavedrive.common.link import LinkParams
        from wavedrive.common.params import preset
        from wavedrive.operator.safety import OperatorSafety

        self.cfg, self.bus, self.core, self.device, self.clock = cfg, bus, core, device, clock
        self.params = params or preset(cfg.operator.preset)
        self.start_on_heard = start_on_heard
        self.heard_at: int | None = None
        self.last_x_l: tuple[float, float] = (0.0, 0.0)
        self.link = LinkParams(core.ch1.k, core.ch2.k, 1.0 / cfg.operator.rate_hz, cfg.passivity.strategy,
                               core.lateral_channel) if not core.direct else None
        self.link_spec = wire.LinkSpec.of(self.link) if self.link is not None else None
        self.window_keys = window_keys
        self.input_rejected = 0
        self.period_s = 1.0 / cfg.operator.rate_hz
        self.sealer = sealer  # a wavedrive.common.runtime.auth.Sealer, or None (authentication off)
        # A scripted driver (a device that leads the wave channel itself) arms once at its start.
        self.safety = OperatorSafety(auto_arm=device.leads,
                                     rest_tolerance=cfg.operator.mapping.pedal_rest_tolerance)
        self.fwd_suppressed = 0
        self.keys = cfg.keys()
        self._k_fwd, self._k_input = self.keys.pub(keys.FWD), self.keys.pub(keys.INPUT)
        self._publish = bus.publish  # the bound method, once (the bus is the node's for its life)
        self.rejects = wire.RejectCounter()
        self._lock = threading.Lock()
        self.telemetry = telemetry
        self.session = session
        self.veh_session: int | None = None  # the vehicle session of the backward waves in use
        self.energy_resets = 0
        # With a verifier the strict sequence check is its job (per vehicle session)
        self.back = bus_mod.MessageSlot(wire.BackwardWave, self.rejects, self._lock, seq_filter=telemetry is None)
        self.state = bus_mod.MessageSlot(wire.VehicleState, self.rejects, self._lock, seq_filter=telemetry is None)
        from wavedrive.operator.video import FrameQueue, VideoReceiver

        self.camera = FrameQueue(self.rejects, self._lock)
        self.video = VideoReceiver(cfg.camera, decode=decode_frames)
        self.video_status = bus_mod.MessageSlot(wire.VideoStatus, self.rejects, self._lock)
        self.events = bus_mod.MessageQueue(wire.ModeEvent, self.rejects, self._lock)
        self._subs = [
            bus.subscribe(self.keys.sub(keys.BACK), self._gate(keys.BACK, self.back)),
            bus.subscribe(self.keys.sub(keys.STATE), self._gate(keys.STATE, self.state)),
            bus.subscribe(self.keys.sub(keys.CAMERA), self.camera),
            bus.subscribe(self.keys.sub(keys.VEH_EVENT), self._gate(keys.VEH_EVENT, self.events)),
            bus.subscribe(self.keys.sub(keys.VIDEO_STATUS), self.video_status),
        ]
        self._k_video = self.keys.pub(keys.VIDEO_FB)
        self.decode_frames = decode_frames
        self.sync = ClockSync()
        # Before the first backward wave: the waves of a vehicle at the scenario's
        # start (the deterministic simulator's initial condition), else zeros.
        y0 = device.initial_outputs()
        self.y_l: tuple[float, float] = (float(y0[0]), float(y0[1]))
        w0 = core.steady_waves(y0)
        self.w_l: tuple[float, float] = (float(w0[0]), float(w0[1]))
        self.last_back: tuple[wire.BackwardWave, int] | None = None
        self.vehicle_arms: int | None = None  # the newest state's arm count (None: no state yet)
        self._last_echo = -1
        self.t_start: int | None = None  # first backward wave: the drive starts
        self.t_prev: int | None = None
        self.seq = 0
        self.seq_event = 0
        self.sent = 0
        self.sent_heard = 0  # sent after the vehicle was first heard (it was subscribed then)
        self.ticks = 0
        self.frames_decoded = 0
        self.frames_invalid = 0
        self.delay_fwd = Samples()
        self.delay_back = Samples()
        self.delay_fwd_raw = Samples()
        self.delay_back_raw = Samples()
        self.camera_ms = Samples()
        self.camera_raw_ms = Samples()
        self.camera_pose_ms = Samples()
        self.frames_shown = 0
        self._first_shown: int | None = None
        self._last_shown: int | None = None
        self.mode = "?"
        self._state_mode = None  # the wire.Mode behind self.mode when the state set it
        self.reading = None
        self.frame_img = None
        self.frame_msg: wire.CameraFrame | None = None  # the frame shown (its car state at capture)
        self._warped = False  # the frame shown was re-projected to the predicted pose (warp)
        self.frames_warped = 0
        self.frame_age_ms: float | None = None
        self.events_seen: list[dict] = []
        self.requests_sent: list[dict] = []
        self.last_notice = ""
        self.armed_seen = False
        self._rtt_seen: list[float] = []
        self.sync_at: int | None = None  # local time of the newest clock-sync exchange [ns]
        self.predictive = None  # a wavedrive.operator.predictive.Predictive when [operator] predictive is on
        if cfg.operator.predictive != "off" and not core.direct:
            from wavedrive.operator.predictive import Predictive

            self.predictive = Predictive(self.params, cfg.operator.predictive, self.period_s,
                                         _predictor_params(cfg), k=(core.ch1.k, core.ch2.k),
                                         lateral=cfg.link.lateral_channel)

    def _gate(self, stream, handler):
        if self.telemetry is None:
            return handler
        from wavedrive.common.runtime.auth import AuthGate

        return AuthGate(self.telemetry, stream.suffix, handler, self.rejects, self._lock)

    # --- per period -------------------------------------------------------------

    def on_backward(self, msg: wire.BackwardWave, t_recv: int) -> None:
        if msg.session != self.veh_session:
            if self.veh_session is not None:
                # a restarted vehicle counts its energy from zero: so must we (see ForwardWave.session)
                for ch in (getattr(self.core, "ch1", None), getattr(self.core, "ch2", None)):
                    if ch is not None:
                        ch.reset_energy()
                self.energy_resets += 1
                self.last_notice = f"vehicle session changed ({self.veh_session:x} -> {msg.session:x}): energy counters reset"
            self.veh_session = msg.session
        self.w_l = (float(msg.w[0]), float(msg.w[1]))
        self.core.take_energy(msg.energy)  # the follower's counters, for the passivity check
        self.last_back = (msg, t_recv)
        if msg.echo_seq >= 0 and msg.echo_t_send_ns:
            ex = self.sync.add(msg.echo_t_send_ns, msg.echo_t_recv_ns, msg.t_send_ns, t_recv)
            if ex is not None:
                self.sync_at = t_recv
                if msg.echo_seq != self._last_echo:
                    self.delay_fwd.add(ex.forward_ns / 1e6)
                    self.delay_fwd_raw.add((msg.echo_t_recv_ns - msg.echo_t_send_ns) / 1e6)
                    self._last_echo = msg.echo_seq
                self.delay_back.add(ex.backward_ns / 1e6)
        self.delay_back_raw.add((t_recv - msg.t_send_ns) / 1e6)

    def view(self) -> Measurement | None:
        """What the operator sees of the car: the newest state, or with ``[operator] predictive``
        on the predicted state when the command now sent acts (the state itself while the
        prediction is refused)."""
        item = self.state.newest
        if item is None:
            return None
        s = item[0]
        if self.predictive is not None:
            pr = self.prediction()
            if pr is not None and pr.valid:
                return self.predictive.measurement()
        return Measurement(X=s.x, Y=s.y, psi=s.yaw, vx=s.v, vy=s.vy, r=s.yaw_rate, delta=s.delta_applied)

    def prediction(self):
        """This period's `Prediction` (None: prediction off or no state yet)."""
        item = self.state.newest
        if self.predictive is None or item is None:
            return None
        now = self.t_prev if self.t_prev is not None else self.clock()
        d = self.delay_fwd.values[-1] / 1000.0 if self.delay_fwd.values else math.nan
        age = None if self.sync_at is None else (now - self.sync_at) / 1e9
        return self.predictive.update(now, item[0], self.sync.offset_ns, d, age)

    def tick(self, now_ns: int) -> None:
        """One period in named steps: hear the vehicle, read the device, lead the wave
        channel, the operator's safety decisions, send, telemetry."""
        self.hear(now_ns)
        dt = 0.0 if self.t_prev is None else (now_ns - self.t_prev) / 1e9
        self.t_prev = now_ns
        t = 0.0 if self.t_start is None else (now_ns - self.t_start) / 1e9
        reading, x_l, u_l, y_l = self.lead(t, dt)
        self.reading = reading
        self.last_x_l = x_l
        y1, y2 = y_l
        if isfinite(y1) and isfinite(y2):  # else keep the last finite decode
            self.y_l = (float(y1), float(y2))
        if not (isfinite(u_l[0]) and isfinite(u_l[1])):
            u_l = (0.0, 0.0)
        lb = self.last_back
        two_way = lb is not None and lb[0].echo_seq >= 0
        decision = self.safety.step(now_ns, reading, two_way, self.mode, heard=lb is not None, arms=self.vehicle_arms)
        # An authenticated command must carry the vehicle's session: nothing to send before hearing it.
        if decision.send_fwd and (self.sealer is None or lb is not None or self._heard_session() is not None):
            self.send_forward(reading, u_l)
        else:
            self.fwd_suppressed += 1
        for mode, why, at_rest in decision.requests:
            self.publish_event(mode, why, pedals_at_rest=at_rest)
        if self.ticks % 5 == 0:
            self.publish_input(reading, x_l)
        self.ticks += 1

    def hear(self, now_ns: int) -> None:
        """The newest backward wave (the drive clock starts on the first, `start_on_heard`),
        the vehicle's events and its mode."""
        item = self.back.take()
        if item is not None:
            self.on_backward(*item)
            if self.heard_at is None:
                self.heard_at = now_ns
                if self.start_on_heard:
                    self.t_start = now_ns  # the drive starts on this period (t = 0)
        for ev, _t in self.events.drain():
            self.mode = ev.mode.value
            self._state_mode = None
            self.events_seen.append({"mode": ev.mode.value, "reason": ev.reason})
            self.last_notice = ev.reason
            if ev.mode is wire.Mode.ARMED:
                self.armed_seen = True
        st = self.state.newest
        if st is not None:
            self.vehicle_arms = st[0].arms
            m = st[0].mode
            if m is not self._state_mode:  # the newest state's mode overrides (read .value only on a change)
                self._state_mode, self.mode = m, m.value
                if m is _ARMED:  # (armed_seen is never cleared: setting it on the change is enough)
                    self.armed_seen = True

    def start_drive(self, now_ns: int) -> None:
        """Start the drive clock now (a scripted driver's t = 0). The live operator starts it
        on the first backward wave; a composition that starts both ends together calls this."""
        self.t_start = now_ns

    def lead(self, t: float, dt: float):
        """(reading, x_l, u_l, y_l) of this period: the device's reading and the leader's
        step. A scripted driver solves its algebraic loop with the leader itself; a
        person's wheel and pedals go through the matched termination; with a direct
        core the commands go out as they are."""
        if self.heard_at is None:  # no link yet: nothing to lead, do not start a script's clock
            reading = Reading(ready=False)
            x_l = (0.0, 0.0)
            u_l, y_l = self.core.step(x_l, self.w_l)
            return reading, x_l, u_l, y_l
        if self.device.leads and not self.core.direct:
            if len(self._rtt_seen) < RTT_SAMPLES_FOR_DRIVER and self.delay_fwd.values and self.delay_back.values:
                self._rtt_seen.append((self.delay_fwd.values[-1] + self.delay_back.values[-1]) / 1000.0)
                if len(self._rtt_seen) == RTT_SAMPLES_FOR_DRIVER:  # the median of the first half second
                    self.device.set_rtt(sorted(self._rtt_seen)[RTT_SAMPLES_FOR_DRIVER // 2])
            reading, u_l, y_l = self.device.lead(t, self.core, self.w_l, self.view(), self.y_l[0])
            # reading.x_l, the property written out (one Python call fewer a period)
            x_l = (reading.F_l, reading.ddelta_l) if reading.ready and reading.connected else (0.0, 0.0)
            return reading, x_l, u_l, y_l
        reading = self.device.read(t, dt, self.y_l, self.view())
        if self.window_keys is not None:  # Enter and Space work in the window whatever the device
            import pygame

            reading.arm = reading.arm or self.window_keys.take_press(pygame.K_RETURN, pygame.K_KP_ENTER)
            reading.estop = reading.estop or self.window_keys.take_press(pygame.K_SPACE)
        x_l = reading.x_l if self.core.direct or self.device.leads else self.person_command(reading)
        u_l, y_l = self.core.step(x_l, self.w_l)
        return reading, x_l, u_l, y_l

    def send_forward(self, reading, u_l) -> None:
        lb = self.last_back
        wheel = reading.delta_w if reading.ready and reading.connected else 0.0
        if isfinite(wheel):  # clipped to the message's ±4 rad (comparisons: see _c)
            wheel = float(wheel)
            wheel = -4.0 if wheel < -4.0 else (4.0 if wheel > 4.0 else wheel)
        else:
            wheel = None  # not sent
        if lb is None:
            echo_seq, echo_t_send_ns, echo_t_recv_ns = -1, 0, 0
        else:
            back, echo_t_recv_ns = lb
            echo_seq, echo_t_send_ns = back.seq, back.t_send_ns
        msg = _ForwardWave(
            seq=self.seq, t_send_ns=self.clock(), u=(float(u_l[0]), float(u_l[1])),
            echo_seq=echo_seq, echo_t_send_ns=echo_t_send_ns, echo_t_recv_ns=echo_t_recv_ns,
            energy=self.core.energy_report(), wheel=wheel, link=self.link_spec, session=self.session,
        )
        payload = msg if self.sealer is None else self._seal(_FWD, wire.encode(msg), msg.t_send_ns)
        self._publish(self._k_fwd, payload, _FWD)
        if self.predictive is not None:
            self.predictive.record(msg.t_send_ns, msg.u[0], msg.u[1], wheel)
        self.seq += 1
        self.sent += 1
        if self.heard_at is not None:
            self.sent_heard += 1

    def publish_input(self, reading, x_l) -> None:
        core = self.core
        inp = wire.OperatorInput(
            seq=self.ticks // 5, t_send_ns=self.clock(), F_l=_c(x_l[0], 1e6), ddelta_l=_c(x_l[1], 1e3),
            steer=_c(reading.steer, 1.5), throttle=_c(reading.throttle, 1.5), brake=_c(reading.brake, 1.5),
            v_l=_c(self.y_l[0], 1e3), r_l=_c(self.y_l[1], 1e3),
            device=self.device.name[:256], ready=bool(reading.ready and reading.connected),
            E_in=_c(core.energy_in(), 1e12),
            P_in=_c(x_l[0] * self.y_l[0] + x_l[1] * self.y_l[1], 1e9),
            delay_fwd_ms=_last_ms(self.delay_fwd), delay_back_ms=_last_ms(self.delay_back),
        )
        pr = self.predictive.last if self.predictive is not None else None
        if pr is not None and pr.valid:
            inp.pred_x, inp.pred_y, inp.pred_yaw = _c(pr.X, 1e7), _c(pr.Y, 1e7), _c(pr.psi, 1e4)
            inp.pred_horizon_s = _c(pr.horizon_s, 1e9)
        self.bus.publish(self._k_input, inp, keys.INPUT)

    def person_command(self, reading) -> tuple[float, float]:
        """x_l for a person's wheel and pedals: the matched wheel termination
        (`OperatorCore.matched_demand`), within the pedal and steering-rate limits.
        Nothing (zeros) until the device is ready; a non-finite value is counted and zeroed.

        The reference speed model is capped as the vehicle's trajectory module
        is (the speed limit the vehicle reports, and the preset's v_max) and
        held at the car's speed while the car is not ARMED."""
        if not (reading.ready and reading.connected):
            return (0.0, 0.0)
        vals = (reading.F_l, reading.ddelta_l, reading.delta_w)
        if not all(math.isfinite(v) for v in vals):
            self.input_rejected += 1
            return (0.0, 0.0)
        v = seen_speed(self.y_l, self.view())
        p = self.params
        st = self.state.newest
        v_cap = p.v_max if st is None or st[0].v_limit <= 0 else min(p.v_max, st[0].v_limit)
        if self.mode != _ARMED.value:
            self.core.anchor(v)
        view = self.view()
        a, K = self.core.matched_demand(reading.F_l, reading.ddelta_l, reading.delta_w, v, self.period_s, v_cap,
                                        psi_seen=view.psi if view is not None else None)
        F, dd = self.core.commands(a, K, self.w_l)
        F = min(max(F, p.F_min), p.F_max)
        dd = min(max(dd, -p.ddelta_max), p.ddelta_max)
        if not (math.isfinite(F) and math.isfinite(dd)):
            self.input_rejected += 1
            return (0.0, 0.0)
        return (F, dd)

    def _heard_session(self) -> int | None:
        """The vehicle session an authentic (MAC-valid) message carried, even one refused as
        not yet fresh: what breaks the start-up circle (`auth` module docstring)."""
        tv = self.telemetry
        return None if tv is None else tv.session

    def _seal(self, stream, body: bytes, t_send_ns: int) -> bytes:
        """``body`` as sent: sealed (MAC, sequence, the vehicle session and
        newest vehicle time we heard) when a key is configured."""
        if self.sealer is None:
            return body
        lb = self.last_back
        session, echo = (lb[0].session, lb[0].t_send_ns) if lb else (0, 0)
        tv = self.telemetry
        if tv is not None and tv.session is not None and tv.vehicle_t_ns > echo:
            session, echo = tv.session, tv.vehicle_t_ns  # newer than the newest verified wave
        return self.sealer.seal(stream.suffix, body, t_send_ns, session=session, echo_ns=echo)

    def publish_event(self, mode: wire.Mode, reason: str, pedals_at_rest: bool = False) -> None:
        ev = wire.ModeEvent(seq=self.seq_event, t_send_ns=self.clock(), origin="operator", mode=mode, reason=reason,
                            pedals_at_rest=pedals_at_rest)
        self.seq_event += 1
        self.requests_sent.append({"mode": mode.value, "reason": reason})
        payload = ev if self.sealer is None else self._seal(keys.OP_EVENT, wire.encode(ev), ev.t_send_ns)
        self.bus.publish(self.keys.pub(keys.OP_EVENT), payload, keys.OP_EVENT)

    def on_frame(self, msg: wire.CameraFrame, t_recv: int) -> bool:
        """One arrived frame to the decoder (`wavedrive.operator.video.VideoReceiver`: H.264 or JPEG,
        no buffering, too old: decoded, not shown); whether there is a picture to show. Latency is
        recorded by `frame_shown` once it is on screen (or decoded, headless)."""
        back = self.delay_back.values
        img = self.video.receive(msg, t_recv, self.sync.offset_ns, int(back[-1] * 1e6) if back else 0)
        if not self.decode_frames:
            return True
        if img is None:
            return False
        self.frames_decoded += 1
        self.frame_img = img
        self.frame_msg = msg
        return True

    def on_frames(self, now_ns: int):
        """Every frame that arrived, in order (each decoded: the reference chain); the newest one
        to show, or None. A key-frame request goes out at once when one is needed."""
        show = None
        for msg, t_recv in self.camera.drain():
            if self.on_frame(msg, t_recv):
                show = msg
        self.send_video_feedback(now_ns)
        return show

    def send_video_feedback(self, now_ns: int) -> None:
        """The receiver report when due (and a key-frame request when needed), to the camera."""
        fb = self.video.feedback(now_ns, self.sync.offset_ns)
        if fb is None:
            return
        payload = fb if self.sealer is None else self._seal(keys.VIDEO_FB, wire.encode(fb), fb.t_send_ns)
        self.bus.publish(self._k_video, payload, keys.VIDEO_FB)

    def frame_shown(self, msg: wire.CameraFrame, t_shown: int) -> None:
        age = (t_shown - self.sync.to_local(msg.t_capture_ns)) / 1e6
        self.frame_age_ms = age
        self.camera_ms.add(age)
        self.camera_raw_ms.add((t_shown - msg.t_capture_ns) / 1e6)
        if msg.state_t_ns:
            # the synthetic camera's glass-to-glass from the pose it drew (the state's own latency included)
            self.camera_pose_ms.add((t_shown - self.sync.to_local(msg.state_t_ns)) / 1e6)
        self.video.shown_at(t_shown)
        self.frames_shown += 1
        if self._first_shown is None:
            self._first_shown = t_shown
        self._last_shown = t_shown

    def link_state(self, now_ns: int) -> str:
        if self.last_back is None:
            return "waiting"
        age = (now_ns - self.last_back[1]) / 1e9
        return "up" if age < 0.2 else ("late" if age < 1.0 else "down")

    def hud(self, now_ns: int):
        from wavedrive.operator.display import Hud

        st = self.state.newest
        s = st[0] if st else None
        r = self.reading
        p = self.params
        wheel = 0.0
        if r is not None and r.delta_w and p is not None:
            wheel = r.delta_w / p.delta_max
        hint = "press Enter to arm"
        if self.device.name.startswith("joystick") and self.cfg.operator.mapping.arm_button >= 0:
            hint = f"press button {self.cfg.operator.mapping.arm_button} or Enter to arm"
        notice = (r.notice if r is not None and r.notice else "") or self.safety.last_refusal or self.last_notice
        if self.telemetry is not None and self.last_back is None and self.telemetry.counts:
            why = ", ".join(f"{k} {n}" for k, n in sorted(self.telemetry.counts.items()))
            notice = f"vehicle telemetry not authenticated ({why}): not arming"
        return Hud(
            v_kmh=None if s is None else s.v * 3.6, v_ref_kmh=None if s is None else s.v_ref * 3.6,
            v_l_kmh=self.y_l[0] * 3.6, link=self.link_state(now_ns),
            delay_fwd_ms=self.delay_fwd.values[-1] if self.delay_fwd.values else None,
            delay_back_ms=self.delay_back.values[-1] if self.delay_back.values else None,
            frame_age_ms=self.frame_age_ms, mode=self.mode, device=self.device.name,
            ready=bool(r and r.ready), e_lat_m=None if s is None else s.e_lat,
            v_limit_kmh=None if s is None or s.v_limit <= 0 else s.v_limit * 3.6,
            rtt_ms=None if s is None or s.rtt_ms < 0 else s.rtt_ms,
            device_lost=self.safety.device_lost, notice=notice,
            wheel=-r.steer if r is not None and r.steer else wheel,
            wheel_deg=math.degrees(r.delta_w) if r is not None else 0.0,
            throttle=r.throttle if r is not None else 0.0, brake=r.brake if r is not None else 0.0,
            arm_hint="" if self.device.leads else hint,
            predict=self._predict_text(),
            **self.video_hud(now_ns),
            estimate="exact" if s is None else s.estimate,
        )

    def _predict_text(self) -> str:
        if self.predictive is None:
            return ""
        from wavedrive.operator.predictive import hud_text

        return hud_text(self.predictive.mode, self.predictive.last)

    def _frame_view(self):
        """(camera, the car's state the shown frame was taken from, prediction) for the predictive
        display, or None (prediction off or refused, no frame)."""
        pv, img, st = self.predictive, self.frame_img, self.state.newest
        if pv is None or img is None or st is None or pv.last is None or not pv.last.valid:
            return None
        from wavedrive.common.pinhole import Pinhole
        from wavedrive.operator.predictive import capture_state, frame_state

        h, w = img.shape[:2]
        cam = Pinhole.of(w, h, height_m=self.params.camera_height, fov_deg=self.cfg.camera.fov_deg)
        # projected from where the shown frame was taken (its own state at capture when it carries one)
        seen = frame_state(self.frame_msg) if self.frame_msg is not None else None
        return cam, seen or capture_state(st[0]), pv.last

    def overlay(self):
        """The predictive overlay for the frame now shown (None: prediction off or refused, no frame).
        In ``warp`` the frame is seen from the predicted pose (`shown_frame`), so the overlay is too."""
        fv = self._frame_view()
        if fv is None:
            return None
        from wavedrive.operator.predictive import CarState, overlay

        cam, seen, pr = fv
        if self.predictive.mode == "warp" and self._warped:
            seen = CarState(pr.X, pr.Y, pr.psi, seen.vx, 0.0, seen.r, 0.0, seen.t_ns)
        h, w = self.frame_img.shape[:2]
        return overlay(cam, seen, pr, self.params.length, self.params.width, (w, h))

    def shown_frame(self):
        """The frame to draw: in ``warp`` the newest frame re-projected to the predicted pose
        (`wavedrive.operator.predictive.warp`), else the newest frame as it came."""
        self._warped = False
        fv = self._frame_view() if self.predictive is not None and self.predictive.mode == "warp" else None
        if fv is None:
            return self.frame_img
        from wavedrive.operator.predictive import warp

        out = warp(self.frame_img, *fv)
        if out is None:
            return self.frame_img
        self._warped = True
        self.frames_warped += 1
        return out

    def video_hud(self, now_ns: int) -> dict:
        """The HUD's video fields: what arrives, and the camera's newest `wire.VideoStatus`."""
        v = self.video
        d = {"video_kbps": v.kbps(now_ns), "video_fps": v.fps(now_ns), "video_codec": v.codec}
        item = self.video_status.newest
        if item is not None:
            st, t_recv = item
            d.update(video_target_kbps=st.bitrate_bps / 1e3, video_rung=f"{st.width}x{st.height}@{st.fps:g}",
                     video_rc=st.rc_state, video_change=st.reason,
                     video_change_age_s=(now_ns - self.sync.to_local(st.last_change_ns)) / 1e9 if st.last_change_ns else None)
            d["video_codec"] = d["video_codec"] or st.codec
        return d

    def summary(self) -> dict:
        d = {
            "ticks": self.ticks,
            "control_msgs_sent": self.sent,
            "control_msgs_sent_heard": self.sent_heard,
            "back_msgs_received": self.back.accepted,
            "back_msgs_stale": self.back.stale,
            "state_msgs_received": self.state.accepted,
            "frames_received": self.camera.accepted,
            "frames_decoded": self.frames_decoded,
            "frames_warped": self.frames_warped,
            "frames_invalid": self.frames_invalid,
            "rejected": self.rejects.as_dict(),
            "rejected_last": self.rejects.last_as_dict(),  # what each count was for: its last detail
            "rejected_total": self.rejects.total(),
            "clock_offset_ms": round(self.sync.offset_ns / 1e6, 4),
            "clock_min_rtt_ms": None if self.sync.min_rtt_ns is None else round(self.sync.min_rtt_ns / 1e6, 4),
            "vehicle_mode": self.mode,
            "vehicle_events": self.events_seen,
            "last_notice": self.last_notice,
            "session": f"{self.session:016x}",
            "energy_resets": self.energy_resets,
            "telemetry_auth": self.telemetry is not None,
            "telemetry_rejected": dict(self.telemetry.counts) if self.telemetry is not None else {},
            "telemetry_accepted": self.telemetry.accepted if self.telemetry is not None else 0,
            "requests_sent": self.requests_sent[-20:],
            "fwd_suppressed": self.fwd_suppressed,
            "device_lost": self.safety.device_lost,
            "armed_seen": self.armed_seen,
            "arm_refusal": self.safety.last_refusal,
            "input_rejected": self.input_rejected,
            "device_rejected": dict(self.device.rejected),
            "auth": self.sealer is not None,
            "device": self.device.name,
            "driver_rtt_s": self.device.rtt_s if self.device.leads else None,
            "driving_s": 0.0 if self.t_start is None or self.t_prev is None else round((self.t_prev - self.t_start) / 1e9, 3),
        }
        d.update(self.delay_fwd.summary("delay_fwd_ms"))
        d.update(self.delay_back.summary("delay_back_ms"))
        d.update(self.delay_fwd_raw.summary("delay_fwd_raw_ms"))
        d.update(self.delay_back_raw.summary("delay_back_raw_ms"))
        d.update(self.camera_ms.summary("camera_ms"))
        d.update(self.camera_raw_ms.summary("camera_raw_ms"))
        d.update(self.camera_pose_ms.summary("camera_pose_ms"))
        d.update(self.video.summary())
        d["frames_shown"] = self.frames_shown
        span = None if self._first_shown is None else (self._last_shown - self._first_shown) / 1e9
        d["frames_shown_per_s"] = round((self.frames_shown - 1) / span, 2) if span else None
        st = self.video_status.newest
        d["video_status"] = None if st is None else wire.to_builtins(st[0])
        st = self.state.newest
        if st is not None:
            s = st[0]
            d["vehicle_final"] = {"t": round(s.t, 3), "x": s.x, "y": s.y, "yaw": s.yaw, "v": s.v}
        return d

    def close(self) -> None:
        for s in self._subs:
            try:
                s.close()
            except Exception:
                pass


def _predictor_params(cfg: config.Config):
    """The predictor's settings: its defaults with the vehicle's pull to the wheel."""
    from wavedrive.common.predict import PredictorParams

    return PredictorParams(wheel_return_s=cfg.vehicle.wheel_return_s)


def _last_ms(samples: Samples) -> float:
    """The newest delay estimate [ms] for telemetry (-1: none yet)."""
    v = _c(samples.values[-1], 1e9) if samples.values else -1.0
    return v if v > -1.0 else -1.0  # max(-1.0, v)


def _c(x: float, lim: float) -> float:
    """``x`` clipped to ±``lim`` as a float (0.0 if not finite). The clip is written as
    comparisons, min(max(x, -lim), lim) without the builtins (~170 ns a call each on
    Python 3.11; telemetry runs this about a dozen times every fifth period): the same value for every
    input (max(a, b) is b only when b > a, min(a, b) b only when b < a)."""
    if not isfinite(x):
        return 0.0
    if x < -lim:
        x = -lim
    return float(lim if x > lim else x)


# --- the shell ---------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    config.add_common_arguments(p)
    p.add_argument("--driver", choices=("joystick", "keyboard", "scripted"), help="input device (overrides operator.driver)")
    p.add_argument("--scenario", metavar="NAME", help="scripted driver's scenario: longitudinal, lateral, dlc (overrides "
                                                      "operator.scenario)")
    p.add_argument("--speed", type=float, metavar="KMH", help="scripted driver's target speed [km/h] (overrides operator.speed_kmh)")
    p.add_argument("--preset", choices=("full", "scale"), help="vehicle parameters assumed (overrides operator.preset)")
    config.add_lateral_argument(p)
    p.add_argument("--headless", action="store_true", help="no window (frames are still decoded and timed)")
    p.add_argument("--predictive", choices=("off", "overlay", "warp"), help="the predictive display (overrides operator.predictive): "
                   "the view shows, and the scripted driver steers by, the car's predicted pose when the command now sent acts")
    p.add_argument("--keys", metavar="SCRIPT", help="play a person's key presses into the window: 'human' (the built-in drive) "
                   "or a key-script file (wavedrive.operator.human); with --driver keyboard; exits when the script ends")
    p.add_argument("--window-size", metavar="WxH", help="window size at start, e.g. 960x540 (overrides operator.window_width/height; the "
                                                        "window is resizable)")
    p.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S seconds of driving (0: until SIGTERM/SIGINT)")
    p.add_argument("--summary", metavar="FILE", help="write a JSON summary here at exit ('-': stdout)")
    p.add_argument("--calibrate", action="store_true", help="show raw wheel/pedal axes and write [operator.mapping] into --config FILE")
    p.add_argument("--calibrate-seconds", type=float, default=4.0, metavar="S", help="length of each calibration step")


def config_from_args(args: argparse.Namespace) -> config.Config:
    cfg = config.from_args(args)
    o: dict = {}
    if args.driver:
        o["driver"] = args.driver
    if args.scenario:
        o["scenario"] = args.scenario
    if args.speed is not None:
        o["speed_kmh"] = args.speed
    if args.preset:
        o["preset"] = args.preset
    if args.headless:
        o["headless"] = True
    if args.predictive:
        o["predictive"] = args.predictive
    if args.window_size:
        try:
            o["window_width"], o["window_height"] = (int(x) for x in args.window_size.lower().split("x"))
        except ValueError:
            raise config.ConfigError(f"--window-size {args.window_size!r}: expected WxH, e.g. 960x540") from None
    patch = {**({"operator": o} if o else {}), **config.lateral_overrides(args)}
    return config.merge(cfg, patch, source="command line") if patch else cfg


def make_core(params, dt: float = 0.02, passivity=None, link=None, direct: bool = False):
    """The operator's leader: an `OperatorCore` with ``link``'s impedances (a `LinkConfig`;
    None: the preset's defaults), or for direct teleoperation a `DirectLeader`."""
    from wavedrive.common.link import LinkConfig, LinkParams
    from wavedrive.operator.core import DirectLeader, OperatorCore

    if direct:
        return DirectLeader(params, dt)
    pas = passivity if passivity is not None and passivity.strategy != "none" else None
    lp = LinkParams.of(link or LinkConfig(), params)
    return OperatorCore(params, k=lp.k, dt=dt, passivity=pas, lateral_channel=lp.lateral_channel)


def main(cfg: config.Config, *, duration_s: float = 0.0, summary_path: str | None = None,
         stop: bus_mod.StopFlag | None = None, keys_script: str | None = None) -> int:
    """The operator process. ``keys_script``: a person's key script (`wavedrive.operator.human`:
    ``human`` or a file) played into the window as key events, for the keyboard driver."""
    from wavedrive.common.params import preset
    from wavedrive.operator.inputs import make_device

    o = cfg.operator
    params = preset(o.preset)
    stop = stop or bus_mod.StopFlag()
    notifier = sdnotify.Notifier()
    clock = time.monotonic_ns
    display = None
    keys_state = None
    if not o.headless:
        from wavedrive.operator.display import Display
        from wavedrive.operator.inputs import KeyState

        keys_state = KeyState()
        display = Display(o.window_width, o.window_height, f"wavedrive {cfg.vehicle_id}", keys=keys_state)
    elif o.driver != "scripted":
        import pygame

        pygame.display.init()  # joystick/keyboard need the event system even without a window
    if o.driver == "keyboard" and display is None:
        raise ValueError("the keyboard driver needs a window; use --driver scripted or joystick with --headless")
    if keys_script and o.driver != "keyboard":
        raise ValueError("--keys plays key presses into the window: it needs --driver keyboard")
    if keys_script:
        from wavedrive.common.human import load_script

        load_script(keys_script)  # a bad script stops the start-up with the line that is wrong
    sealer = None
    if cfg.safety.key_file:
        from wavedrive.common.runtime import auth

        # Sequence numbers start at the wall clock in microseconds: above any a
        # previous run of this operator used (see wavedrive.common.runtime.auth).
        key = auth.load_key(cfg.safety.key_file, "safety.key_file")
        sealer = auth.Sealer(key, cfg.vehicle_id, seq0=time.time_ns() // 1000)
        sc = cfg.safety
        telemetry = auth.TelemetryVerifier(key, cfg.vehicle_id, auth.FreshnessLimit(
            int(sc.max_age_s * 1e9), int(sc.max_age_floor_s * 1e9), int(sc.max_age_ceiling_s * 1e9)))
    else:
        telemetry = None
    from wavedrive.common.runtime import video as vid

    vid.warm_up()  # not at the first frame, inside the control loop (see `warm_up`)
    device = make_device(o.driver, cfg, params, keys=keys_state)
    core = make_core(params, 1.0 / o.rate_hz, cfg.passivity, cfg.link, direct=cfg.controller.name == "direct")
    period_ns = int(round(1e9 / o.rate_hz))
    node = None
    injector = None
    try:
        with bus_mod.ZenohBus(cfg.network, clock=clock) as bus:
            node = OperatorNode(cfg, bus, core, device, clock, sealer=sealer, params=params,
                                window_keys=keys_state if o.driver != "keyboard" else None, telemetry=telemetry,
                                session=secrets.randbits(63) or 1)
            if keys_script:
                from wavedrive.common.human import HumanDriver, load_script
                from wavedrive.common.scenario import build
                from wavedrive.operator.human import KeyInjector

                sc = build(o.scenario, o.speed_kmh)
                lanes = tuple(sc.lane_width * i for i in range(sc.extra.get("lanes", 2)))
                injector = KeyInjector(HumanDriver(load_script(keys_script), lanes=lanes, feel=device.feel, L=params.L,
                                                   delta_max=params.delta_max), node)
            notifier.ready(f"operator {cfg.vehicle_id} {device.name}")
            next_t = clock()
            last_show = 0
            wd_every = max(1, int((notifier.watchdog_interval_s() or 0.5) * o.rate_hz / 2))
            while not stop.is_set():
                now = clock()
                if now < next_t:
                    # Sleep on the camera stream until the next control deadline.
                    if node.camera.wait((next_t - now) / 1e9):
                        shown = node.on_frames(clock())
                        if shown is not None:
                            if display is not None:
                                display.set_frame(node.shown_frame())
                                display.show(node.hud(clock()), node.overlay())
                                last_show = clock()
                            node.frame_shown(shown, clock())
                        continue
                if injector is not None:
                    injector.step(clock())  # a scripted person's key presses, into the window's event queue
                    if injector.driver.ended:
                        break
                if display is not None:
                    if not display.pump():
                        break
                elif o.driver != "scripted":
                    import pygame

                    pygame.event.pump()
                node.tick(clock())
                node.send_video_feedback(clock())
                next_t += period_ns
                late = clock() - next_t
                if late > period_ns:
                    next_t += (late // period_ns + 1) * period_ns
                if display is not None and clock() - last_show > 100_000_000:
                    display.show(node.hud(clock()), node.overlay())
                    last_show = clock()
                if node.ticks % wd_every == 0:
                    notifier.watchdog()
                if duration_s > 0 and node.t_start is not None and clock() - node.t_start >= duration_s * 1e9:
                    break
            notifier.stopping()
            node.publish_event(wire.Mode.STOPPED, wire.SHUTDOWN_REASON)  # stop now, not after the link timeout
            node.close()
    finally:
        if display is not None:
            display.close()
    if node is not None and summary_path:
        summ = node.summary()
        if display is not None:
            summ["display_flips"] = display.flips
        if injector is not None and node.t_start is not None:
            # the scripted person's key events on this machine's monotonic clock [ns]
            summ["keys_log"] = [(node.t_start + int(t * 1e9), k, down, kind) for t, k, down, kind in injector.driver.log]
            summ["keys_posted"] = injector.posted
        write_summary(summary_path, summ)
    if node is not None and node.safety.auto_arm and not node.armed_seen and node.t_start is not None:
        # A scripted drive whose car never armed has not driven: that is a failure, say why.
        why = next((e["reason"] for e in reversed(node.events_seen) if "refused" in e["reason"]), "")
        print("wavedrive operator: the vehicle never armed" + (f" ({why})" if why else ""), file=sys.stderr, flush=True)
        return 1
    return 0


def run(args: argparse.Namespace) -> int:
    try:
        cfg = config_from_args(args)
    except config.ConfigError as e:
        print(f"wavedrive operator: {e}", file=sys.stderr)
        return 2
    if args.calibrate:
        from wavedrive.operator import calibrate

        return calibrate.run(cfg, args.config, args.calibrate_seconds)
    stop = bus_mod.StopFlag()
    bus_mod.install_signal_handlers(stop)
    try:
        return main(cfg, duration_s=args.duration, summary_path=args.summary, stop=stop, keys_script=args.keys)
    except ValueError as e:
        print(f"wavedrive operator: {e}", file=sys.stderr)
        return 2
