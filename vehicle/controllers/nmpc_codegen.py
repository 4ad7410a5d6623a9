"""Compiled NMPC problems: CasADi's C code for an NLP, built once per machine and cached.

The NMPC's solvers spend most of a step evaluating the Hessian of the Lagrangian
in CasADi's virtual machine (``wavedrive bench controllers``: ~4 of IPOPT's ~6 ms).
This module turns a solver's functions into C (``Function.generate_dependencies``),
compiles them with the machine's C compiler into a shared library, and returns its
path; ``casadi.nlpsol(name, plugin, path, opts)`` then evaluates them natively.

Cache: ``$WAVEDRIVE_CACHE_DIR`` or ``$XDG_CACHE_HOME/wavedrive`` or
``~/.cache/wavedrive``, subfolder ``nmpc/``; a library is named by the SHA-256 of
its C source, the compiler command and CasADi's version, so a changed model,
preset or option compiles anew and nothing stale is loaded. Processes that need
the same library at once take a file lock: one compiles (5-15 s with gcc -O2 on
this project's machine), the others wait and load it, or, within `without_waiting`,
compile another problem first. Within a process the path
is remembered by the problem's key, so a new controller costs one library load.

Off (the controller then uses CasADi's virtual machine, same problem and results
within the tolerance ``tests/test_baselines.py`` states): when no C compiler is
found (``$CC``, else ``gcc``, else ``cc``), when ``WAVEDRIVE_NMPC_CODEGEN=0``, or
when compiling fails (a warning says why, once per problem).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
import warnings
from collections.abc import Callable
from pathlib import Path

FLAGS = ("-O2", "-fPIC", "-shared")
_memo: dict[str, Path | None] = {}
_no_wait = threading.local()  # .active: inside `without_waiting`, in this thread


def waits() -> bool:
    """Whether `library`, in this thread, waits for a library another process is compiling."""
    return not getattr(_no_wait, "active", False)


class Busy(Exception):
    """Another process holds the library's lock (it is compiling it), and this one asked not to wait
    (`without_waiting`): it may do other work and ask again."""


@contextlib.contextmanager
def without_waiting():
    """Within: `library` raises `Busy` instead of waiting while another process compiles the same library.

    A worker that prepares several problems at once takes one that nobody is compiling
    first (`wavedrive.netem.studies.experiments.prepare_nmpc`; `wavedrive bench nmpc`'s workers
    prepare two), so two workers on a cold cache compile two problems at once instead of one
    after the other."""
    before = getattr(_no_wait, "active", False)
    _no_wait.active = True  # this thread only: another thread's controller still waits
    try:
        yield
    finally:
        _no_wait.active = before


def _lock(f, wait: bool) -> None:
    """An exclusive lock on the open file ``f``; without ``wait``, `Busy` if another process holds it."""
    import fcntl

    try:
        fcntl.flock(f, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise Busy(f"another process is compiling {Path(f.name).stem}") from None


def compiler() -> str | None:
    """The C compiler to use, or None when there is none."""
    for c in (os.environ.get("CC"), "gcc", "cc"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


def enabled() -> bool:
    """Whether compiled NMPC problems are on (a compiler exists and ``WAVEDRIVE_NMPC_CODEGEN`` is not 0/off/false)."""
    if os.environ.get("WAVEDRIVE_NMPC_CODEGEN", "1").strip().lower() in ("0", "off", "false", "no"):
        return False
    return compiler() is not None


def cache_dir() -> Path:
    base = os.environ.get("WAVEDRIVE_CACHE_DIR")
    if not base:
        base = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "wavedrive")
    return Path(base) / "nmpc"


def library(key: str, build: Callable[[], object]) -> Path | None:
    """The compiled library for the problem ``key`` (``build()`` makes its CasADi solver), or None.

    ``key`` must identify the problem completely (model parameters, horizon,
    weights, solver): it is only an in-process shortcut; the file's name comes
    from the generated source itself. Within `without_waiting`, `Busy` while
    another process compiles it (nothing is remembered: ask again).
    """
    if key in _memo:
        return _memo[key]
    try:
        path = _compile(build())
    except (OSError, RuntimeError, subprocess.SubprocessError) as e:
        warnings.warn(f"NMPC: compiling the problem failed ({e}); using CasADi's virtual machine", RuntimeWarning,
                      stacklevel=3)
        path = None
    _memo[key] = path
    return path


def _compile(solver) -> Path:
    import casadi as ca

    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler ($CC, gcc, cc)")
    out_dir = cache_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir, prefix="gen-") as tmp:
        # What Function.generate_dependencies writes (the oracle and the solver's functions of it),
        # but into tmp: generate_dependencies writes into the working directory, and changing that
        # under other threads is not safe.
        gen = ca.CodeGenerator("nmpc.c")
        gen.add(solver.oracle())
        for name in solver.get_function():
            gen.add(solver.get_function(name))
        src = Path(gen.generate(tmp + os.sep))
        code = src.read_bytes()
        cmd_id = " ".join((os.path.basename(cc),) + FLAGS)
        digest = hashlib.sha256(code + b"\0" + cmd_id.encode() + b"\0" + ca.__version__.encode()).hexdigest()[:20]
        lib = out_dir / f"nmpc-{digest}.so"
        if lib.exists():
            return lib
        with open(out_dir / f"nmpc-{digest}.lock", "w") as lock:
            _lock(lock, waits())  # another process may be compiling the same library
            if lib.exists():
                return lib
            built = Path(tmp) / "nmpc.so"
            r = subprocess.run([cc, *FLAGS, str(src), "-o", str(built)], capture_output=True, text=True)
            if r.returncode != 0:
                raise RuntimeError(f"{cmd_id} exited {r.returncode}: {r.stderr.strip()[-400:]}")
            os.replace(built, lib)
        return lib
