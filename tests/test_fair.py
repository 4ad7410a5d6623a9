"""The realistic full-size plant (common/plant.py RealisticPlant) and the fair comparison study (netem/studies/fair.py)."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from wavedrive.common import scenario as S
from wavedrive.common.params import preset
from wavedrive.common.plant import REALISTIC_FULL, Gyro, Plant, RealisticParams, RealisticPlant, WheelSpeedSensor, lag_step, make_plant
from wavedrive.common.signals import Command, Environment

DT = 0.02


def test_ideal_plant_is_unchanged():
    """plant="ideal" is the plant simulate() always built: the same class, and the same traces bit for bit."""
    from wavedrive.netem.sim import simulate

    sc = replace(S.longitudinal(60.0), t_dist=4.0, duration=8.0)
    seen = []
    a = simulate(sc, controller="pid", seed=3, hold_on_overrun=False, observer=lambda w: seen.append(type(w.backend.plant)))
    b = simulate(sc, controller="pid", seed=3, hold_on_overrun=False, plant="ideal")
    assert set(seen) == {Plant}
    for k in a.traces:
        if k != "tE_us":  # the controller's CPU time, measured
            assert np.array_equal(a.traces[k], b.traces[k]), k
    for k in ("t1_s", "h1_kmh", "t2_s", "h2_kmh"):
        assert a.metrics[k] == b.metrics[k], k
    assert math.isfinite(a.metrics["h2_kmh"])


def test_realistic_plant_runs_in_the_simulator_and_scores_the_truth():
    from wavedrive.netem.sim import simulate

    seen = []
    sc = S.longitudinal(60.0, duration=6.0)
    r = simulate(sc, controller="rbfn", seed=0, hold_on_overrun=False, plant="realistic",
                 observer=lambda w: seen.append((w.backend.plant.last_true.vx, w.vehicle.last_meas.vx)))
    true, read = np.array(seen).T
    assert np.all(np.isfinite(r.traces["v"]))
    assert np.allclose(r.traces["v"], true[-len(r.traces["v"]):])  # the traces are the truth ...
    assert 0 < np.abs(read - true).max() < 0.5  # ... the controller saw readings that differ from it


def test_drive_force_lag_reaches_63_percent_after_tau_e():
    """A force step below the rate limit: 1 - 1/e of it after tau_e (exact zero-order-hold discretisation)."""
    p = preset("full")
    plant = RealisticPlant(p, (0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0))
    n = round(REALISTIC_FULL.tau_e / DT)
    for _ in range(n):
        plant.step(Command(1000.0, 0.0), Environment(), DT)
    assert plant.F_drive == pytest.approx(1000.0 * (1.0 - math.exp(-1.0)), rel=1e-9)
    assert plant.F_brake == 0.0


def test_brake_lag_and_rate_limit():
    rp = REALISTIC_FULL
    F, hist = 0.0, [0.0]
    for _ in range(60):  # a 10 kN step: the lag asks 20 kN/s at first, the limit allows 7.5 kN/s
        F = lag_step(F, 10_000.0, rp.tau_e, rp.dF_max, DT)
        hist.append(F)
    rate = np.diff(hist) / DT
    assert rate.max() <= rp.dF_max * (1 + 1e-12)
    assert rate[0] == pytest.approx(rp.dF_max)  # the limit binds at the step
    assert hist[-1] < 10_000.0 * (1 - math.exp(-60 * DT / rp.tau_e))  # slower than the lag alone
    p = preset("full")
    plant = RealisticPlant(p, (0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0))
    for _ in range(15):  # 0.3 s of braking: 1 - exp(-2) of the command (tau_b = 0.15 s, no dead time)
        plant.step(Command(-3000.0, 0.0), Environment(), DT)
    assert plant.F_brake == pytest.approx(-3000.0 * (1.0 - math.exp(-0.3 / rp.tau_b)), rel=1e-9)
    delayed = RealisticPlant(p, (0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0), rp=RealisticParams(brake_delay=0.1))
    for _ in range(5):  # within the dead time nothing brakes
        delayed.step(Command(-3000.0, 0.0), Environment(), DT)
    assert delayed.F_brake == 0.0
    delayed.step(Command(-3000.0, 0.0), Environment(), DT)
    assert delayed.F_brake < 0.0


def test_gyro_noise_matches_the_data_sheet():
    """BMI088: 0.014 °/s/√Hz over 25 Hz -> σ 0.07 °/s (5000 samples: the estimate's spread is 1 %; bound 5 %);
    the zero-rate offset ±1 °/s as 3σ (400 seeds: spread 3.5 %; bound 15 %)."""
    g = Gyro(REALISTIC_FULL, DT, np.random.default_rng(1))
    x = np.array([g.read(0.0) for _ in range(5000)])
    assert np.degrees(x.std()) == pytest.approx(0.07, rel=0.05)
    assert abs(x.mean() - g.bias0) < 5 * g.sigma / math.sqrt(5000) + 1e-5  # the drift is 2 °/h: 1e-5 rad/s
    biases = [Gyro(REALISTIC_FULL, DT, np.random.default_rng(s)).bias0 for s in range(400)]
    assert np.degrees(np.std(biases)) == pytest.approx(1.0 / 3.0, rel=0.15)


def test_wheel_speed_reading():
    """48-tooth tone wheel, M/T: unbiased at speed (tooth-pitch errors average out over turns), a spread of
    ~0.1-0.5 % (measured: 0.016 m/s at 16.7 m/s, 0.02 m/s at 4.2 m/s; bound 3x), a widened window at crawl."""
    p = preset("full")
    for v, spread in ((16.67, 0.05), (4.17, 0.06)):
        w = WheelSpeedSensor(REALISTIC_FULL, p.wheel_radius, np.random.default_rng(2))
        r = np.array([w.read(v * DT * k, v * DT * (k + 1), DT) for k in range(3000)], dtype=float)
        r = r[np.isfinite(r)]
        assert abs(r.mean() - v) < 0.002 * v
        assert 0 < r.std() < spread
    plant = RealisticPlant(p, (0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0))  # 0.5 m/s: 1 cm a period, a tooth is 4 cm
    reads, hold = [], p.m * 9.81 * p.f_roll
    plant.preload(hold)
    for _ in range(100):
        plant.step(Command(hold, 0.0), Environment(), DT)
        reads.append(plant.measurement().vx)
    assert reads[-1] == pytest.approx(plant.state[3], rel=0.05)


def test_bad_plant_is_rejected_naming_the_option(capsys):
    from wavedrive.netem import sim_cli
    from wavedrive.netem.sim import simulate
    from wavedrive.netem.studies import fair

    for mod in (sim_cli, fair):
        p = argparse.ArgumentParser(prog="x")
        mod.add_arguments(p)
        with pytest.raises(SystemExit) as e:
            p.parse_args((["longitudinal"] if mod is sim_cli else ["--out", "d"]) + ["--plant", "stiff"])
        assert e.value.code == 2
        assert "--plant" in capsys.readouterr().err
    with pytest.raises(ValueError, match="plant 'stiff'"):
        simulate(S.longitudinal(15.0, duration=1.0), plant="stiff")
    with pytest.raises(ValueError, match="plant model 'stiff'"):
        make_plant("stiff", preset("full"))
    with pytest.raises(ValueError, match="preset 'scale'"):
        simulate(S.longitudinal(3.6, duration=1.0), params=preset("scale"), plant="realistic")
    with pytest.raises(ValueError, match="tau_e"):
        RealisticParams(tau_e=0.0)


def test_quick_study(tmp_path):
    """`wavedrive experiment fair --quick`: one pool, both plants; the files, the units, the budget per controller."""
    from wavedrive.netem.studies import fair

    p = argparse.ArgumentParser()
    fair.add_arguments(p)
    args = p.parse_args(["--out", str(tmp_path), "--quick", "--evals", "2", "--controllers", "pid",
                         "--executor", "local:2"])
    assert fair.run(args) == 0
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["plants"] == ["ideal", "realistic"]
    for key, s in data["search"].items():
        assert s["evaluations"] == 2, key
        assert len({tuple(r["x"]) for r in s["all"]}) == 2, key  # today's values and one point of the search
        assert s["best_cost"] <= s["today_cost"]
    assert len(data["report"]) == 2 * 1 * 2 * 2  # plants x controllers x (tuned, today) x speeds
    md = (tmp_path / "fair.md").read_text()
    assert "## realistic plant" in md and "h2 [km/h] @60" in md and "Lowest tuned cost" in md
    assert (tmp_path / "fair.png").stat().st_size > 1000


def test_the_tuned_designs_are_the_committed_studys():
    """fair.TUNED (what the tables' plant axis and the baselines' tests run) is results/fair/results.json's best."""
    import pathlib

    from wavedrive.netem.studies import fair

    root = pathlib.Path(__file__).resolve().parent.parent / "results"
    found = {}
    for f in sorted(root.glob("fair*/results.json")):
        found.update({tuple(k.split("/")): tuple(s["best"]) for k, s in json.loads(f.read_text())["search"].items()})
    assert found == fair.TUNED
    assert fair.tuned_options("realistic", "direct") is None
    assert fair.tuned_options("ideal", "pid")["gains"].kp_long == fair.TUNED[("ideal", "pid")][0]


def test_the_tables_plant_axis_runs_the_tuned_designs_on_both_plants():
    """ad_vel_plant (netem/studies/plant_table.py): every tuned controller x plant x the study's speeds; a job
    of another table gets nothing added; the quick set is the RBFN at 60 km/h on both plants."""
    from wavedrive.netem.studies import experiments, fair, plant_table

    full = plant_table.jobs(quick=False)
    tuned = {k for k in fair.TUNED if k[1] != "nmpc"}  # NMPC: left out (plant_table's docstring says why)
    assert {(j["plant"], j["controller"]) for j in full} == tuned
    assert sorted({j["speed"] for j in full}) == list(fair.SPEEDS_KMH) and len(full) == 2 * len(tuned)
    assert [(j["plant"], j["speed"]) for j in plant_table.jobs(quick=True)] == [("ideal", 60.0), ("realistic", 60.0)]
    kw = plant_table.simulate_kwargs(full[1])
    assert kw["plant"] == full[1]["plant"] and kw["lateral_channel"] == fair.LATERAL
    assert kw["controller_options"]["config"].long_omega == fair.TUNED[(full[1]["plant"], "rbfn")][0]
    assert plant_table.simulate_kwargs({"table": "ad_vel_all"}) == {}
    assert sum(j["table"] == plant_table.TABLE for j in experiments._plan(quick=True)) == 2
