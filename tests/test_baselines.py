"""Baseline controllers (PID, LQR, MPC, NMPC), the DLC scenario, and the reproduction command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are
from scipy.signal import cont2discrete

from wavedrive.common import scenario as S
from wavedrive.common.lateral import error_model
from wavedrive.common.params import preset
from wavedrive.common.signals import Measurement, Reference
from wavedrive.netem.sim import simulate
from wavedrive.vehicle.controllers import make, names

FULL = preset("full")
ALL = ["rbfn", "pid", "lqr", "mpc", "nmpc", "nmpc-ipopt", "nmpc-sqp"]


def test_every_baseline_is_registered():
    assert set(ALL) <= set(names())


@pytest.mark.parametrize("name", ALL)
def test_every_controller_tracks_the_nominal_case(name):
    # Longitudinal: the speed step from 54 to 60 km/h, no disturbance.
    lo = simulate(S.longitudinal(60.0, disturbance=False, duration=10.0), controller=name, hold_on_overrun=False)
    tr = lo.traces
    assert np.all(np.isfinite(tr["v"]))
    assert abs(tr["v"][-1] - 60.0 / 3.6) * 3.6 < 0.6, "speed not within 0.6 km/h of the target after 8 s"
    assert np.abs(tr["tde1"][50:]).max() < 0.3, "speed tracking error vs the desired trajectory above 0.3 m/s"
    # Lateral: the 3.5 m lane change within 3 s at 60 km/h, no bank.
    la = simulate(S.lateral(60.0, disturbance=False, duration=10.0), controller=name, hold_on_overrun=False)
    tr = la.traces
    assert abs(tr["Y"][-1] - 3.5) < 0.05, "not in the target lane (+-5 cm) 5 s after the lane change"
    assert np.abs(tr["te2"]).max() < 0.3, "lateral error vs the desired trajectory above 0.3 m"
    assert np.abs(tr["delta"]).max() < FULL.delta_max  # never pinned at the steering limit


def test_rbfn_settles_after_the_disturbance_and_pid_too():
    """Both recover from the slope + wind step. Measured over seeds 0-2 (this loop with seed=s):
    RBFN t2 1.70 s, h2 0.5770-0.5779 km/h; PID t2 0 s (never leaves the band), h2 0.0841-0.0850
    km/h. Bounds: the measured value, its spread plus a floor of 0.2 s (ten periods) and 0.05 km/h."""
    for name, (t2, h2) in (("rbfn", (1.70, 0.5775)), ("pid", (0.0, 0.0845))):
        m = simulate(S.longitudinal(60.0, duration=45.0), controller=name, hold_on_overrun=False).metrics
        assert m["t2_s"] == pytest.approx(t2, abs=0.2), name
        assert m["h2_kmh"] == pytest.approx(h2, abs=0.001 + 0.05), name


def test_tuned_rbfn_does_not_settle_before_pid_after_the_disturbance():
    """The paper's claim (the RBFN settles after the disturbance before the PID) with the designs the fair
    study tuned for each plant (netem/studies/fair.py TUNED: the same search and cost for both): it does not
    hold. On the ideal plant it is a tie, on the realistic one the PID wins.

    Measured, 60 km/h, 45 s, seeds 0-4 (this test's runs with seed=s), (t2 [s], h2 [km/h]):
    ideal: RBFN t2 0 (never leaves the ±0.5 km/h band), h2 0.0839-0.0850; PID t2 0, h2 0.0840-0.0852; the
    RBFN's h2 below the PID's by 0.0001-0.0002 km/h in every seed. Realistic: RBFN t2 4.98-5.02 s, h2
    0.813-0.841; PID t2 0, h2 0.166-0.309 (a gap of 0.51-0.68 km/h). Bounds: the tie within 0.005 km/h (25x
    the largest measured difference, a hundredth of the band); the realistic RBFN settling after 4 s (1 s
    below the fastest seed) and its h2 above the PID's by 0.3 km/h (0.2 km/h below the smallest gap)."""
    from wavedrive.netem.studies.fair import LATERAL, tuned_options

    m = {(pl, c): simulate(S.longitudinal(60.0, duration=45.0), controller=c, seed=0, hold_on_overrun=False,
                           plant=pl, lateral_channel=LATERAL, controller_options=tuned_options(pl, c)).metrics
         for pl in ("ideal", "realistic") for c in ("rbfn", "pid")}
    rb, pid = m[("ideal", "rbfn")], m[("ideal", "pid")]
    assert rb["t2_s"] == 0.0 and pid["t2_s"] == 0.0  # neither leaves the band: no settling to compare
    assert abs(rb["h2_kmh"] - pid["h2_kmh"]) < 0.005
    rb, pid = m[("realistic", "rbfn")], m[("realistic", "pid")]
    assert pid["t2_s"] == 0.0 and rb["t2_s"] > 4.0
    assert rb["h2_kmh"] > pid["h2_kmh"] + 0.3


def test_lqr_gains_match_scipy_dare():
    ctl = make("lqr", FULL, 0.02)
    w = ctl.w
    Q, R = w.Q_lat(), w.R_lat()
    for v in (5.0, 16.5, 33.0):
        i = int(np.argmin(np.abs(ctl.grid - v)))
        vg = float(ctl.grid[i])
        A, B1, _ = error_model(FULL, vg)
        Ad, Bd, *_ = cont2discrete((A, B1[:, None], np.eye(4), np.zeros((4, 1))), 0.02, method="zoh")
        P = solve_discrete_are(Ad, Bd, Q, R)
        K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)[0]
        np.testing.assert_allclose(ctl.design(i)[1], K, rtol=1e-6, atol=1e-9)
        assert max(abs(np.linalg.eigvals(Ad - Bd @ K[None, :]))) < 1.0


