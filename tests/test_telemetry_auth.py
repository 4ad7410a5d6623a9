"""Vehicle -> operator authentication: the vehicle seals its backward waves, state and
events with the drive key; the operator uses only authentic, fresh, unreplayed ones.
And the session ids both ends put in their waves: a restarted end resets the other's
energy counters."""

import json
import signal
import subprocess
import sys
import threading
import time

import pytest

from wavedrive.common.params import preset
from wavedrive.common.runtime import auth, config, keys, wire
from wavedrive.common.runtime import bus as bus_mod
from wavedrive.common.scenario import build
from wavedrive.operator.inputs import ScriptedDevice
from wavedrive.operator.process import OperatorNode
from wavedrive.operator.process import make_core as op_core
from wavedrive.vehicle.backend import SimBackend
from wavedrive.vehicle.process import VehicleNode
from wavedrive.vehicle.process import make_core as veh_core

KEY = bytes(range(32))
MS = 1_000_000


def _back(seq=0, session=7, t=1):
    return wire.encode(wire.BackwardWave(seq=seq, t_send_ns=t, w=(0.0, 0.0), session=session))


def test_the_operator_verifier_by_reason():
    v = auth.TelemetryVerifier(KEY, "car1", 1000 * MS)
    veh = auth.Sealer(KEY, "car1", seq0=100)
    now = 10_000 * MS
    # authentic but echoing no operator time yet: refused, yet it teaches the session and a vehicle time to echo
    r = v.open("veh/back", veh.seal("veh/back", _back(), 5 * MS, session=7, echo_ns=0), now)
    assert r.reason == "unechoed" and v.session == 7 and v.vehicle_t_ns == 5 * MS
    ok = veh.seal("veh/back", _back(1), 6 * MS, session=7, echo_ns=now - 50 * MS)
    assert v.open("veh/back", ok, now)[1].seq == 101
    assert v.open("veh/back", ok, now).reason == "replay"
    older = auth.Sealer(KEY, "car1", seq0=50).seal("veh/back", _back(2), 7 * MS, session=7, echo_ns=now - 10 * MS)
    assert v.open("veh/back", older, now).reason == "out_of_order"
    assert v.open("veh/back", veh.seal("veh/back", _back(3), 8 * MS, 7, now - 5000 * MS), now).reason == "too_old"
    assert v.open("veh/back", auth.Sealer(b"x" * 32, "car1").seal("veh/back", _back(), 1, 7, now), now).reason == "bad_mac"
    # an operator's command sealed with the same key cannot pass for telemetry (the stream is in the MAC)
    assert v.open("veh/back", veh.seal("op/fwd", _back(), 1, 7, now - MS), now).reason == "bad_mac"
    assert v.open("veh/back", _back(), now).reason == "unauthenticated"
    # a restarted vehicle: a new session, its own sequence (even a lower one) is fresh
    again = auth.Sealer(KEY, "car1", seq0=10).seal("veh/back", _back(session=8), 9 * MS, session=8, echo_ns=now - MS)
    assert v.open("veh/back", again, now)[1].session == 8 and v.session == 8
    assert dict(v.counts) == {"unechoed": 1, "too_old": 1, "replay": 1, "out_of_order": 1, "bad_mac": 2,
                              "unauthenticated": 1}
    assert set(v.counts) <= set(auth.TELEMETRY_REASONS)
    assert v.accepted == 2 and "00" not in repr(v)


def _pair(b, clock, cfg, p, sc, session):
    veh = VehicleNode(cfg, b, SimBackend(p, state=(0, 0, 0, sc.v0, 0, 0, 0), clock=clock, paused=True),
                      veh_core(cfg, p), p, clock, scenario=sc, session=session)
    return veh


def test_a_restarted_end_resets_the_other_ends_energy_counters():
    """Both nodes on the in-memory bus; the operator restarts (a new node, a new session):
    the vehicle zeroes its wave energy counters and says so; then the vehicle restarts and
    the operator does the same."""
    now = [5_000_000_000]
    clock = lambda: now[0]  # noqa: E731
    cfg = config.Config()
    p = preset("full")
    sc = build("lateral", 60.0)
    b = bus_mod.MemoryBus(clock)
    veh = _pair(b, clock, cfg, p, sc, session=11)
    op = OperatorNode(cfg, b, op_core(p), ScriptedDevice("lateral", 60.0, p), clock, decode_frames=False, session=21)

    def run(n, v, o):
        for _ in range(n):
            o.tick(now[0])
            v.tick(now[0])
            now[0] += 20_000_000

    run(150, veh, op)
    e_before = abs(veh.core.ch1.E_out) + abs(veh.core.ch2.E_out)
    assert e_before > 1.0 and veh.op_session == 21 and veh.energy_resets == 0
    op.close()
    op2 = OperatorNode(cfg, b, op_core(p), ScriptedDevice("lateral", 60.0, p), clock, decode_frames=False, session=22)
    # the latest-value filter lets a restarted sender's low sequence numbers in after 25 older ones
    for _ in range(40):
        run(1, veh, op2)
        if veh.energy_resets:
            break
    assert veh.op_session == 22 and veh.energy_resets == 1
    # counted from zero: exactly this period's x_f y_f dt (wave.WaveChannel), not the old sum
    x_f, m = veh.last_step.x_f, veh.last_meas
    assert veh.core.ch1.E_out == pytest.approx(x_f[0] * m.vx * 0.02, rel=1e-9, abs=1e-9), (veh.core.ch1.E_out, e_before)
    run(100, veh, op2)
    e_op = abs(op2.core.ch1.E_in) + abs(op2.core.ch2.E_in)
    assert e_op > 0.0 and op2.energy_resets == 0
    veh.close()
    veh2 = _pair(b, clock, cfg, p, sc, session=12)
    run(27, veh2, op2)
    assert op2.veh_session == 12 and op2.energy_resets == 1
    assert abs(op2.core.ch1.E_in) + abs(op2.core.ch2.E_in) < 0.05 * e_op + 1e-9
    op2.close()
    veh2.close()


