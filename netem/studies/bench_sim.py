"""`wavedrive bench sim`: the in-process simulator's speed and the RBFN step time.

Every figure is measured twice in the same run, once with the compiled kernels
(common/kernels.py) and once with the reference implementation, interleaved,
so the ratio holds on a shared, noisy machine even when the absolute numbers
move. The speed is the median of ``--repeat`` closed-loop runs of the
longitudinal 60 km/h scenario (90 s simulated, no trace recording), wall and
CPU time, and the least CPU time of them (``realtime_factor_cpu_best``,
``period_cpu_us_best``: other processes only ever add to a run's time, so on a
shared machine the least is the figure that moves least); the RBFN
step is timed on (reference, measurement) pairs recorded from a lateral 60 km/h
run (``wavedrive bench controllers``' inputs). ``clock_call_us``: one read of the
simulator's controller timer (``time.thread_time_ns``, two a period) and of
``time.perf_counter_ns`` (`clock_costs`).

Options that measure more:

- ``--profile``: where a period's microseconds go, by component (a sampling
  profiler over five runs, see :func:`profile`), plus the cost of trace
  recording (a recorded run minus an unrecorded one).
- ``--compile-time``: the kernels' start-up cost in a fresh process, cold (an
  empty cache directory) and warm (the cache it left), beside ``import numba``.
- ``--predictive``: the per-period cost of the operator's predictive display:
  the lane change at 60 km/h with a constant 150 ms and 500 ms each way,
  prediction off and on, interleaved, median of ``--repeat`` (the roll-out's
  length grows with the horizon, the round trip).
- ``--casadi``: the per-call cost of the alternatives to numba (a CasADi
  Function, its generated C behind ``casadi.external`` and behind ctypes) for
  a function of the plant period's shape.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict

import numpy as np

TARGET_REALTIME = 500.0
TARGET_RBFN_US = 5.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--steps", type=int, default=20000, help="controller steps to time (default 20000)")
    p.add_argument("--repeat", type=int, default=3, help="timed simulator runs per implementation (default 3)")
    p.add_argument("--profile", action="store_true", help="also break one period down by component")
    p.add_argument("--compile-time", action="store_true", help="also time the kernels' cold and warm start-up")
    p.add_argument("--casadi", action="store_true", help="also time CasADi's call paths against numba's")
    p.add_argument("--predictive", action="store_true", help="also time a period with the predictive display off and on")
    p.add_argument("--interp", action="store_true", help="also count the Python calls and bytecodes of a period (the "
                                                         "interpreter's work: the same on a loaded machine)")


def controller_step_samples(name: str, steps: int, seed: int = 0) -> np.ndarray:
    """Time `steps` controller steps (µs each) on inputs recorded from a lateral 60 km/h run."""
    from wavedrive.common.params import preset
    from wavedrive.netem.studies.bench_controllers import recorded_inputs
    from wavedrive.vehicle.controllers import make

    pairs = recorded_inputs(seed)
    ctl = make(name, preset("full"), 0.02)
    st = ctl.init_state()
    out = np.empty(steps)
    clock = time.perf_counter_ns
    n = len(pairs)
    for i in range(steps):
        ref, meas = pairs[i % n]
        t0 = clock()
        st, _ = ctl.step(st, ref, meas)
        out[i] = (clock() - t0) / 1000.0
    return out


def _timed_run(record: bool = False, duration: float | None = None) -> tuple[float, float, float]:
    """(simulated s, wall s, CPU s) of one longitudinal 60 km/h run (``duration`` s, default the scenario's)."""
    from wavedrive.common import scenario as S
    from wavedrive.netem.sim import simulate

    sc = S.longitudinal(60.0) if duration is None else S.longitudinal(60.0, duration=duration)
    t0, c0 = time.perf_counter(), time.thread_time()
    simulate(sc, record=record)
    return sc.duration, time.perf_counter() - t0, time.thread_time() - c0


def predictive_cost(repeat: int, delays_ms=(150, 500)) -> dict:
    """CPU µs per period (this thread's time: steadier than wall time on a shared machine) of the lane
    change (60 km/h, 20 s, no recording) with the predictive display off and on, per constant
    one-way delay; runs interleaved, medians of ``repeat``."""
    from wavedrive.common import scenario as S
    from wavedrive.netem.sim import simulate

    sc = S.lateral(60.0, duration=20.0)
    n = sc.duration / 0.02
    simulate(S.lateral(60.0, duration=2.0), record=False, predictive="overlay")  # warm-up
    out = {}
    for d in delays_ms:
        runs = defaultdict(list)
        for _ in range(repeat):
            for mode in ("off", "overlay"):
                t0 = time.thread_time()
                simulate(sc, record=False, delay=f"const:{d}", predictive=mode)
                runs[mode].append((time.thread_time() - t0) / n * 1e6)
        off, on = float(np.median(runs["off"])), float(np.median(runs["overlay"]))
        out[f"{d}ms"] = {"off_us": off, "on_us": on, "added_us": on - off, "runs": repeat}
    return out


#: The runs `interpreter_work` counts: bench sim's own (no recording) and a sweep's (the metrics' traces).
WORK_CASES = {"longitudinal60": ("longitudinal", False), "lateral60_metrics": ("lateral", "metrics")}


def interpreter_work(first: int = 200, periods: int = 200) -> dict[str, dict[str, float]]:
    """Python calls, bytecodes and calls of C functions a period, periods ``first`` .. ``first + periods`` of each of
    `WORK_CASES` (60 km/h, run long enough). A trace function (``sys.settrace``, opcode events)
    is set by `simulate`'s observer after period ``first - 1`` and cleared after the last one
    counted, so the counts are the nodes', the link's and the recorder's work alone. They do not
    depend on the machine or its load: two versions of the code compare where timings cannot
    (C code counts as the call that runs it; the time per bytecode varies). Calls of C functions
    from Python (a profile function's ``c_call`` events: builtins, methods of built-in types, numpy
    and numba entry points) are counted beside them, and the builtins ``min`` and ``max`` apart:
    on Python 3.11 one of those costs ~250 ns (``python -m timeit -s "a=1.5; b=2.5" "max(a, b)"``;
    ``b if b > a else a``, the same value, ~25 ns). The garbage
    collector is off meanwhile: a collection would run the finalizers of whatever the process
    left behind, at an allocation count that depends on its history."""
    import gc

    gc.collect()
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        return _count_work(first, periods)
    finally:
        if was_enabled:
            gc.enable()


def _count_work(first: int, periods: int) -> dict[str, dict[str, float]]:
    from wavedrive.common import scenario as S
    from wavedrive.netem.sim import simulate

    out = {}
    for name, (kind, record) in WORK_CASES.items():
        n = {"calls": 0, "bytecodes": 0, "c_calls": 0, "minmax": 0, "seen": 0}

        def opcodes(frame, event, arg, n=n):
            if event == "opcode":
                n["bytecodes"] += 1
            return opcodes

        def calls(frame, event, arg, n=n):
            n["calls"] += 1
            frame.f_trace_opcodes = True
            return opcodes

        def c_calls(frame, event, arg, n=n, minmax=(min, max)):
            if event == "c_call":
                n["c_calls"] += 1
                if arg in minmax:
                    n["minmax"] += 1

        def observer(world, n=n):
            n["seen"] += 1  # periods run
            if n["seen"] == first:
                sys.settrace(calls)
                sys.setprofile(c_calls)
            elif n["seen"] == first + periods:
                sys.settrace(None)
                sys.setprofile(None)

        sc = getattr(S, kind)(60.0, duration=(first + periods + 10) * 0.02)
        try:
            simulate(sc, record=record, observer=observer)
        finally:
            sys.settrace(None)
            sys.setprofile(None)
        out[name] = {"python_calls_per_period": n["calls"] / periods, "bytecodes_per_period": n["bytecodes"] / periods,
                     "c_calls_per_period": n["c_calls"] / periods, "min_max_calls_per_period": n["minmax"] / periods,
                     "periods": periods}
    return out


def clock_costs(n: int = 20000, repeat: int = 7) -> dict[str, float]:
    """µs per call (the least of ``repeat`` timings of ``n`` calls) of the clock the simulator
    times the controller with, ``time.thread_time_ns`` (this thread's CPU time: two reads a
    period, `wavedrive.netem.sim`), and of the monotonic wall clock ``time.perf_counter_ns``.
    On Linux a thread's CPU clock is read by a system call, the monotonic clock through the vDSO."""
    import timeit

    return {name: min(timeit.repeat(getattr(time, name), number=n, repeat=repeat)) / n * 1e6
            for name in ("thread_time_ns", "perf_counter_ns")}


def speed(impls, repeat: int) -> dict:
    """Median wall and CPU time of `repeat` runs per implementation, interleaved."""
    from wavedrive.common import kernels
    from wavedrive.common import scenario as S
    from wavedrive.netem.sim import simulate

    runs = defaultdict(list)
    for impl in impls:
        with kernels.use(impl):
            simulate(S.longitudinal(60.0, duration=5.0))  # warm-up (imports, caches, kernels)
    for _ in range(repeat):
        for impl in impls:
            with kernels.use(impl):
                runs[impl].append(_timed_run())
    out = {}
    for impl, rs in runs.items():
        sim_s = rs[0][0]
        wall = float(np.median([r[1] for r in rs]))
        cpu = float(np.median([r[2] for r in rs]))
        best = min(r[2] for r in rs)  # a busy machine only ever adds time: the least CPU is the steadiest figure
        out[impl] = {"realtime_factor": sim_s / wall, "realtime_factor_cpu": sim_s / cpu,
                     "realtime_factor_cpu_best": sim_s / best, "period_cpu_us_best": best / (sim_s / 0.02) * 1e6,
                     "sim_seconds": sim_s, "wall_seconds": wall, "cpu_seconds": cpu, "runs": len(rs)}
    return out


# Components of one period, by the file (and for sim.py the function) a sampled frame belongs to. A compiled
# kernel has no frame of its own: its time goes to the Python method that called it (Plant, RbfnController).
_COMPONENTS = (
    ("plant", ("common/plant.py", "vehicle/backend.py")),
    ("controller (RBFN)", ("vehicle/controllers/", "common/rbfn.py", "common/kernels.py")),
    ("trajectory", ("vehicle/trajectory.py",)),
    ("wave channels + energy", ("common/wave.py", "common/passivity.py")),
    ("vehicle core (follower, governor)", ("vehicle/core.py",)),
    ("vehicle node (modes, limits, telemetry)", ("vehicle/process.py", "vehicle/modes.py", "vehicle/safety.py")),
    ("operator node (driver, leader, safety)", ("operator/", "common/driver.py")),
    ("link (netem scheduler, delay, loss)", ("netem/core.py", "netem/world.py", "common/delay.py", "common/loss.py")),
    ("bus and message slots", ("common/runtime/bus.py", "common/runtime/wire.py")),
    ("clock sync and stats", ("common/runtime/clocksync.py", "common/stats.py")),
    ("scenario disturbances", ("common/scenario.py",)),
    ("simulator loop and recorder", ("netem/sim.py",)),
)


def _component(path: str, name: str) -> str | None:
    """The component code in ``path`` (function ``name``) belongs to; None for code outside every component."""
    path = path.replace(os.sep, "/")
    for comp, marks in _COMPONENTS:
        for m in marks:
            file, _, func = m.partition(":")
            if file in path and name.startswith(func):
                return comp
    return None


def profile(impl, runs: int = 5, interval: float = 50e-6, duration: float | None = None) -> dict:
    """Per-component µs of one period of a longitudinal 60 km/h run (no recording) under ``impl``
    (``duration``: simulated s per run, default the scenario's; a shorter run for a smoke test).

    A statistical profiler: a wall-clock interval timer (``setitimer(ITIMER_REAL)``,
    every ``interval`` s) interrupts the runs, and the handler charges the
    innermost stack frame that belongs to a component. A signal is handled
    between bytecodes, so time in C (math, heapq, numpy, a compiled kernel) goes
    to the Python function that called it. Unlike a tracing profiler it adds
    nothing per call, so the shares hold; the µs are those shares of the
    unprofiled period (median of 3 runs). Unix only (the main thread).
    """
    import signal

    from wavedrive.common import kernels
    from wavedrive.common import scenario as S
    from wavedrive.netem.sim import simulate

    counts: dict[str, int] = defaultdict(int)
    cache: dict = {}

    busy = [False]

    def sample(signum, frame) -> None:
        if busy[0]:  # a signal while the handler runs (a slow first look-up): not a sample
            return
        busy[0] = True
        try:
            _sample(frame)
        finally:
            busy[0] = False

    def _sample(frame) -> None:
        comp = None
        while frame is not None and comp is None:
            code = frame.f_code
            if code not in cache:
                cache[code] = _component(code.co_filename, code.co_name)
            comp = cache[code]
            frame = frame.f_back
        counts[comp or "other"] += 1

    with kernels.use(impl):
        simulate(S.longitudinal(60.0, duration=5.0))
        timed = [_timed_run(duration=duration) for _ in range(3)]
        old = signal.signal(signal.SIGALRM, sample)
        signal.setitimer(signal.ITIMER_REAL, interval, interval)
        try:
            for _ in range(runs):
                _timed_run(duration=duration)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0.0, 0.0)
            signal.signal(signal.SIGALRM, old)
    sim_s = timed[0][0]
    period_us = float(np.median([t[1] for t in timed])) / (sim_s / 0.02) * 1e6
    total = sum(counts.values())
    rows = {comp: {"us": n / total * period_us, "share": n / total, "samples": n}
            for comp, n in sorted(counts.items(), key=lambda kv: -kv[1])}
    return {"period_us": period_us, "samples": total, "components": rows}


