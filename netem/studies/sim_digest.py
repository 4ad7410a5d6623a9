"""Digests of the simulator's results, to show that a change to the node path changed no number.

`digest` runs one case of :data:`CASES` (a paper scenario with its delay,
loss, passivity, sensors and plant) through `wavedrive.netem.sim.simulate` and
hashes what it returned: sha256 over every float64 trace array (name and
bytes, in name order) and over the metrics (canonical JSON, floats by
``repr``, so a last-bit change shows). Left out are the only results that
depend on the machine rather than on the arguments: the controller's measured
CPU time (trace ``tE_us``, metrics ``tE_ms``, ``tE_p99_ms``) and the overrun
count; every case runs with ``hold_on_overrun=False`` so a loaded machine
cannot hold a command either.

The digests of the code before an optimisation are stored in
``tests/data/sim_digests.json`` per kernel implementation (compiled and
reference differ in the last bits of the RBFN's arithmetic), with a few
metrics in plain numbers beside each hash so a mismatch can be told from a
last-bit change (`compare`). ``tests/test_sim_digest.py`` checks them.

    python -m wavedrive.netem.studies.sim_digest              # compare with the stored digests
    python -m wavedrive.netem.studies.sim_digest --write      # record them (on the reference code)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np

#: Timing-dependent results, not a function of a run's arguments.
UNTIMED_TRACES = ("tE_us",)
UNTIMED_METRICS = ("tE_ms", "tE_p99_ms", "overruns")

#: name -> (scenario builder, its arguments, simulate's keyword arguments). The paper's scenarios at full
#: length, plus shorter runs through the paths the paper's runs leave out (loss and a passivity strategy,
#: the car's sensors and the estimate, the realistic plant).
CASES: dict[str, tuple[str, dict, dict]] = {
    "longitudinal_15_gev": ("longitudinal", {"speed_kmh": 15.0}, {}),
    "longitudinal_60_gev": ("longitudinal", {"speed_kmh": 60.0}, {}),
    "lateral_60_gev": ("lateral", {"speed_kmh": 60.0}, {}),
    "dlc_100_gev": ("dlc", {"speed_kmh": 100.0}, {}),
    "lateral_60_realistic": ("lateral", {"speed_kmh": 60.0, "duration": 40.0}, {"plant": "realistic"}),
    "lateral_60_loss_tdpa": ("lateral", {"speed_kmh": 60.0, "duration": 20.0},
                             {"loss": "ge:p=0.02,r=0.25", "passivity": "tdpa", "seed": 3}),
    "lateral_60_sensors": ("lateral", {"speed_kmh": 60.0, "duration": 8.0}, {"sensors": "realistic", "seed": 1}),
}

#: Metrics stored in plain numbers beside each digest (the ones the paper's tables report).
SHOWN = ("t1_s", "t2_s", "h1_kmh", "h2_kmh", "l1_m", "l2_m", "cones_hit", "wave_energy_min_J", "lost")

#: The stored digests, in the checkout: beside this module's package when it runs from one (an
#: editable install), else relative to where the command runs (an installed package has no tests/).
_CHECKOUT_FILE = Path(__file__).resolve().parents[2] / "tests" / "data" / "sim_digests.json"
DEFAULT_FILE = _CHECKOUT_FILE if _CHECKOUT_FILE.exists() else Path("tests") / "data" / "sim_digests.json"


def run_case(name: str, **extra):
    """The `SimResult` of case ``name`` (``extra``: more keyword arguments for `simulate`)."""
    from wavedrive.common import scenario as S
    from wavedrive.netem.sim import simulate

    kind, sc_kw, kw = CASES[name]
    sc_kw = dict(sc_kw)
    sc = getattr(S, kind)(sc_kw.pop("speed_kmh"), **sc_kw)
    return simulate(sc, hold_on_overrun=False, **{**kw, **extra})


def _canon(v):
    if isinstance(v, float):  # numpy's float64 too (a subclass)
        v = float(v)
        return repr(v) if math.isfinite(v) else str(v)
    if isinstance(v, (list, tuple)):
        return [_canon(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _canon(x) for k, x in sorted(v.items())}
    if isinstance(v, np.integer):
        return int(v)
    return v


def digest_of(res) -> dict:
    """{"traces": sha256 hex, "metrics": sha256 hex, "shown": {metric: value}} of a `SimResult`."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(res.t, dtype=np.float64).tobytes())
    for k in sorted(res.traces):
        if k in UNTIMED_TRACES:
            continue
        h.update(k.encode())
        h.update(np.ascontiguousarray(res.traces[k], dtype=np.float64).tobytes())
    m = {k: v for k, v in res.metrics.items() if k not in UNTIMED_METRICS}
    mh = hashlib.sha256(json.dumps(_canon(m), sort_keys=True).encode()).hexdigest()
    shown = {k: _canon(m[k]) for k in SHOWN if k in m}
    return {"traces": h.hexdigest(), "metrics": mh, "shown": shown}


