"""VescBackend against the emulator over a real pseudo-terminal: real VESC bytes,
real pyserial, the real reader thread. The loops run at the vehicle's 50 Hz."""

from __future__ import annotations

import math
import os
import time

import pytest

from wavedrive.common.signals import Command
from wavedrive.vehicle.backend import ActuatorBackend, Rearmable
from wavedrive.vehicle.vesc.backend import VescBackend
from wavedrive.vehicle.vesc.emulator import CarParams, MotorMode, VescEmulator
from wavedrive.vehicle.vesc.mapping import VescConfig

PERIOD = 0.02


def config(port: str, **kw) -> VescConfig:
    base = dict(port=port, reconnect_interval_s=0.05, reply_timeout_s=0.3, brake_hold_s=0.2)
    base.update(kw)
    return VescConfig(**base)


def backend(port: str, **kw) -> VescBackend:
    # measure() waits for its replies up to 50 ms here (5 ms by default) so a
    # loaded test machine does not hand the assertions a reply one period old
    return VescBackend(config(port, **kw), wait_reply_s=0.05)


def drive(backend: VescBackend, cmd: Command, periods: int, fresh: bool = True) -> list:
    out = []
    for _ in range(periods):
        out.append(backend.measure())
        backend.apply(cmd, fresh)
        time.sleep(PERIOD)
    return out


