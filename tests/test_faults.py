"""Fault tests: real vehicle/operator/router processes over real Zenoh on loopback,
authenticated commands, observed by a test-owned Zenoh session.

The black-hole test needs a link the test can cut: netem is not on this
branch, so the endpoints use the netem key spaces (publish under
``wavedrive-netem/in``, subscribe under ``wavedrive-netem/out``, as with the
delay injector) and a test-owned forwarding session bridges them, dropping
every sample while the hole is open (100 % loss both ways).
"""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import msgspec

from wavedrive.common.runtime import auth, config, keys, wire
from wavedrive.common.runtime import bus as bus_mod
from wavedrive.common.runtime.supervise import free_port
from wavedrive.netem.studies.bench_safety import stop_after_link_loss

WAVEDRIVE = [sys.executable, "-m", "wavedrive.common"]
#: Stopping bound after link loss at 60 km/h (full-size car), from the real plant at the
#: default thresholds, plus slack for a loaded test machine (scheduling, process start).
STOP_BOUND_S = stop_after_link_loss("full", 60 / 3.6, config.SafetyConfig())["stop_time_s"] + 1.0


def _config(tmp_path, extra: str = "") -> str:
    key = tmp_path / "car1.key"
    if not key.exists():
        auth.write_key(str(key))
    cfg = tmp_path / "car1.toml"
    cfg.write_text(f'vehicle_id = "car1"\n{extra}\n[safety]\nkey_file = "{key}"\n')
    config.load(cfg)  # the test's own config must be valid
    return str(cfg)


def _start(args, env):
    return subprocess.Popen([*WAVEDRIVE, *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _stop(p, timeout=20):
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=timeout)
    return p.returncode, err


def _opened(net: config.NetworkConfig, gossip: bool = True) -> config.NetworkConfig:
    """A test-owned session opens once the endpoints it connects to accept connections,
    so it does not start in Zenoh's reconnect back-off while a loaded machine is still
    starting the processes. ``gossip=False``: it talks only to the endpoints it names."""
    for ep in net.connect:
        host, port = ep.removeprefix("tcp/").rsplit(":", 1)
        _wait_listening(host, int(port), 60)
    return msgspec.structs.replace(net, gossip=gossip)


def _wait_listening(host: str, port: int, timeout: float) -> None:
    t_end = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, port), timeout=1.0):
                return
        except OSError:
            if time.monotonic() > t_end:
                raise AssertionError(f"nothing listened on {host}:{port} within {timeout} s") from None
            time.sleep(0.05)


def _unsealed(payload):
    env = wire.decode(payload, wire.Sealed)
    return env.body if isinstance(env, wire.Sealed) else payload


class Observer:
    """A test-owned Zenoh session recording the vehicle's state and events (arrival time, message)."""

    def __init__(self, net: config.NetworkConfig, k: keys.Keys, gossip: bool = True):
        self.bus = bus_mod.ZenohBus(_opened(net, gossip))
        self.states: list[tuple[float, wire.VehicleState]] = []
        self.events: list[wire.ModeEvent] = []
        self._lock = threading.Lock()

        # with a key the vehicle seals its telemetry; the observer reads it (the operator verifies it)
        def on_state(key, payload, t):
            m = wire.decode(_unsealed(payload), wire.VehicleState)
            if isinstance(m, wire.VehicleState):
                with self._lock:
                    self.states.append((time.monotonic(), m))

        def on_event(key, payload, t):
            m = wire.decode(_unsealed(payload), wire.ModeEvent)
            if isinstance(m, wire.ModeEvent):
                with self._lock:
                    self.events.append(m)

        self.bus.subscribe(k.sub(keys.STATE), on_state)
        self.bus.subscribe(k.sub(keys.VEH_EVENT), on_event)

    def latest(self) -> wire.VehicleState | None:
        with self._lock:
            return self.states[-1][1] if self.states else None

    def since(self, t0: float) -> list[wire.VehicleState]:
        with self._lock:
            return [s for t, s in self.states if t >= t0]

    def wait(self, cond, timeout: float, what: str):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            s = self.latest()
            if s is not None and cond(s):
                return time.monotonic(), s
            time.sleep(0.01)
        with self._lock:
            n, t_last = len(self.states), (self.states[-1][0] if self.states else None)
        heard = "nothing" if t_last is None else (
            f"{n} states, the last {time.monotonic() - t_last:.2f} s ago,"
            f" {t_last - self.states[-1][1].t_send_ns * 1e-9:.3f} s after it was sent")
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; heard {heard}; last state {self.latest()}")

    def close(self):
        self.bus.close()