def recording_cost_us() -> float:
    """µs per period that trace recording adds (median recorded run minus median unrecorded, interleaved)."""
    on, off = [], []
    for _ in range(3):
        sim_s, wall, _ = _timed_run(True)
        on.append(wall)
        off.append(_timed_run(False)[1])
    return (float(np.median(on)) - float(np.median(off))) / (sim_s / 0.02) * 1e6


_CHILD = """
import json, time
t0 = time.perf_counter()
from wavedrive.common import kernels
t1 = time.perf_counter()
status = kernels.ready()
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "ready_s": t2 - t1, "total_s": t2 - t0, "status": status}))
"""


def compile_times() -> dict:
    """Start-up of the kernels in fresh processes: cold (empty NUMBA_CACHE_DIR), then warm (its cache)."""
    cache = tempfile.mkdtemp(prefix="wavedrive-numba-")
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    try:
        def child(code: str) -> dict:
            r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
            if r.returncode != 0:
                raise RuntimeError(f"kernel start-up child failed: {r.stderr.strip()[-500:]}")
            return json.loads(r.stdout.strip().splitlines()[-1])

        numba_s = child("import time; t=time.perf_counter(); import numba; import json; "
                        "print(json.dumps(time.perf_counter()-t))")
        cold = child(_CHILD)
        warm = child(_CHILD)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return {"numba_import_s": numba_s, "cold": cold, "warm": warm}


