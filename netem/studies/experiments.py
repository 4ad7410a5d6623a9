"""The paper's tables, regenerated: job list, parallel runner, Markdown/JSON/PNG writers.

Every run is one :func:`~wavedrive.netem.sim.simulate` call described by a
plain dict (a *job*), so jobs pickle to spawned worker processes. Tables
(paper labels):

- ``ad_vel_all``: longitudinal 15/60/120 km/h, every controller (t1, h1, t2, h2, t_E).
- ``ad_vdelay``: longitudinal 60 km/h, RBFN, forward delay median 300/400/500 ms.
- ``ad_lateral_all``: lane change 15/60/120 km/h then 8° bank, every controller.
- ``ad_ldelay``: lateral 60 km/h, RBFN, forward delay 300/400/500 ms.
- ``ad_serve``: ISO 3888-1 double lane change at 80, 100 and 130 km/h (the paper:
  100 and 130), every controller and direct teleoperation, in both readings of
  the standard's lateral offset (`wavedrive.common.dlc_plan.Convention`); beside
  each speed the peak lateral acceleration the course needs (the planned path's
  linear programs); l1, l2 against the planned path and the lane centres, cones
  hit (the box count of `netem.sim.dlc_metrics`) and touched by the body.
- ``ad_ex_vel_all``: scale car, speed holding 1 and 2 m/s, lab / outside, with
  the system (wave channel + RBFN) and without (direct teleoperation), default
  and 300/400/500 ms operator->vehicle delay; mean over three seeds of the
  maximum speed deviation.
- ``ad_ex_lateral_all``: scale car, lane change at 0.65 and 1.2 m/s, lab and
  on a 5° bank up / down, with and without the system; W_l, W_r after stopping,
  mean over three seeds.
- ``ad_track``: scale car, closed-track driving (§IV-B-2, `wavedrive.common.scenario.track`):
  the idle-speed test (0.65 m/s; without the system the vehicle's PID holds the
  idle speed) and the variable-speed test (0.9-1.2 m/s), with and without the
  system, forward delay 60 ms (the lab's GEV both ways) and 300/400/500 ms
  (forward GEV shifted to that median, 60 ms back); speed and lateral
  deviations, least wheel-to-border distances, laps, whether a wheel left the
  lane; mean over three seeds. The paper shows these runs as figures only.

Delays: simulation tables use the default 4G GEV (median 60 ms) both ways and,
for the delay tables, a forward GEV with the same shape shifted to the stated
median (``GevDelay.with_median``). The scale-car experiments use the paper's
measured link (§IV-A: ≈100 ms operator->vehicle, ≈300 ms back) as the default
and 300/400/500 ms forward with 300 ms back as the elevated levels. The
scale-car driver has a human reaction time of 0.2 s on the camera view.

h1 and l1 are the deviation after the target is first reached
(`wavedrive.common.metrics`); where a response never got past its target the
value only restates the settling band, and the table prints "< band" there.

t_E is not taken from the runs (each step there is timed as one piece of a whole
simulated period): it is the median of ``bench controllers``, every controller on the
same inputs, one controller at a time. On local processes the bench is one task of the
pool (`run_all`), beside at most one simulation: a two-core machine gives each its own
core (the machine may still be shared with other work, as always).

Overruns: the simulator's default holds the previous command when a step takes
longer than the 20 ms period by the wall clock (the paper's rule). Under two
parallel runs on a shared two-core machine, the operating system alone stalls
even a 3 µs LQR step past 20 ms now and then, and the number of held steps then
measures the machine's load, not the controller. The tables therefore run with
``hold_on_overrun=False`` (every run a pure function of its seed) and report
the wall-clock overrun count beside each row; a controller whose *benchmarked*
median step exceeded 20 ms would be unusable at this rate, and none does here.
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from wavedrive.common.dlc_plan import CONVENTIONS
from wavedrive.netem.studies import plant_table

#: The tables' controllers, simulated and timed. NMPC is solved by projected Newton (``nmpc``); IPOPT
#: and SQP solve the same problem (``nmpc-ipopt``, ``nmpc-sqp``) to the same closed loop (every table
#: metric within 1.6e-8, `wavedrive bench nmpc --newton`), more slowly: `wavedrive bench controllers
#: --controllers nmpc,nmpc-ipopt,nmpc-sqp` times the three.
CONTROLLERS = ("rbfn", "pid", "lqr", "mpc", "nmpc")
DLC_SPEEDS = (80.0, 100.0, 130.0)
SEEDS3 = (0, 1, 2)
REACTION_S = 0.2

# The paper's values (tables/*.tex): (t1, h1, t2, h2, tE_ms) or (t1, l1, t2, l2, tE_ms) etc.
PAPER = {
    "ad_vel_all": {
        15: {"rbfn": (1.3, 0.3, 6.5, 1.3, 0.03), "pid": (3.7, 0.3, 27.5, 2.7, 0.02),
             "mpc": (1.3, 0.3, 11.3, 0.8, 1.81), "nmpc": (1.2, 0.3, 8.3, 0.7, 41.21)},
        60: {"rbfn": (1.5, 0.8, 7.6, 1.6, 0.03), "pid": (4.6, 1.0, 32.2, 3.1, 0.01),
             "mpc": (3.1, 0.9, 10.1, 1.3, 1.79), "nmpc": (2.6, 0.8, 9.3, 0.9, 39.56)},
        120: {"rbfn": (2.1, 1.1, 8.8, 1.9, 0.03), "pid": (5.8, 1.2, 48.9, 3.2, 0.02),
              "mpc": (4.1, 1.2, 10.8, 1.5, 2.01), "nmpc": (3.1, 1.0, 9.2, 1.5, 44.38)},
    },
    "ad_vdelay": {300: (2.3, 1.0, 8.6, 2.1), 400: (4.4, 1.2, 8.8, 2.3), 500: (5.5, 1.3, 10.4, 2.6)},
    "ad_lateral_all": {
        15: {"rbfn": (15.6, 0.15, 22.6, 0.08, 0.03), "lqr": (14.3, 0.19, 21.5, 0.07, 0.12),
             "mpc": (13.1, 0.18, 19.8, 0.07, 2.40), "nmpc": (10.6, 0.15, 15.8, 0.07, 72.40)},
        60: {"rbfn": (17.3, 0.19, 26.6, 0.08, 0.03), "lqr": (14.8, 0.21, 23.7, 0.07, 0.11),
             "mpc": (14.1, 0.20, 22.1, 0.07, 2.49), "nmpc": (11.1, 0.15, 16.3, 0.06, 75.20)},
        120: {"rbfn": (18.4, 0.23, 27.3, 0.08, 0.03), "lqr": (16.8, 0.26, 25.9, 0.08, 0.12),
              "mpc": (15.9, 0.26, 24.2, 0.08, 2.58), "nmpc": (14.2, 0.26, 22.2, 0.06, 72.58)},
    },
    "ad_ldelay": {300: (19.1, 0.36, 27.1, 0.08), 400: (22.1, 0.38, 33.6, 0.08), 500: (24.5, 0.39, 34.2, 0.08)},
    "ad_serve": {100: {"rbfn": (0.21, 0.22), "lqr": (0.24, 0.28), "mpc": (0.24, 0.27), "nmpc": (0.23, 0.26)},
                 130: {"rbfn": (0.23, 0.24), "lqr": (0.27, 0.30), "mpc": (0.26, 0.30), "nmpc": (0.26, 0.29)}},
    # latency -> speed -> (lab with, lab without, outside with, outside without)
    "ad_ex_vel_all": {
        "default": {1.0: (0.1, 0.3, 0.2, 0.4), 2.0: (0.2, 0.5, 0.4, 0.6)},
        300: {1.0: (0.3, 0.4, 0.4, 0.6), 2.0: (0.4, 0.7, 0.6, 1.1)},
        400: {1.0: (0.3, 0.5, 0.4, 0.8), 2.0: (0.4, 0.7, 0.6, 1.2)},
        500: {1.0: (0.4, 0.6, 0.4, 0.9), 2.0: (0.5, 0.8, 0.6, 1.3)},
    },
    # latency -> speed -> 12 values: lab with (Wl, Wr), lab without, up with, up without, down with, down without
    "ad_ex_lateral_all": {
        "default": {0.65: (0.31, 0.34, 0.33, 0.32, 0.30, 0.35, 0.25, 0.40, 0.32, 0.33, 0.40, 0.25),
                    1.2: (0.30, 0.35, 0.29, 0.36, 0.28, 0.37, 0.15, 0.50, 0.36, 0.29, 0.55, 0.10)},
        300: {0.65: (0.30, 0.35, 0.30, 0.35, 0.28, 0.37, 0.20, 0.45, 0.32, 0.33, 0.40, 0.25),
              1.2: (0.29, 0.36, 0.10, 0.55, 0.25, 0.40, 0.10, 0.55, 0.38, 0.27, 0.60, 0.05)},
        400: {0.65: (0.29, 0.36, 0.25, 0.40, 0.28, 0.37, 0.00, 0.65, 0.33, 0.32, 0.41, 0.24),
              1.2: (0.25, 0.38, -0.07, 0.72, 0.28, 0.37, -0.10, 0.75, 0.40, 0.25, 0.72, -0.07)},
        500: {0.65: (0.27, 0.38, 0.25, 0.40, 0.27, 0.38, 0.20, 0.45, 0.37, 0.28, 0.42, 0.23),
              1.2: (0.22, 0.43, -0.15, 0.80, 0.27, 0.38, -0.10, 0.75, 0.45, 0.20, 0.80, -0.15)},
    },
}
PAPER_TE_MS = {"rbfn": 0.03, "pid": 0.02, "lqr": 0.12, "mpc": 2.0, "nmpc": 40.0}


def _smoke_plan(sensors: str = "ideal") -> list[dict]:
    """One real run per table (RBFN, and direct where the table compares with it): for the test suite."""
    jobs = [{"table": "ad_vel_all", "kind": "longitudinal", "speed": 60.0, "controller": "rbfn", "figure": True},
            {"table": "ad_lateral_all", "kind": "lateral", "speed": 60.0, "controller": "rbfn", "figure": True},
            {"table": "ad_vdelay", "kind": "longitudinal", "speed": 60.0, "controller": "rbfn", "fwd_ms": 300},
            {"table": "ad_ldelay", "kind": "lateral", "speed": 60.0, "controller": "rbfn", "fwd_ms": 300},
            {"table": "ad_serve", "kind": "dlc", "speed": 100.0, "controller": "rbfn", "convention": "chrono",
             "figure": True}]
    for direct in (False, True):
        jobs.append({"table": "ad_ex_vel_all", "kind": "speed_hold", "speed": 1.0, "outside": True, "direct": direct,
                     "latency": "default", "seed": 0, "preset": "scale", "figure": True})
        jobs.append({"table": "ad_ex_lateral_all", "kind": "lane_stop", "speed": 1.2, "bank": 5.0, "direct": direct,
                     "latency": "default", "seed": 0, "preset": "scale", "figure": True})
    jobs.append(track_job("variable", 60, False, 0))
    jobs += [j for j in plant_table.jobs(quick=True) if j["plant"] == "realistic"]
    return _with_sensors(jobs, sensors)


def _with_sensors(jobs: list[dict], sensors: str) -> list[dict]:
    """The scale-car jobs (``ad_ex_*``) with the car's sensors ``sensors`` (the controllers
    see the state estimate; the true pose is scored); ``ideal`` leaves every job as it was."""
    if sensors != "ideal":
        for j in jobs:
            if j["table"].startswith("ad_ex_"):
                j["sensors"] = sensors
    return jobs



#: The track tests' operator->vehicle delays [ms]: the lab's 60 ms, then the paper's extended latencies.
TRACK_LATENCIES_MS = (60, 300, 400, 500)


def track_job(test: str, latency_ms: int, direct: bool, seed: int) -> dict:
    """One closed-track run (``ad_track``): ``test`` "idle" | "variable", forward delay median ``latency_ms``."""
    from wavedrive.common.scenario import TRACK_IDLE_MS, TRACK_RANGE_MS

    job = {"table": "ad_track", "kind": "track", "test": test,
           "speed": TRACK_IDLE_MS if test == "idle" else TRACK_RANGE_MS[0], "direct": direct,
           "latency_ms": latency_ms, "seed": seed, "preset": "scale", "figure": seed == 0}
    if latency_ms != TRACK_LATENCIES_MS[0]:
        job["fwd_ms"] = latency_ms
    return job


def _plan(quick: bool, sensors: str = "ideal") -> list[dict]:
    """Every run as a job dict (``sensors``: the scale car's, `_with_sensors`)."""
    jobs: list[dict] = []
    sp_long = (60.0,) if quick else (15.0, 60.0, 120.0)
    sp_dlc = (100.0,) if quick else DLC_SPEEDS
    delays = (300,) if quick else (300, 400, 500)
    for v in sp_long:
        for c in CONTROLLERS:
            jobs.append({"table": "ad_vel_all", "kind": "longitudinal", "speed": v, "controller": c,
                         "figure": v == 60.0})
            jobs.append({"table": "ad_lateral_all", "kind": "lateral", "speed": v, "controller": c,
                         "figure": v == 60.0})
    for d in delays:
        jobs.append({"table": "ad_vdelay", "kind": "longitudinal", "speed": 60.0, "controller": "rbfn", "fwd_ms": d})
        jobs.append({"table": "ad_ldelay", "kind": "lateral", "speed": 60.0, "controller": "rbfn", "fwd_ms": d})
    for conv in CONVENTIONS:
        for v in sp_dlc:
            for c in CONTROLLERS + ("direct",):
                jobs.append({"table": "ad_serve", "kind": "dlc", "speed": v, "controller": c, "convention": conv,
                             "figure": True})
    jobs += plant_table.jobs(quick)
    lat = ("default",) + ((500,) if quick else (300, 400, 500))
    seeds = (0,) if quick else SEEDS3
    for d in lat:
        for v in ((1.0,) if quick else (1.0, 2.0)):
            for outside in (False, True):
                for direct in (False, True):
                    for s in seeds:
                        jobs.append({"table": "ad_ex_vel_all", "kind": "speed_hold", "speed": v, "outside": outside,
                                     "direct": direct, "latency": d, "seed": s, "preset": "scale",
                                     "figure": s == 0 and d == lat[-1] and outside})
        for v in ((1.2,) if quick else (0.65, 1.2)):
            for bank in (0.0, -5.0, 5.0):
                for direct in (False, True):
                    for s in seeds:
                        jobs.append({"table": "ad_ex_lateral_all", "kind": "lane_stop", "speed": v, "bank": bank,
                                     "direct": direct, "latency": d, "seed": s, "preset": "scale",
                                     "figure": s == 0 and d == lat[-1] and v == 1.2})
    for test in ("idle", "variable"):
        for d in ((60, 500) if quick else TRACK_LATENCIES_MS):
            for direct in (False, True):
                for s in seeds:
                    jobs.append(track_job(test, d, direct, s))
    return _with_sensors(jobs, sensors)


def run_job(job: dict) -> dict:
    """Run one job (in a worker process); return its metrics and, for figures, thinned traces."""
    from wavedrive.common import scenario as S
    from wavedrive.common.delay import GevDelay, parse_delay
    from wavedrive.common.driver import DriverGains, gains_for_delay, scenario_gains
    from wavedrive.common.metrics import supplementary
    from wavedrive.common.params import preset
    from wavedrive.netem.sim import simulate

    t0, c0, m0 = time.perf_counter(), time.process_time(), time.monotonic()
    p = preset(job.get("preset", "full"))
    kind = job["kind"]
    seed = int(job.get("seed", 0))
    driver = None
    if kind == "speed_hold":
        sc = S.speed_hold(job["speed"], outside=job["outside"], seed=seed)
    elif kind == "lane_stop":
        sc = S.lane_stop(job["speed"], bank_deg=job["bank"])
    elif kind == "track":
        sc = S.track(test=job["test"])
    elif kind == "dlc":
        sc = S.dlc(job["speed"], vehicle_width=p.width, vehicle_length=p.length, mu=p.mu,
                   convention=job.get("convention", "chrono"))
    else:
        sc = S.build(kind, job["speed"])
    if "latency" in job:
        fwd = GevDelay.with_median(100.0 if job["latency"] == "default" else float(job["latency"]))
        back = GevDelay.with_median(300.0)
        driver = gains_for_delay((fwd.median_ms() + back.median_ms()) / 1000.0, DriverGains(reaction=REACTION_S))
    else:
        fwd = GevDelay.with_median(float(job["fwd_ms"])) if "fwd_ms" in job else parse_delay("gev")
        back = parse_delay("gev")
    c = job.get("controller", "rbfn")
    direct = job.get("direct", False) or c == "direct"
    if driver is None:  # the scenario's driver for this car (the double lane change's lead is per car)
        driver = scenario_gains(sc, "direct" if direct else c, (fwd.median_ms() + back.median_ms()) / 1000.0)
    res = simulate(sc, controller="rbfn" if direct else c, params=p, delay=fwd, delay_back=back, seed=seed,
                   driver_gains=driver, direct=direct, hold_on_overrun=False, sensors=job.get("sensors", "ideal"),
                   **{"controller_options": job.get("controller_options"), **plant_table.simulate_kwargs(job)})
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    metrics = {**res.metrics, **supplementary(sc, res.t, res.traces)}
    out = {"job": job, "metrics": _clean(metrics), "wall_s": wall, "cpu_s": cpu, "steps": int(res.t.size),
           "worker": os.getpid(), "span": [m0, m0 + wall], "delay_fwd": fwd.spec(), "delay_back": back.spec()}
    if job.get("figure"):
        k = 5
        tr = res.traces
        out["trace"] = {"t": res.t[::k].tolist(), "v": tr["v"][::k].tolist(), "X": tr["X"][::k].tolist(),
                        "Y": tr["Y"][::k].tolist(), "target_v": sc.speed, "t_dist": _finite(sc.t_dist),
                        "t_ref": sc.t_ref, "lane_offset": sc.lane_offset, "lane_width": sc.lane_width}
        if kind == "track":
            out["trace"]["v_star"] = [sc.target_speed(x) for x in out["trace"]["t"]]
            out["trace"]["borders"] = [b[::4].tolist() for b in sc.track.borders()]
        if kind == "dlc":
            course = sc.extra["course"]
            out["trace"]["psi"] = tr["psi"][::k].tolist()
            out["trace"]["cones"] = [(c.x, c.y, c.side, c.lane) for c in course.cones]
            out["trace"]["lanes"] = [(ln.name, ln.x0, ln.x1, ln.y, ln.width) for ln in course.lanes]
            xs = np.linspace(0.0, course.x_end + 20.0, 600)
            out["trace"]["path"] = [xs.tolist(), [sc.target_y(x) for x in xs]]
    return out


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _clean(d: dict) -> dict:
    o = {}
    for k, v in d.items():
        if isinstance(v, (float, np.floating)):
            v = float(v)
            o[k] = v if math.isfinite(v) else None
        elif isinstance(v, (np.integer,)):
            o[k] = int(v)
        else:
            o[k] = v
    return o


#: Per-run overhead [s]: the worker's scenario (a double lane change plans its path) and the simulator's set-up.
#: Measured on one warm `experiment tables` run (its results.json: each run's CPU time less its periods' cost,
#: `estimate_s` without this term): median 0.012 s over the 388 runs (0.008 a lane stop, 0.063 a double lane
#: change), 0.039 s on average, the value that makes the runs' estimated CPU time their measured 164 s.
#: It was 0.3 s, which put the tables' first estimate at 136 s for 87 s of simulations.
RUN_OVERHEAD_S = 0.04


def sim_seconds(job: dict) -> float:
    """The simulated duration [s] of a job (from the scenario builders' defaults, without building a plan)."""
    from wavedrive.common import scenario as S

    kind = job["kind"]
    if kind == "dlc":
        return S.dlc_duration(job["speed"])
    if kind == "speed_hold":
        return S.speed_hold(job["speed"]).duration
    if kind == "lane_stop":
        return S.lane_stop(job["speed"]).duration
    if kind == "track":
        return S.track(test=job["test"]).duration
    return S.build(kind, job["speed"]).duration


def estimate_s(job: dict) -> float:
    """A job's expected wall time [s]: `RUN_OVERHEAD_S` plus its periods at the controller's cost
    (`wavedrive.netem.studies.executors.run_cost`, the one cost model of every study)."""
    from wavedrive.netem.studies.executors import run_cost

    c = "direct" if job.get("direct") else job.get("controller", "rbfn")
    return RUN_OVERHEAD_S + run_cost(c, sim_seconds(job)) * 1e-6


#: The NMPC problems a worker prepares (`prepare_worker`): the full-size car's, the only preset the
#: tables and the bench run NMPC on.
NMPC_PROBLEMS = ("nmpc",)


def prepare_nmpc(names=NMPC_PROBLEMS, make=None) -> list[str]:
    """Compile (or find in the cache) the NMPC problems ``names``; returns the order they became ready.

    A problem another worker is compiling is left for later (`nmpc_codegen.without_waiting`):
    two workers on a cold cache compile two problems at once, not one after the other
    while the second waits on its lock; what is left is then waited for and loaded.
    ``make(name)``: builds the controller (default: `wavedrive.vehicle.controllers.make`
    on the full-size preset)."""
    from wavedrive.vehicle.controllers import nmpc_codegen

    if make is None:
        from wavedrive.common.params import preset
        from wavedrive.vehicle.controllers import make as make_controller

        def make(name):
            return make_controller(name, preset("full"), 0.02)

    ready, later = [], []
    with nmpc_codegen.without_waiting():
        for name in names:
            try:
                make(name)
                ready.append(name)
            except nmpc_codegen.Busy:
                later.append(name)
    for name in later:
        make(name)  # waits for the other worker's compiler, then loads its library
        ready.append(name)
    return ready


def prepare_worker(problems=NMPC_PROBLEMS) -> None:
    """Worker initializer: prepare the NMPC ``problems`` once per machine before the runs start
    (`prepare_nmpc`), so no run waits on the compiler; import the simulator."""
    prepare_nmpc(problems)
    import wavedrive.netem.sim  # noqa: F401


def _label(j: dict) -> str:
    who = j.get("controller", "direct" if j.get("direct") else "system")
    conv = f" {j['convention']}" if "convention" in j else ""
    return f"{j['table']} {j['kind']}{conv} {j['speed']:g} {who}"


#: The thread pools of the BLAS libraries (numpy's and scipy's OpenBLAS, CasADi's) a worker may start.
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextmanager
def _one_blas_thread(on: bool = True):
    """While open, processes started from here use one BLAS thread each (unless the environment
    already says how many): each local worker has its core, and a second BLAS thread only competes
    with the other worker. The controllers' small linear algebra paid for it: waking the pool for
    scipy's small triangular solves (the DAREs of the LQR and MPC gain schedules) made the double
    lane change's MPC runs cost 2612 CPU µs a period instead of 1132 (`wavedrive experiment tables
    --quick --profile` on this project's machine; every metric bit-identical)."""
    set_here = [k for k in BLAS_THREADS if on and k not in os.environ]
    for k in set_here:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k in set_here:
            os.environ.pop(k, None)


def bench_estimate_s(steps: int) -> float:
    """The controller bench's expected wall time [s] (`bench_controllers.bench`): its recorded
    40 s RBFN run, then ``steps`` steps of every controller it times (`CONTROLLERS`, `executors.CONTROLLER_US`)."""
    from wavedrive.netem.studies.executors import CONTROLLER_US, run_cost

    return RUN_OVERHEAD_S + run_cost("rbfn", 40.0) * 1e-6 + steps * sum(
        max(0.0, CONTROLLER_US[k]) for k in CONTROLLERS) * 1e-6


def run_key(job: dict) -> str:
    """What makes a job's simulation: every field but the table it is shown in and whether it
    has a figure. Two jobs with one key are one simulation (`run_all` runs it once)."""
    return json.dumps({k: v for k, v in job.items() if k not in ("table", "figure")}, sort_keys=True)


def unique_runs(jobs: list[dict]) -> tuple[list[str], list[dict]]:
    """Each job's `run_key`, and one job per key (the first, with a figure if any of its jobs has one)."""
    keys = [run_key(j) for j in jobs]
    fig: dict[str, bool] = {}
    for j, k in zip(jobs, keys):
        fig[k] = fig.get(k, False) or bool(j.get("figure"))
    seen: set[str] = set()
    tasks = []
    for j, k in zip(jobs, keys):
        if k not in seen:
            seen.add(k)
            tasks.append({**j, "figure": fig[k]})
    return keys, tasks


def fan_out(jobs: list[dict], keys: list[str], by_key: dict[str, dict]) -> list[dict]:
    """Each job's result from its run's (``by_key``: `run_key` -> result), with the job's own
    fields, and its trace only where the job has a figure."""
    out = []
    for j, k in zip(jobs, keys):
        r = {**by_key[k], "job": j}
        if not j.get("figure"):
            r.pop("trace", None)
        out.append(r)
    return out


def run_item(item: dict) -> dict:
    """A worker's task in `run_all`: a job (`run_job`), the controller bench (``kind`` "bench")
    or one part of the figures (``kind`` "figures", `figures.write_figures`)."""
    kind = item["kind"]
    if kind == "bench":
        from wavedrive.netem.studies.bench_controllers import bench

        t0, m0 = time.perf_counter(), time.monotonic()
        res = bench(steps=item["steps"], names=list(CONTROLLERS))
        wall = time.perf_counter() - t0
        return {"bench": res, "wall_s": wall, "worker": os.getpid(), "span": [m0, m0 + wall]}
    if kind == "figures":
        from wavedrive.netem.studies.figures import write_figures

        return {"figures": write_figures(item["doc"], Path(item["out"]), item["part"])}
    return run_job(item)


def run_all(quick: bool = False, workers: int = 2, log=print, bench_steps: int | None = None,
            smoke: bool = False, executor: str | None = None, sensors: str = "ideal", profile: bool = False,
            figures_out: Path | None = None) -> dict:
    """Run every job on the executor (default: ``workers`` local processes) and the controller
    bench; return the results document (with ``figures_out``, the figures drawn there too).

    Before the runs start it logs how long they should take (``estimate_s``,
    summed, over ``workers``); each finished run logs its wall time and the
    time left, the estimate rescaled by how the finished runs compared with theirs.
    Jobs with one `run_key` are simulated once. On local processes the controller
    bench is one more task of the pool, started by its estimated length among the runs
    (`bench_estimate_s`): it then shares the machine with one simulation (a two-core
    machine gives each a core) instead of running alone after them; and the figures
    are drawn by the pool's processes, in `figures.FIGURE_PARTS` parts at once. On a
    Dask cluster both stay in this process, after the runs.
    ``smoke``: one run per table (see :func:`_smoke_plan`), for the test suite.
    ``executor``: ``local[:N]`` or ``dask://HOST:PORT`` (netem/studies/executors.py).
    ``sensors``: the scale car's sensors (``[sensors] preset``; its tables then use
    the state estimate and report its position error). ``profile``: log where the
    simulations' time went (`wavedrive.netem.studies.tables_profile`).
    """
    from wavedrive.netem.studies.executors import longest_first, open_executor, parse_executor, run_unordered

    spec = parse_executor(executor or f"local:{workers}")
    jobs = _smoke_plan(sensors) if smoke else _plan(quick, sensors)
    n = len(jobs)
    keys, tasks = unique_runs(jobs)
    uniq = tasks[:]
    bench_n = bench_steps or (300 if quick or smoke else 2000)
    local = spec.kind == "local"
    if local:
        tasks.append({"kind": "bench", "steps": bench_n})
    est = [bench_estimate_s(t["steps"]) if t["kind"] == "bench" else estimate_s(t) for t in tasks]
    order = longest_first(range(len(tasks)), est.__getitem__)  # the long NMPC runs first: the workers drain evenly
    t0 = time.perf_counter()
    if not local and not smoke:
        prepare_worker()  # this process runs the bench after the runs (on local processes a worker does)
    width = spec.workers if local else 2
    total_est = sum(est) / max(1, width)
    where = f"{spec.workers} processes" if local else spec.describe()
    bench_when = "and" if local else "then"
    log(f"{len(uniq)} runs on {where}: about {total_est:.0f} s (estimate), {bench_when} the controller bench "
        f"({bench_n} steps per controller); set-up {time.perf_counter() - t0:.1f} s"
        + (f"; {n - len(uniq)} repeated jobs run once" if len(uniq) < n else ""))
    done: dict[int, dict] = {}
    bench_res, bench_s, bench_task = None, 0.0, None
    done_est = done_wall = 0.0
    figs: list[str] = []
    with _one_blas_thread(local), open_executor(spec, initializer=None if smoke else prepare_worker) as (ex, width):
        k = 0
        # two in flight per worker: a worker's next task is queued before its current one ends
        for i, r in run_unordered(ex, run_item, [tasks[i] for i in order], in_flight=2 * width):
            i = order[i]
            done_est += est[i]
            done_wall += r["wall_s"]
            left = (sum(est) - done_est) * (done_wall / done_est if done_est > 0 else 1.0) / max(1, width)
            left = left if left > 0.0 else 0.0  # the estimates' rounding leaves -1e-14 at the end: not "-0 s"
            if "bench" in r:
                bench_res, bench_s, bench_task = r["bench"], r["wall_s"], r
                log(f"controller bench done ({bench_s:.1f} s); {time.perf_counter() - t0:.0f} s elapsed, "
                    f"about {left:.0f} s left")
                continue
            k += 1
            done[i] = r
            log(f"[{k}/{len(uniq)}] {_label(r['job'])} ({r['wall_s']:.1f} s); {time.perf_counter() - t0:.0f} s "
                f"elapsed, about {left:.0f} s left")
        sims_s = time.perf_counter() - t0
        results = fan_out(jobs, keys, {run_key(uniq[i]): r for i, r in done.items()})
        if profile:
            from wavedrive.netem.studies.tables_profile import profile_lines

            for line in profile_lines(list(done.values()), width, others=[bench_task] if bench_task else []):
                log(line)
        if figures_out is not None and local:
            from wavedrive.netem.studies.figures import FIGURE_PARTS

            tf = time.perf_counter()
            runs = [r for r in results if "trace" in r]
            parts = [{"kind": "figures", "doc": {"runs": runs}, "out": str(figures_out), "part": p}
                     for p in range(FIGURE_PARTS)]
            got = dict(run_unordered(ex, run_item, parts, in_flight=len(parts)))
            figs = [f for p in range(len(parts)) for f in got[p]["figures"]]
            figs_s = time.perf_counter() - tf
    if bench_res is None:
        log(f"simulations done in {sims_s:.0f} s (estimated {total_est:.0f} s); timing the controllers "
            f"(bench controllers, {bench_n} steps each) ...")
        from wavedrive.netem.studies.bench_controllers import bench

        tb = time.perf_counter()
        bench_res = bench(steps=bench_n, names=list(CONTROLLERS))
        bench_s = time.perf_counter() - tb
    else:
        log(f"simulations and the controller bench done in {sims_s:.0f} s (estimated {total_est:.0f} s)")
    if figures_out is not None and not local:
        from wavedrive.netem.studies.figures import write_figures

        tf = time.perf_counter()
        figs = write_figures({"runs": results}, Path(figures_out))
        figs_s = time.perf_counter() - tf
    doc = {
        "quick": quick,
        "smoke": smoke,
        "runs": results,
        "bench_controllers": bench_res,
        "wall_s": {"simulations": sims_s, "simulations_estimated": total_est, "bench": bench_s,
                   "total": time.perf_counter() - t0,
                   "runs_cpu": sum(r.get("cpu_s", 0.0) for r in done.values())},
        "seeds": {"simulation_tables": [0], "scale_car": list((0,) if quick or smoke else SEEDS3)},
        "software": _versions(),
        "executor": spec.describe(),
        "sensors": sensors,
        "paper": _json_keys(PAPER),
    }
    if figures_out is not None:
        doc["figures"] = figs
        doc["wall_s"]["figures"] = figs_s
    return doc


def _json_keys(d):
    if isinstance(d, dict):
        return {str(k): _json_keys(v) for k, v in d.items()}
    return d


def _versions() -> dict:
    import importlib.metadata as md

    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for pkg in ("wavedrive", "numpy", "scipy", "osqp", "casadi", "matplotlib"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


# ----------------------------------------------------------------------------- tables.md


def _f(v, nd=2) -> str:
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    return f"{v:.{nd}f}"


def _cell(ours, paper, nd=2) -> str:
    return f"{_f(ours, nd)} ({_f(paper, nd) if paper is not None else '—'})"


def _settle(v) -> Any:
    return "n.s." if v is None else v


def _dev1(m: dict, key: str, band: float) -> Any:
    """h1 / l1 for a table cell: the number, or "< band" where it only restates the settling band."""
    return f"< {band:g}" if m.get(f"{key}_band_only") else m.get(key)


class _Runs:
    """The finished runs of a results document, looked up by their job fields."""

    def __init__(self, doc: dict) -> None:
        self.runs = [r for r in doc["runs"] if r is not None]

    def find(self, table: str, **kw) -> list[dict]:
        return [r for r in self.runs if r["job"]["table"] == table and all(r["job"].get(k) == v for k, v in kw.items())]

    def one(self, table: str, **kw) -> dict | None:
        rs = self.find(table, **kw)
        return rs[0]["metrics"] if rs else None


def _figure_links(doc: dict, names: list[str]) -> list[str]:
    figs = set(doc.get("figures", []))
    return [f"![{n}]({n})" for n in names if n in figs]


def write_tables(doc: dict, out: Path) -> str:
    """tables.md: every table (ours beside the paper's), its figures linked, the notes generated from the same runs."""
    text = "\n".join(render_tables(doc))
    out.write_text(text)
    return text


def render_tables(doc: dict) -> list[str]:
    """The lines of tables.md for the results document ``doc``."""
    from wavedrive.common.link import DEFAULT_LATERAL
    from wavedrive.common.metrics import LATERAL_BAND_M, SPEED_BAND_KMH

    R = _Runs(doc)
    te = {name: b["median_us"] / 1000.0 for name, b in doc["bench_controllers"].items()}
    figs = doc.get("figures", [])
    L: list[str] = ["# wavedrive: the paper's tables, regenerated", "",
                    "Each cell: **our value (paper's value)**; — where the paper has no value. Units are in the "
                    "column headers. n.s. = not settled within the run. h1, l1: the largest deviation after the "
                    "response first reached its target (`wavedrive.common.metrics`); \"< 0.5\" (km/h) or "
                    "\"< 0.05\" (m): it approached from one side and never got past the target, so the only "
                    "number we have is the settling band's. t_E: median controller step from "
                    "`wavedrive bench controllers` (Python, this machine) vs the paper's MATLAB figure.",
                    f"Software: {json.dumps(doc['software'])}",
                    f"Wave channel 2: (δ̇, {'φ' if DEFAULT_LATERAL == 'phi' else 'r'}), the default `[link] lateral_channel` "
                    "(`wavedrive experiment channels` compares both).", ""]
    if figs:
        L += ["Figures: " + ", ".join(f"[{n}]({n})" for n in figs) + ".", ""]

    def overrun_note(table):
        bad = [(r["job"].get("controller"), r["job"]["speed"], r["metrics"].get("overruns", 0)) for r in R.find(table)
               if r["metrics"].get("overruns", 0)]
        if bad:
            return ("Wall-clock overruns (steps longer than 20 ms; counted, not held: see results.json/experiments.py): "
                    + ", ".join(f"{c} {v:g} km/h: {n}" for c, v, n in bad) + ".")
        return ""

    for table, unit, keys, band, fig in (("ad_vel_all", "km/h", ("t1_s", "h1_kmh", "t2_s", "h2_kmh"), SPEED_BAND_KMH,
                                          "longitudinal_60.png"),
                                         ("ad_lateral_all", "m", ("t1_s", "l1_m", "t2_s", "l2_m"), LATERAL_BAND_M,
                                          "lateral_60.png")):
        title = "Longitudinal Control Results (Tab:ad_vel_all)" if table == "ad_vel_all" else \
            "Lateral Control Results (Tab:ad_lateral_all)"
        h = "h" if table == "ad_vel_all" else "l"
        L += [f"## {title}", "", *_figure_links(doc, [fig]), "",
              f"| Speed (km/h) | Controller | t1 (s) | {h}1 ({unit}) | t2 (s) | {h}2 ({unit}) | t_E (ms) | "
              "overruns (periods) |",
              "|---|---|---|---|---|---|---|---|"]
        for r in sorted(R.find(table), key=lambda r: (r["job"]["speed"], CONTROLLERS.index(r["job"]["controller"]))):
            j, m = r["job"], r["metrics"]
            pp = PAPER[table].get(int(j["speed"]), {}).get(j["controller"], (None,) * 5)
            vals = [_settle(m[keys[0]]), _dev1(m, keys[1], band), _settle(m[keys[2]]), m[keys[3]]]
            cells = [_cell(vals[i], pp[i], 1 if i % 2 == 0 else 2) for i in range(4)]
            cells.append(_cell(te.get(j["controller"]), pp[4], 3))
            L.append(f"| {j['speed']:g} | {j['controller']} | " + " | ".join(cells) + f" | {m.get('overruns', 0)} |")
        L += ["", overrun_note(table), ""]

    L += plant_table.render(doc["runs"], _settle, _dev1, _f, SPEED_BAND_KMH)

    for table, title, keys, units, band in (
            ("ad_vdelay", "Longitudinal control at 60 km/h under forward delays (Tab:ad_vdelay), RBFN",
             ("t1_s", "h1_kmh", "t2_s", "h2_kmh"), ("s", "km/h", "s", "km/h"), SPEED_BAND_KMH),
            ("ad_ldelay", "Lateral control at 60 km/h under forward delays (Tab:ad_ldelay), RBFN",
             ("t1_s", "l1_m", "t2_s", "l2_m"), ("s", "m", "s", "m"), LATERAL_BAND_M)):
        names = [k.split("_")[0] for k in keys]
        L += [f"## {title}", "", "| forward delay median (ms) | " + " | ".join(f"{n} ({u})" for n, u in zip(names, units))
              + " |", "|---|---|---|---|---|"]
        for r in sorted(R.find(table), key=lambda r: r["job"]["fwd_ms"]):
            m = r["metrics"]
            pp = PAPER[table][r["job"]["fwd_ms"]]
            vals = [_settle(m[keys[0]]), _dev1(m, keys[1], band), _settle(m[keys[2]]), m[keys[3]]]
            L.append(f"| {r['job']['fwd_ms']} | " + " | ".join(_cell(vals[i], pp[i], 1 if i % 2 == 0 else 2) for i in range(4)) + " |")
        L.append("")

    L += _dlc_tables(doc, R)

    # scale car, speed
    L += ["## Scale car: maximum speed deviation (Tab:ad_ex_vel_all)", "", *_figure_links(doc, ["scale_speed.png"]), "",
          f"Mean over seeds {doc['seeds']['scale_car']} of the max |v - v*| after 10 s. with = wave channel + RBFN; "
          "without = direct teleoperation. Default latency = GEV medians 100 ms forward / 300 ms back (the paper's "
          "measured link); elevated = forward median as stated, 300 ms back. Driver reaction time 0.2 s.", "",
          "| Latency (ms) | Speed (m/s) | lab with (m/s) | lab without (m/s) | outside with (m/s) | outside without (m/s) |",
          "|---|---|---|---|---|---|"]
    for lat in ("default", 300, 400, 500):
        for v in (1.0, 2.0):
            rs = R.find("ad_ex_vel_all", latency=lat, speed=v)
            if not rs:
                continue
            cells = []
            for i, (outside, direct) in enumerate(((False, False), (False, True), (True, False), (True, True))):
                xs = [r["metrics"]["max_speed_dev_ms"] for r in rs if r["job"]["outside"] == outside and r["job"]["direct"] == direct]
                cells.append(_cell(float(np.mean(xs)) if xs else None, PAPER["ad_ex_vel_all"][lat][v][i]))
            L.append(f"| {lat} | {v:g} | " + " | ".join(cells) + " |")
    L.append("")

    L += ["## Scale car: wheel-to-lane-border distances W_l, W_r after stopping (Tab:ad_ex_lateral_all)", "",
          *_figure_links(doc, ["scale_lane_change.png"]), "",
          f"Mean over seeds {doc['seeds']['scale_car']}. Lane 0.96 m wide (car 0.31 m: centred gives 0.325 m each "
          "side); bank 5°, Up = pushing the car to the left. without = direct teleoperation of both axes (the paper "
          "kept its RBFN speed controller in this baseline).", "",
          "| Latency (ms) | Speed (m/s) | lab with, Wl/Wr (m) | lab without (m) | up with (m) | up without (m) | "
          "down with (m) | down without (m) |",
          "|---|---|---|---|---|---|---|---|"]
    for lat in ("default", 300, 400, 500):
        for v in (0.65, 1.2):
            rs = R.find("ad_ex_lateral_all", latency=lat, speed=v)
            if not rs:
                continue
            pp = PAPER["ad_ex_lateral_all"][lat][v]
            cells = []
            for i, (bank, direct) in enumerate(((0.0, False), (0.0, True), (-5.0, False), (-5.0, True), (5.0, False), (5.0, True))):
                sel = [r["metrics"] for r in rs if r["job"]["bank"] == bank and r["job"]["direct"] == direct]
                if not sel:
                    cells.append("—")
                    continue
                wl = float(np.mean([m["W_l_m"] for m in sel]))
                wr = float(np.mean([m["W_r_m"] for m in sel]))
                cells.append(f"{wl:.2f}/{wr:.2f} ({pp[2 * i]:.2f}/{pp[2 * i + 1]:.2f})")
            L.append(f"| {lat} | {v:g} | " + " | ".join(cells) + " |")
    L.append("")
    L += _estimate_lines(R)

    L += _track_table(doc, R)

    L += ["## Controller step time (bench controllers)", "",
          "| Controller | median (µs) | p99 (µs) | ratio to RBFN (-) | paper (ms, MATLAB) |", "|---|---|---|---|---|"]
    bench_ = doc["bench_controllers"]
    # In CONTROLLERS' order: a summary written with sorted keys gives the same table as results.json.
    for name in sorted(bench_, key=lambda n: (CONTROLLERS.index(n) if n in CONTROLLERS else len(CONTROLLERS), n)):
        b = bench_[name]
        L.append(f"| {name} | {b['median_us']:.1f} | {b['p99_us']:.1f} | {b['ratio_to_rbfn']:.2f} | "
                 f"{_f(PAPER_TE_MS.get(name))} |")
    L += ["", f"Wall time: simulations {doc['wall_s']['simulations']:.0f} s, total {doc['wall_s']['total']:.0f} s.", ""]
    L += notes(doc)
    return L


# ----------------------------------------------------------------------------- README blocks

#: The tables of tables.md a README may embed, by name: (the heading they stand under, as a pattern).
BLOCKS = (("ad_vel_all", r"\(Tab:ad_vel_all\)"), ("ad_vel_plant", r"\(Tab:ad_vel_plant\)"),
          ("ad_lateral_all", r"\(Tab:ad_lateral_all\)"),
          ("ad_vdelay", r"\(Tab:ad_vdelay\)"), ("ad_ldelay", r"\(Tab:ad_ldelay\)"),
          ("dlc_course", r"^### What the course needs"), ("dlc_chrono", r"^### Runs, chrono"),
          ("dlc_centreline", r"^### Runs, centreline"), ("ad_ex_vel_all", r"\(Tab:ad_ex_vel_all\)"),
          ("ad_ex_lateral_all", r"\(Tab:ad_ex_lateral_all\)"), ("track", r"closed-track driving"),
          ("bench_controllers", r"^## Controller step time"), ("notes", r"^## Where this reproduction disagrees"))
BEGIN, END = "<!-- tables:begin {} -->", "<!-- tables:end {} -->"


class ReadmeError(ValueError):
    """A README's table markers are malformed or name a table the results do not have."""


def table_blocks(lines: list[str]) -> dict[str, str]:
    """The named tables of tables.md's ``lines`` (`BLOCKS`): each the first Markdown table under its
    heading (its header, rule and rows, as tables.md has them); ``notes``: the notes' bullet list."""
    import re

    out: dict[str, str] = {}
    name = None
    for i, line in enumerate(lines):
        if line.startswith("#"):
            name = next((n for n, pat in BLOCKS if re.search(pat, line) and n not in out), None)
            if name is None:
                continue
            rows: list[str] = []
            lead = "- " if name == "notes" else "|"
            for nxt in lines[i + 1:]:
                if nxt.startswith("#"):
                    break
                if nxt.startswith(lead):
                    rows.append(nxt)
                elif rows:
                    break
            if rows:
                out[name] = "\n".join(rows)
    return out


def update_readme(text: str, blocks: dict[str, str], source: str = "README.md") -> tuple[str, list[str]]:
    """``text`` with every block between ``<!-- tables:begin NAME -->`` and ``<!-- tables:end NAME -->``
    replaced by ``blocks[NAME]``; returns (new text, the names replaced, in order).

    Raises `ReadmeError` naming ``source`` and the line for a begin without its end, an end
    without its begin, a nested begin, or a name ``blocks`` does not have."""
    import re

    pat = re.compile(r"^<!-- tables:(begin|end) ([A-Za-z0-9_]+) -->$")
    out: list[str] = []
    names: list[str] = []
    open_: tuple[str, int] | None = None
    for n, line in enumerate(text.split("\n"), 1):
        m = pat.match(line.strip())
        if m is None:
            if open_ is None:
                out.append(line)
            continue
        kind, name = m.groups()
        if kind == "begin":
            if open_ is not None:
                raise ReadmeError(f"{source}:{n}: tables:begin {name} inside tables:begin {open_[0]} "
                                  f"(line {open_[1]}), which has no end yet")
            if name not in blocks:
                raise ReadmeError(f"{source}:{n}: no table {name!r} in the results; expected one of {sorted(blocks)}")
            open_ = (name, n)
            out += [line, blocks[name]]
        else:
            if open_ is None or open_[0] != name:
                raise ReadmeError(f"{source}:{n}: tables:end {name} without its tables:begin {name}")
            out.append(line)
            names.append(name)
            open_ = None
    if open_ is not None:
        raise ReadmeError(f"{source}:{open_[1]}: tables:begin {open_[0]} has no tables:end {open_[0]}")
    return "\n".join(out), names


#: significant digits a summary keeps of every number (the tables print at most 4)
SUMMARY_DIGITS = 7


class _Seen(dict):
    """A run's metrics that remember which keys the tables read."""

    def __init__(self, d: dict, seen: set) -> None:
        super().__init__(d)
        self.seen = seen

    def __getitem__(self, k):
        self.seen.add(k)
        return super().__getitem__(k)

    def get(self, k, default=None):
        self.seen.add(k)
        return super().get(k, default)

    def __contains__(self, k) -> bool:
        self.seen.add(k)
        return super().__contains__(k)


#: What a run carries that the summary leaves out: the figures' traces, and which worker ran it when
#: (`tables_profile`'s, different on every run).
_NOT_IN_SUMMARY = ("trace", "worker", "span")


def summary(doc: dict) -> dict:
    """``doc`` without what only the figures need (the runs' traces) and with only the metrics
    tables.md reads (found by rendering it), every float rounded to `SUMMARY_DIGITS` significant
    digits: the numbers the tables are made of, small enough to commit. `render_tables` of the
    summary is `render_tables` of ``doc`` up to that rounding."""
    seen: set = set()
    runs = [None if r is None else {**r, "metrics": _Seen(r["metrics"], seen)} for r in doc["runs"]]
    render_tables({**doc, "runs": runs})
    runs = [None if r is None else {k: ({m: v[m] for m in dict.keys(v) if m in seen} if k == "metrics" else v)
                                    for k, v in r.items() if k not in _NOT_IN_SUMMARY} for r in runs]

    def rnd(v):
        if isinstance(v, float):
            return float(f"{v:.{SUMMARY_DIGITS}g}") if math.isfinite(v) else v
        if isinstance(v, dict):
            return {k: rnd(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [rnd(x) for x in v]
        return v

    return rnd({**doc, "runs": runs})


def _track_table(doc: dict, R: _Runs) -> list[str]:
    """The closed-track tests: one row per test, latency and case, the mean over the seeds."""
    rows = R.find("ad_track")
    if not rows:
        return []
    seeds = sorted({r["job"]["seed"] for r in rows})
    L = ["## Scale car: closed-track driving (§IV-B-2; the paper's Figs. experiment_result_vel, experiment_result, "
         "experiment_result_delay)", "",
         *_figure_links(doc, ["track_speed.png", "track_paths.png", "track_latency.png"]), "",
         f"Mean over seeds {seeds}, scored from t = 5 s of 80 s. Stadium track: straights 6 m, curves of radius 2 m, "
         "lane 0.96 m (`wavedrive.common.scenario.track`). idle: 0.65 m/s, the operator steers (without the "
         "system the vehicle's PID holds the idle speed); variable: a desired speed swaying 0.9-1.2 m/s that the "
         "operator holds. Latency: the operator->vehicle GEV median (60 ms: the lab's GEV both ways; else 60 ms "
         "back). W_l, W_r: the least wheel-to-border distance during the run. The paper reports these tests as "
         "figures only (no values to set beside ours).", "",
         "| Test | Latency (ms) | Case | max abs speed dev (m/s) | RMS speed dev (m/s) | max lateral dev (m) | "
         "RMS lateral dev (m) | least W_l (m) | least W_r (m) | laps (-) | off the lane (runs) |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for test in ("idle", "variable"):
        for lat in TRACK_LATENCIES_MS:
            for direct in (False, True):
                sel = [r["metrics"] for r in R.find("ad_track", test=test, latency_ms=lat, direct=direct)]
                if not sel:
                    continue

                def mean(key, sel=sel):
                    return float(np.mean([m[key] for m in sel]))

                L.append(f"| {test} | {lat} | {'without' if direct else 'with'} | {mean('speed_dev_max_ms'):.3f} | "
                         f"{mean('speed_dev_rms_ms'):.3f} | {mean('lat_dev_max_m'):.3f} | {mean('lat_dev_rms_m'):.3f} | "
                         f"{mean('W_l_min_m'):.2f} | {mean('W_r_min_m'):.2f} | {mean('laps'):.2f} | "
                         f"{sum(bool(m['left_track']) for m in sel)} of {len(sel)} |")
    L.append("")
    return L


def _estimate_lines(R) -> list[str]:
    """With non-ideal sensors: the scale-car runs' state-estimate position error (the runs with the system)."""
    rows = [r for t in ("ad_ex_vel_all", "ad_ex_lateral_all") for r in R.find(t)
            if r["job"].get("sensors", "ideal") != "ideal" and "est_pos_err_p95_m" in r["metrics"]]
    if not rows:
        return []
    sens = sorted({r["job"]["sensors"] for r in rows})
    p95 = [r["metrics"]["est_pos_err_p95_m"] for r in rows]
    mx = [r["metrics"]["est_pos_err_max_m"] for r in rows]
    return [f"Scale car with sensors {', '.join(sens)}: the controllers saw the state estimate (the tables score "
            f"the true pose); its position error over {len(rows)} runs: p95 {1000 * float(np.median(p95)):.1f} mm "
            f"(median over runs; largest {1000 * max(p95):.1f} mm), max {1000 * max(mx):.1f} mm.", ""]


def _g(v) -> str:
    return "—" if v is None else f"{v:.2f}"


def _dlc_tables(doc: dict, R: _Runs) -> list[str]:
    """The double lane change: what the course needs per speed and convention, then every run."""
    from wavedrive.common.dlc_plan import SOURCES

    rows = R.find("ad_serve")
    if not rows:
        return []
    L = ["## ISO 3888-1 double lane change (Tab:ad_serve)", "",
         "Two readings of the standard's 3.5 m lateral offset: **chrono** (3.5 m from lane 1's centre to lane 3's "
         f"near border; {SOURCES['chrono']}) and **centreline** (lane centrelines 3.5 m apart; "
         f"{SOURCES['centreline']}). The driver aims at a planned path (`wavedrive.common.dlc_plan`): the least "
         "peak lateral acceleration through the lanes less half the car's width and a margin, within the 0.85 μg "
         "the reference may use.", "",
         "### What the course needs", "",
         "Least peak lateral acceleration any path needs (linear programs, no margin): with the CG held inside "
         "each lane less half the car's width; with the body's sides also clear of every cone; with the body's whole "
         "extent across the road (w/2 |cos ψ| + ℓ/2 |sin ψ|) clear of each cone as the CG passes it, the test "
         "the simulator's cone count applies. Then the path the driver was given: the bound it was planned "
         "for, its peak, and the clearance it keeps.", "",
         "| Convention | Speed (km/h) | CG in the lanes (g) | body clear of the cones (g) | box clear of the cones (g) "
         "| the reference may use (g) | planned for | path peak (g) | clearance kept (m) |",
         "|---|---|---|---|---|---|---|---|---|"]
    seen = set()
    for r in sorted(rows, key=lambda r: (CONVENTIONS.index(r["job"].get("convention", "chrono")), r["job"]["speed"])):
        key = (r["job"].get("convention", "chrono"), r["job"]["speed"])
        if key in seen or "plan" not in r["metrics"]:
            continue
        seen.add(key)
        pl = r["metrics"]["plan"]
        L.append(f"| {key[0]} | {key[1]:g} | {_g(pl['required_cg_g'])} | {_g(pl['required_body_g'])} | "
                 f"{_g(pl['required_box_g'])} | {_g(pl['a_limit_g'])} | {pl['planned_for']} | {_g(pl['path_peak_g'])} | "
                 f"{pl['planned_clearance_m']:+.2f} of {pl['margin_m']:.2f} |")
    L.append("")
    order = CONTROLLERS + ("direct",)
    for conv in CONVENTIONS:
        rs = [r for r in rows if r["job"].get("convention", "chrono") == conv]
        if not rs:
            continue
        speeds = sorted({r["job"]["speed"] for r in rs})
        L += [f"### Runs, {conv} convention", "",
              *_figure_links(doc, [f"dlc_{conv}_{int(v)}.png" for v in speeds]), "",
              "l1, l2: the largest |Y - path| in lane 3 and in lanes 5-6 (the paper's deviation after each lane "
              "change; the paper's values in brackets) and, after them, the largest |Y - lane centre| there. "
              "Cones hit: the simulator's box count; touched: the body's outline over the passage "
              "(`dlc_plan.body_clearance`).", "",
              "| Speed (km/h) | course needs, body / box (g) | Controller | cones hit, box (of 18) | cones touched, "
              "body (of 18) | least body clearance (m) | l1 from the path (m) | l2 from the path (m) | "
              "l1 from lane 3's centre (m) | l2 from lane 5's centre (m) | min speed (km/h) | max abs δ (rad) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in sorted(rs, key=lambda r: (r["job"]["speed"], order.index(r["job"]["controller"]))):
            j, m = r["job"], r["metrics"]
            pp = PAPER["ad_serve"].get(int(j["speed"]), {}).get(j["controller"], (None, None))
            pl = m.get("plan", {})
            L.append(f"| {j['speed']:g} | {_g(pl.get('required_body_g'))} / {_g(pl.get('required_box_g'))} | "
                     f"{j['controller']} | {m['cones_hit']} | {m.get('cones_touched', '—')} | "
                     f"{_f(m.get('body_clearance_min_m'))} | {_cell(m.get('l1_path_m'), pp[0])} | "
                     f"{_cell(m.get('l2_path_m'), pp[1])} | {_f(m['l1_m'])} | {_f(m['l2_m'])} | "
                     f"{_f(m['min_speed_kmh'], 1)} | {_f(m['max_abs_delta_rad'])} |")
        L.append("")
    return L


def _span(xs: list[float], nd: int = 2, unit: str = "") -> str:
    xs = [x for x in xs if x is not None]
    if not xs:
        return "—"
    lo, hi = min(xs), max(xs)
    u = f" {unit}" if unit else ""
    return f"{lo:.{nd}f}{u}" if abs(hi - lo) < 0.5 * 10 ** -nd else f"{lo:.{nd}f}–{hi:.{nd}f}{u}"


def _lane3_offset(convention: str) -> float:
    """Lane 3's centre [m] for the full-size car in a convention."""
    from wavedrive.common.dlc_plan import iso3888_1
    from wavedrive.common.params import preset

    p = preset("full")
    return iso3888_1(p.width, p.length, 30.0, convention).lane("lane3").y


def notes(doc: dict) -> list[str]:
    """'Where this reproduction disagrees with the paper, and why': every number from ``doc``'s runs and bench."""
    from wavedrive.common.dlc_plan import cosine_transition_peak
    from wavedrive.common.params import G

    R = _Runs(doc)
    L = ["## Where this reproduction disagrees with the paper, and why", ""]
    bench_ = doc["bench_controllers"]

    # longitudinal: t1, h1 across controllers; disturbance rejection
    for v in (15.0, 60.0, 120.0):
        rs = R.find("ad_vel_all", speed=v)
        if len(rs) < 2:
            continue
        t1 = [r["metrics"]["t1_s"] for r in rs]
        h1 = [r["metrics"]["h1_kmh"] for r in rs if not r["metrics"].get("h1_kmh_band_only")]
        paper = PAPER["ad_vel_all"].get(int(v), {})
        L.append(f"- **Longitudinal {v:g} km/h, before the disturbance**: t1 {_span(t1, 1, 's')} and h1 "
                 f"{_span(h1, 2, 'km/h')} over the {len(rs)} controllers (paper: t1 "
                 f"{_span([x[0] for x in paper.values()], 1, 's')}, h1 {_span([x[1] for x in paper.values()], 1, 'km/h')}). "
                 "The operator model (a PI driver through the wave channel and the trajectory module) sets the "
                 "response to the speed step; the tracking controllers follow the desired trajectory it produces.")
        break
    rs60 = {r["job"]["controller"]: r["metrics"] for r in R.find("ad_vel_all", speed=60.0)}
    if "rbfn" in rs60 and len(rs60) > 1:
        base = {c: m for c, m in rs60.items() if c != "rbfn"}
        rb = rs60["rbfn"]
        faster = all((m["h2_kmh"] or 0) < rb["h2_kmh"] for m in base.values())
        L.append(f"- **Disturbance rejection at 60 km/h** (slope 8°, wind 10 m/s): RBFN t2 {_f(rb['t2_s'], 1)} s, "
                 f"h2 {_f(rb['h2_kmh'])} km/h; the baselines t2 {_span([m['t2_s'] for m in base.values()], 1, 's')}, "
                 f"h2 {_span([m['h2_kmh'] for m in base.values()], 2, 'km/h')} (paper: RBFN 7.6 s, 1.6 km/h, the "
                 "others slower). "
                 + ("Every baseline rejects it with a smaller deviation than the RBFN here. " if faster else "")
                 + "The plant's drive force has no actuator lag and the speed is measured without noise: the "
                 "Ziegler-Nichols ultimate gain of the speed loop is set by the 20 ms sample alone, and LQR/MPC/NMPC "
                 "feed the nominal resistance forward; the RBFN's fixed design (ω = 1 rad/s outer gains) was not "
                 "retuned.")
    L += plant_table.notes(doc["runs"], _f)
    lat = [r["metrics"]["t1_s"] for r in R.find("ad_lateral_all")]
    if lat:
        pl = [x[0] for d in PAPER["ad_lateral_all"].values() for x in d.values()]
        L.append(f"- **Lateral t1** {_span(lat, 1, 's')} against the paper's {_span(pl, 1, 's')}: the bank is "
                 "handled by the operator model's integral on the course error as well as by the controllers, and "
                 "the band (±0.05 m) is reached soon after the lane change.")

    # double lane change
    dl = R.find("ad_serve")
    for conv in CONVENTIONS:
        rs = [r for r in dl if r["job"].get("convention", "chrono") == conv and "plan" in r["metrics"]]
        if not rs:
            continue
        parts = []
        for v in sorted({r["job"]["speed"] for r in rs}):
            sel = [r for r in rs if r["job"]["speed"] == v]
            pl = sel[0]["metrics"]["plan"]
            clean = [r["job"]["controller"] for r in sel if r["metrics"].get("cones_touched") == 0]
            rb = next((r["metrics"] for r in sel if r["job"]["controller"] == "rbfn"), None)
            rbs = "" if rb is None else (f"; RBFN touches {rb.get('cones_touched')} (box count {rb['cones_hit']}), "
                                         f"l1/l2 from the path {_f(rb.get('l1_path_m'))}/{_f(rb.get('l2_path_m'))} m")
            parts.append(f"{v:g} km/h needs {pl['required_cg_g']:.2f} g (CG), {pl['required_body_g']:.2f} g (body), "
                         f"{pl['required_box_g']:.2f} g (box) against {pl['a_limit_g']:.2f} g; "
                         f"{len(clean)} of {len(sel)} runs touch no cone{rbs}")
        L.append(f"- **ISO 3888-1, {conv} convention**: " + "; ".join(parts) + ".")
    if dl:
        L.append("- **Cone counts.** The simulator's count (`netem.sim.dlc_metrics`) tests the body's whole extent "
                 "across the road, w/2 |cos ψ| + ℓ/2 |sin ψ|, at the instant the CG passes a cone: for a car crossing "
                 "at heading ψ it adds ℓ/2 sin ψ (0.34 m at 0.15 rad) that no part of the body occupies at the cone. "
                 "The body's outline (`dlc_plan.body_clearance`) is the count that matters for the standard; the "
                 "box count is kept beside it. The paper's l1, l2 below 0.3 m need a path the car can follow: "
                 "lane centres joined by cosine transitions over section 2 (30 m), the target this reproduction's "
                 "driver had before it planned its path, need "
                 + ", ".join(f"{cosine_transition_peak(_lane3_offset(c), 30.0, 100.0 / 3.6) / G:.1f} g ({c})"
                             for c in CONVENTIONS) + " at 100 km/h.")

    # execution time
    if "rbfn" in bench_:
        def us(name):
            return bench_[name]["median_us"] if name in bench_ else None

        nmpcs = ("nmpc", "nmpc-ipopt", "nmpc-sqp")
        nm = [bench_[n]["ratio_to_rbfn"] for n in nmpcs if n in bench_]
        tail = [n for n in nmpcs if n in bench_ and bench_[n]["p99_us"] > 20000]
        L.append(f"- **Execution time** (`bench controllers`, median): PID {_f(us('pid'), 1)} µs, LQR "
                 f"{_f(us('lqr'), 1)} µs, RBFN {_f(us('rbfn'), 1)} µs, MPC {_f(us('mpc'), 1)} µs "
                 f"({_f(bench_.get('mpc', {}).get('ratio_to_rbfn'))}x the RBFN), NMPC "
                 f"{_f((us('nmpc') or 0) / 1000, 2)} ms (projected Newton; IPOPT and SQP on the same problem: "
                 "`wavedrive bench controllers --controllers nmpc,nmpc-ipopt,nmpc-sqp`), "
                 f"{_span(nm, 0)}x the RBFN; the paper (MATLAB): RBFN 0.03 ms, MPC about 2 ms, NMPC 40-75 ms. "
                 + (f"The p99 of {', '.join(tail)} exceeds the 20 ms period. " if tail else "")
                 + "The machine is shared, so the ratios move with its load (results.json).")

    # scale car
    sv = R.find("ad_ex_vel_all")
    if sv:
        def mean_dev(outside, direct):
            xs = [r["metrics"]["max_speed_dev_ms"] for r in sv if r["job"]["outside"] == outside and r["job"]["direct"] == direct]
            return xs

        L.append(f"- **Scale car, speed holding**: with the system the deviation is {_span(mean_dev(False, False), 2, 'm/s')} "
                 f"in the lab and {_span(mean_dev(True, False), 2, 'm/s')} outside; without it "
                 f"{_span(mean_dev(False, True), 2, 'm/s')} and {_span(mean_dev(True, True), 2, 'm/s')} (every run). "
                 "The modelled driver is noise-free and the car starts at its speed; the driver previews further "
                 "when the delay is larger (gains_for_delay), so our numbers hardly grow with the delay.")
    sl = R.find("ad_ex_lateral_all")
    if sl:
        w = [min(r["metrics"]["W_l_m"], r["metrics"]["W_r_m"]) for r in sl]
        L.append(f"- **Scale car, lane change**: the smallest wheel-to-border distance over every run is "
                 f"{min(w):.2f} m " + ("(no wheel crossed a border)" if min(w) > 0 else "(a wheel crossed a border)")
                 + "; the baseline here is direct teleoperation of both axes.")
    tk = R.find("ad_track")
    if tk:
        def sel(test, direct, key):
            return [r["metrics"][key] for r in tk if r["job"]["test"] == test and r["job"]["direct"] == direct]

        off = {d: sum(bool(r["metrics"]["left_track"]) for r in tk if r["job"]["direct"] == d) for d in (False, True)}
        n = {d: sum(r["job"]["direct"] == d for r in tk) for d in (False, True)}
        L.append(f"- **Scale car, closed track** (the paper shows figures only): in the variable-speed test the RMS "
                 f"speed deviation is {_span(sel('variable', False, 'speed_dev_rms_ms'), 3, 'm/s')} with the system "
                 f"and {_span(sel('variable', True, 'speed_dev_rms_ms'), 3, 'm/s')} without it; the largest lateral "
                 f"deviation from the centreline {_span(sel('variable', False, 'lat_dev_max_m'), 2, 'm')} with and "
                 f"{_span(sel('variable', True, 'lat_dev_max_m'), 2, 'm')} without (idle: "
                 f"{_span(sel('idle', False, 'lat_dev_max_m'), 2, 'm')} and {_span(sel('idle', True, 'lat_dev_max_m'), 2, 'm')}), "
                 f"every latency and seed; a wheel left the lane in {off[False]} of {n[False]} runs with the system "
                 f"and {off[True]} of {n[True]} without.")
    L.append("")
    return L