def test_a_real_operator_refuses_forged_and_replayed_telemetry(tmp_path, endpoint, child_env):
    """A real operator process with a key, no vehicle: this test plays the vehicle's part on
    Zenoh. Plain, wrongly keyed and replayed backward waves and a forged ARMED state are
    refused and counted; the one authentic, fresh wave is used (heard once)."""
    key = tmp_path / "car1.key"
    auth.write_key(str(key))
    (tmp_path / "car.toml").write_text(f'[safety]\nkey_file = "{key}"\n')
    summary = tmp_path / "op.json"
    cfg = config.merge(config.Config(), {"network": {"listen": [endpoint], "connect": []}})
    k = cfg.keys()
    fwd: list[wire.ForwardWave] = []
    lock = threading.Lock()

    def on_fwd(key_expr, payload, t):
        env = wire.decode(payload, wire.Sealed)
        if isinstance(env, wire.Sealed):
            m = wire.decode(env.body, wire.ForwardWave)
            if isinstance(m, wire.ForwardWave):
                with lock:
                    fwd.append(m)

    sealer = auth.Sealer(auth.load_key(str(key)), "car1", seq0=1000)
    forger = auth.Sealer(b"f" * 32, "car1", seq0=1000)
    with bus_mod.ZenohBus(cfg.network) as b:
        b.subscribe(k.sub(keys.FWD), on_fwd)
        op = subprocess.Popen([sys.executable, "-m", "wavedrive.common", "operator", "--config", str(tmp_path / "car.toml"),
                               "--connect", endpoint, "--driver", "scripted", "--scenario", "lateral", "--headless",
                               "--summary", str(summary)], env=child_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
        try:
            def send(stream, payload):
                b.publish(k.pub(stream), payload, stream)

            t_end = time.monotonic() + 20
            # authentic but unechoed: teaches the operator our session, so it starts sending sealed waves
            while time.monotonic() < t_end and not fwd:
                send(keys.BACK, sealer.seal("veh/back", _back(0, 99, time.monotonic_ns()), time.monotonic_ns(), 99, 0))
                time.sleep(0.05)
            assert fwd, "the operator never sent a forward wave"
            with lock:
                echo = fwd[-1].t_send_ns
            state = wire.encode(wire.VehicleState(seq=1, t_send_ns=time.monotonic_ns(), t=0.0, x=0.0, y=0.0, yaw=0.0,
                                                  v=0.0, yaw_rate=0.0, mode=wire.Mode.ARMED, session=99))
            for _ in range(5):
                send(keys.BACK, _back(5, 99, time.monotonic_ns()))  # plain: unauthenticated
                send(keys.BACK, forger.seal("veh/back", _back(6, 99, 1), time.monotonic_ns(), 99, echo))  # bad_mac
                send(keys.STATE, forger.seal("veh/state", state, time.monotonic_ns(), 99, echo))  # a forged ARMED
                time.sleep(0.02)
            good = sealer.seal("veh/back", _back(7, 99, time.monotonic_ns()), time.monotonic_ns(), 99, echo)
            for _ in range(4):
                send(keys.BACK, good)  # once authentic, then replays
                time.sleep(0.05)
            time.sleep(0.3)
        finally:
            op.send_signal(signal.SIGTERM)
            _out, err = op.communicate(timeout=30)
    # it never armed (the forged ARMED state was not believed; no real vehicle answered it)
    assert op.returncode == 1 and "the vehicle never armed" in err, err[-2000:]
    s = json.loads(summary.read_text())
    rej = s["telemetry_rejected"]
    assert s["telemetry_auth"] and s["telemetry_accepted"] == 1, s
    assert rej.get("unauthenticated", 0) >= 5 and rej.get("bad_mac", 0) >= 10 and rej.get("replay", 0) >= 3, rej
    assert rej.get("unechoed", 0) >= 1  # the vehicle's messages before it heard an authenticated command
    assert s["back_msgs_received"] == 1 and s["state_msgs_received"] == 0, s  # only the authentic wave was used
    assert not any(e["mode"] == "ARMED" for e in s.get("events_seen", [])), s


def test_a_reject_count_keeps_what_its_last_rejection_was_for():
    rc = wire.RejectCounter()
    rc.add("veh/back", wire.Rejected("unechoed", "first"))
    rc.add("veh/back", wire.Rejected("unechoed", "second"))
    rc.add("veh/state", wire.Rejected("too_old", "echoes an operator time 1500 ms old (limit 1000 ms)"))
    assert rc.as_dict() == {"veh/back": {"unechoed": 2}, "veh/state": {"too_old": 1}}
    assert rc.last_as_dict() == {"veh/back": {"unechoed": "second"},
                                 "veh/state": {"too_old": "echoes an operator time 1500 ms old (limit 1000 ms)"}}
