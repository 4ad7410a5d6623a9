"""The compiled kernels (common/kernels.py) against the reference implementations.

The contract: equal to the reference within 1e-9 on the paper's 60 km/h lateral
and longitudinal scenarios, state by state and command by command (relative to
the value's magnitude, absolute below 1), every other trace relative to its
magnitude over the run; and on random inputs for the plant's derivative and
period and for one RBFN step. The plant's kernels make the same libm calls as
the reference in the same order. The RBFN kernel factorises each Gaussian over
its grid's levels (one exponential per level, `kernels.rbfn_step`), where the
reference takes the exponential of a sum: the same function, rounded
differently. Measured on this project's machine (`python -m pytest
tests/test_kernels.py -k paper -s` prints it): the plant's states and commands
within 1e-12, the traces within 2e-12 of their magnitude. A trace compared
sample by sample would not hold the contract, and not for lack of agreement:
the wave powers P_in, P_out are products of forces of ~1e3 N and speeds that
cancel to a few W-equiv. near their zero crossings, where a 1e-8 difference is
2e-9 of the value.
"""

import json
import math
import os
import shutil
import stat
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import wavedrive.netem.sim as sim
from wavedrive.common import kernels
from wavedrive.common import scenario as S
from wavedrive.common.kernels import Impl
from wavedrive.common.params import preset
from wavedrive.common.plant import Plant
from wavedrive.common.signals import Command, Environment, Measurement, Reference
from wavedrive.vehicle.controllers import make
from wavedrive.vehicle.controllers.rbfn import RbfnConfig

pytestmark = pytest.mark.skipif(not kernels.available(), reason=f"numba cannot run here: {kernels.JIT_ERROR}")

TOL = 1e-9


def assert_close(name, got, want):
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    assert got.shape == want.shape, name
    both_nan = np.isnan(got) & np.isnan(want)
    err = np.where(both_nan, 0.0, np.abs(got - want) / np.maximum(1.0, np.abs(want)))
    worst = float(np.max(err)) if err.size else 0.0
    assert worst <= TOL, f"{name}: compiled differs from the reference by {worst:.3g} (relative)"
    return worst


def assert_close_over_run(name, got, want):
    """Within TOL of the signal's magnitude over the run (absolute below 1); NaN where both are NaN."""
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    assert got.shape == want.shape, name
    both_nan = np.isnan(got) & np.isnan(want)
    scale = max(1.0, float(np.max(np.abs(np.where(both_nan, 0.0, want))))) if want.size else 1.0
    err = np.where(both_nan, 0.0, np.abs(got - want)) / scale
    worst = float(np.max(err)) if err.size else 0.0
    assert worst <= TOL, f"{name}: compiled differs from the reference by {worst:.3g} of its magnitude {scale:.3g}"
    return worst


class RecordingPlant(Plant):
    """The simulator's plant, keeping every state and applied command (the simulator has no observer hook)."""

    __slots__ = ("log",)

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.log = []

    def step(self, cmd, env, dt):
        F, d = super().step(cmd, env, dt)
        self.log.append((*self.state, F, d))
        return F, d


def closed_loop(kind, impl, monkeypatch):
    """One simulated run with ``impl``; the plant's state and the applied command of
    every period, seen through the simulator's observer hook."""
    log = []
    impls = set()

    def watch(world):
        plant = world.backend.plant
        impls.add(plant.impl)
        log.append((*plant.state, *plant.saturate(world.vehicle.last_applied)))

    with kernels.use(impl):
        res = sim.simulate(S.build(kind, 60), seed=7, hold_on_overrun=False, observer=watch)
    assert impls == {impl}
    return res, np.array(log)