def test_mpc_without_active_constraints_equals_lqr():
    """Finite horizon, control horizon = horizon, DARE terminal cost, same model/step: first move = LQR."""
    mpc = make("mpc", FULL, 0.02, N=10, Nc=10, pred_dt=0.02, affine=False)
    lqr = make("lqr", FULL, 0.02)
    rng = np.random.default_rng(4)
    st = mpc.init_state()
    for _ in range(8):
        ref = Reference(X_d=0.0, Y_d=0.0, psi_d=0.0, v_d=20.0, v_xd=20.0, a_xd=float(rng.normal(0, 0.1)))
        meas = Measurement(X=float(rng.normal(0, 0.02)), Y=float(rng.normal(0, 0.02)), psi=float(rng.normal(0, 0.005)),
                           vx=20.0 + float(rng.normal(0, 0.005)), vy=float(rng.normal(0, 0.01)), r=float(rng.normal(0, 0.005)))
        st, c1 = mpc.step(st, ref, meas)
        _, c2 = lqr.step(None, ref, meas)
        assert abs(c2.delta) < FULL.delta_max and FULL.F_min < c2.F < FULL.F_max  # no active bound
        assert c1.delta == pytest.approx(c2.delta, rel=1e-4, abs=1e-6)
        assert c1.F == pytest.approx(c2.F, rel=1e-4, abs=1e-2)


def test_mpc_respects_input_bounds_the_lqr_exceeds():
    mpc = make("mpc", FULL, 0.02)
    ref = Reference(v_d=20.0, v_xd=20.0)
    meas = Measurement(Y=3.0, vx=20.0)  # 3 m off: unconstrained LQR would ask far beyond 0.6 rad
    st = mpc.init_state()
    st, c = mpc.step(st, ref, meas)
    assert st.status == "solved"
    assert abs(c.delta) <= FULL.delta_max + 1e-9


@pytest.mark.parametrize("name", ["rbfn", "pid", "lqr", "mpc"])
def test_runs_are_deterministic_under_their_seed(name):
    a = simulate(S.lateral(60.0, duration=8.0), controller=name, seed=3, hold_on_overrun=False)
    b = simulate(S.lateral(60.0, duration=8.0), controller=name, seed=3, hold_on_overrun=False)
    c = simulate(S.lateral(60.0, duration=8.0), controller=name, seed=4, hold_on_overrun=False)
    for k in ("X", "Y", "v", "F", "delta"):
        np.testing.assert_array_equal(a.traces[k], b.traces[k])
    assert not np.array_equal(a.traces["Y"], c.traces["Y"])  # the seed does reach the delays


def test_nmpc_newton_ipopt_and_sqp_solve_the_same_problem():
    ref = Reference(X_d=0.0, Y_d=0.0, psi_d=0.0, v_d=20.0, v_xd=20.0)
    meas = Measurement(X=0.3, Y=0.05, psi=0.01, vx=20.1, vy=0.02, r=0.01)
    cmds = []
    for name in ("nmpc", "nmpc-ipopt", "nmpc-sqp"):
        ctl = make(name, FULL, 0.02)
        st = ctl.init_state()
        for _ in range(3):
            st, c = ctl.step(st, ref, meas)
        cmds.append(c)
        assert st.status == "Solve_Succeeded"  # warm-started (a cold first SQP step may hit its iteration cap)
    for c in cmds[1:]:
        assert c.F == pytest.approx(cmds[0].F, rel=1e-4)
        assert c.delta == pytest.approx(cmds[0].delta, rel=1e-4)


