"""`wavedrive bench compile`: the simulator's period with its Python compiled by Cython, against the same source interpreted.

A probe of one route to a faster composed simulator (`wavedrive bench sim`'s target):
compile, unchanged, the modules a simulated period runs (`PERIOD_MODULES`: the live
nodes, the link, the bus, the plant's and the controller's Python around their numba
kernels) with Cython in pure-Python mode, without type declarations
(``annotation_typing=False``: the annotations are not all exact, and with them on Cython
would check every one at run time; ``binding=False`` unless ``--binding``). Two copies
of the installed package are made in a temporary directory, one of them compiled in
place; `wavedrive bench sim --json` then runs from each in turn (``PYTHONPATH``),
``--rounds`` times, interleaved, so both see the same load. It prints each copy's least
CPU µs a simulated period and the ratio (compiled over interpreted: below 1 is faster).

Cython is not a dependency of the project: ``pip install cython`` first (the build
takes 2-3 minutes on two cores and needs a C compiler). A compiled module keeps the
source's behaviour (the same Python objects and calls); what it removes is the
interpreter's dispatch, and what it gives up is CPython 3.11's specialising interpreter
(its inline caches of attribute look-ups and calls). The probe measures which weighs more.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: The modules whose Python a simulated period runs (`wavedrive bench sim --profile`'s
#: components), relative to the package.
PERIOD_MODULES = (
    "common/plant.py", "vehicle/backend.py", "vehicle/controllers/base.py", "vehicle/controllers/rbfn.py",
    "common/rbfn.py", "vehicle/trajectory.py", "common/wave.py", "common/passivity.py", "vehicle/core.py",
    "vehicle/process.py", "vehicle/modes.py", "vehicle/safety.py", "operator/process.py", "operator/core.py",
    "operator/safety.py", "common/driver.py", "netem/core.py", "netem/world.py", "common/delay.py",
    "common/loss.py", "common/runtime/bus.py", "common/runtime/wire.py", "common/runtime/clocksync.py",
    "common/stats.py", "common/scenario.py", "netem/sim.py",
)
#: Modules a period runs that are left as they are, and why.
NOT_COMPILED = {"common/kernels.py": "its kernels are numba's to compile (numba cannot compile a Cython function)"}
PARTS = ("common", "vehicle", "operator", "netem")

_BUILD = """
import sys
from setuptools import setup, Extension
from Cython.Build import cythonize
binding = sys.argv[1] == "binding"
mods = sys.argv[2:]
sys.argv[1:] = ["build_ext", "--inplace", "-j", "2"]
exts = [Extension("wavedrive." + m[:-3].replace("/", "."), ["wavedrive/" + m]) for m in mods]
setup(name="wavedrive-compile-probe", ext_modules=cythonize(exts, nthreads=2, quiet=True, compiler_directives={
    "language_level": 3, "annotation_typing": False, "binding": binding}))
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--rounds", type=int, default=3, help="interleaved `bench sim` runs of each copy (default 3)")
    p.add_argument("--repeat", type=int, default=3, help="`bench sim --repeat` of each run (default 3)")
    p.add_argument("--binding", action="store_true", help="compile with Cython's binding=True (functions as full "
                                                          "Python function objects; off by default, the faster)")
    p.add_argument("--keep", metavar="DIR", default=None, help="build in DIR and keep it (default: a temporary directory)")


def package_root() -> Path:
    """The directory holding the installed package's four parts (common/, vehicle/, operator/, netem/)."""
    import wavedrive.common

    return Path(wavedrive.common.__file__).resolve().parent.parent


def copy_package(dst: Path) -> None:
    """The package's source as a regular package ``dst/wavedrive`` (no caches, no compiled modules)."""
    root = package_root()
    pkg = dst / "wavedrive"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    ignore = shutil.ignore_patterns("__pycache__", "*.so", "*.c")
    for part in PARTS:
        shutil.copytree(root / part, pkg / part, ignore=ignore)