def digests(names=None) -> dict:
    """{case: digest_of(run_case(case))} for ``names`` (default: every case)."""
    return {n: digest_of(run_case(n)) for n in (names or CASES)}


def compare(got: dict, want: dict) -> list[str]:
    """What differs between two digests of one case (empty: bit-identical), each line naming the part."""
    out = []
    for part in ("traces", "metrics"):
        if got[part] != want[part]:
            out.append(f"{part} sha256 {got[part][:12]} != stored {want[part][:12]}")
    for k, v in want["shown"].items():
        g = got["shown"].get(k)
        if g != v:
            out.append(f"metric {k}: {g} != stored {v}")
    return out


def host() -> dict:
    """What a run's last bits depend on besides the code: the CPU (numba compiles the kernels
    for it, OpenBLAS picks its kernels by it), the C library and the numerical packages."""
    import platform
    from importlib import metadata

    model = flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key = line.split(":", 1)[0].strip()
            if key == "model name" and not model:
                model = line.split(":", 1)[1].strip()
            elif key == "flags" and not flags:  # the instruction sets (AVX2, AVX-512, FMA...)
                flags = hashlib.sha256(" ".join(sorted(line.split(":", 1)[1].split())).encode()).hexdigest()[:16]
    except OSError:
        pass
    pkgs = {}
    for name in ("numpy", "scipy", "numba", "llvmlite"):
        try:
            pkgs[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pkgs[name] = None
    return {"machine": platform.machine(), "cpu": model or platform.processor(), "cpu_flags": flags,
            "libc": "-".join(platform.libc_ver()), **pkgs}


def compare_shown(got: dict, want: dict, rel: float = 1e-9) -> list[str]:
    """What differs in the stored plain metrics beyond ``rel`` (relative; counts and
    missing values exactly): the check on a host other than the one that recorded."""
    out = []
    for k, v in want["shown"].items():
        g = got["shown"].get(k)
        try:
            a, b = float(g), float(v)
        except (TypeError, ValueError):
            if g != v:
                out.append(f"metric {k}: {g} != stored {v}")
            continue
        if isinstance(v, int) or not (math.isfinite(a) and math.isfinite(b)):
            if not (g == v or (math.isnan(a) and math.isnan(b))):
                out.append(f"metric {k}: {g} != stored {v}")
        elif abs(a - b) > rel * max(abs(a), abs(b), 1.0):
            out.append(f"metric {k}: {g} != stored {v} (beyond {rel:g} relative)")
    return out


def load(path: Path = DEFAULT_FILE) -> dict:
    """The stored digests: {impl: {case: digest}, "host": the `host` that recorded them}."""
    return json.loads(Path(path).read_text())


def main(argv=None) -> int:
    from wavedrive.common import kernels

    ap = argparse.ArgumentParser(prog="python -m wavedrive.netem.studies.sim_digest", description=__doc__.split("\n")[0])
    ap.add_argument("--write", action="store_true", help="record the digests (every implementation) into --file")
    ap.add_argument("--file", type=Path, default=DEFAULT_FILE,
                    help=f"the stored digests (default {DEFAULT_FILE})")
    ap.add_argument("--case", action="append", help="only these cases (default: all)")
    a = ap.parse_args(argv)
    if not a.write and not a.file.exists():
        print(f"sim_digest: no stored digests at {a.file}: run it from the checkout, or name the file with --file",
              file=sys.stderr)
        return 2
    impls = [kernels.Impl.REFERENCE] + ([kernels.Impl.COMPILED] if kernels.available() else [])
    stored = load(a.file) if a.file.exists() else {}
    bad = 0
    for impl in impls:
        with kernels.use(impl):
            got = digests(a.case)
        if a.write:
            stored.setdefault(impl.value, {}).update(got)
            stored["host"] = host()
            continue
        for name, d in got.items():
            want = stored.get(impl.value, {}).get(name)
            diff = ["no stored digest"] if want is None else compare(d, want)
            bad += bool(diff)
            print(f"[{impl.value:>9}] {name:<24} {'identical' if not diff else '; '.join(diff)}")
    if a.write:
        a.file.write_text(json.dumps(stored, indent=1, sort_keys=True) + "\n")
        print(f"wrote {a.file}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
