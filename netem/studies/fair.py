"""`wavedrive experiment fair --out DIR [--quick]`: every longitudinal controller re-tuned by one procedure, on both plants.

The paper's comparison tunes the PID (Ziegler-Nichols, then an IAE grid search,
`wavedrive.netem.studies.tuning`) on a plant whose force acts at once and whose
speed is measured exactly, while the RBFN keeps its ω = 1 rad/s design. This
study gives every controller the same search, on the ideal plant and on the
realistic one (`wavedrive.common.plant.RealisticPlant`: powertrain and brake
lags, a force rate limit, wheel-speed and gyro readings), and reports what it
measures.

The procedure (the same for every controller and plant)
-------------------------------------------------------
- Design parameters: three per controller, each searched on a log scale over a
  box that contains today's value (:data:`SPACES`): the RBFN's longitudinal
  natural frequency ω [rad/s], damping ζ [-] and adaptation gain γ_n [-]
  (`RbfnConfig`); the PID's longitudinal kp, ki, kd (`PidGains`, the lateral
  gains kept from ``pid_gains.json``); the LQR's and the MPC's Bryson
  deviations e1 [m], ė1 [m/s] and the force's fraction of M g (`LqrWeights`,
  the lateral weights kept). They reach the controllers through the factory's
  options (``controller_options`` of `simulate`).
- Search: ``evals`` closed-loop evaluations: today's values, then points of one
  seeded uniform sample of the unit cube (``numpy.random.default_rng(SEARCH_SEED)``,
  the same points for every controller, mapped into its box) up to 3/4 of the
  budget, then the rest drawn from a box a quarter as wide (in log) centred on
  the best so far.
- Cost of one evaluation: over the longitudinal scenarios at 15 and 60 km/h with
  the disturbance (8° slope and 10 m/s head wind from 30 s), ``TUNE_DURATION_S``
  long, seed 0, the default GEV delay, wave channel 2 carrying φ (:data:`LATERAL`): the sum of the IAE of the true speed
  tracking error ė1 [m/s·s] from t_ref on, plus ``LAMBDA_RATE`` × the r.m.s. of
  the commanded force's rate over M g [1/s] (noise amplification is not free).
  A run that ends non-finite, or whose speed leaves the scenario's by more than
  ``BOUND_KMH``, costs +inf.
- Report: the best parameters of each controller and plant, run on the full
  90 s scenarios at 15 and 60 km/h with seed 1 (a noise and delay draw the search
  never saw), scored with the paper's t1, h1, t2, h2
  (`wavedrive.netem.sim.scenario_metrics`); today's parameters beside them.

NMPC (``--controllers nmpc``, the same three Bryson deviations as LQR and MPC: its
weights are `LqrWeights`) costs 1-3 ms a step (`executors.CONTROLLER_US`), 10-30× a
linear controller's evaluation, so it is tuned with the same procedure, cost and
seeds but a smaller budget, ``--evals 12``: today's values, the first 8 points of
the same seeded sample (the points the other controllers' searches start with),
then 3 in the local box (README "A fair longitudinal comparison" says so beside
its result). NMPC-SQP is left out (the same problem, another solver).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

CONTROLLERS = ("rbfn", "pid", "lqr", "mpc")
PLANTS = ("ideal", "realistic")
SPEEDS_KMH = (15.0, 60.0)
TUNE_DURATION_S = 60.0
TUNE_SEED = 0
REPORT_SEED = 1
SEARCH_SEED = 20240515
LAMBDA_RATE = 0.1  # m·s: 1 g/s of r.m.s. force rate costs as much as 0.1 m of IAE
BOUND_KMH = 30.0
EVALS = 32
#: Wave channel 2's output in every run: phi (the paper's pair), not the project's default r. With r the
#: car's heading is a free integrator (netem/studies/channels.py) and the gyro's offset turns it: on the
#: realistic plant at 60 km/h every controller leaves its lane within the 90 s (tens to hundreds of
#: metres), which is not the longitudinal question (`--lateral-channel r` reproduces it).
LATERAL = "phi"
QUICK_EVALS = 2


@dataclass(frozen=True)
class Space:
    """A controller's searched parameters: names, units, log-scale boxes (lo, hi) and today's values."""

    names: tuple[str, str, str]
    units: tuple[str, str, str]
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


SPACES = {
    "rbfn": Space(("omega", "zeta", "gamma_n"), ("rad/s", "-", "-"), (0.3, 0.5, 1.0), (60.0, 2.0, 300.0)),
    "pid": Space(("kp", "ki", "kd"), ("N/(m/s)", "N/m", "N s^2/m"), (1e3, 1e2, 1.0), (1.5e5, 1e7, 3e3)),
    "lqr": Space(("e1", "de1", "force_g"), ("m", "m/s", "-"), (0.05, 0.005, 0.05), (20.0, 2.0, 2.0)),
    "mpc": Space(("e1", "de1", "force_g"), ("m", "m/s", "-"), (0.05, 0.005, 0.05), (20.0, 2.0, 2.0)),
    "nmpc": Space(("e1", "de1", "force_g"), ("m", "m/s", "-"), (0.05, 0.005, 0.05), (20.0, 2.0, 2.0)),
}
SPACES["nmpc-ipopt"] = SPACES["nmpc-sqp"] = SPACES["nmpc"]  # the same problem and weights, another solver


#: The designs `wavedrive experiment fair --out results/fair` found (results/fair/results.json, "best":
#: 32 evaluations each, wave channel 2 = phi; NMPC: results/fair-nmpc, the same), by (plant, controller): what the tables' plant axis
#: (`wavedrive.netem.studies.plant_table`) and tests/test_baselines.py run. tests/test_fair.py holds them
#: equal to the committed results, so a rerun of the study that moves them fails until they are updated.
TUNED: dict[tuple[str, str], tuple[float, float, float]] = {
    ("ideal", "rbfn"): (59.999999999999986, 0.6366911713027003, 159.83458575371048),
    ("ideal", "pid"): (58736.89579542971, 7211729.1422219, 569.5962817651567),
    ("ideal", "lqr"): (0.06249336183202439, 1.7736027693163914, 0.39230802440817014),
    ("ideal", "mpc"): (0.06249336183202439, 1.7736027693163914, 0.39230802440817014),
    ("realistic", "rbfn"): (2.053848254280596, 1.9047679917933693, 6.053207576253631),
    ("realistic", "pid"): (47288.39060493629, 1561.768189812637, 8.743063535320035),
    ("realistic", "lqr"): (1.1483238008675665, 0.35456559939935, 0.26882108741625926),
    ("realistic", "mpc"): (1.1483238008675665, 0.35456559939935, 0.26882108741625926),
    # `wavedrive experiment fair --out results/fair-nmpc --controllers nmpc` (32 evaluations: MPC's points)
    ("ideal", "nmpc"): (0.06249336183202439, 1.7736027693163914, 0.39230802440817014),
    ("realistic", "nmpc"): (1.1483238008675665, 0.35456559939935, 0.26882108741625926),
}


def tuned_options(plant: str, controller: str) -> dict | None:
    """The factory options of the study's tuned design for (plant, controller) (:data:`TUNED`), or None
    where the study has none (the controller's default design)."""
    x = TUNED.get((plant, controller))
    return None if x is None else options(controller, x)


def today(controller: str) -> tuple[float, float, float]:
    """Today's values of a controller's searched parameters (full-size preset)."""
    from wavedrive.common.params import preset

    p = preset("full")
    if controller == "rbfn":
        from wavedrive.vehicle.controllers.rbfn import default_config

        c = default_config(p)
        return c.long_omega, c.long_zeta, c.gamma_n
    if controller == "pid":
        from wavedrive.vehicle.controllers.pid import load_gains

        g = load_gains("full")
        return g.kp_long, g.ki_long, g.kd_long
    if controller in ("lqr", "mpc", "nmpc", "nmpc-ipopt", "nmpc-sqp"):
        from wavedrive.vehicle.controllers.lqr import default_weights

        w = default_weights(p)
        return w.e1, w.de1, w.force_g
    raise ValueError(f"controller {controller!r}: the fair study knows {', '.join(SPACES)}")


def options(controller: str, x: tuple[float, float, float]) -> dict:
    """The factory options (``controller_options``) that set a controller's searched parameters to x."""
    import msgspec

    from wavedrive.common.params import preset

    p = preset("full")
    if controller == "rbfn":
        from wavedrive.vehicle.controllers.rbfn import default_config

        return {"config": msgspec.structs.replace(default_config(p), long_omega=x[0], long_zeta=x[1], gamma_n=x[2])}
    if controller == "pid":
        from wavedrive.vehicle.controllers.pid import load_gains

        return {"gains": load_gains("full").with_axis("long", *x)}
    from wavedrive.vehicle.controllers.lqr import default_weights

    return {"weights": replace(default_weights(p), e1=x[0], de1=x[1], force_g=x[2])}


def scenarios(duration: float, quick: bool):
    from wavedrive.common import scenario as S

    out = []
    for kmh in SPEEDS_KMH:
        sc = S.longitudinal(kmh, duration=duration)
        if quick:  # the disturbance early, a short run: the same code path at a tenth of the cost
            sc = replace(sc, t_dist=5.0, duration=min(duration, 9.0))
        out.append(sc)
    return out


def evaluate(job: tuple) -> dict:
    """One closed-loop evaluation (module docstring): job = (plant, controller, x, quick, lateral channel). Picklable."""
    from wavedrive.common.params import preset
    from wavedrive.netem.sim import simulate

    plant, ctl, x, quick, lateral, *prm = job
    p = preset("full")
    cost, parts = 0.0, []
    for sc in scenarios(TUNE_DURATION_S, quick):
        res = simulate(sc, controller=ctl, params=p, seed=TUNE_SEED, controller_options=options(ctl, x),
                       hold_on_overrun=False, plant={**(prm[0] if prm else {}), "model": plant}, lateral_channel=lateral)
        tr, t = res.traces, res.t
        m = t >= sc.t_ref
        e, F = tr["tde1"][m], tr["F"][m]
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(F))) or np.abs(tr["v"] - sc.speed).max() * 3.6 > BOUND_KMH:
            return {"job": job, "cost": math.inf, "parts": None}
        iae = float(np.sum(np.abs(e)) * 0.02)
        rate = float(np.sqrt(np.mean((np.diff(F) / 0.02) ** 2)) / (p.m * 9.81))
        parts.append((iae, rate))
        cost += iae + LAMBDA_RATE * rate
    return {"job": job, "cost": cost, "parts": parts}