def _driving(s: wire.VehicleState) -> bool:
    return s.mode == wire.Mode.ARMED and s.v > 10.0


def _assert_stopped_latched(obs: Observer, t_cut: float, hold_s: float = 1.0):
    t_stop, s = obs.wait(lambda s: s.mode == wire.Mode.STOPPED and abs(s.v) < 0.05, STOP_BOUND_S + 5,
                         "a stop after the link loss")
    assert t_stop - t_cut < STOP_BOUND_S, (t_stop - t_cut, STOP_BOUND_S)
    with obs._lock:
        before = [m for t, m in obs.states if t <= t_cut]
    if before:
        c = before[-1]
        print(f"stopped {t_stop - t_cut:.2f} s and {s.x - c.x:.1f} m (x) after the cut at {c.v:.2f} m/s"
              f" (bound {STOP_BOUND_S:.2f} s)")
    time.sleep(hold_s)
    after = obs.since(t_stop)
    assert len(after) > 10
    assert all(a.mode == wire.Mode.STOPPED and abs(a.v) < 0.05 for a in after)
    assert all(a.delta_applied == 0.0 and a.F_applied < 0 for a in after)  # braking, steering centred
    assert max(a.x for a in after) - min(a.x for a in after) < 0.05  # no motion
    return t_stop


def test_sigkill_operator_while_driving_stops_centred_and_latched(tmp_path, child_env):
    cfg = _config(tmp_path)
    ep, op_ep = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    vs = tmp_path / "veh.json"
    veh = _start(["vehicle", "--config", cfg, "--listen", ep, "--no-camera", "--scenario", "lateral", "--summary", str(vs)], child_env)
    op = _start(["operator", "--config", cfg, "--connect", ep, "--listen", op_ep, "--driver", "scripted",
                 "--scenario", "lateral", "--speed", "60", "--headless"], child_env)
    obs = Observer(config.NetworkConfig(connect=[ep]), keys.Keys("car1"))
    try:
        obs.wait(_driving, 30, "the car driving")
        obs.wait(lambda s: abs(s.delta_applied) > 0.002, 8, "the lane change (steering)")
        op.send_signal(signal.SIGKILL)
        t_cut = time.monotonic()
        op.wait(timeout=10)
        _assert_stopped_latched(obs, t_cut)
        reasons = [e.reason for e in obs.events if e.mode == wire.Mode.STOPPED]
        assert reasons and "link lost" in reasons[0]
    finally:
        obs.close()
        if op.poll() is None:
            op.kill()
        rc, err = _stop(veh)
    assert rc == 0, err[-2000:]
    summ = json.loads(vs.read_text())
    assert summ["auth"] and summ["auth_accepted"] > 25 and summ["mode"] == "STOPPED"
    assert [t["mode"] for t in summ["transitions"]][:3] == ["DISARMED", "ARMED", "STOPPED"]
    assert summ["nonfinite_commands"] == 0