def casadi_call_costs(n: int = 20000) -> dict:
    """µs per call of a 16-vector -> 9-vector function (the plant period's shape), four ways."""
    import ctypes

    import casadi as ca

    from wavedrive.common import kernels

    def per_call(fn, *a) -> float:
        for _ in range(100):
            fn(*a)
        t0 = time.perf_counter_ns()
        for _ in range(n):
            fn(*a)
        return (time.perf_counter_ns() - t0) / n / 1000.0

    x = ca.SX.sym("x", 16)
    f = ca.Function("f", [x], [ca.vertcat(*[ca.sin(x[i]) * x[(i + 1) % 16] for i in range(9)])])
    arg = np.arange(16.0)
    out: dict = {"casadi_function_us": per_call(f, arg)}
    if kernels.available():
        import math

        import numba

        @numba.njit("UniTuple(float64, 9)(float64[::1])")
        def same(v):
            return (math.sin(v[0]) * v[1], math.sin(v[1]) * v[2], math.sin(v[2]) * v[3], math.sin(v[3]) * v[4],
                    math.sin(v[4]) * v[5], math.sin(v[5]) * v[6], math.sin(v[6]) * v[7], math.sin(v[7]) * v[8],
                    math.sin(v[8]) * v[9])

        out["numba_same_function_us"] = per_call(same, arg)
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        out["casadi_external_us"] = out["casadi_ctypes_us"] = None
        out["note"] = "no C compiler found: generated-C paths not measured"
    else:
        d = tempfile.mkdtemp(prefix="wavedrive-casadi-")
        try:
            cg = ca.CodeGenerator("fgen.c")
            cg.add(f)
            cg.generate(d + os.sep)
            so = os.path.join(d, "fgen.so")
            subprocess.run([gcc, "-O2", "-fPIC", "-shared", os.path.join(d, "fgen.c"), "-o", so], check=True)
            out["casadi_external_us"] = per_call(ca.external("f", so), arg)
            lib = ctypes.CDLL(so)
            D = ctypes.POINTER(ctypes.c_double)
            lib.f.argtypes = [ctypes.POINTER(D), ctypes.POINTER(D), ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
            xin, yout = (ctypes.c_double * 16)(), (ctypes.c_double * 9)()
            args, res = (D * 1)(ctypes.cast(xin, D)), (D * 1)(ctypes.cast(yout, D))
            w, iw = (ctypes.c_double * 64)(), (ctypes.c_longlong * 64)()
            vals = [float(v) for v in arg]

            def via_ctypes(v):
                xin[:] = v
                lib.f(args, res, iw, w, 0)
                return tuple(yout)

            out["casadi_ctypes_us"] = per_call(via_ctypes, vals)
        finally:
            shutil.rmtree(d, ignore_errors=True)
    # numba with the same shape: the plant kernel's real period (7-tuple, 6 floats, the constant vector).
    from wavedrive.common.params import preset
    from wavedrive.common.plant import Plant

    if kernels.available():
        pl = Plant.at_speed(preset("full"), 16.7, impl=kernels.Impl.COMPILED)
        out["numba_plant_period_us"] = per_call(kernels.plant_step, pl.state, 500.0, 0.01, 0.0, 0.0, 0.0, 0.02, pl._k)
    return out


def run(args: argparse.Namespace) -> int:
    from wavedrive.common import kernels
    from wavedrive.common.kernels import Impl

    if args.steps < 1 or args.repeat < 1:
        print(f"wavedrive bench sim: --steps and --repeat must be >= 1, got {args.steps}, {args.repeat}", file=sys.stderr)
        return 2
    main = kernels.resolve(None)
    impls = [main] + [i for i in (Impl.COMPILED, Impl.REFERENCE) if i is not main and (i is Impl.REFERENCE or kernels.available())]
    sp = speed(impls, args.repeat)
    per_impl = {}
    for impl in impls:
        with kernels.use(impl):
            us = controller_step_samples("rbfn", args.steps)
        per_impl[impl] = dict(sp[impl], rbfn_step_us_median=float(np.median(us)),
                              rbfn_step_us_p99=float(np.percentile(us, 99)))
    res = dict(per_impl[main], impl=main.value)
    res["clock_call_us"] = clock_costs()
    res["targets"] = {"realtime_factor_min": TARGET_REALTIME, "rbfn_step_us_median_max": TARGET_RBFN_US}
    res["meets_targets"] = res["realtime_factor"] >= TARGET_REALTIME and res["rbfn_step_us_median"] < TARGET_RBFN_US
    others = {impl.value: per_impl[impl] for impl in impls if impl is not main}
    if others:
        res["baselines"] = others
    if Impl.REFERENCE in per_impl and Impl.COMPILED in per_impl:
        c, r = per_impl[Impl.COMPILED], per_impl[Impl.REFERENCE]
        res["speedup"] = {"simulator": c["realtime_factor"] / r["realtime_factor"],
                          "rbfn_step_median": r["rbfn_step_us_median"] / c["rbfn_step_us_median"]}
    if args.profile:
        res["profile"] = {impl.value: profile(impl) for impl in impls}
        res["profile"]["recording_us_per_period"] = recording_cost_us()
    if args.compile_time and kernels.available():
        res["compile_time"] = compile_times()
    if args.casadi:
        res["call_costs"] = casadi_call_costs()
    if args.predictive:
        res["predictive_cost"] = predictive_cost(args.repeat)
    if args.interp:
        res["interpreter_work"] = interpreter_work()
    if args.json:
        print(json.dumps(res))
        return 0
    for impl in impls:
        r = per_impl[impl]
        print(f"[{impl.value:>9}] simulator: {r['realtime_factor']:.0f}x real time ({r['sim_seconds']:.0f} s simulated in "
              f"{r['wall_seconds']:.3f} s wall, median of {r['runs']}; {r['realtime_factor_cpu']:.0f}x per CPU second, "
              f"best {r['realtime_factor_cpu_best']:.0f}x = {r['period_cpu_us_best']:.1f} us CPU a period); "
              f"RBFN step median {r['rbfn_step_us_median']:.1f} us, p99 {r['rbfn_step_us_p99']:.1f} us")
    cc = res["clock_call_us"]
    print(f"clock reads: thread_time_ns {cc['thread_time_ns']:.2f} us a call (the controller's timer, two a period), "
          f"perf_counter_ns {cc['perf_counter_ns']:.2f} us")
    print(f"targets: >= {TARGET_REALTIME:.0f}x real time, RBFN step median < {TARGET_RBFN_US:.0f} us "
          f"({main.value}: {'met' if res['meets_targets'] else 'missed'})")
    if "speedup" in res:
        print(f"compiled / reference: simulator x{res['speedup']['simulator']:.2f}, RBFN step x{res['speedup']['rbfn_step_median']:.2f}")
    if args.profile:
        for impl in impls:
            pr = res["profile"][impl.value]
            print(f"\n[{impl.value}] one period: {pr['period_us']:.1f} us ({pr['samples']} stack samples)")
            for comp, row in pr["components"].items():
                print(f"  {comp:<28} {row['us']:7.2f} us  {100 * row['share']:5.1f} %")
        print(f"trace recording (record=True) adds {res['profile']['recording_us_per_period']:.1f} us per period")
    for case, w in res.get("interpreter_work", {}).items():
        print(f"interpreter work, {case}: {w['python_calls_per_period']:.1f} Python calls, "
              f"{w['bytecodes_per_period']:.0f} bytecodes and {w['c_calls_per_period']:.1f} calls of C functions "
              f"({w['min_max_calls_per_period']:.1f} of them the builtins min and max) a period ({w['periods']} periods)")
    if "predictive_cost" in res:
        for d, c in res["predictive_cost"].items():
            print(f"predictive display, lane change at {d} each way: {c['off_us']:.1f} us CPU a period off, {c['on_us']:.1f} us on "
                  f"(+{c['added_us']:.1f} us; median of {c['runs']})")
    if "compile_time" in res:
        ct = res["compile_time"]
        print(f"\nkernel start-up in a fresh process: cold {ct['cold']['total_s']:.2f} s (compile {ct['cold']['ready_s']:.2f} s), "
              f"warm {ct['warm']['total_s']:.2f} s (cache load {ct['warm']['ready_s']:.2f} s); import numba alone "
              f"{ct['numba_import_s']:.2f} s")
    if "call_costs" in res:
        print("\nper call, 16 floats in, 9 out:")
        for k, v in res["call_costs"].items():
            print(f"  {k:<24} {v if isinstance(v, str) else ('-' if v is None else f'{v:.2f} us')}")
    return 0


if __name__ == "__main__":  # the file run directly measures whichever wavedrive is imported (e.g. another checkout's)
    parser = argparse.ArgumentParser(description="simulator speed and RBFN controller step time")
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
