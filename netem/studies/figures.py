"""The figures of ``wavedrive experiment tables`` (PNG, matplotlib's Agg backend).

Readable first: every controller has its own colour, line style and marker
(six controllers drawn in one axes otherwise merge into two bundles), axes
cover the whole run with a zoomed panel below where the detail is small, runs
that leave the plotted road are clipped and marked where they leave, lane
borders are labelled, and where the paper reports a value it is written
beside ours in the legend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: colour, line style, marker per controller (and the scale car's two cases)
STYLE = {
    "rbfn": ("#1f77b4", "-", "o"),
    "pid": ("#d62728", "--", "s"),
    "lqr": ("#2ca02c", "-.", "^"),
    "mpc": ("#9467bd", ":", "D"),
    "nmpc": ("#ff7f0e", (0, (5, 1, 1, 1)), "v"),
    "nmpc-sqp": ("#8c564b", (0, (1, 1)), "P"),
    "direct": ("#7f7f7f", (0, (8, 2)), "x"),
    "with": ("#1f77b4", "-", "o"),
    "without": ("#d62728", "--", "s"),
    # the track's latencies (ms)
    "60 ms": ("#1f77b4", "-", "o"),
    "300 ms": ("#2ca02c", "-.", "^"),
    "400 ms": ("#ff7f0e", ":", "D"),
    "500 ms": ("#d62728", (0, (5, 1, 1, 1)), "v"),
}


def _style(name: str, n_points: int, k: int = 0) -> dict:
    c, ls, mk = STYLE.get(name, ("k", "-", None))
    # markers staggered per line so that overlapping lines still show every marker
    every = max(1, n_points // 12)
    return {"color": c, "linestyle": ls, "marker": mk, "markevery": (min(k * every // 7, every - 1), every),
            "markersize": 5, "linewidth": 1.2}


#: How many parts `write_figures` splits the figures into (``part``), so that two processes can
#: draw them at once; the parts hold about equal work (the six double lane change figures
#: take most of it) and, concatenated in order, list the figures in the order of part None.
FIGURE_PARTS = 2


def in_part(job: dict, part: int | None) -> bool:
    """Whether ``job``'s figures are drawn in ``part`` (None: all): part 0 the longitudinal and
    lateral runs and the centreline double lane changes, part 1 the rest."""
    if part is None:
        return True
    first = job["table"] in ("ad_vel_all", "ad_lateral_all") or (
        job["table"] == "ad_serve" and job.get("convention", "chrono") == "centreline")
    return first == (part == 0)


def write_figures(doc: dict, out: Path, part: int | None = None) -> list[str]:
    """Every figure of the results document ``doc`` into ``out`` (``part``: only those of
    :func:`in_part`); returns the file names written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wavedrive.netem.studies.experiments import CONTROLLERS, PAPER

    runs = [r for r in doc["runs"] if r is not None and "trace" in r and in_part(r["job"], part)]
    files: list[str] = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)

    order = CONTROLLERS + ("direct",)

    # ---- longitudinal and lateral at 60 km/h: whole run above, zoom on the target below
    for table, key, name in (("ad_vel_all", "v", "longitudinal_60.png"), ("ad_lateral_all", "Y", "lateral_60.png")):
        sel = sorted([r for r in runs if r["job"]["table"] == table and r["job"]["speed"] == 60.0],
                     key=lambda r: order.index(r["job"]["controller"]))
        if not sel:
            continue
        tr0 = sel[0]["trace"]
        fig, (ax, az) = plt.subplots(2, 1, figsize=(9, 7), sharex=True, gridspec_kw={"height_ratios": [1, 1.3]})
        if table == "ad_vel_all":
            target, scale, unit, band, m1, m2 = tr0["target_v"] * 3.6, 3.6, "km/h", 0.5, "h1_kmh", "h2_kmh"
        else:
            target, scale, unit, band, m1, m2 = tr0["lane_offset"], 1.0, "m", 0.05, "l1_m", "l2_m"
        for k, r in enumerate(sel):
            c, tr, m = r["job"]["controller"], r["trace"], r["metrics"]
            pp = PAPER[table].get(60, {}).get(c)
            d1 = f"< {band:g}" if m.get(f"{m1}_band_only") else f"{m[m1]:.2f}"
            lab = f"{c}: {m1[:2]} {d1}, {m2[:2]} {m[m2]:.2f} {unit}" + (f" (paper {pp[1]:g}, {pp[3]:g})" if pp else " (paper —)")
            y = np.array(tr[key]) * scale
            for a in (ax, az):
                a.plot(tr["t"], y, label=lab if a is ax else None, **_style(c, len(y), k))
        for a in (ax, az):
            if tr0.get("t_dist") is not None:
                a.axvline(tr0["t_dist"], color="k", ls=":", lw=0.8)
            a.axhline(target, color="k", lw=0.6)
            a.grid(alpha=0.3)
        az.axhspan(target - band, target + band, color="0.85", zorder=0, label=f"settling band ±{band:g} {unit}")
        ymin, ymax = ax.get_ylim()
        ax.text(tr0["t_dist"], ymax, " disturbance", va="top", fontsize=8)
        if table == "ad_vel_all":
            ax.set(ylabel="speed (km/h)", title="Longitudinal 60 km/h: speed step from 54 km/h at t = 2 s; "
                                                "slope 8° and wind 10 m/s from t = 30 s")
            az.set_ylim(target - 2.5, target + 1.5)
        else:
            w = tr0["lane_width"]
            _borders(ax, tr0["t"][-1], (-w / 2, w / 2, target + w / 2), color="0.4", ls="--")
            ax.set(ylabel="Y (m)", title="Lane change (3.5 m in 3 s) at 60 km/h from t = 2 s; bank 8° from t = 30 s")
            az.set_ylim(target - 0.3, target + 0.3)
        az.set(xlabel="t (s)", ylabel=f"zoom on the target ({unit})", xlim=(0.0, tr0["t"][-1]))
        ax.legend(fontsize=7, ncol=2, loc="center right")
        az.legend(fontsize=7, loc="lower right")
        save(fig, name)

    # ---- double lane change: one panel per controller, per convention and speed
    dl = [r for r in runs if r["job"]["table"] == "ad_serve"]
    for conv in sorted({r["job"].get("convention", "chrono") for r in dl}):
        for v in sorted({r["job"]["speed"] for r in dl}):
            sel = sorted([r for r in dl if r["job"].get("convention", "chrono") == conv and r["job"]["speed"] == v],
                         key=lambda r: order.index(r["job"]["controller"]))
            if sel:
                save(_dlc_figure(plt, sel, conv, v, PAPER), f"dlc_{conv}_{int(v)}.png")

    # ---- scale car
    sel = [r for r in runs if r["job"]["table"] == "ad_ex_lateral_all"]
    if sel:
        fig, ax = plt.subplots(figsize=(9, 4.5))
        for k, r in enumerate(sel):
            j = r["job"]
            case = "without" if j["direct"] else "with"
            c, _, mk = STYLE[case]
            ls = {0.0: "-", -5.0: "--", 5.0: ":"}.get(j["bank"], "-")
            ax.plot(r["trace"]["X"], r["trace"]["Y"], color=c, ls=ls, marker=mk, markevery=(k * 3 % 20 + 1, 20),
                    markersize=4, lw=1.2, label=f"{case} the system, bank {j['bank']:g}° "
                                                 f"(W_l {r['metrics']['W_l_m']:.2f}, W_r {r['metrics']['W_r_m']:.2f} m)")
        w = sel[0]["trace"]["lane_width"]
        _borders(ax, max(max(r["trace"]["X"]) for r in sel), (-w / 2, w / 2, 1.5 * w), color="k", ls="-")
        ax.set(xlabel="X (m)", ylabel="Y (m)",
               title=f"Scale car lane change at 1.2 m/s, latency {sel[0]['job']['latency']} ms (solid lab, dashed up, dotted down)")
        ax.legend(fontsize=7, loc="upper left")
        save(fig, "scale_lane_change.png")
    sel = [r for r in runs if r["job"]["table"] == "ad_ex_vel_all"]
    if sel:
        fig, ax = plt.subplots(figsize=(9, 4))
        for k, r in enumerate(sel):
            j = r["job"]
            case = "without" if j["direct"] else "with"
            ax.plot(r["trace"]["t"], r["trace"]["v"], label=f"{case} the system, {j['speed']:g} m/s "
                                                             f"(max dev {r['metrics']['max_speed_dev_ms']:.2f} m/s)",
                    **_style(case, len(r["trace"]["t"]), k))
            ax.axhline(j["speed"], color="k", lw=0.6)
        ax.axvline(10.0, color="k", ls=":", lw=0.8)
        ax.set(xlabel="t (s)", ylabel="speed (m/s)", xlim=(0, max(sel[0]["trace"]["t"])),
               title=f"Scale car speed holding outside, latency {sel[0]['job']['latency']} ms (scored from t = 10 s)")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        save(fig, "scale_speed.png")
    _track_figures(plt, [r for r in runs if r["job"]["table"] == "ad_track"], save)
    return files