class Forwarder:
    """A test-owned link between the netem key spaces: republishes ``in`` -> ``out``
    with each stream's QoS; ``hole`` set drops everything (a black hole)."""

    def __init__(self, net: config.NetworkConfig):
        self.bus = bus_mod.ZenohBus(_opened(net, gossip=False))  # the only path between the key spaces
        self.hole = threading.Event()
        self.dropped = 0

        def fwd(key, payload, t):
            if self.hole.is_set():
                self.dropped += 1
                return
            self.bus.publish(keys.swap_prefix(key, keys.NETEM_IN, keys.NETEM_OUT), payload, keys.stream_of(key))

        self.bus.subscribe(f"{keys.NETEM_IN}/**", fwd)

    def close(self):
        self.bus.close()


def test_black_hole_for_two_seconds_then_restore_no_motion_until_rearmed(tmp_path, child_env):
    cfg = _config(tmp_path, f'[network]\npublish_prefix = "{keys.NETEM_IN}"\nsubscribe_prefix = "{keys.NETEM_OUT}"\n')
    ep, op_ep = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    veh = _start(["vehicle", "--config", cfg, "--listen", ep, "--no-camera", "--scenario", "longitudinal"], child_env)
    op = _start(["operator", "--config", cfg, "--connect", ep, "--listen", op_ep, "--driver", "scripted",
                 "--scenario", "longitudinal", "--speed", "60", "--headless"], child_env)
    link = Forwarder(config.NetworkConfig(connect=[ep, op_ep]))
    obs = Observer(config.NetworkConfig(connect=[ep]), keys.Keys("car1", keys.NETEM_IN, keys.NETEM_IN), gossip=False)
    failure = None
    try:
        obs.wait(_driving, 30, "the car driving through the forwarder")
        link.hole.set()
        t_cut = time.monotonic()
        time.sleep(2.0)
        link.hole.clear()
        t_restore = time.monotonic()
        assert link.dropped > 100  # both directions really went dark
        _assert_stopped_latched(obs, t_cut, hold_s=0.5)
        # the link is back (the vehicle hears fresh forward waves), the car stays put
        obs.wait(lambda s: 0 <= s.link_age_ms < 100 and s.t > 0, 5, "the link to come back")
        time.sleep(1.5)
        after = obs.since(t_restore + 0.5)
        assert all(a.mode == wire.Mode.STOPPED for a in after)
        assert max(a.x for a in after) - min(a.x for a in after) < 0.05
        assert any(0 <= a.link_age_ms < 100 for a in after)
    except AssertionError as e:  # said with what the vehicle printed
        failure = e
    finally:
        obs.close()
        link.close()
        _stop(op)
        rc, err = _stop(veh)
    if failure is not None:
        raise AssertionError(f"{failure}\nthe vehicle's stderr (exit {rc}):\n{err[-3000:]}") from failure
    assert rc == 0, err[-2000:]


def test_router_restart_mid_drive_both_ends_reconnect_vehicle_stopped_meanwhile(tmp_path, child_env):
    cfg = _config(tmp_path)
    rep = f"tcp/127.0.0.1:{free_port()}"
    router = _start(["router", "--listen", rep], child_env)
    client = ["--mode", "client", "--connect", rep]
    vs = tmp_path / "veh.json"
    veh = _start(["vehicle", "--config", cfg, *client, "--no-camera", "--scenario", "longitudinal", "--summary", str(vs)], child_env)
    op = _start(["operator", "--config", cfg, *client, "--driver", "scripted", "--scenario", "longitudinal",
                 "--speed", "60", "--headless"], child_env)
    obs = Observer(config.NetworkConfig(mode="client", connect=[rep]), keys.Keys("car1"))
    try:
        obs.wait(_driving, 40, "the car driving through the router")
        router.send_signal(signal.SIGKILL)
        router.wait(timeout=10)
        time.sleep(1.5)
        router = _start(["router", "--listen", rep], child_env)
        t_back = time.monotonic()
        # Both ends come back by themselves: the observer hears the vehicle again, and the
        # vehicle reports fresh forward waves from the operator.
        t_up, s = obs.wait(lambda s: s.mode == wire.Mode.STOPPED and 0 <= s.link_age_ms < 100, 15,
                           "vehicle and operator to reconnect")
        assert t_up - t_back < 10.0, t_up - t_back
        print(f"both ends back {t_up - t_back:.2f} s after the router restarted")
        assert abs(s.v) < 0.05  # stopped meanwhile (the router was gone for > 1.5 s)
        time.sleep(1.0)
        assert all(a.mode == wire.Mode.STOPPED and abs(a.v) < 0.05 for a in obs.since(t_up))
    finally:
        obs.close()
        _stop(op)
        rc, err = _stop(veh)
        _stop(router)
    assert rc == 0, err[-2000:]
    summ = json.loads(vs.read_text())
    stop = [t for t in summ["transitions"] if t["mode"] == "STOPPED"]
    assert stop and "link lost" in stop[0]["reason"]