@pytest.mark.parametrize("kind", ["lateral", "longitudinal"])
def test_paper_scenario_equals_the_reference_state_by_state(kind, monkeypatch):
    ref, ref_log = closed_loop(kind, Impl.REFERENCE, monkeypatch)
    got, got_log = closed_loop(kind, Impl.COMPILED, monkeypatch)
    assert ref_log.shape == (int(round(S.build(kind, 60).duration / 0.02)), 9)
    worst = {}
    for i, name in enumerate(("X", "Y", "psi", "vx", "vy", "r", "delta", "F applied", "delta_c applied")):
        worst[name] = assert_close(f"{kind} {name}", got_log[:, i], ref_log[:, i])
    # the controller's commands (held command = the step's output: hold_on_overrun=False) and every other trace
    for name in ref.traces:
        if name != "tE_us":  # the controller's execution time differs, by design
            worst[name] = assert_close_over_run(f"{kind} trace {name}", got.traces[name], ref.traces[name])
    print(f"{kind}: largest relative difference {max(worst.values()):.3g} over {len(worst)} signals")
    # the scenario did what it is for: the car moved and was controlled
    assert np.ptp(ref_log[:, 3]) > 1.0 if kind == "longitudinal" else np.ptp(ref_log[:, 1]) > 3.0


def random_plant_inputs(rng, n, F_max):
    """States over the operating range (a fifth at rest), commands partly saturating or non-finite."""
    out = []
    for _ in range(n):
        at_rest = rng.random() < 0.2
        s = (rng.normal(0, 100), rng.normal(0, 100), rng.uniform(-4, 4),
             0.0 if at_rest else rng.uniform(-1, 45), 0.0 if at_rest else rng.normal(0, 2),
             0.0 if at_rest else rng.normal(0, 0.5), rng.uniform(-0.6, 0.6))
        F = float(rng.choice([rng.normal(0, 0.5 * F_max), -abs(rng.normal(0, F_max)), 1e9, -1e9, math.nan, math.inf]))
        out.append(dict(s=s, F=F, delta=float(rng.choice([rng.normal(0, 0.3), 2.0, -2.0, math.nan])),
                        env=Environment(slope=rng.normal(0, 0.05), wind=rng.normal(0, 5), bank=rng.normal(0, 0.1)),
                        dt=float(rng.choice([0.02, 0.01, 0.005, 0.033, 1e-4]))))
    return out


@pytest.mark.parametrize("name", ["full", "scale"])
def test_derivative_equals_the_reference_on_random_inputs(name):
    p = preset(name)
    a, b = Plant(p, impl=Impl.REFERENCE), Plant(p, impl=Impl.COMPILED)
    rng = np.random.default_rng(1)
    for x in random_plant_inputs(rng, 2000, p.F_max):
        F, d = a.saturate(Command(x["F"], x["delta"]))
        assert_close("derivative", b.derivative(x["s"], F, d, x["env"]), a.derivative(x["s"], F, d, x["env"]))


@pytest.mark.parametrize("name", ["full", "scale"])
def test_one_period_equals_the_reference_on_random_inputs(name):
    """Saturation, non-finite commands, the standstill and no-reversing rules, odd periods."""
    p = preset(name)
    rng = np.random.default_rng(2)
    standstill = 0
    for x in random_plant_inputs(rng, 2000, p.F_max):
        a, b = Plant(p, x["s"], impl=Impl.REFERENCE), Plant(p, x["s"], impl=Impl.COMPILED)
        cmd = Command(x["F"], x["delta"])
        applied_a, applied_b = a.step(cmd, x["env"], x["dt"]), b.step(cmd, x["env"], x["dt"])
        assert_close("applied", applied_b, applied_a)
        assert_close("state", b.state, a.state)
        standstill += x["s"][3] == x["s"][4] == 0.0 and applied_a[0] <= 0.0
    assert standstill > 100  # the brake-hold branch was exercised


def test_plant_accepts_ints_and_numpy_scalars_like_the_reference():
    p = preset("full")
    for s in ((0, 0, 0, 10, 0, 0, 0), tuple(np.float64(v) for v in (1, 2, 0.1, 12, 0.2, 0.01, 0.02))):
        a, b = Plant(p, s, impl=Impl.REFERENCE), Plant(p, s, impl=Impl.COMPILED)
        for _ in range(3):
            assert b.step(Command(1000, 0), Environment(), 0.02) == a.step(Command(1000, 0), Environment(), 0.02)
        assert_close("state", b.state, a.state)
    with pytest.raises(ValueError, match="dt must be finite"):
        Plant(p, impl=Impl.COMPILED).step(Command(), Environment(), math.nan)