def report_run(job: tuple) -> dict:
    """The paper's metrics of one controller and plant at one speed (90 s, seed REPORT_SEED). Picklable."""
    from wavedrive.common import scenario as S
    from wavedrive.common.params import preset
    from wavedrive.netem.sim import simulate

    plant, ctl, x, kmh, quick, which, lateral, *prm = job
    sc = scenarios(90.0, quick)[SPEEDS_KMH.index(kmh)] if quick else S.longitudinal(kmh)
    res = simulate(sc, controller=ctl, params=preset("full"), seed=REPORT_SEED, controller_options=options(ctl, x),
                   hold_on_overrun=False, plant={**(prm[0] if prm else {}), "model": plant}, lateral_channel=lateral)
    m = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
         for k, v in res.metrics.items() if k in ("t1_s", "h1_kmh", "t2_s", "h2_kmh")}
    F = res.traces["F"][res.t >= sc.t_ref]
    m["F_rate_rms_kNs"] = float(np.sqrt(np.mean((np.diff(F) / 0.02) ** 2)) / 1000.0)
    m["reanchors"] = int(res.metrics["reanchors"])  # the reference governor: the car left the reference sideways
    m["e2_max_m"] = float(np.abs(res.traces["e2"]).max())
    out = {"plant": plant, "controller": ctl, "x": list(x), "speed_kmh": kmh, "params": which, **m}
    if kmh == 60.0 and which == "tuned":
        k = (res.t >= sc.t_dist - 2.0) & (res.t <= sc.t_dist + 20.0)
        out["trace"] = {"t": res.t[k].tolist(), "v_kmh": (res.traces["v"][k] * 3.6).tolist()}
    return out


