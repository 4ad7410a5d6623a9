"""`wavedrive bench controllers`: one step of every controller, timed on the same inputs.

The inputs are the (reference, measurement) pairs of one RBFN lateral 60 km/h
run (lane change, then the 8° bank), recorded once and replayed to every
controller in turn from a fresh state, in this process, one controller at a
time. Each step is timed with ``time.perf_counter_ns``; the first 20 steps
(warm-up: caches, first solver calls) are dropped. The tables' t_E is this
median. For the NMPC controllers a step also splits into the time the solver spent
evaluating the problem's functions (``eval_us_median``, from CasADi's stats, see
`wavedrive.vehicle.controllers.nmpc.NmpcState`) and the rest, the solver's own work
(``solver_own_us_median``: the median over steps of the step's time less its evaluations).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object: controller -> {median_us, p99_us, ratio_to_rbfn}")
    p.add_argument("--steps", type=int, default=2000, help="steps timed per controller (default 2000)")
    p.add_argument("--controllers", default=None, help="comma-separated subset (default: all registered)")


def recorded_inputs(seed: int = 0) -> list:
    """(reference, measurement) of every period of a lateral 60 km/h run, seen through
    the simulator's observer hook (`wavedrive.netem.world.World`)."""
    from wavedrive.common import scenario as S
    from wavedrive.common.params import preset
    from wavedrive.netem.sim import simulate

    pairs = []

    def watch(world):
        v = world.vehicle
        pairs.append((v.last_step.ref, v.last_meas))

    simulate(S.lateral(60.0, duration=40.0), params=preset("full"), seed=seed, record=False, observer=watch)
    return pairs


def bench(steps: int = 2000, names: list[str] | None = None, warmup: int = 20) -> dict:
    from wavedrive.common.params import preset
    from wavedrive.vehicle.controllers import make
    from wavedrive.vehicle.controllers import names as all_names

    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    names = names or all_names()
    pairs = recorded_inputs()
    p = preset("full")
    clock = time.perf_counter_ns
    out: dict = {}
    for name in ["rbfn"] + [n for n in names if n != "rbfn"]:
        ctl = make(name, p, 0.02)
        st = ctl.init_state()
        n = len(pairs)
        us = np.empty(steps + warmup)
        evals = np.empty(steps + warmup) if hasattr(st, "eval_us") else None
        # Replay in order from the start (a controller's warm start must follow a continuous trajectory).
        for i in range(steps + warmup):
            ref, meas = pairs[i % n]
            t0 = clock()
            st, _ = ctl.step(st, ref, meas)
            us[i] = (clock() - t0) / 1000.0
            if evals is not None:
                evals[i] = st.eval_us
        us = us[warmup:]
        out[name] = {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)), "steps": steps}
        if evals is not None:  # a solver's step: the problem's evaluations and the rest, the solver's own work
            evals = evals[warmup:]
            out[name]["eval_us_median"] = float(np.median(evals))
            out[name]["solver_own_us_median"] = float(np.median(us - evals))
    base = out["rbfn"]["median_us"]
    for v in out.values():
        v["ratio_to_rbfn"] = v["median_us"] / base
    if "rbfn" not in names:
        out.pop("rbfn")
    return out


def run(args: argparse.Namespace) -> int:
    import sys

    from wavedrive.vehicle.controllers import names as all_names

    names = None
    if args.controllers:
        names = [s.strip() for s in args.controllers.split(",") if s.strip()]
        bad = [n for n in names if n not in all_names()]
        if bad:
            print(f"wavedrive bench controllers: unknown controller(s) {bad}; expected some of {all_names()}", file=sys.stderr)
            return 2
    if args.steps < 1:
        print(f"wavedrive bench controllers: --steps must be >= 1, got {args.steps}", file=sys.stderr)
        return 2
    res = bench(args.steps, names)
    if args.json:
        print(json.dumps(res))
        return 0
    for name, r in res.items():
        split = (f"  (evaluations {r['eval_us_median']:.1f} us, the solver's own work {r['solver_own_us_median']:.1f} us)"
                 if "eval_us_median" in r else "")
        print(f"{name:>9}: median {r['median_us']:9.1f} us  p99 {r['p99_us']:9.1f} us  x{r['ratio_to_rbfn']:.2f} RBFN{split}")
    return 0