def random_step_inputs(rng, size):
    """A reference and a measurement with small, typical or saturating errors; size: lengths, speeds (1 = full car)."""
    ref = Reference(X_d=rng.normal(0, 50), Y_d=rng.normal(0, 3), psi_d=rng.uniform(-4, 4), v_d=0.0,
                    v_xd=rng.uniform(0, 40 * size), v_yd=rng.normal(0, 0.3 * size), r_d=rng.normal(0, 0.2),
                    a_xd=rng.normal(0, 2 * size), a_yd=rng.normal(0, 2 * size), rdot_d=rng.normal(0, 0.5))
    e = size * rng.choice([0.1, 1.0, 10.0])
    meas = Measurement(X=ref.X_d + rng.normal(0, e), Y=ref.Y_d + rng.normal(0, e),
                       psi=ref.psi_d + rng.normal(0, 0.1 * e / size), vx=max(0.0, ref.v_xd + rng.normal(0, e)),
                       vy=rng.normal(0, 0.5 * size), r=rng.normal(0, 0.3), delta=rng.uniform(-0.5, 0.5))
    return ref, meas


def state_tuple(st):
    return (st.W1.copy(), st.w2.copy(), st.sat_F, st.sat_d, st.f_hat, st.g_hat)


@pytest.mark.parametrize("name,feedforward", [("full", False), ("full", True), ("scale", False)])
def test_one_rbfn_step_equals_the_reference_on_random_inputs(name, feedforward):
    p = preset(name)
    cfg = None if not feedforward else RbfnConfig(feedforward_H=True)
    a = make("rbfn", p, 0.02, config=cfg, impl=Impl.REFERENCE)
    b = make("rbfn", p, 0.02, config=cfg, impl=Impl.COMPILED)
    rng = np.random.default_rng(3)
    sat = np.zeros(2, dtype=int)
    for _ in range(1000):
        ref, meas = random_step_inputs(rng, p.L / preset("full").L)
        sa, sb = a.init_state(), b.init_state()
        W1 = rng.normal(0, rng.choice([0.01, 0.1, 1.0]) * p.F_max, sa.W1.size)
        w2 = rng.normal(0, 2, sa.w2.size)  # learned weights, the same in both
        sa.W1[:], sb.W1[:], sa.w2[:], sb.w2[:] = W1, W1, w2, w2
        sa, ca = a.step(sa, ref, meas)
        sb, cb = b.step(sb, ref, meas)
        assert_close("command", (cb.F, cb.delta), (ca.F, ca.delta))
        for i, (x, y) in enumerate(zip(state_tuple(sb), state_tuple(sa))):
            assert_close(f"state[{i}]", x, y)
        sat += (sa.sat_F, sa.sat_d)
    assert np.all((sat > 50) & (sat < 950)), sat  # both the adapting and the frozen (saturated) branches


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # the reference's numpy, on purpose
def test_rbfn_non_finite_inputs_and_outputs_behave_like_the_reference():
    p = preset("full")
    a, b = (make("rbfn", p, 0.02, impl=i) for i in (Impl.REFERENCE, Impl.COMPILED))
    ref = Reference(X_d=1.0, v_xd=16.0)
    # a non-finite measurement: coast, the state untouched
    for bad in (math.nan, math.inf):
        sa, sb = a.init_state(), b.init_state()
        sa.W1[:] = sb.W1[:] = 3.0
        sa.f_hat = sb.f_hat = 7.0
        sa, ca = a.step(sa, ref, Measurement(X=bad, vx=16.0))
        sb, cb = b.step(sb, ref, Measurement(X=bad, vx=16.0))
        assert (cb.F, cb.delta) == (ca.F, ca.delta) == (0.0, 0.0)
        assert sb.f_hat == sa.f_hat == 7.0 and np.all(sb.W1 == 3.0)
    # weights that overflow the force: coast and restart the learning
    sa, sb = a.init_state(), b.init_state()
    sa.W1[:] = sb.W1[:] = 1e308
    sa, ca = a.step(sa, ref, Measurement(X=1.0, vx=16.0))
    sb, cb = b.step(sb, ref, Measurement(X=1.0, vx=16.0))
    assert (cb.F, cb.delta) == (ca.F, ca.delta) == (0.0, 0.0)
    assert not sb.W1.any() and not sb.w2.any() and not sa.W1.any()
    assert (sb.sat_F, sb.sat_d) == (sa.sat_F, sa.sat_d)


