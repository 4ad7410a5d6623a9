"""The longitudinal table's plant axis (``ad_vel_plant`` in `wavedrive experiment tables`).

Every controller the fair study tuned (`wavedrive.netem.studies.fair`: rbfn, pid, lqr, mpc), with
its tuned design for each plant (:data:`fair.TUNED`), on the ideal plant and on the realistic one
(`wavedrive.common.plant.RealisticPlant`) side by side: the longitudinal scenario at the fair study's
speeds (15 and 60 km/h, 90 s, the disturbance at 30 s), seed :data:`fair.REPORT_SEED` (a draw the
search never saw), wave channel 2 carrying :data:`fair.LATERAL` (φ: with r the realistic gyro's offset
turns the car off its lane, which is not the longitudinal question). So its rows reproduce the fair
study's report (results/fair/fair.md) from `experiment tables`' own runs. NMPC is not in it: the same
search found MPC's design for it on both plants (results/fair-nmpc, whose report has its rows), and its
4 runs would add about 5 CPU-s to the tables (4500 periods each at the 0.3 ms a period of
``ad_vel_all``'s NMPC runs, `experiment tables --profile`); the paper's table (``ad_vel_all``) keeps
today's NMPC on the ideal plant.

The jobs are plain dicts like every table's (`experiments.run_job` runs them); this module adds the
table's jobs, their controller options and its Markdown, so `experiments.py` only calls it.

Cost: the 16 runs take 16.4-17.6 s of CPU here (two measurements), the quick set's 2 runs 1.9 s (after one
warm-up run)::

    python -c "import time; from wavedrive.netem.studies import experiments as E, plant_table as P; \
    E.run_job(P.jobs(True)[0]); t = time.process_time(); [E.run_job(j) for j in P.jobs(False)]; \
    print(time.process_time() - t)"
"""

from __future__ import annotations

TABLE = "ad_vel_plant"
SPEEDS_KMH = (15.0, 60.0)
PLANTS = ("ideal", "realistic")
CONTROLLERS = ("rbfn", "pid", "lqr", "mpc")
HEADING = "## Longitudinal control on the ideal and the realistic plant, tuned designs (Tab:ad_vel_plant)"


def jobs(quick: bool) -> list[dict]:
    """The table's runs: every controller x plant at 15 and 60 km/h (quick: the RBFN at 60 km/h on both plants;
    about 1 s of CPU a run, module docstring)."""
    from wavedrive.netem.studies.fair import LATERAL, REPORT_SEED

    speeds, ctls = ((60.0,), ("rbfn",)) if quick else (SPEEDS_KMH, CONTROLLERS)
    return [{"table": TABLE, "kind": "longitudinal", "speed": v, "controller": c, "plant": pl, "design": "tuned",
             "seed": REPORT_SEED, "lateral": LATERAL} for v in speeds for c in ctls for pl in PLANTS]


def simulate_kwargs(job: dict) -> dict:
    """What a job of this table adds to `simulate`'s arguments (nothing for other tables' jobs): the plant,
    the lateral channel and the tuned design's controller options."""
    if job.get("table") != TABLE:
        return {}
    from wavedrive.netem.studies.fair import tuned_options

    return {"plant": job["plant"], "lateral_channel": job["lateral"],
            "controller_options": tuned_options(job["plant"], job["controller"])}


def render(runs: list[dict], settle, dev1, fmt, band: float) -> list[str]:
    """The table's Markdown lines from its runs (the results document's ``runs`` of this table);
    ``settle``, ``dev1``, ``fmt``: the tables' cell formatters (`experiments._settle`, `_dev1`, `_f`);
    ``band`` [km/h]."""
    from wavedrive.netem.studies.fair import LATERAL, REPORT_SEED

    mine = [r for r in runs if r is not None and r["job"]["table"] == TABLE]
    if not mine:
        return []

    L = [HEADING, "",
         "Each controller with the design `wavedrive experiment fair` tuned for that plant (results/fair; the same "
         "search and cost for every controller, README \"A fair longitudinal comparison\"); 90 s longitudinal "
         f"scenario, the disturbance at 30 s, seed {REPORT_SEED} (unseen by the search), wave channel 2 = "
         f"{'φ' if LATERAL == 'phi' else 'r'}. Realistic plant: `common/plant.py` `RealisticPlant` (powertrain and "
         "brake lags, force rate limit, ABS tone-wheel speed, MEMS gyro); the true speed is scored.", "",
         "| Speed (km/h) | Controller | ideal t1 (s) | ideal h1 (km/h) | ideal t2 (s) | ideal h2 (km/h) | "
         "realistic t1 (s) | realistic h1 (km/h) | realistic t2 (s) | realistic h2 (km/h) |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for v in sorted({r["job"]["speed"] for r in mine}):
        for c in CONTROLLERS:
            cells = []
            for pl in PLANTS:
                r = next((r for r in mine if r["job"]["speed"] == v and r["job"]["controller"] == c
                          and r["job"]["plant"] == pl), None)
                if r is None:
                    cells += ["—"] * 4
                    continue
                m = r["metrics"]
                cells += [fmt(settle(m["t1_s"]), 2), fmt(dev1(m, "h1_kmh", band), 2), fmt(settle(m["t2_s"]), 2),
                          fmt(m["h2_kmh"], 2)]
            if any(x != "—" for x in cells):
                L.append(f"| {v:g} | {c} | " + " | ".join(cells) + " |")
    return L + [""]


def notes(runs: list[dict], fmt) -> list[str]:
    """The notes' bullet on this table (the disturbance at 60 km/h, tuned designs, both plants), computed from its
    runs; ``fmt``: the tables' number formatter (`experiments._f`). Empty without the table's runs."""
    mine = [r for r in runs if r is not None and r["job"]["table"] == TABLE and r["job"]["speed"] == 60.0]
    parts, before = [], []
    inf = float("inf")
    for pl in PLANTS:
        ms = {r["job"]["controller"]: r["metrics"] for r in mine if r["job"]["plant"] == pl}
        if len(ms) < 2:
            continue
        if "rbfn" in ms and "pid" in ms:
            t2 = {c: inf if ms[c]["t2_s"] is None else ms[c]["t2_s"] for c in ("rbfn", "pid")}
            before += [pl] if t2["rbfn"] < t2["pid"] else []
        order = sorted(ms, key=lambda c: (ms[c]["t2_s"] is None, ms[c]["t2_s"] or 0.0, ms[c]["h2_kmh"]))
        parts.append(f"{pl} plant: " + ", ".join(f"{c} t2 {fmt(ms[c]['t2_s'], 1)} s, h2 {fmt(ms[c]['h2_kmh'])} km/h"
                                                 for c in order))
    if not parts:
        return []
    return ["- **Disturbance rejection at 60 km/h with the designs the fair comparison tuned for each plant** "
            "(Tab:ad_vel_plant), first settled first: " + "; ".join(parts) + ". Tuned by one procedure, the RBFN "
            "settles before the PID " + (f"on the {' and the '.join(before)} plant" if before else "on neither plant")
            + " (the paper: RBFN first)."]