def _track_borders(ax, tr: dict) -> None:
    """The track's lane borders (labelled once) and its start line."""
    for (name, b), ls in zip((("outer border", tr["borders"][0]), ("inner border", tr["borders"][1])), ("-", "-")):
        b = np.array(b)
        ax.plot(b[:, 0], b[:, 1], color="0.3", lw=1.0, ls=ls)
        k = int(0.45 * len(b))  # label on the upper straight, above the line
        ax.text(b[k, 0], b[k, 1], name, fontsize=7, color="0.3", ha="center", va="bottom")
    w = np.array(tr["borders"][0])[0, 1] - np.array(tr["borders"][1])[0, 1]
    ax.plot([0.0, 0.0], [-abs(w) / 2, abs(w) / 2], color="k", lw=2.0)
    ax.text(0.0, -abs(w) / 2, "start ", fontsize=7, ha="right", va="top")
    ax.set_aspect("equal")
    ax.grid(alpha=0.2)


def _track_figures(plt, sel: list[dict], save) -> None:
    """The paper's three track figures from our runs: speed over time, the paths with and without the
    system (the lab's 60 ms), and the paths with the system under extended latency. The paper gives
    no values for these runs, so the legends carry ours alone."""
    if not sel:
        return
    tests = [x for x in ("idle", "variable") if any(r["job"]["test"] == x for r in sel)]
    title = {"idle": "idle-speed test (0.65 m/s)", "variable": "variable-speed test (0.9-1.2 m/s)"}
    lab = [r for r in sel if r["job"]["latency_ms"] == 60]
    if lab:
        fig, axes = plt.subplots(len(tests), 1, figsize=(9, 3.2 * len(tests)), squeeze=False)
        for ax, test in zip(axes[:, 0], tests):
            rs = sorted([r for r in lab if r["job"]["test"] == test], key=lambda r: r["job"]["direct"])
            for k, r in enumerate(rs):
                case, m, tr = "without" if r["job"]["direct"] else "with", r["metrics"], r["trace"]
                ax.plot(tr["t"], tr["v"], label=f"{case} the system: max |v - v_d| {m['speed_dev_max_ms']:.3f}, "
                                                f"RMS {m['speed_dev_rms_ms']:.3f} m/s", **_style(case, len(tr["t"]), k))
            if rs:
                ax.plot(rs[0]["trace"]["t"], rs[0]["trace"]["v_star"], color="k", lw=0.9, ls=(0, (2, 2)),
                        label="desired speed v_d")
            ax.axvline(5.0, color="k", ls=":", lw=0.8)
            ax.set(ylabel="speed v_f (m/s)", title=f"Track, {title[test]}, 60 ms (scored from t = 5 s)")
            ax.legend(fontsize=7, loc="lower right")
            ax.grid(alpha=0.3)
        axes[-1, 0].set_xlabel("t (s)")
        save(fig, "track_speed.png")
        save(_track_paths(plt, tests, lab, lambda r: r["job"]["direct"],
                          lambda r: "without" if r["job"]["direct"] else "with",
                          lambda m: f"least W_l/W_r {m['W_l_min_m']:.2f}/{m['W_r_min_m']:.2f} m",
                          lambda test: f"{title[test]}, 60 ms"), "track_paths.png")
    ext = [r for r in sel if not r["job"]["direct"]]
    if len({r["job"]["latency_ms"] for r in ext}) > 1:
        save(_track_paths(plt, tests, ext, lambda r: r["job"]["latency_ms"], lambda r: f"{r['job']['latency_ms']} ms",
                          lambda m: "left the lane" if m["left_track"] else "on the lane",
                          lambda test: f"{title[test]} with the system, extended latency"), "track_latency.png")