def test_selection_default_override_and_errors(monkeypatch):
    p = preset("full")
    monkeypatch.setattr(kernels, "_default", None)  # auto, whatever WAVEDRIVE_KERNELS the suite runs with
    with kernels.use(Impl.REFERENCE):
        assert Plant(p).impl is Impl.REFERENCE and make("rbfn", p).impl is Impl.REFERENCE
        assert Plant(p, impl=Impl.COMPILED).impl is Impl.COMPILED  # an explicit choice wins
    assert kernels.resolve(None) is Impl.COMPILED
    with pytest.raises(ValueError, match=r"WAVEDRIVE_KERNELS='fast'.*auto, compiled, reference"):
        kernels._parse_env("fast")
    assert kernels._parse_env(" Reference ") is Impl.REFERENCE and kernels._parse_env("auto") is None
    with pytest.raises(TypeError, match="Impl"):
        kernels.resolve("compiled")
    with pytest.raises(TypeError, match="Impl"):
        with kernels.use("reference"):
            pass
    # a compiler or cache that fails: auto runs the reference and says why (monkeypatch restores JIT_ERROR)
    monkeypatch.setattr(kernels, "JIT_ERROR", None)

    def broken():
        raise OSError("cache file truncated")

    monkeypatch.setattr(kernels, "ready", broken)
    assert kernels.resolve(None) is Impl.REFERENCE
    assert kernels.JIT_ERROR == "compilation failed: OSError: cache file truncated"
    # where numba cannot run, auto falls back to the reference and an explicit COMPILED says why
    monkeypatch.setattr(kernels, "JIT_ERROR", "PermissionError: cannot allocate executable memory")
    assert kernels.resolve(None) is Impl.REFERENCE
    assert Plant(p).impl is Impl.REFERENCE
    with pytest.raises(RuntimeError, match="executable memory.*WAVEDRIVE_KERNELS=reference"):
        Plant(p, impl=Impl.COMPILED)


def test_environment_variable_selects_the_reference_in_a_child_process():
    env = dict(os.environ, WAVEDRIVE_KERNELS="reference")
    code = ("from wavedrive.common.plant import Plant; from wavedrive.common.params import preset; "
            "print(Plant(preset('full')).impl.value)")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[0] == "reference"
    env["WAVEDRIVE_KERNELS"] = "turbo"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "WAVEDRIVE_KERNELS='turbo'" in r.stderr


_CHILD = """
import json, sys
sys.path.insert(0, sys.argv[1])
import wdkernels as k
status = k.ready()
import numpy as np
s = k.plant_step((0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0), 1000.0, 0.01, 0.0, 0.0, 0.0, 0.02, np.linspace(1.0, 2.0, 20))
print(json.dumps({"status": status, "cache_error": k.CACHE_ERROR, "step": s}))
"""


