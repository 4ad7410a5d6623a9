"""`wavedrive experiment tables`: its profile (`netem/studies/tables_profile.py`) and its schedule.

The profile is computed from the runs alone, so it is checked here on hand-made runs whose
numbers are known; the real runs' fields (cpu_s, worker, span) are checked on the suite's one
smoke run (`tests/test_baselines.py` `check_smoke_tables`).
"""

from __future__ import annotations

import re

from wavedrive.netem.studies.tables_profile import label, profile_lines


def _run(table, controller, cpu, wall, steps, worker, start, **job):
    j = {"table": table, "kind": "lateral", "speed": 60.0, **job}
    if controller == "direct":
        j["direct"] = True
    elif controller != "system":
        j["controller"] = controller
    return {"job": j, "cpu_s": cpu, "wall_s": wall, "steps": steps, "worker": worker, "span": [start, start + wall]}


def test_the_profile_ranks_runs_by_cpu_and_measures_the_pool():
    # worker 1 runs 0-10 s and 10-12 s; worker 2 runs 0-6 s and then idles: the tail is 12 - 6 = 6 s,
    # busy (10 + 2 + 6) / (2 x 12) = 75 %.
    runs = [_run("ad_vel_all", "nmpc", 9.0, 10.0, 2250, 1, 100.0),
            _run("ad_vel_all", "rbfn", 0.5, 2.0, 2250, 1, 110.0),
            _run("ad_ex_vel_all", "direct", 3.0, 6.0, 2000, 2, 100.0, seed=1, latency=300),
            None]
    lines = profile_lines(runs, width=2, top=2)
    assert lines[0].startswith("profile: 3 runs, 6500 periods, 12.5 CPU-s")
    # the two costliest by CPU time, NMPC first, with CPU µs per period (9 s / 2250 = 4000 µs)
    assert re.search(r"9\.00 +10\.00 +2250 +4000  ad_vel_all lateral 60 nmpc$", lines[2]), lines[2]
    assert lines[3].endswith("ad_ex_vel_all lateral 60 direct latency=300 seed=1"), lines[3]
    assert not any("rbfn" in ln for ln in lines[2:4])
    share = next(ln for ln in lines if ln.endswith("ad_vel_all nmpc") and "%" in ln)
    assert "72.0%" in share  # 9 of 12.5 CPU-s
    pool = next(ln for ln in lines if ln.startswith("workers:"))
    assert "2 of 2 ran runs over 12.0 s; busy 75% of that; tail (the first worker out of work to the end) 6.0 s" in pool


def test_a_worker_that_ran_nothing_counts_as_idle_for_the_whole_span():
    runs = [_run("ad_vel_all", "pid", 1.0, 4.0, 200, 7, 0.0)]
    pool = next(ln for ln in profile_lines(runs, width=2) if ln.startswith("workers:"))
    assert "1 of 2 ran runs over 4.0 s; busy 50% of that; tail (the first worker out of work to the end) 4.0 s" in pool


def test_labels_tell_the_runs_of_a_table_apart():
    track = {"table": "ad_track", "kind": "track", "test": "idle", "speed": 0.65, "direct": False,
             "latency_ms": 300, "fwd_ms": 300, "seed": 2}
    assert label(track) == "ad_track track idle 0.65 system latency_ms=300 seed=2"
    dlc = {"table": "ad_serve", "kind": "dlc", "convention": "chrono", "speed": 130.0, "controller": "nmpc-sqp"}
    assert label(dlc) == "ad_serve dlc chrono 130 nmpc-sqp"


def test_bench_nmpc_pairs_every_tables_nmpc_run_with_the_previous_options():
    from wavedrive.netem.studies.bench_nmpc import _key, jobs
    from wavedrive.vehicle.controllers.nmpc import IPOPT_OPTS, IPOPT_OPTS_V1, SQP_OPTS, SQP_OPTS_V1

    js = jobs()
    prev = [j for j in js if j["variant"] == "previous"]
    assert len(prev) == len(js) // 2 == 24  # (3 longitudinal + 3 lateral + 6 double lane changes) x 2 solvers
    assert len({_key(j) for j in js}) == 24  # each run and solver once, in two variants
    for j in prev:
        want = IPOPT_OPTS_V1 if j["controller"] == "nmpc-ipopt" else SQP_OPTS_V1
        assert j["controller_options"] == {"solver_options": want}
    assert IPOPT_OPTS != IPOPT_OPTS_V1 and SQP_OPTS != SQP_OPTS_V1  # else the bench compares a thing with itself
    tried = jobs(quick=True, ipopt={"ipopt.tol": 1e-4})
    cur = [j for j in tried if j["variant"] == "current" and j["controller"] == "nmpc-ipopt"]
    assert cur and all(j["controller_options"]["solver_options"] == {**IPOPT_OPTS, "ipopt.tol": 1e-4} for j in cur)
    assert all(j["speed"] in (60.0, 100.0) for j in tried)