def _track_paths(plt, tests: list[str], sel: list[dict], order, case, extra, title):
    """One panel per test: the track's borders and each run's path, ``case(run)`` its style and label
    start, ``extra(metrics)`` the label's end, ``order(run)`` the drawing order."""
    fig, axes = plt.subplots(1, len(tests), figsize=(6.5 * len(tests), 4.2), squeeze=False)
    for ax, test in zip(axes[0], tests):
        rs = sorted([r for r in sel if r["job"]["test"] == test], key=order)
        if not rs:
            continue
        _track_borders(ax, rs[0]["trace"])
        for k, r in enumerate(rs):
            c, m, tr = case(r), r["metrics"], r["trace"]
            ax.plot(tr["X"], tr["Y"], label=f"{c}: max lateral dev {m['lat_dev_max_m']:.3f} m, {extra(m)}",
                    **{**_style(c, len(tr["X"]), k), "linewidth": 0.9})
        ax.set(xlabel="X (m)", ylabel="Y (m)", title=title(test))
        ax.legend(fontsize=7, loc="center")
    return fig


def _borders(ax, x_text: float, ys: tuple[float, float, float], color: str, ls: str) -> None:
    """A two-lane road's lines at ``ys`` (lane 1's right border, the lane line, lane 2's left border), labelled at x_text."""
    for y, txt in zip(ys, ("lane 1 right border", "lane line", "lane 2 left border")):
        ax.axhline(y, color=color, lw=0.8, ls=ls)
        ax.text(x_text, y, txt + " ", ha="right", va="bottom", fontsize=7, color=color)