def test_bench_controllers_splits_an_nmpc_step_into_evaluations_and_the_solvers_own_work():
    from wavedrive.netem.studies.bench_controllers import bench

    res = bench(steps=30, names=["lqr", "nmpc", "nmpc-ipopt", "nmpc-sqp"])
    assert "eval_us_median" not in res["lqr"]  # no solver, no split
    for name in ("nmpc", "nmpc-ipopt", "nmpc-sqp"):
        r = res[name]
        # every step evaluates the cost, its gradient and its Hessian at least once; the rest is the solver's
        assert 0.0 < r["eval_us_median"] < r["median_us"], r
        assert 0.0 < r["solver_own_us_median"] < r["median_us"], r


def test_pid_gains_file_holds_the_zn_procedure_result():
    from wavedrive.netem.studies.tuning import ultimate, zn_pid
    from wavedrive.vehicle.controllers.pid import GAINS_FILE, load_gains

    data = json.loads(GAINS_FILE.read_text())
    for axis in ("long", "lat"):
        Ku, Tu = ultimate(FULL, axis)
        zn = zn_pid(Ku, Tu)
        stored = data["presets"]["full"][axis]["zn"]
        np.testing.assert_allclose([stored["kp"], stored["ki"], stored["kd"]], zn, rtol=1e-6)
        g = data["presets"]["full"][axis]
        for k, z in zip(("kp", "ki", "kd"), zn):
            assert 0 < g[k] <= 2.0 * z * (1 + 1e-9)  # inside the bounded search box
    g = load_gains("full")
    assert all(math.isfinite(x) and x > 0 for x in (g.kp_long, g.ki_long, g.kd_long, g.kp_lat, g.ki_lat, g.kd_lat))


def test_pid_gains_file_errors_are_clear(tmp_path):
    from wavedrive.vehicle.controllers.pid import load_gains

    bad = tmp_path / "g.json"
    bad.write_text('{"presets": {"full": {"long": {"kp": 1}}}}')
    with pytest.raises(ValueError, match="no complete gains for preset 'full'"):
        load_gains("full", bad)
    with pytest.raises(ValueError, match="not found"):
        load_gains("full", tmp_path / "missing.json")


def test_dlc_track_follows_iso_3888_1():
    w = FULL.width
    sc = S.dlc(100.0, vehicle_width=w)
    secs = sc.extra["sections"]
    a1, b1, y1, w1 = secs["lane1"]
    a3, b3, y3, w3 = secs["lane3"]
    a5, b5, y5, w5 = secs["lane5"]
    assert (b1 - a1, a3 - b1, b3 - a3, a5 - b3, b5 - a5) == pytest.approx((15, 30, 25, 25, 30))
    assert (w1, w3, w5) == pytest.approx((1.1 * w + 0.25, 1.2 * w + 0.25, 1.3 * w + 0.25))
    assert y3 - w3 / 2 == pytest.approx(y1 + 3.5)  # lane 3's right border 3.5 m left of lane 1's centre
    assert y5 - w5 / 2 == pytest.approx(y1 - w1 / 2)  # lane 5 shares lane 1's right border
    assert len(sc.cones()) == 18
    # the driver's target is the planned path: inside lane 3 (less half the car) all along the lane
    assert all(abs(sc.target_y(x) - y3) <= w3 / 2 - w / 2 for x in np.arange(a3, b3, 0.5))