def wait_for(pred, timeout: float = 2.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


@pytest.fixture
def emu():
    with VescEmulator(CarParams(timeout_ms=500, timeout_brake_current_a=10.0)) as e:
        yield e


def test_backend_satisfies_the_seam(emu):
    b = backend(emu.port_path)
    try:
        assert isinstance(b, ActuatorBackend) and isinstance(b, Rearmable)
        assert wait_for(lambda: b.fw_version is not None)
        assert b.fw_version.fw_name == "wavedrive-emulator"
    finally:
        b.close()


def test_commanded_current_accelerates_and_measured_speed_rises(emu):
    b = backend(emu.port_path)
    try:
        assert b.faulted() is None
        meas = drive(b, Command(F=8.0, delta=0.0), 30)
        speeds = [x.vx for x in meas]
        assert speeds[0] < 0.05 < speeds[10] < speeds[-1]
        car = emu.snapshot()
        assert car.mode is MotorMode.CURRENT and car.v > 1.0
        # the measured speed is the emulator's within one period of acceleration
        assert b.measure().vx == pytest.approx(emu.snapshot().v, abs=0.1)
        assert b.values.rpm == pytest.approx(4614.0 * b.measure().vx, rel=0.05)
        # COMM_ALIVE went out once per fresh period, and the firmware saw it
        assert b.stats.alive_sent == 30
        assert emu.firmware.stats.commands["Alive"] == 30
        assert b.faulted() is None and b.stats.reply_errors == 0
    finally:
        b.close()


def test_no_alive_without_fresh_commands(emu):
    b = backend(emu.port_path)
    try:
        drive(b, Command(F=2.0, delta=0.0), 10, fresh=False)
        assert b.stats.alive_sent == 0 and "Alive" not in emu.firmware.stats.commands
    finally:
        b.close()


def test_safe_stop_brakes_then_releases_and_centres_the_servo(emu):
    b = backend(emu.port_path)
    try:
        drive(b, Command(F=10.0, delta=0.25), 25)
        car = emu.snapshot()
        assert car.v > 1.0 and car.servo < 0.3
        b.measure()
        b.safe_stop()
        # servo centre is int16(0.5304*1000)/1000 on the wire; the two commands are separate frames
        assert wait_for(lambda: emu.snapshot().mode is MotorMode.BRAKE and abs(emu.snapshot().servo - 0.53) < 1e-9, 1.0)
        assert emu.snapshot().v > 0.5  # still rolling: it is the brake acting, not a stopped car
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:
            b.measure()
            b.safe_stop()
            time.sleep(PERIOD)
        car = emu.snapshot()
        assert car.v == 0.0 and car.mode is MotorMode.RELEASE
        assert b.measure().delta == pytest.approx(0.0, abs=1e-3)
    finally:
        b.close()


def test_firmware_timeout_fires_when_the_host_goes_quiet(emu):
    b = backend(emu.port_path)
    try:
        drive(b, Command(F=8.0, delta=0.0), 10)
        time.sleep(0.7)  # the host stops sending: only the firmware's timeout acts
        assert emu.has_timeout and emu.snapshot().mode is MotorMode.BRAKE
        # the backend sees status bit 0 in the next GET_VALUES reply (replies are asynchronous)
        assert wait_for(lambda: b.measure() is not None and b.values.status & 1, 1.0)
    finally:
        b.close()


def test_non_finite_command_never_reaches_the_wire(emu):
    b = backend(emu.port_path)
    try:
        drive(b, Command(F=math.nan, delta=math.inf), 3)
        assert b.mapping_stats.force_nonfinite == 3 and b.mapping_stats.steering_nonfinite == 3
        car = emu.snapshot()
        assert car.mode is MotorMode.BRAKE and car.setpoint == 0.0 and car.servo == pytest.approx(0.53)
        assert emu.firmware.stats.malformed == 0 and b.stats.nonfinite_commands == 0
    finally:
        b.close()


def test_imu_yaw_and_yaw_rate(emu):
    b = backend(emu.port_path)
    try:
        meas = drive(b, Command(F=8.0, delta=0.2), 40)
        assert b.imu_present is True
        before = emu.snapshot()
        last = b.measure()
        after = emu.snapshot()
        assert last.psi > 0.2 and meas[-1].psi > meas[20].psi
        # the reply was made between the two snapshots
        assert before.psi - 1e-3 <= last.psi <= after.psi + 1e-3
        assert last.r == pytest.approx(after.r, abs=0.1)
        assert last.delta == pytest.approx(0.2, abs=2e-3)
    finally:
        b.close()


@pytest.mark.parametrize("use_imu", [False, True])
def test_external_pose_without_imu(use_imu):
    with VescEmulator(CarParams(timeout_ms=0, has_imu=False)) as emu:
        b = backend(emu.port_path, use_imu=use_imu)
        try:
            # with use_imu, ten zero readings mark the IMU absent
            assert wait_for(lambda: b.measure() is not None and b.imu_present is False, 2.0)
            assert b.imu is None
            b.set_external_pose(1.0, 2.0, 0.3, 0.05)
            meas = b.measure()
            assert (meas.X, meas.Y, meas.psi, meas.r) == (1.0, 2.0, 0.3, 0.05)
            b.set_external_pose(math.nan, 0.0, 0.0, 0.0)  # ignored
            assert b.measure().X == 1.0
            assert b.faulted() is None
        finally:
            b.close()


def test_closing_the_pty_faults_the_backend(emu):
    b = backend(emu.port_path)
    try:
        drive(b, Command(F=5.0, delta=0.0), 5)
        assert b.faulted() is None
        emu.close()
        assert wait_for(lambda: b.faulted() is not None, 2.0)
        reason = b.faulted()
        assert emu.port_path in reason and ("lost" in reason or "failed" in reason), reason
        drive(b, Command(F=5.0, delta=0.0), 3)  # never raises while faulted
        b.safe_stop()
        assert b.faulted() is not None
    finally:
        b.close()


def test_no_replies_is_a_fault():
    master, slave = os.openpty()  # a port where nothing answers
    try:
        b = VescBackend(config(os.ttyname(slave), reply_timeout_s=0.1), wait_reply_s=0.0)
        try:
            assert b.faulted() is None
            drive(b, Command(), 10)
            reason = b.faulted()
            assert reason is not None and "no reply" in reason
        finally:
            b.close()
    finally:
        os.close(master)
        os.close(slave)


def test_restart_on_the_same_path_reconnects_disarmed(tmp_path):
    link = str(tmp_path / "vesc")
    prm = CarParams(timeout_ms=500)
    emu1 = VescEmulator(prm, link_path=link).start()
    b = backend(link)
    try:
        drive(b, Command(F=5.0, delta=0.0), 5)
        assert b.armed() and not b.reconnected(), (b.transport.losses, b.transport.connections, b.faulted())
        emu1.close()
        assert wait_for(lambda: b.faulted() is not None, 2.0)
        with VescEmulator(prm, link_path=link) as emu2:
            assert wait_for(lambda: b.faulted() is None, 2.0), b.faulted()
            assert b.reconnected() and not b.reconnected()  # reported once
            assert not b.armed()
            drive(b, Command(F=8.0, delta=0.3), 10)  # disarmed: only safe commands go out
            car = emu2.snapshot()
            assert car.v == 0.0 and car.servo == pytest.approx(0.53) and car.mode is MotorMode.RELEASE
            b.arm()
            drive(b, Command(F=8.0, delta=0.0), 15)
            assert emu2.snapshot().v > 0.3 and b.faulted() is None
    finally:
        b.close()
        emu1.close()