#: lateral window of the double-lane-change plots [m]; a run outside it has left the course's road
DLC_Y = (-3.0, 8.0)


def _dlc_figure(plt, sel: list[dict], conv: str, v: float, PAPER: dict):
    """Small multiples: the course (lanes shaded and named, cones, the planned path) and one run per panel."""
    n = len(sel)
    fig, axes = plt.subplots(n, 1, figsize=(10, 1.9 * n + 1.0), sharex=True, squeeze=False)
    tr0 = sel[0]["trace"]
    pl = sel[0]["metrics"].get("plan", {})
    lanes, cones = tr0["lanes"], tr0["cones"]
    x0, x1 = lanes[0][1] - 25.0, lanes[-1][2] + 15.0
    for ax, r in zip(axes[:, 0], sel):
        tr, m, c = r["trace"], r["metrics"], r["job"]["controller"]
        for name, a, b, y, w in lanes:
            ax.fill_between([a, b], y - w / 2, y + w / 2, color="0.92", zorder=0)
            ax.plot([a, b], [y + w / 2] * 2, color="0.5", lw=0.7)
            ax.plot([a, b], [y - w / 2] * 2, color="0.5", lw=0.7)
            ax.text(0.5 * (a + b), y + w / 2 + 0.25, name.replace("lane", "lane ") + " borders", ha="center",
                    va="bottom", fontsize=7, color="0.35")
        ax.plot(tr0["path"][0], tr0["path"][1], color="k", ls="--", lw=0.9, label="planned path")
        X, Y = np.array(tr["X"]), np.array(tr["Y"])
        inside = (Y >= DLC_Y[0]) & (Y <= DLC_Y[1]) & (X >= x0 - 50)
        k_out = int(np.argmin(inside)) if not inside.all() else None
        keep = slice(0, k_out) if k_out is not None else slice(None)
        col, ls, _ = STYLE.get(c, ("C0", "-", None))
        ax.plot(X[keep], Y[keep], color=col, ls=ls, lw=1.4, label=c)
        if k_out is not None and k_out > 0:
            xe, ye = X[k_out - 1], float(np.clip(Y[k_out - 1], *DLC_Y))
            ax.plot([xe], [ye], marker="X", color="red", ms=9, zorder=5)
            ax.annotate(f"left the road at X = {xe:.0f} m", (xe, ye), textcoords="offset points", xytext=(6, -10),
                        fontsize=7, color="red")
        clr = m.get("body_clearance_m") or [None] * len(cones)
        hit = np.array([cl is None or cl < 0 for cl in clr])
        cx = np.array([cn[0] for cn in cones])
        cy = np.array([cn[1] for cn in cones])
        ax.plot(cx[~hit], cy[~hit], ls="none", marker="^", color="orange", ms=5, zorder=4, label="cone")
        ax.plot(cx[hit], cy[hit], ls="none", marker="^", color="red", mec="k", ms=7, zorder=4,
                label="cone touched by the body")
        pp = PAPER["ad_serve"].get(int(v), {}).get(c)
        paper = f"; paper l1/l2 {pp[0]:.2f}/{pp[1]:.2f} m" if pp else ""
        touched = m.get("cones_touched")
        ax.set_title(f"{c}: cones touched {touched}/18 (box count {m['cones_hit']}), l1/l2 from the path "
                     f"{_num(m.get('l1_path_m'))}/{_num(m.get('l2_path_m'))} m{paper}", fontsize=8, loc="left")
        ax.set_ylim(*DLC_Y)
        ax.set_ylabel("Y (m)", fontsize=8)
        ax.grid(alpha=0.2)
    axes[0, 0].legend(fontsize=7, loc="upper left", ncol=2)
    axes[-1, 0].set(xlabel="X (m)", xlim=(x0, x1))
    need = (f"the course needs {pl.get('required_cg_g', float('nan')):.2f} g (CG), "
            f"{pl.get('required_body_g', float('nan')):.2f} g (body), {pl.get('required_box_g', float('nan')):.2f} g "
            f"(box); path peak {pl.get('path_peak_g', float('nan')):.2f} g") if pl else ""
    fig.suptitle(f"ISO 3888-1 double lane change at {v:g} km/h, {conv} convention: {need}", fontsize=9)
    return fig


def _num(v) -> str:
    return "—" if v is None else f"{v:.2f}"
