"""`wavedrive bench sim`: the same-run reference baseline, the profile, the call-cost comparison."""

import math
import sys
from pathlib import Path

import pytest

from wavedrive.common import kernels
from wavedrive.common.kernels import Impl
from wavedrive.netem.studies import bench_sim

pytestmark = pytest.mark.skipif(not kernels.available(), reason=f"numba cannot run here: {kernels.JIT_ERROR}")


def test_speed_measures_both_implementations_in_one_run():
    sp = bench_sim.speed([Impl.COMPILED, Impl.REFERENCE], repeat=3)
    c, r = sp[Impl.COMPILED], sp[Impl.REFERENCE]
    assert c["sim_seconds"] == r["sim_seconds"] == 90.0 and c["runs"] == r["runs"] == 3
    # The kernels speed up the plant and the RBFN: the least CPU time of interleaved runs, measured
    # 1.47-2.0x over ten invocations of `wavedrive bench sim --json --repeat 5` on one day; 1.15 leaves
    # room for a noisy machine. One run each (wall time) was not enough: the machine's speed moved
    # between the two, and once the compiled run came out as slow as the reference one (116x, 116x).
    assert c["realtime_factor_cpu_best"] > 1.15 * r["realtime_factor_cpu_best"], (c, r)


def test_profile_splits_a_period_into_components():
    pr = bench_sim.profile(Impl.REFERENCE, runs=1, duration=20.0)  # 1000 periods
    comps = pr["components"]
    assert {"plant", "controller (RBFN)", "trajectory", "link (netem scheduler, delay, loss)", "wave channels + energy",
            "vehicle node (modes, limits, telemetry)", "operator node (driver, leader, safety)"} <= set(comps)
    assert sum(row["share"] for row in comps.values()) == pytest.approx(1.0)
    assert sum(row["us"] for row in comps.values()) == pytest.approx(pr["period_us"])
    assert pr["samples"] > 1000
    # the reference's plant and controller are the largest single share of a period (measured 0.32)
    assert comps["plant"]["share"] + comps["controller (RBFN)"]["share"] > 0.2, comps


def test_casadi_calls_cost_more_than_numba_dispatch():
    costs = bench_sim.casadi_call_costs(n=2000)
    assert all(v is None or (math.isfinite(v) and v > 0) for k, v in costs.items() if k.endswith("_us"))
    # measured 26 us against 0.4 us
    assert costs["casadi_function_us"] > 5 * costs["numba_same_function_us"]
    if costs["casadi_ctypes_us"] is not None:
        assert costs["casadi_ctypes_us"] > costs["numba_same_function_us"]


def test_interpreter_work_is_the_same_on_every_run():
    # counts, not times: two runs of the same code give the same figures whatever the machine's load
    a = bench_sim.interpreter_work(first=20, periods=10)
    b = bench_sim.interpreter_work(first=20, periods=10)
    assert a == b, (a, b)
    for case in bench_sim.WORK_CASES:
        w = a[case]
        assert w["periods"] == 10
        # measured ~125 Python calls and ~6,000 bytecodes a period (`wavedrive bench sim --interp`)
        assert 50 < w["python_calls_per_period"] < 1000 and 1000 < w["bytecodes_per_period"] < 50_000, w
        # ~135 calls of C functions (numba's kernels, math, builtins), 5 of them min/max (`--interp`); more than
        # 10 would mean the builtins (~250 ns a call on 3.11) came back into the period's code
        assert 20 < w["c_calls_per_period"] < 2000 and 0 <= w["min_max_calls_per_period"] <= 10, w


def test_compile_probe_covers_the_periods_modules_and_runs_the_copies_it_makes(tmp_path):
    """`wavedrive bench compile`'s module list names files that exist and every file `bench sim
    --profile` charges a period's time to; its copy of the package is what a child imports."""
    from wavedrive.netem.studies import bench_compile

    root = bench_compile.package_root()
    assert all((root / m).is_file() for m in bench_compile.PERIOD_MODULES)
    files = {m for _, marks in bench_sim._COMPONENTS for m in marks if m.endswith(".py")}
    listed = set(bench_compile.PERIOD_MODULES) | set(bench_compile.NOT_COMPILED)
    assert files <= listed, files - listed
    bench_compile.copy_package(tmp_path)
    where = bench_compile.loaded_from(tmp_path)
    assert set(where) == {"wavedrive." + m[:-3].replace("/", ".") for m in bench_compile.PERIOD_MODULES}
    assert all(Path(f).resolve().is_relative_to(tmp_path.resolve()) and f.endswith(".py") for f in where.values()), where


def test_compile_probe_without_cython_says_how_to_get_it(monkeypatch, capsys):
    import argparse

    from wavedrive.netem.studies import bench_compile

    monkeypatch.setitem(sys.modules, "Cython", None)  # import Cython raises ImportError
    p = argparse.ArgumentParser()
    bench_compile.add_arguments(p)
    assert bench_compile.run(p.parse_args([])) == 2
    assert "pip install cython" in capsys.readouterr().err
    assert bench_compile.run(p.parse_args(["--rounds", "0"])) == 2
    assert "--rounds and --repeat must be >= 1, got 0" in capsys.readouterr().err