def test_bench_nmpc_reports_the_largest_change_of_a_table_metric():
    from wavedrive.netem.studies.bench_nmpc import compare

    job = {"table": "ad_lateral_all", "kind": "lateral", "speed": 60.0, "controller": "nmpc"}

    def res(variant, l1, t1, cpu):
        m = {"t1_s": t1, "l1_m": l1, "t2_s": None, "l2_m": 0.07, "tE_ms": 2.0, "tE_p99_ms": 4.0, "unprinted": 9.0 * cpu}
        return {"job": {**job, "variant": variant}, "metrics": m, "cpu_s": cpu, "steps": 1000}

    out = compare([res("previous", 0.20, 10.0, 3.0), res("current", 0.21, 10.0, 2.0)])
    (row,) = out["runs"]
    assert row["largest_change"]["metric"] == "l1_m"
    assert abs(row["largest_change"]["abs"] - 0.01) < 1e-12 and abs(row["largest_change"]["rel"] - 0.05) < 1e-12
    s = out["summary"]["nmpc"]
    assert s["previous_cpu_ms_per_period"] == 3.0 and s["current_cpu_ms_per_period"] == 2.0
    # a metric that settles in one variant and not in the other is an infinite change
    out = compare([res("previous", 0.2, 10.0, 1.0), res("current", 0.2, None, 1.0)])
    assert out["runs"][0]["largest_change"] == {"metric": "t1_s", "abs": float("inf"), "rel": float("inf")}


def test_jobs_that_make_one_simulation_run_once_and_each_gets_its_result():
    from wavedrive.netem.studies.experiments import fan_out, unique_runs

    a = {"table": "ad_vel_all", "kind": "longitudinal", "speed": 60.0, "controller": "rbfn", "figure": False}
    b = {**a, "table": "ad_other", "figure": True}  # the same simulation, shown in another table, with a figure
    c = {**a, "speed": 15.0}
    keys, tasks = unique_runs([a, b, c])
    assert keys[0] == keys[1] != keys[2]
    assert tasks == [{**a, "figure": True}, c]  # the first of its jobs, with the figure one of them needs
    by_key = {keys[0]: {"job": tasks[0], "metrics": {"t1_s": 1.0}, "trace": {"t": [0.0]}},
              keys[2]: {"job": c, "metrics": {"t1_s": 2.0}}}
    ra, rb, rc = fan_out([a, b, c], keys, by_key)
    assert ra["job"] is a and rb["job"] is b and rc["job"] is c
    assert ra["metrics"] == rb["metrics"] == {"t1_s": 1.0} and rc["metrics"] == {"t1_s": 2.0}
    assert "trace" not in ra and rb["trace"] == {"t": [0.0]}


def test_the_tables_plan_has_no_repeated_simulation():
    from wavedrive.netem.studies.experiments import _plan, unique_runs

    jobs = _plan(False)
    assert len(unique_runs(jobs)[1]) == len(jobs) == 376  # the paper's tables (360) and the plant table (16)


def test_the_figure_parts_split_every_figure_run_once():
    from wavedrive.netem.studies.experiments import _plan
    from wavedrive.netem.studies.figures import FIGURE_PARTS, in_part

    figs = [j for j in _plan(False) if j.get("figure")]
    for j in figs:
        assert sum(in_part(j, p) for p in range(FIGURE_PARTS)) == 1 and in_part(j, None), j
    dlc = [j for j in figs if j["table"] == "ad_serve"]
    # the double lane change figures (most of the drawing) split evenly
    assert sum(in_part(j, 0) for j in dlc) == sum(in_part(j, 1) for j in dlc) > 0


def test_workers_get_one_blas_thread_unless_the_environment_says_otherwise(monkeypatch):
    import os

    from wavedrive.netem.studies.experiments import BLAS_THREADS, _one_blas_thread

    for k in BLAS_THREADS:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    with _one_blas_thread():
        assert os.environ["OPENBLAS_NUM_THREADS"] == "1" and os.environ["OMP_NUM_THREADS"] == "3"
    assert "OPENBLAS_NUM_THREADS" not in os.environ and os.environ["OMP_NUM_THREADS"] == "3"
    with _one_blas_thread(on=False):  # a Dask cluster's workers are not started from here
        assert "OPENBLAS_NUM_THREADS" not in os.environ


def test_the_pools_other_tasks_count_in_its_busy_time_only():
    runs = [_run("ad_vel_all", "pid", 1.0, 4.0, 200, 7, 0.0)]
    bench = {"worker": 8, "span": [0.0, 4.0], "wall_s": 4.0}
    lines = profile_lines(runs, width=2, others=[bench])
    assert lines[0].startswith("profile: 1 runs, 200 periods, 1.0 CPU-s")
    pool = next(ln for ln in lines if ln.startswith("workers:"))
    assert "2 of 2 ran runs over 4.0 s; busy 100% of that; tail (the first worker out of work to the end) 0.0 s" in pool
