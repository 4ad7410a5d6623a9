"""Controller outputs to VESC commands: numbers, limits, clip counting, non-finite inputs, config validation."""

from __future__ import annotations

import math

import msgspec
import pytest

from wavedrive.vehicle.vesc import mapping as m
from wavedrive.vehicle.vesc import protocol as p


def test_defaults_are_the_f1tenth_values_and_derived_drivetrain():
    cfg = m.VescConfig()
    # f1tenth_system f1tenth_stack/config/vesc.yaml
    assert (cfg.speed_to_erpm_gain, cfg.speed_to_erpm_offset) == (4614.0, 0.0)
    assert (cfg.steering_angle_to_servo_gain, cfg.steering_angle_to_servo_offset) == (-1.2135, 0.5304)
    assert (cfg.servo_min, cfg.servo_max) == (0.15, 0.85)
    # G = 4614 * 2 pi 0.05 / (60 * 2) = 12.08; k_t = 60 / (2 pi 3500) = 2.728e-3 N m/A
    assert cfg.gear_ratio == pytest.approx(12.081, rel=1e-3)
    assert cfg.torque_constant == pytest.approx(2.7284e-3, rel=1e-3)
    # 1 m/s at the wheel -> G rad/s... -> ERPM: consistent with the gain by construction
    wheel_rpm = 60.0 / (2 * math.pi * cfg.wheel_radius_m)
    assert wheel_rpm * cfg.gear_ratio * cfg.motor_pole_pairs == pytest.approx(4614.0)


def test_force_to_current_and_brake():
    cfg = m.VescConfig()
    st = m.MappingStats()
    npa = cfg.torque_constant * cfg.gear_ratio * cfg.drivetrain_efficiency / cfg.wheel_radius_m
    cmd = m.force_to_command(cfg, 6.0, st)
    assert isinstance(cmd, p.SetCurrent) and cmd.current == pytest.approx(6.0 / npa)
    cmd = m.force_to_command(cfg, -3.0, st)
    assert isinstance(cmd, p.SetCurrentBrake) and cmd.current == pytest.approx(3.0 / npa)
    assert m.force_to_command(cfg, 0.0, st) == p.SetCurrent(0.0)
    assert st == m.MappingStats()  # nothing clipped or rejected yet
    big = m.force_to_command(cfg, 1e4, st)
    assert big == p.SetCurrent(cfg.current_max_a) and st.force_clipped == 1
    assert m.force_to_command(cfg, -1e4, st) == p.SetCurrentBrake(cfg.brake_current_max_a) and st.force_clipped == 2


def test_duty_mode():
    cfg = m.VescConfig(drive_mode=m.DriveMode.DUTY, duty_force_n=40.0, duty_max=0.9)
    st = m.MappingStats()
    assert m.force_to_command(cfg, 20.0, st) == p.SetDuty(0.5)
    assert m.force_to_command(cfg, 100.0, st) == p.SetDuty(0.9) and st.force_clipped == 1


def test_steering_to_servo_with_clips_counted():
    cfg = m.VescConfig()
    st = m.MappingStats()
    assert m.steering_to_servo(cfg, 0.0, st) == pytest.approx(0.5304)
    assert m.steering_to_servo(cfg, 0.1, st) == pytest.approx(0.5304 - 0.12135)
    assert st.servo_clipped == 0
    assert m.steering_to_servo(cfg, 0.5, st) == 0.15  # -1.2135*0.5+0.5304 = -0.076 -> 0.15
    assert m.steering_to_servo(cfg, -0.5, st) == 0.85
    assert st.servo_clipped == 2
    assert m.servo_to_steering(cfg, m.steering_to_servo(cfg, 0.2, st)) == pytest.approx(0.2)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_inputs_give_the_safe_command(bad):
    cfg = m.VescConfig()
    st = m.MappingStats()
    assert m.force_to_command(cfg, bad, st) == p.SetCurrentBrake(0.0)
    assert m.steering_to_servo(cfg, bad, st) == cfg.servo_centre
    assert (st.force_nonfinite, st.steering_nonfinite) == (1, 1)
    # and what comes out always encodes (is finite)
    p.encode(m.force_to_command(cfg, bad, st))


def test_speed_from_erpm():
    cfg = m.VescConfig(speed_to_erpm_offset=100.0)
    assert m.erpm_to_speed(cfg, 4614.0 * 2 + 100.0) == pytest.approx(2.0)
    assert m.speed_to_erpm(cfg, 2.0) == pytest.approx(4614.0 * 2 + 100.0)


def test_config_is_frozen_and_validated():
    cfg = msgspec.convert({"port": "/dev/ttyUSB1", "reply_timeout_s": 0.3}, m.VescConfig)
    assert cfg.port == "/dev/ttyUSB1" and cfg.reply_timeout_s == 0.3
    with pytest.raises(AttributeError):
        cfg.port = "x"  # type: ignore[misc]
    with pytest.raises(msgspec.ValidationError, match="servo_gain"):
        msgspec.convert({"servo_gain": 1.0}, m.VescConfig)  # typo: unknown field
    with pytest.raises(msgspec.ValidationError, match="wheel_radius_m"):
        msgspec.toml.decode(b"wheel_radius_m = nan", type=m.VescConfig)
    with pytest.raises(msgspec.ValidationError, match="servo_min"):
        msgspec.convert({"servo_min": 0.9, "servo_max": 0.1}, m.VescConfig)