def build(dst: Path, binding: bool = False) -> float:
    """Compile `PERIOD_MODULES` in ``dst/wavedrive`` in place; the build's wall time [s]."""
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", _BUILD, "binding" if binding else "-", *PERIOD_MODULES], cwd=dst,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"the Cython build failed (exit {r.returncode}):\n{r.stderr[-3000:]}")
    return time.perf_counter() - t0


def loaded_from(path: Path) -> dict[str, str]:
    """Which file each of `PERIOD_MODULES` loads from with ``path`` first on the import path."""
    names = ["wavedrive." + m[:-3].replace("/", ".") for m in PERIOD_MODULES]
    code = ("import importlib, json, sys; print(json.dumps({n: importlib.import_module(n).__file__ "
            "for n in sys.argv[1:]}))")
    r = subprocess.run([sys.executable, "-c", code, *names], env={**os.environ, "PYTHONPATH": str(path)},
                       capture_output=True, text=True, check=True)
    return json.loads(r.stdout)


def bench_sim(path: Path, repeat: int) -> dict:
    r = subprocess.run([sys.executable, "-m", "wavedrive.netem.studies.bench_sim", "--json", "--repeat", str(repeat)],
                       env={**os.environ, "PYTHONPATH": str(path)}, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"bench sim from {path} failed (exit {r.returncode}):\n{r.stderr[-3000:]}")
    return json.loads(r.stdout)


def run(args: argparse.Namespace) -> int:
    name = "wavedrive bench compile"
    if args.rounds < 1 or args.repeat < 1:
        print(f"{name}: --rounds and --repeat must be >= 1, got {args.rounds} and {args.repeat}", file=sys.stderr)
        return 2
    try:
        import Cython
    except ImportError:
        print(f"{name}: needs Cython, which is not a dependency of the project: pip install cython", file=sys.stderr)
        return 2
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="wavedrive-compile-"))
    try:
        if args.keep and work.exists() and any(work.iterdir()):
            print(f"{name}: --keep {work} is not empty", file=sys.stderr)
            return 2
        plain, compiled = work / "interpreted", work / "compiled"
        copy_package(plain)
        copy_package(compiled)
        print(f"{name}: compiling {len(PERIOD_MODULES)} modules with Cython {Cython.__version__} ...",
              file=sys.stderr, flush=True)
        build_s = build(compiled, args.binding)
        where = loaded_from(compiled)
        not_compiled = sorted(n for n, f in where.items() if not f.endswith(".so"))
        if not_compiled:
            print(f"{name}: these modules did not load compiled: {not_compiled}", file=sys.stderr)
            return 1
        if any(f.endswith(".so") for f in loaded_from(plain).values()):
            print(f"{name}: the interpreted copy loads compiled modules", file=sys.stderr)
            return 1
        rows: dict[str, list[float]] = {"compiled": [], "interpreted": []}
        for i in range(args.rounds):
            for label, path in (("compiled", compiled), ("interpreted", plain)):
                rows[label].append(bench_sim(path, args.repeat)["period_cpu_us_best"])
                print(f"{name}: round {i + 1}/{args.rounds} {label}: {rows[label][-1]:.1f} us a period",
                      file=sys.stderr, flush=True)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    best = {k: min(v) for k, v in rows.items()}
    out = {"cython": Cython.__version__, "python": sys.version.split()[0], "modules": len(PERIOD_MODULES),
           "binding": args.binding,
           "build_s": build_s, "period_cpu_us_best": rows, "best": best,
           "compiled_over_interpreted": best["compiled"] / best["interpreted"]}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{len(PERIOD_MODULES)} modules compiled by Cython {out['cython']} in {build_s:.0f} s (Python {out['python']})")
        for k, v in rows.items():
            print(f"{k:>12}: least CPU a period {best[k]:6.1f} us  (runs: {', '.join(f'{x:.1f}' for x in v)})")
        print(f"compiled / interpreted: {out['compiled_over_interpreted']:.2f}")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