def test_rogue_session_forges_and_replays_commands_the_car_does_not_move(tmp_path, child_env):
    cfg = _config(tmp_path)
    ep, op_ep = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    vs = tmp_path / "veh.json"
    veh = _start(["vehicle", "--config", cfg, "--listen", ep, "--no-camera", "--scenario", "longitudinal", "--summary", str(vs)], child_env)
    op = _start(["operator", "--config", cfg, "--connect", ep, "--listen", op_ep, "--driver", "scripted",
                 "--scenario", "longitudinal", "--speed", "60", "--headless"], child_env)
    k = keys.Keys("car1")
    obs = Observer(config.NetworkConfig(connect=[ep]), k)
    rogue = bus_mod.ZenohBus(config.NetworkConfig(connect=[ep, op_ep]))
    tape: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def record(key, payload, t):
        with lock:
            tape.append((key, payload))

    try:
        rogue.subscribe(k.sub(keys.FWD), record)
        rogue.subscribe(k.sub(keys.OP_EVENT), record)
        obs.wait(_driving, 30, "the car driving")
        # At least a second of the operator's waves on tape (50 at 50 Hz; a loaded machine
        # may join the rogue late, so wait for the count, not for a second).
        t_tape = time.monotonic() + 20
        while time.monotonic() < t_tape:
            with lock:
                if sum(1 for key, _ in tape if key.endswith("op/fwd")) > 50:
                    break
            time.sleep(0.05)
        rc, _ = _stop(op)  # the operator leaves: its shutdown request stops the car
        assert rc == 0
        obs.wait(lambda s: s.mode == wire.Mode.STOPPED and abs(s.v) < 0.05, STOP_BOUND_S + 5, "the stop")
        with lock:
            recorded = list(tape)
        assert sum(1 for key, _ in recorded if key.endswith("op/event")) >= 1 and len(recorded) > 50
        s = obs.latest()
        forged = auth.Sealer(b"\x00" * 32, "car1", seq0=time.time_ns() // 1000 + 10**9)  # wrong key, newest seq
        t0 = time.monotonic()
        n_forged = 0
        while time.monotonic() - t0 < 2.0:
            s = obs.latest()
            echo = s.t_send_ns
            arm = wire.ModeEvent(seq=0, t_send_ns=1, origin="operator", mode=wire.Mode.ARMED, pedals_at_rest=True)
            rogue.publish(k.pub(keys.OP_EVENT), forged.seal("op/event", wire.encode(arm), 1, s.session, echo), keys.OP_EVENT)
            fwd = wire.ForwardWave(seq=n_forged, t_send_ns=1, u=(500.0, 0.0), echo_seq=s.seq, echo_t_send_ns=echo)
            rogue.publish(k.pub(keys.FWD), forged.seal("op/fwd", wire.encode(fwd), 1, s.session, echo), keys.OP_EVENT)
            rogue.publish(k.pub(keys.FWD), wire.encode(fwd), keys.OP_EVENT)  # and unauthenticated
            n_forged += 1
            time.sleep(0.02)
        for key, payload in recorded:  # replay everything recorded, the arming request included
            rogue.publish(key, payload, keys.OP_EVENT)
        time.sleep(1.0)
        after = obs.since(t0)
        assert all(a.mode == wire.Mode.STOPPED for a in after)
        assert max(a.x for a in after) - min(a.x for a in after) < 0.05
    finally:
        rogue.close()
        obs.close()
        rc, err = _stop(veh)
        if op.poll() is None:
            op.kill()
    assert rc == 0, err[-2000:]
    summ = json.loads(vs.read_text())
    rej = summ["auth_rejected"]
    assert rej.get("bad_mac", 0) >= 2 * n_forged * 0.9, rej
    assert rej.get("unauthenticated", 0) >= n_forged * 0.9, rej
    assert rej.get("replay", 0) + rej.get("too_old", 0) >= 0.9 * len(recorded), (rej, len(recorded))
    assert [t["mode"] for t in summ["transitions"]].count("ARMED") == 1


def test_restarted_vehicle_comes_up_disarmed_and_stays_so(tmp_path, child_env):
    cfg = _config(tmp_path)
    ep, op_ep = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    args = ["vehicle", "--config", cfg, "--listen", ep, "--connect", op_ep, "--no-camera", "--scenario", "longitudinal"]
    veh = _start(args, child_env)
    op = _start(["operator", "--config", cfg, "--connect", ep, "--listen", op_ep, "--driver", "scripted",
                 "--scenario", "longitudinal", "--speed", "60", "--headless"], child_env)
    obs = Observer(config.NetworkConfig(connect=[op_ep]), keys.Keys("car1"))
    vs = tmp_path / "veh2.json"
    veh2 = None
    try:
        _, s1 = obs.wait(_driving, 30, "the car driving")
        veh.send_signal(signal.SIGKILL)
        veh.wait(timeout=10)
        veh2 = _start([*args, "--summary", str(vs)], child_env)
        _, s2 = obs.wait(lambda s: s.session != s1.session, 30, "the restarted vehicle")
        # the operator hears the new vehicle: its forward waves are fresh again
        t2, _ = obs.wait(lambda s: s.session == s2.session and 0 <= s.link_age_ms < 100, 10, "the operator's waves")
        time.sleep(2.0)
        after = [a for a in obs.since(t2) if a.session == s2.session]
        assert len(after) > 50 and all(a.mode == wire.Mode.DISARMED for a in after)
        assert all(a.F_applied < 0 and a.delta_applied == 0.0 for a in after)
    finally:
        obs.close()
        _stop(op)
        if veh.poll() is None:
            veh.kill()
        rc, err = _stop(veh2) if veh2 is not None else (0, "")
    assert rc == 0, err[-2000:]
    summ = json.loads(vs.read_text())
    assert "ARMED" not in [t["mode"] for t in summ["transitions"]]  # boot, the operator's shutdown stop, its own
    assert summ["auth_accepted"] > 50  # the operator's waves were valid, and still did not arm it


def test_estop_client_with_the_estop_credential_stops_and_latches(tmp_path, child_env):
    estop_key = tmp_path / "estop.key"
    auth.write_key(str(estop_key))
    cfg = _config(tmp_path, "")
    text = open(cfg).read().replace("[safety]\n", f'[safety]\nestop_key_file = "{estop_key}"\n')
    open(cfg, "w").write(text)
    ep, op_ep = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    vs = tmp_path / "veh.json"
    veh = _start(["vehicle", "--config", cfg, "--listen", ep, "--no-camera", "--scenario", "longitudinal", "--summary", str(vs)], child_env)
    op = _start(["operator", "--config", cfg, "--connect", ep, "--listen", op_ep, "--driver", "scripted",
                 "--scenario", "longitudinal", "--speed", "60", "--headless"], child_env)
    obs = Observer(config.NetworkConfig(connect=[ep]), keys.Keys("car1"))
    try:
        obs.wait(_driving, 30, "the car driving")
        # a wrong e-stop key is refused (the car keeps driving) ...
        bad = tmp_path / "bad.key"
        auth.write_key(str(bad))
        p = subprocess.run([*WAVEDRIVE, "estop", "--config", cfg, "--connect", ep, "--key", str(bad), "--kid", "estop",
                            "--wait", "1.5"], env=child_env, capture_output=True, text=True, timeout=60)
        assert p.returncode == 1, p.stdout + p.stderr
        assert obs.latest().mode == wire.Mode.ARMED
        # ... the e-stop credential stops the car, though it cannot drive it. The stop is timed
        # from the vehicle's own STOPPED event (its send time is this host's monotonic clock),
        # not from the client's start: the client's start-up (a Python process opening a
        # Zenoh session and hearing the vehicle's session first) is not stopping time.
        p = subprocess.run([*WAVEDRIVE, "estop", "--config", cfg, "--connect", ep, "--reason", "observer saw a child"],
                           env=child_env, capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, p.stderr
        ev = next((e for e in list(obs.events) if e.mode == wire.Mode.STOPPED and "e-stop" in e.reason), None)
        assert ev is not None and "observer saw a child" in ev.reason, [e.reason for e in obs.events]
        _assert_stopped_latched(obs, ev.t_send_ns / 1e9 - 0.5, hold_s=1.5)  # the operator keeps sending: still latched
    finally:
        obs.close()
        _stop(op)
        rc, err = _stop(veh)
    assert rc == 0, err[-2000:]
    summ = json.loads(vs.read_text())
    assert summ["auth_rejected"].get("bad_mac", 0) >= 1


def test_exposed_or_bad_key_file_fails_at_startup_naming_it(tmp_path, child_env):
    cfg = _config(tmp_path)
    key = tmp_path / "car1.key"
    os.chmod(key, 0o644)
    for cmd in (["vehicle", "--no-camera"], ["operator", "--driver", "scripted", "--headless"]):
        p = subprocess.run([*WAVEDRIVE, *cmd, "--config", cfg, "--listen", f"tcp/127.0.0.1:{free_port()}"],
                           env=child_env, capture_output=True, text=True, timeout=60)
        assert p.returncode == 2, (cmd, p.stderr)
        assert str(key) in p.stderr and "safety.key_file" in p.stderr and "chmod 600" in p.stderr
        assert key.read_text().strip() not in p.stderr + p.stdout  # the key is never printed
    bad = tmp_path / "bad.toml"
    bad.write_text("[safety]\nhold_s = 0.5\nbrake_after_s = 0.2\n")
    p = subprocess.run([*WAVEDRIVE, "vehicle", "--config", str(bad)], env=child_env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and str(bad) in p.stderr and "safety" in p.stderr and "brake_after_s" in p.stderr


def test_a_simulated_run_that_ends_stopped_says_why(capsys):
    """One of the three seeds in the 10,000-run Monte Carlo that ended STOPPED (README, Sweeps): a forward
    wave's long GEV draw, delivered in order, left the watchdog without a wave for 320 ms."""
    from wavedrive.common.tools.cli import main

    args = ["sim", "lateral", "--speed", "60", "--delay", "gev", "--seed", "546265805"]
    assert main([*args, "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["mode_at_end"] == "STOPPED"
    assert [c["mode"] for c in m["mode_changes"]] == ["ARMED", "STOPPED"]
    assert m["mode_changes"][-1]["reason"] == "link lost: no valid forward wave for 320 ms (limit 300 ms)"
    assert main(args) == 0
    assert "ended STOPPED: link lost: no valid forward wave for 320 ms" in capsys.readouterr().out
    # a run that stays ARMED lists its arming only, and its text says nothing of an end
    assert main(["sim", "lateral", "--speed", "60", "--duration", "3", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["mode_at_end"] == "ARMED" and [c["mode"] for c in m["mode_changes"]] == ["ARMED"]
