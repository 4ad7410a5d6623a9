"""`wavedrive bench nmpc`: the tables' NMPC runs with the solvers' previous options and the current ones.

Every NMPC run of `wavedrive experiment tables` (longitudinal and lateral at 15/60/120
km/h, the ISO 3888-1 double lane change at 80/100/130 km/h in both conventions;
``--quick``: 60 and 100 km/h only; the tables solve them by projected Newton, ``nmpc``)
is run with IPOPT (``nmpc-ipopt``) and with SQP (``nmpc-sqp``), each twice in this one
invocation, on the same executor and so under the same load: with the options of
`wavedrive.vehicle.controllers.nmpc` ``IPOPT_OPTS_V1`` / ``SQP_OPTS_V1`` and with the
current ``IPOPT_OPTS`` / ``SQP_OPTS``. Per run it prints the controller's
step time inside the simulator (the CPU time of each step, ``time.thread_time_ns``:
median and p99 over the run, the table's t_E column comes from `bench controllers`
instead) for both, and the largest change of any metric the tables print for that
run, absolute and relative to the previous value. The summary line gives the solver's
CPU time per step over all its runs, before and after, and the largest changes.
``--newton`` instead pairs each run solved by IPOPT (the current options) with the same
run solved by projected Newton (`wavedrive.vehicle.controllers.box_newton`, the tables'
``nmpc``): the same problem, another solver.

The simulator's runs apply every command (``hold_on_overrun=False``), so each is a
pure function of its seed and the options: a metric that moved, moved because of
the options.

Measured (``wavedrive bench nmpc``, 2 local processes, this project's 2-core machine at
load average 6-7): IPOPT 2.66 -> 1.99 ms of CPU per simulated period (the simulator's
~0.15 ms included), every table metric within 1.8e-8 of its previous value (1e-5 %, the
tables print 2 decimals), the worst step's p99 14.4 ms either way; SQP 0.91 -> 0.83 ms,
every metric bit-identical.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

#: The metrics the tables print for the NMPC runs (`experiments.render_tables`, `_dlc_tables`).
TABLE_METRICS = {"ad_vel_all": ("t1_s", "h1_kmh", "t2_s", "h2_kmh"),
                 "ad_lateral_all": ("t1_s", "l1_m", "t2_s", "l2_m"),
                 "ad_serve": ("cones_hit", "cones_touched", "body_clearance_min_m", "l1_path_m", "l2_path_m",
                              "l1_m", "l2_m", "min_speed_kmh", "max_abs_delta_rad")}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="the 60 km/h and 100 km/h runs only")
    p.add_argument("--json", action="store_true", help="print one JSON object: the runs and the summary")
    p.add_argument("--ipopt-options", default=None, metavar="JSON",
                   help="options merged onto IPOPT_OPTS for the 'current' runs (e.g. '{\"ipopt.tol\": 1e-4}')")
    p.add_argument("--sqp-options", default=None, metavar="JSON", help="the same for SQP_OPTS")
    p.add_argument("--newton", action="store_true",
                   help="compare the runs solved by IPOPT (current options) with the same runs solved by projected "
                        "Newton (the tables' nmpc) instead")
    from wavedrive.netem.studies.executors import add_executor_argument

    add_executor_argument(p)


def jobs(quick: bool = False, ipopt: dict | None = None, sqp: dict | None = None, newton: bool = False) -> list[dict]:
    """The tables' NMPC jobs solved by IPOPT (``nmpc-ipopt``) and by SQP (``nmpc-sqp``), each twice:
    ``variant`` "previous" (the V1 options) and "current" (the current options, with ``ipopt`` /
    ``sqp`` merged onto them when given). ``newton``: "previous" solved by IPOPT with the current
    options, "current" by projected Newton (the tables' own ``nmpc`` job)."""
    from wavedrive.netem.studies.experiments import _plan
    from wavedrive.vehicle.controllers.nmpc import IPOPT_OPTS, IPOPT_OPTS_V1, SQP_OPTS, SQP_OPTS_V1

    out = []
    for j in _plan(False):
        if j.get("controller") != "nmpc" or j["table"] not in TABLE_METRICS:
            continue
        if quick and j["speed"] not in (60.0, 100.0):
            continue
        j = {**j, "figure": False}
        if newton:
            out.append({**j, "controller": "nmpc-ipopt", "variant": "previous", "pair": "newton"})
            out.append({**j, "variant": "current", "pair": "newton"})
            continue
        for c, old, cur, extra in (("nmpc-ipopt", IPOPT_OPTS_V1, IPOPT_OPTS, ipopt), ("nmpc-sqp", SQP_OPTS_V1, SQP_OPTS, sqp)):
            jc = {**j, "controller": c, "pair": c}
            out.append({**jc, "variant": "previous", "controller_options": {"solver_options": old}})
            now = {} if not extra else {"controller_options": {"solver_options": {**cur, **extra}}}
            out.append({**jc, "variant": "current", **now})
    return out


def _key(job: dict) -> str:
    """What pairs two variants: the run and what is compared (``pair``), whatever solves each."""
    return json.dumps({k: v for k, v in job.items() if k not in ("variant", "controller_options", "controller")},
                      sort_keys=True)


def compare(results: list[dict]) -> dict:
    """Pair each run's two variants; per pair the step times and the largest metric change (pure)."""
    pairs: dict[str, dict] = {}
    for r in results:
        pairs.setdefault(_key(r["job"]), {})[r["job"]["variant"]] = r
    rows = []
    for pr in pairs.values():
        a, b = pr["previous"], pr["current"]
        j = a["job"]
        worst = {"metric": None, "abs": 0.0, "rel": 0.0}
        for m in TABLE_METRICS[j["table"]]:
            x, y = a["metrics"].get(m), b["metrics"].get(m)
            if x is None or y is None:
                if x != y:
                    worst = {"metric": m, "abs": math.inf, "rel": math.inf}
                continue
            d = abs(float(y) - float(x))
            rel = d / abs(float(x)) if x else (0.0 if d == 0 else math.inf)
            if d > worst["abs"] or rel > worst["rel"]:
                worst = {"metric": m, "abs": max(d, worst["abs"]), "rel": max(rel, worst["rel"])}
        rows.append({"table": j["table"], "kind": j["kind"], "convention": j.get("convention", ""),
                     "speed": j["speed"], "controller": j["controller"], "pair": j.get("pair", j["controller"]),
                     "steps": a["steps"],
                     "previous_ms": [a["metrics"]["tE_ms"], a["metrics"]["tE_p99_ms"]],
                     "current_ms": [b["metrics"]["tE_ms"], b["metrics"]["tE_p99_ms"]],
                     "previous_cpu_s": a["cpu_s"], "current_cpu_s": b["cpu_s"], "largest_change": worst})
    summary = {}
    for c in dict.fromkeys(r["pair"] for r in rows):  # what was compared: a solver's options, or "newton"
        rs = [r for r in rows if r["pair"] == c]
        steps = sum(r["steps"] for r in rs)
        summary[c] = {"runs": len(rs),
                      "previous_cpu_ms_per_period": 1e3 * sum(r["previous_cpu_s"] for r in rs) / steps,
                      "current_cpu_ms_per_period": 1e3 * sum(r["current_cpu_s"] for r in rs) / steps,
                      "previous_step_p99_ms_max": max(r["previous_ms"][1] for r in rs),
                      "current_step_p99_ms_max": max(r["current_ms"][1] for r in rs),
                      "largest_abs_change": max(r["largest_change"]["abs"] for r in rs),
                      "largest_rel_change": max(r["largest_change"]["rel"] for r in rs)}
    return {"runs": rows, "summary": summary}


def prepare_worker() -> None:
    """Worker initializer (`experiments.prepare_worker`): the tables' NMPC problem, whose library IPOPT
    and Newton both solve, and SQP's."""
    from wavedrive.netem.studies import experiments

    experiments.prepare_worker(("nmpc", "nmpc-sqp"))


def run(args: argparse.Namespace) -> int:
    from wavedrive.netem.studies.executors import ExecutorSpecError, longest_first, parse_executor, run_study
    from wavedrive.netem.studies.experiments import estimate_s, run_job

    try:
        spec = parse_executor(args.executor)
    except ExecutorSpecError as e:
        print(f"wavedrive bench nmpc: {e}", file=sys.stderr)
        return 2
    extra = {}
    for name in ("ipopt_options", "sqp_options"):
        text = getattr(args, name)
        try:
            extra[name] = json.loads(text) if text else None
        except json.JSONDecodeError as e:
            print(f"wavedrive bench nmpc: --{name.replace('_', '-')}: not JSON ({e.msg}): {text!r}", file=sys.stderr)
            return 2
        if extra[name] is not None and not isinstance(extra[name], dict):
            print(f"wavedrive bench nmpc: --{name.replace('_', '-')}: expected a JSON object, got {text!r}", file=sys.stderr)
            return 2
    if args.newton and (extra["ipopt_options"] or extra["sqp_options"]):
        print("wavedrive bench nmpc: --newton compares the current IPOPT options with Newton; it takes no "
              "--ipopt-options or --sqp-options", file=sys.stderr)
        return 2
    js = jobs(args.quick, extra["ipopt_options"], extra["sqp_options"], newton=args.newton)
    order = longest_first(js, estimate_s)
    results = run_study(spec, run_job, [js[i] for i in order], initializer=prepare_worker)
    out = compare(results)
    if args.json:
        print(json.dumps(out))
        return 0
    if args.newton:
        print("previous: IPOPT (IPOPT_OPTS); current: projected Newton (solver 'newton')")
    print(f"{'run':<34} {'step median / p99 (ms CPU)':>28} {'run CPU (s)':>15}  largest metric change")
    print(f"{'':<34} {'previous':>13} {'current':>14} {'prev':>7} {'now':>7}")
    for r in sorted(out["runs"], key=lambda r: (r["pair"], r["table"], r["convention"], r["speed"])):
        name = f"{r['pair']} {r['table']} {r['convention']} {r['speed']:g}".replace("  ", " ")
        w = r["largest_change"]
        ch = "none" if w["metric"] is None else f"{w['metric']} {w['abs']:.3g} ({100 * w['rel']:.3g} %)"
        print(f"{name:<34} {r['previous_ms'][0]:6.2f}/{r['previous_ms'][1]:6.2f} {r['current_ms'][0]:6.2f}/"
              f"{r['current_ms'][1]:6.2f} {r['previous_cpu_s']:7.1f} {r['current_cpu_s']:7.1f}  {ch}")
    for c, s in out["summary"].items():
        print(f"{c}: {s['runs']} runs, CPU per period {s['previous_cpu_ms_per_period']:.2f} -> "
              f"{s['current_cpu_ms_per_period']:.2f} ms, worst step p99 {s['previous_step_p99_ms_max']:.2f} -> "
              f"{s['current_step_p99_ms_max']:.2f} ms; largest metric change {s['largest_abs_change']:.3g} "
              f"({100 * s['largest_rel_change']:.3g} %)")
    return 0