def test_cache_in_a_read_only_install_and_two_processes_compiling_at_once(tmp_path):
    """kernels.py where its directory cannot be written (a read-only or root-owned site-packages):
    numba falls back to the user's cache directory; two cold processes at once both succeed and
    leave a cache that a third process loads without compiling."""
    pkg = tmp_path / "site"
    pkg.mkdir()
    shutil.copy(Path(kernels.__file__), pkg / "wdkernels.py")
    # Read-only for its owner, and a file where __pycache__ would go: unwritable for root too.
    (pkg / "__pycache__").write_text("not a directory")
    home = tmp_path / "home"
    home.mkdir()
    pkg.chmod(stat.S_IRUSR | stat.S_IXUSR)
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_") and k != "XDG_CACHE_HOME"}
    env["HOME"] = str(home)
    cmd = [sys.executable, "-c", _CHILD, str(pkg)]
    try:
        first = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for _ in range(2)]
        outs = [p.communicate(timeout=300) for p in first]
        third = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    finally:
        pkg.chmod(stat.S_IRWXU)
    for p, (_out, err) in zip(first, outs):
        assert p.returncode == 0, err
    assert third.returncode == 0, third.stderr
    docs = [json.loads(o.strip().splitlines()[-1]) for o, _ in outs] + [json.loads(third.stdout.strip().splitlines()[-1])]
    assert all(d["cache_error"] is None for d in docs)
    assert all("compiled" in d["status"].values() for d in docs[:2]), docs  # both compiled, at the same time
    assert docs[0]["step"] == docs[1]["step"] == docs[2]["step"]
    assert set(docs[2]["status"].values()) == {"cache"}, docs[2]["status"]
    cached = list((home / ".cache" / "numba").rglob("wdkernels.*.nbi"))
    assert len(cached) == len(docs[2]["status"]), cached
    assert not list(pkg.rglob("*.nbi"))


_NO_EXEC_MEMORY = """
import ctypes, sys
libc = ctypes.CDLL(None, use_errno=True)
PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN = 65, 1  # linux/prctl.h: what systemd's MemoryDenyWriteExecute= enforces
if libc.prctl(PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN, 0, 0, 0) != 0:
    print("UNSUPPORTED", ctypes.get_errno())
    sys.exit(0)
from wavedrive.common import kernels
from wavedrive.common.params import preset
from wavedrive.common.plant import Plant
from wavedrive.common.signals import Command, Environment
from wavedrive.vehicle.controllers import make
pl, ctl = Plant.at_speed(preset("full"), 10.0), make("rbfn", preset("full"))
pl.step(Command(100.0, 0.0), Environment(), 0.02)
print(pl.impl.value, ctl.impl.value, kernels.JIT_ERROR)
try:
    Plant(preset("full"), impl=kernels.Impl.COMPILED)
except RuntimeError as e:
    print("REFUSED", e)
"""


