"""The simulator's results are those recorded before its node path was optimised, bit for bit.

`wavedrive.netem.studies.sim_digest` hashes every float64 trace array and the
metrics of a run (timing-dependent fields left out); the stored digests in
tests/data/sim_digests.json were written by the code before the optimisation
(main at e0446ea, with this module copied in: `python -m
wavedrive.netem.studies.sim_digest --write`), per kernel implementation; the
compiled ones were recorded again when the RBFN kernel began to factorise its
Gaussians (a last-bit change: the stored plain metrics moved by at most 2.1e-13
relative, `python -m wavedrive.netem.studies.sim_digest` before the re-record). A
changed operation order in any period shows here as a different hash and, for
a larger change, a different table metric; a change meant to change results
re-records them and says so.

The hashes hold on the host that recorded them (`sim_digest.host`: the CPU, for
which numba compiles the kernels and by which OpenBLAS picks its own, the C
library and the numerical packages). On another host the stored plain metrics
are checked instead, to 1e-9 relative (the kernels' contract with the
reference; the compiled and reference digests differ in the RBFN's last
bits, and their stored metrics by at most 2.1e-13 relative).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wavedrive.common import kernels
from wavedrive.netem.studies import sim_digest as D

# The paper's cases the default run checks (about 3 s together); the rest are marked slow.
FAST = ("lateral_60_gev", "dlc_100_gev", "lateral_60_realistic", "lateral_60_loss_tdpa", "lateral_60_sensors")
STORED = D.load(Path(__file__).resolve().parent / "data" / "sim_digests.json")
#: The hashes are compared only where they were recorded (see the module docstring).
RECORDING_HOST = STORED.get("host") == D.host()


@pytest.mark.parametrize("case", [c if c in FAST else pytest.param(c, marks=pytest.mark.slow) for c in D.CASES])
def test_the_simulator_reproduces_the_stored_digest(case):
    impl = kernels.resolve(None)
    want = STORED[impl.value][case]
    got = D.digest_of(D.run_case(case))
    diff = D.compare(got, want) if RECORDING_HOST else D.compare_shown(got, want)
    assert diff == [], f"{case} ({impl.value}) changed"


def test_another_host_is_held_to_the_plain_metrics():
    want = STORED["compiled"]["lateral_60_gev"]
    same = {**want, "traces": "0" * 64, "metrics": "0" * 64}  # other last bits, the same metrics
    assert D.compare(same, want) and D.compare_shown(same, want) == []
    moved = {**want, "shown": {**want["shown"], "l1_m": repr(float(want["shown"]["l1_m"]) * (1 + 1e-6))}}
    assert D.compare_shown(moved, want) and "l1_m" in D.compare_shown(moved, want)[0]
    assert set(D.host()) >= {"cpu", "machine", "libc", "numpy", "numba"}


def test_the_digest_sees_a_last_bit_change():
    res = D.run_case("lateral_60_loss_tdpa")
    before = D.digest_of(res)
    y = res.traces["Y"]
    y[len(y) // 2] = np.nextafter(y[len(y) // 2], np.inf)  # one ulp
    res.metrics["l1_m"] = float(np.nextafter(res.metrics["l1_m"], np.inf))
    after = D.digest_of(res)
    assert after["traces"] != before["traces"] and after["metrics"] != before["metrics"]
    assert D.compare(after, before)  # and compare reports it


def test_recording_only_the_metric_traces_gives_the_same_metrics():
    from wavedrive.netem.sim import METRIC_TRACES

    full = D.run_case("lateral_60_loss_tdpa")
    lean = D.run_case("lateral_60_loss_tdpa", record="metrics")
    assert sorted(lean.traces) == sorted(METRIC_TRACES)
    for k in METRIC_TRACES:
        assert np.array_equal(full.traces[k], lean.traces[k]), k
    timed = set(D.UNTIMED_METRICS)
    assert D._canon({k: v for k, v in lean.metrics.items() if k not in timed}) == \
        D._canon({k: v for k, v in full.metrics.items() if k not in timed})
    with pytest.raises(ValueError, match="record must be"):
        D.run_case("lateral_60_loss_tdpa", record="traces")


def test_a_missing_digest_file_is_named_and_fails(tmp_path, capsys):
    missing = tmp_path / "nowhere.json"
    assert D.main(["--file", str(missing)]) == 2
    assert f"no stored digests at {missing}" in capsys.readouterr().err
    # an editable install finds the checkout's file from any directory; an installed package, from the checkout's root
    assert D.DEFAULT_FILE.exists()