def test_dlc_cli_json(capsys):
    from wavedrive.common.tools.cli import main

    assert main(["sim", "dlc", "--speed", "60", "--controller", "lqr", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert {"l1_m", "l2_m", "cones_hit"} <= m.keys()
    # measured (`wavedrive sim dlc --speed 60 --controller lqr --json --seed S`, S = 0, 1, 2): no cone hit or
    # touched; from the planned path l1 0.046-0.051 m, l2 0.063-0.075 m; from the lane centres l1 0.225-0.238 m,
    # l2 0.285-0.297 m. Bounds: the middle of the range, half its spread each side plus a floor of 0.01 m.
    assert m["cones_hit"] == 0 and m["cones_touched"] == 0 and m["cones_total"] == 18
    assert m["l1_path_m"] == pytest.approx(0.0485, abs=0.0025 + 0.01)
    assert m["l2_path_m"] == pytest.approx(0.0687, abs=0.006 + 0.01)
    assert m["l1_m"] == pytest.approx(0.2315, abs=0.0068 + 0.01)
    assert m["l2_m"] == pytest.approx(0.2912, abs=0.006 + 0.01)


def test_dlc_cone_count_sees_a_car_that_goes_straight():
    from wavedrive.netem.sim import dlc_metrics

    sc = S.dlc(60.0, vehicle_width=FULL.width)
    X = np.linspace(0, 300, 3000)
    tr = {"X": X, "Y": np.zeros_like(X), "psi": np.zeros_like(X), "delta": np.zeros_like(X), "v": np.full_like(X, 16.7)}
    m = dlc_metrics(sc, tr)
    # Straight on: it clears lane 1 and lane 5 (Y = 0 fits both) but hits lane 3's right-border cones.
    assert m["cones_hit"] == 3
    assert m["l1_m"] == pytest.approx(sc.extra["sections"]["lane3"][2])


def test_scale_lane_stop_metrics_for_a_centred_car():
    from wavedrive.netem.sim import lane_stop_metrics

    sc = S.lane_stop(1.2)
    tr = {"X": np.array([10.0]), "Y": np.array([0.96]), "psi": np.array([0.0]), "v": np.array([0.0])}
    m = lane_stop_metrics(sc, tr)
    assert m["W_l_m"] == pytest.approx(0.325) and m["W_r_m"] == pytest.approx(0.325)


def check_smoke_tables(out, log: list[str]) -> None:
    """What a smoke run of `wavedrive experiment tables --out OUT --smoke` must have written
    (OUT) and printed (``log``, its stdout lines). tests/test_readme.py runs the README's
    command once and checks it here (one smoke run in the suite, not two)."""
    import re

    assert re.match(r"\d+ runs on 2 processes: about \d+ s \(estimate\)", log[0])  # said before the first run
    assert any(re.match(r"\[1/\d+\] .*\d+ s left", line) for line in log)
    text = (out / "tables.md").read_text()
    # figures linked, every column with its unit (but the names), notes generated from the same numbers
    figs = sorted(p.name for p in out.glob("*.png"))
    assert figs and all(f"]({f})" in text for f in figs)
    names = {"Controller", "Convention", "planned for", "Test", "Case"}
    for line in text.splitlines():
        if line.startswith("| ") and not line.startswith("|---") and ("Controller" in line or "Convention" in line
                                                                      or "Latency" in line):
            cols = [c.strip() for c in line.strip("|").split("|")]
            assert all("(" in c or c in names for c in cols), line
    doc = json.loads((out / "results.json").read_text())
    assert f"RBFN {doc['bench_controllers']['rbfn']['median_us']:.1f} µs" in text
    for label in ("Tab:ad_vel_all", "Tab:ad_vdelay", "Tab:ad_lateral_all", "Tab:ad_ldelay", "Tab:ad_serve",
                  "Tab:ad_ex_vel_all", "Tab:ad_ex_lateral_all"):
        assert label in text
    doc = json.loads((out / "results.json").read_text())
    assert doc["software"]["numpy"] and doc["seeds"]["scale_car"] == [0]
    assert all(r is not None and r["metrics"] for r in doc["runs"])
    # what the profile (--profile) reads: each run's CPU time, worker and span
    assert all(0 < r["cpu_s"] and r["span"][0] < r["span"][1] and r["worker"] > 0 for r in doc["runs"])
    if any(line.startswith("profile: ") for line in log):
        assert any(line.startswith("workers: 2 of 2 ran runs") for line in log), log
    from wavedrive.netem.studies.experiments import CONTROLLERS

    assert set(doc["bench_controllers"]) == set(CONTROLLERS)  # what the tables simulate, timed
    assert doc["bench_controllers"]["rbfn"]["ratio_to_rbfn"] == 1.0
    assert len(list(out.glob("*.png"))) >= 4
    check_against_the_committed_summary(doc)


#: wall-clock figures a rerun cannot reproduce (the controller's CPU time and the periods it overran)
TIMING = {"tE_ms", "tE_p99_ms", "overruns"}


def _same(a, b, where: str) -> None:
    if isinstance(b, dict):
        assert isinstance(a, dict) and a.keys() >= b.keys(), where
        for k in b:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(b, list):
        assert isinstance(a, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-5, abs=1e-9), where
    else:
        assert a == b, where


def check_against_the_committed_summary(doc: dict) -> None:
    """The README's numbers are the code's: every run of a fresh smoke run is a run of the committed full
    run (results/summary.json: same job, same seed) and reproduces each metric its tables print. A run is a
    pure function of its seed (hold_on_overrun=False), so on this machine they agree to the summary's 7
    significant digits; rel 1e-5 allows for that rounding and another build's last bits. When this fails,
    the code changed the results: rerun `wavedrive experiment tables --out results --summary
    results/summary.json --readme` and commit both."""
    from pathlib import Path

    snap = json.loads((Path(__file__).resolve().parent.parent / "results" / "summary.json").read_text())

    def key(job):
        return json.dumps({k: v for k, v in job.items() if k != "figure"}, sort_keys=True)

    full = {key(r["job"]): r["metrics"] for r in snap["runs"]}
    for r in doc["runs"]:
        k = key(r["job"])
        assert k in full, f"smoke job {k} is not in the full plan"
        want = {m: v for m, v in full[k].items() if m not in TIMING}
        _same(r["metrics"], want, k)


@pytest.mark.parametrize("solver", ["newton", "ipopt", "sqp"])
def test_compiled_nmpc_drives_as_the_virtual_machine_does(solver):
    """The compiled problem (nmpc_codegen.py) is the same problem: closed-loop traces agree to rounding.

    Lane change at 60 km/h for 3 s (into the lane change), seed 0, every command applied
    (hold_on_overrun=False). Measured (this test's print, -s): the runs differ by at most
    ~2e-15 m in Y, ~5e-10 N in F, ~6e-15 rad in δ (rounding); bounds 1e5 times larger.
    """
    from wavedrive.vehicle.controllers import nmpc_codegen
    from wavedrive.vehicle.controllers.nmpc import NmpcController

    if not nmpc_codegen.enabled():
        pytest.skip("no C compiler on this machine (or WAVEDRIVE_NMPC_CODEGEN=0): only the VM backend exists")
    name = "nmpc" if solver == "newton" else f"nmpc-{solver}"
    assert NmpcController(FULL, solver=solver).backend == "compiled"
    runs = [simulate(S.lateral(60.0, duration=3.0), controller=name, seed=0, hold_on_overrun=False,
                     controller_options={"codegen": cg}) for cg in (False, True)]
    dY = float(np.abs(runs[0].traces["Y"] - runs[1].traces["Y"]).max())
    dF = float(np.abs(runs[0].traces["F"] - runs[1].traces["F"]).max())
    dd = float(np.abs(runs[0].traces["delta"] - runs[1].traces["delta"]).max())
    print(f"{name}: max |dY| {dY:.3g} m, |dF| {dF:.3g} N, |d delta| {dd:.3g} rad")
    assert dY < 1e-10 and dF < 1e-4 and dd < 1e-9
    assert runs[0].traces["Y"][-1] > 0.5  # and the car is changing lanes


def test_a_library_being_compiled_elsewhere_is_busy_only_when_asked_not_to_wait(tmp_path):
    """nmpc_codegen's lock: within `without_waiting`, a held lock is `Busy` (flock locks of two open
    file descriptions conflict, within one process too), outside it is waited for."""
    import threading

    from wavedrive.vehicle.controllers import nmpc_codegen

    path = tmp_path / "nmpc-x.lock"
    with open(path, "w") as holder, open(path, "w") as other:
        nmpc_codegen._lock(holder, True)
        with pytest.raises(nmpc_codegen.Busy, match="another process is compiling nmpc-x"):
            nmpc_codegen._lock(other, False)
        got = []
        t = threading.Thread(target=lambda: (nmpc_codegen._lock(other, True), got.append("locked")))
        t.start()
        t.join(0.2)
        assert got == []  # waiting while the holder compiles
        import fcntl

        fcntl.flock(holder, fcntl.LOCK_UN)
        t.join(10)
        assert got == ["locked"]
    assert nmpc_codegen.waits()
    with nmpc_codegen.without_waiting():
        assert not nmpc_codegen.waits()
        seen = []
        t = threading.Thread(target=lambda: seen.append(nmpc_codegen.waits()))
        t.start()
        t.join()
        assert seen == [True]  # another thread still waits
    assert nmpc_codegen.waits()


def test_a_worker_prepares_first_the_nmpc_problems_nobody_else_is_compiling():
    from wavedrive.netem.studies.experiments import prepare_nmpc
    from wavedrive.vehicle.controllers import nmpc_codegen

    calls = []

    def make(name):  # "nmpc" is being compiled by another worker: Busy when not waiting
        calls.append((name, nmpc_codegen.waits()))
        if name == "nmpc" and not nmpc_codegen.waits():
            raise nmpc_codegen.Busy("another process is compiling it")

    assert prepare_nmpc(("nmpc", "nmpc-sqp"), make) == ["nmpc-sqp", "nmpc"]
    assert calls == [("nmpc", False), ("nmpc-sqp", False), ("nmpc", True)]  # the busy one last, waited for