def test_without_executable_memory_auto_falls_back_to_the_reference():
    """Under systemd's MemoryDenyWriteExecute=yes numba cannot start: the vehicle still runs (reference)."""
    r = subprocess.run([sys.executable, "-c", _NO_EXEC_MEMORY], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    if r.stdout.startswith("UNSUPPORTED"):
        pytest.skip(f"this kernel has no PR_SET_MDWE (Linux >= 6.3 needed): errno {r.stdout.split()[1]}")
    first, refused = r.stdout.strip().splitlines()
    assert first.startswith("reference reference ") and "executable memory" in first
    assert refused.startswith("REFUSED compiled kernels unavailable") and "WAVEDRIVE_KERNELS=reference" in refused


_INSTALLED = """
import json
from wavedrive.common import kernels
from wavedrive.common.params import preset
from wavedrive.common.plant import Plant
p = Plant(preset("full"))
print(json.dumps({"file": kernels.__file__, "impl": p.impl.value, "status": kernels.ready(),
                  "cache_error": kernels.CACHE_ERROR}))
"""


@pytest.mark.slow  # a cold compile and a warm start of the whole package: 5-20 s
def test_installed_layout_on_a_read_only_file_system(tmp_path):
    """The package laid out as `pip install .` lays it out (pyproject's package-dir), on a file system
    mounted read-only as systemd's ProtectSystem=strict does: the kernels compile once into $HOME's
    cache and load from it in the next process. (CI's own `pip install .` covers a real wheel.)"""
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        pytest.skip("needs root and unshare(1) for a private read-only bind mount")
    site, home = tmp_path / "site", tmp_path / "home"
    home.mkdir()
    repo = Path(__file__).resolve().parents[1]
    for folder in ("common", "vehicle", "operator", "netem"):
        shutil.copytree(repo / folder, site / "wavedrive" / folder, ignore=shutil.ignore_patterns("__pycache__"))
    script = tmp_path / "check.py"
    script.write_text(_INSTALLED)
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_") and k != "XDG_CACHE_HOME"}
    env.update(HOME=str(home), PYTHONPATH=str(site))
    run = f"{sys.executable} {script}"
    sh = (f"mount --bind {site} {site} && mount -o remount,bind,ro {site} && "
          f"! touch {site}/probe 2>/dev/null && {run} && {run}")
    r = subprocess.run(["unshare", "-m", "sh", "-c", sh], env=env, cwd=str(tmp_path),
                       capture_output=True, text=True, timeout=600)
    if r.returncode != 0 and "mount" in r.stderr:
        pytest.skip(f"no private mounts here: {r.stderr.strip()[-200:]}")
    assert r.returncode == 0, r.stderr
    cold, warm = (json.loads(line) for line in r.stdout.strip().splitlines()[-2:])
    assert cold["file"] == warm["file"] == str(site / "wavedrive" / "common" / "kernels.py")
    assert cold["impl"] == warm["impl"] == "compiled" and cold["cache_error"] is None
    assert set(cold["status"].values()) == {"compiled"} and set(warm["status"].values()) == {"cache"}
    assert list((home / ".cache" / "numba").rglob("kernels.*.nbi"))


@pytest.mark.slow  # a cold compile: 4-10 s
def test_without_any_writable_cache_the_kernels_compile_in_memory(tmp_path):
    pkg = tmp_path / "site"
    pkg.mkdir()
    shutil.copy(Path(kernels.__file__), pkg / "wdkernels.py")
    (pkg / "__pycache__").write_text("not a directory")
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(HOME="/proc/self", XDG_CACHE_HOME="/proc/self")  # nothing can be created there, root included
    r = subprocess.run([sys.executable, "-c", _CHILD, str(pkg)], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert "no locator available" in doc["cache_error"]
    assert set(doc["status"].values()) == {"compiled"} and len(doc["step"]) == 9


@pytest.mark.parametrize("case", ["mocap", "uwb", "dead_reckoning"])
def test_state_estimator_equals_the_reference_estimate_by_estimate(case):
    """The EKF's prediction, scalar and pose updates and finiteness check compiled
    (kernels.ekf_*) against estimator.py's numpy: every 20 ms estimate (state and
    covariance) of the estimator bench's lane change, with late poses replayed."""
    from wavedrive.netem.studies import bench_estimator as be

    out = {}
    for impl in (Impl.REFERENCE, Impl.COMPILED):
        rows = out[impl] = []
        be.drive(0, be.CASES[case](), 6.0, impl=impl, on_estimate=lambda t, e, m, rows=rows: rows.append(
            [*(getattr(e.measurement, k) for k in ("X", "Y", "psi", "vx", "vy", "r", "delta")),
             *np.ravel(e.diagnostics.covariance)]))
    a, b = np.array(out[Impl.REFERENCE]), np.array(out[Impl.COMPILED])
    assert a.shape == b.shape and a.shape[0] == 301
    assert np.all(np.abs(a - b) <= 1e-9 * np.maximum(1.0, np.abs(a))), np.max(np.abs(a - b))


def test_state_estimator_numeric_fault_is_caught_like_the_reference():
    """A reading that overflows the filter: both implementations restore the state
    before it and count one numeric fault."""
    from wavedrive.common import sensors as S
    from wavedrive.common.estimator import StateEstimator

    ests = [StateEstimator(preset("scale"), S.realistic(), impl=i) for i in (Impl.REFERENCE, Impl.COMPILED)]
    with np.errstate(over="ignore", invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for est in ests:
            est.ingest(S.WheelReading(0.0, 3000.0, 0))
            est.ingest(S.ImuReading(0.01, 0.0, 1e300, 0.0))  # an acceleration whose covariance overflows
            est.ingest(S.WheelReading(0.02, 3000.0, 5))
            est.ingest(S.WheelReading(0.04, 3000.0, 10))
        (ma, da), (mb, db) = ((e.estimate(0.05).measurement, e.estimate(0.05).diagnostics) for e in ests)
    assert ma == mb and np.array_equal(da.covariance, db.covariance, equal_nan=True)
    assert da.counters.numeric_faults == db.counters.numeric_faults == 2
