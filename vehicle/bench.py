"""`wavedrive bench sim`: the in-process simulator's speed and the RBFN step time."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--steps", type=int, default=20000, help="controller steps to time (default 20000)")


def controller_step_samples(name: str, steps: int, seed: int = 0) -> np.ndarray:
    """Time `steps` controller steps (µs each) on inputs recorded from a lateral 60 km/h run."""
    from wavedrive.common import scenario as S
    from wavedrive.common.params import preset
    from wavedrive.vehicle.controllers import make
    import wavedrive.vehicle.core as core
    from wavedrive.vehicle.sim import simulate

    p = preset("full")
    pairs = []
    orig = core.VehicleCore.step

    def capture(self, u_f, meas):
        out = orig(self, u_f, meas)
        pairs.append((out.ref, meas))
        return out

    core.VehicleCore.step = capture
    try:
        simulate(S.lateral(60.0), params=p, seed=seed, record=False)
    finally:
        core.VehicleCore.step = orig
    ctl = make(name, p, 0.02)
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


def run(args: argparse.Namespace) -> int:
    from wavedrive.common import scenario as S
    from wavedrive.vehicle.sim import simulate

    sc = S.longitudinal(60.0)
    simulate(S.longitudinal(60.0, duration=5.0))  # warm-up (imports, caches)
    t0, c0 = time.perf_counter(), time.thread_time()
    simulate(sc, record=False)
    wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    us = controller_step_samples("rbfn", args.steps)
    res = {
        "realtime_factor": sc.duration / wall,
        # the same run per CPU second of this thread: what the figure would be on an idle machine
        "realtime_factor_cpu": sc.duration / cpu,
        "sim_seconds": sc.duration,
        "wall_seconds": wall,
        "cpu_seconds": cpu,
        "rbfn_step_us_median": float(np.median(us)),
        "rbfn_step_us_p99": float(np.percentile(us, 99)),
        "targets": {"realtime_factor_min": 500.0, "rbfn_step_us_median_max": 15.0},
    }
    res["meets_targets"] = res["realtime_factor"] >= 500.0 and res["rbfn_step_us_median"] < 15.0
    if args.json:
        print(json.dumps(res))
    else:
        print(f"simulator: {res['realtime_factor']:.0f}x real time ({sc.duration:.0f} s simulated in {wall:.3f} s wall, "
              f"{cpu:.3f} s CPU = {res['realtime_factor_cpu']:.0f}x per CPU second; target >= 500x)")
        print(f"RBFN step (longitudinal + lateral): median {res['rbfn_step_us_median']:.1f} us, p99 {res['rbfn_step_us_p99']:.1f} us (target median < 15 us)")
    return 0