def candidates(space: Space, x0: tuple[float, float, float], n: int, rng: np.random.Generator,
               centre: tuple[float, float, float] | None = None, shrink: float = 1.0) -> list[tuple[float, float, float]]:
    """n points of a log-uniform sample: over the whole box, or a box ``shrink`` as wide centred on ``centre``
    (clipped to the box). Pure: the points depend only on rng's state."""
    lo, hi = np.log(space.lo), np.log(space.hi)
    u = rng.random((n, 3))
    if centre is None:
        z = lo + u * (hi - lo)
    else:
        half = 0.5 * shrink * (hi - lo)
        c = np.log(centre)
        z = np.clip(c - half + u * 2.0 * half, lo, hi)
    return [tuple(float(v) for v in np.exp(row)) for row in z]


def search(plant: str, ctl: str, evals: int, quick: bool, run_batch, log=print, lateral: str = "phi",
           plant_params: dict | None = None) -> dict:
    """The procedure of the module docstring for one controller and plant; ``run_batch(jobs)`` evaluates a list;
    ``plant_params``: the ``[plant]`` parameters (`config.plant_params`, None: the defaults)."""
    tail = (plant_params,) if plant_params else ()
    space = SPACES[ctl]
    x0 = today(ctl)
    rng = np.random.default_rng(SEARCH_SEED)
    n1 = max(1, (3 * evals + 3) // 4)
    xs = [x0] + candidates(space, x0, n1 - 1, rng)
    res = run_batch([(plant, ctl, x, quick, lateral, *tail) for x in xs])
    if evals > n1:
        best = min(res, key=lambda r: r["cost"])
        xs2 = candidates(space, x0, evals - n1, rng, centre=best["job"][2], shrink=0.25)
        res += run_batch([(plant, ctl, x, quick, lateral, *tail) for x in xs2])
    best = min(res, key=lambda r: r["cost"])
    base = next(r for r in res if r["job"][2] == x0)
    log(f"  {plant:9s} {ctl:4s}: {len(res)} evaluations, cost today {base['cost']:.4g} -> best {best['cost']:.4g} at "
        + ", ".join(f"{n}={v:.4g}" for n, v in zip(space.names, best["job"][2])))
    return {"plant": plant, "controller": ctl, "evaluations": len(res), "today": list(x0),
            "today_cost": base["cost"], "best": list(best["job"][2]), "best_cost": best["cost"],
            "best_parts": best["parts"], "names": list(space.names), "units": list(space.units),
            "box": [list(space.lo), list(space.hi)], "all": [{"x": list(r["job"][2]), "cost": r["cost"]} for r in res]}


def _finite(v):
    """JSON-safe: non-finite floats become null, tuples lists."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


def _fmt(v, f: str = ".2f") -> str:
    return "n/a" if v is None else format(v, f)


def write_markdown(out: Path, data: dict) -> None:
    """DIR/fair.md: per plant, the paper's metrics of every tuned controller, its parameters, notes from the numbers."""
    lines = ["# A fair longitudinal comparison", "",
             f"Command: `{data['command']}` ({data['wall_s']:.0f} s on this machine). Every controller: "
             f"{data['evals']} closed-loop evaluations of one seeded search (netem/studies/fair.py), cost = IAE of the "
             f"true speed error + {LAMBDA_RATE} m·s × r.m.s. force rate / (M g) over 15 and 60 km/h with the disturbance "
             f"({TUNE_DURATION_S:.0f} s, seed {TUNE_SEED}); reported on the 90 s scenarios with seed {REPORT_SEED}; wave "
             f"channel 2 carries {data.get('lateral_channel', LATERAL)}. "
             "t1 [s], t2 [s]: settling into the ±0.5 km/h band after the start and after the disturbance (n/a: never); "
             "h1, h2 [km/h]: largest deviation; Ḟ rms [kN/s]: r.m.s. rate of the commanded force; max abs e2 [m]: the "
             "largest distance from the lane; re-anchors: how often the reference governor re-anchored the reference at "
             "the car (vehicle/core.py, cross-track error over 1.5 m or heading error over 10°).", ""]
    rows = data["report"]
    for plant in data["plants"]:
        lines += [f"## {plant} plant", "",
                  "| controller | params | tuned parameters | cost today → tuned | "
                  + " | ".join(f"{k} {u} @{s:.0f}" for s in SPEEDS_KMH for k, u in
                               (("t1", "[s]"), ("h1", "[km/h]"), ("t2", "[s]"), ("h2", "[km/h]"), ("Ḟ rms", "[kN/s]"),
                                ("max abs e2", "[m]"), ("re-anchors", "[-]")))
                  + " |",
                  "|" + "---|" * (4 + 7 * len(SPEEDS_KMH))]
        for ctl in data["controllers"]:
            s = data["search"][f"{plant}/{ctl}"]
            for which in ("tuned", "today"):
                x = s["best"] if which == "tuned" else s["today"]
                par = ", ".join(f"{n}={v:.3g} {u}" for n, v, u in zip(s["names"], x, s["units"]))
                cost = f"{s['today_cost']:.3g} → {s['best_cost']:.3g}" if which == "tuned" else ""
                cells = []
                for kmh in SPEEDS_KMH:
                    r = next(r for r in rows if r["plant"] == plant and r["controller"] == ctl
                             and r["speed_kmh"] == kmh and r["params"] == which)
                    cells += [_fmt(r["t1_s"]), _fmt(r["h1_kmh"]), _fmt(r["t2_s"]), _fmt(r["h2_kmh"]),
                              _fmt(r["F_rate_rms_kNs"], ".1f"), _fmt(r["e2_max_m"]), str(r["reanchors"])]
                lines.append(f"| {ctl} | {which} | {par} | {cost} | " + " | ".join(cells) + " |")
        lines += [""] + [f"- {n}" for n in notes(data, plant)] + [""]
    lines += ["![speed after the disturbance, 60 km/h](fair.png)", ""]
    (out / "fair.md").write_text("\n".join(lines))


def notes(data: dict, plant: str) -> list[str]:
    """Sentences computed from the numbers: who has the lowest tuned cost, and who settles first after the disturbance."""
    out = []
    ss = {c: data["search"][f"{plant}/{c}"] for c in data["controllers"]}
    order = sorted(ss, key=lambda c: ss[c]["best_cost"])
    out.append("Lowest tuned cost: " + " < ".join(f"{c} ({ss[c]['best_cost']:.3g})" for c in order) + ".")
    for kmh in SPEEDS_KMH:
        rr = [r for r in data["report"] if r["plant"] == plant and r["speed_kmh"] == kmh and r["params"] == "tuned"]
        settled = sorted((r for r in rr if r["t2_s"] is not None), key=lambda r: r["t2_s"])
        never = [r["controller"] for r in rr if r["t2_s"] is None]
        h2 = min(rr, key=lambda r: r["h2_kmh"])
        s = f"{kmh:.0f} km/h, tuned: after the disturbance "
        s += ("first settled " + ", ".join(f"{r['controller']} ({r['t2_s']:.2f} s)" for r in settled)) if settled else "none settled"
        s += (f"; never settled: {', '.join(never)}" if never else "")
        s += f"; smallest h2 {h2['controller']} ({h2['h2_kmh']:.2f} km/h)."
        out.append(s)
        for r in rr:
            if r["reanchors"]:
                out.append(f"{kmh:.0f} km/h, tuned {r['controller']}: the car left its reference sideways (max |e2| "
                           f"{r['e2_max_m']:.2f} m from the lane, {r['reanchors']} re-anchors of the reference): a lateral "
                           "failure the speed follows, not a longitudinal one.")
    return out


def plot(out: Path, data: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(data["plants"]), figsize=(6 * len(data["plants"]), 3.6), sharey=True, squeeze=False)
    for ax, plant in zip(axes[0], data["plants"]):
        for r in data["report"]:
            if r["plant"] == plant and "trace" in r:
                ax.plot(r["trace"]["t"], r["trace"]["v_kmh"], label=r["controller"], lw=1)
        ax.set_title(f"{plant} plant, tuned, 60 km/h")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("speed [km/h]")
    axes[0][0].legend()
    fig.tight_layout()
    fig.savefig(out / "fair.png", dpi=110)
    plt.close(fig)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from wavedrive.netem.studies.executors import add_executor_argument

    p.add_argument("--out", required=True, metavar="DIR", help="where fair.md, results.json and fair.png go")
    p.add_argument("--quick", action="store_true",
                   help=f"{QUICK_EVALS} evaluations per controller on 9 s scenarios (a smoke run, not a result)")
    p.add_argument("--evals", type=int, default=None, metavar="N", help=f"evaluations per controller and plant (default {EVALS})")
    p.add_argument("--controllers", default=",".join(CONTROLLERS), metavar="A,B",
                   help=f"controllers to tune (default {','.join(CONTROLLERS)}; known: {', '.join(SPACES)})")
    from wavedrive.common.plant_params import PLANT_MODELS

    p.add_argument("--plant", choices=PLANT_MODELS + ("both",), default="both",
                   help="which plant(s): ideal, realistic or both (default both)")
    from wavedrive.common.link import LATERAL_CHANNELS

    p.add_argument("--lateral-channel", choices=LATERAL_CHANNELS, default=LATERAL,
                   help=f"wave channel 2's output during the runs (default {LATERAL}, the paper's pair: see the module docstring)")
    from wavedrive.common.runtime import config

    config.add_plant_config_argument(p)
    add_executor_argument(p)


def run(args: argparse.Namespace) -> int:
    from wavedrive.netem.studies.executors import ExecutorSpecError, open_executor, run_unordered, study_setup

    ctls = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in ctls if c not in SPACES]
    if bad or not ctls:
        print(f"wavedrive experiment fair: --controllers {args.controllers!r}: unknown {bad}; expected some of "
              f"{', '.join(SPACES)}", file=sys.stderr)
        return 2
    evals = args.evals if args.evals is not None else (QUICK_EVALS if args.quick else EVALS)
    if evals < 1:
        print(f"wavedrive experiment fair: --evals must be >= 1, got {evals}", file=sys.stderr)
        return 2
    from wavedrive.common.runtime import config

    try:
        out, spec = study_setup(args.out, args.executor)
        prm = config.plant_params(args)
    except (ExecutorSpecError, config.ConfigError) as e:
        print(f"wavedrive experiment fair: {e}", file=sys.stderr)
        return 2
    tail = (prm,) if prm else ()
    plants = list(PLANTS) if args.plant == "both" else [args.plant]
    t0 = time.perf_counter()

    found = {}
    print(f"fair: {len(plants)} plant(s) x {len(ctls)} controller(s) x {evals} evaluations on {spec.describe()}", flush=True)
    with open_executor(spec) as (ex, width):
        def batch(fn, jobs):
            res = dict(run_unordered(ex, fn, jobs, in_flight=2 * width))
            return [res[i] for i in range(len(jobs))]

        for plant in plants:
            for ctl in ctls:
                found[f"{plant}/{ctl}"] = search(plant, ctl, evals, args.quick, lambda jobs: batch(evaluate, jobs),
                                                 log=lambda s: print(s, flush=True), lateral=args.lateral_channel,
                                                 plant_params=prm)
        jobs = [(plant, ctl, tuple(found[f"{plant}/{ctl}"][k]), kmh, args.quick, which, args.lateral_channel, *tail)
                for plant in plants for ctl in ctls for which, k in (("tuned", "best"), ("today", "today"))
                for kmh in SPEEDS_KMH]
        report = batch(report_run, jobs)
    cmd = "wavedrive experiment fair --out " + str(args.out) + (" --quick" if args.quick else "") + (
        f" --evals {args.evals}" if args.evals is not None else "") + (
        f" --controllers {args.controllers}" if args.controllers != ",".join(CONTROLLERS) else "") + (
        f" --plant {args.plant}" if args.plant != "both" else "") + (
        f" --lateral-channel {args.lateral_channel}" if args.lateral_channel != LATERAL else "") + (
        f" --config {args.config}" if args.config else "")
    data = {"command": cmd, "wall_s": time.perf_counter() - t0, "evals": evals, "plants": plants, "controllers": ctls,
            "plant_params": prm,
            "quick": args.quick, "lateral_channel": args.lateral_channel,
            "lambda_rate_m_s": LAMBDA_RATE, "tune_seed": TUNE_SEED, "report_seed": REPORT_SEED,
            "search_seed": SEARCH_SEED, "spaces": {c: asdict(SPACES[c]) for c in ctls},
            "search": found, "report": report}
    (out / "results.json").write_text(json.dumps(_finite(data), indent=1, allow_nan=False) + "\n")
    write_markdown(out, data)
    plot(out, data)
    print(f"wrote {out / 'fair.md'}, {out / 'results.json'}, {out / 'fair.png'} ({data['wall_s']:.0f} s)")
    return 0
