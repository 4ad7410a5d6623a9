"""Where a study's runs execute: processes on this machine, or a Dask cluster.

Every study (``experiment sweep``, ``tables``, ``passivity``) hands its runs to a
:class:`concurrent.futures.Executor` opened from one option::

    --executor local        processes on this machine, one per core (the default)
    --executor local:N      N processes on this machine
    --executor dask://HOST:PORT
                            the workers of a Dask distributed scheduler
                            (``pip install 'wavedrive[cluster]'`` here and on every
                            worker; each worker imports wavedrive itself)

Local processes are started with ``spawn`` (a fresh interpreter: no state, RNG or
thread inherited from the parent). A Dask worker's processes are its own (the
nanny spawns them by default); the runs are submitted through
``Client(...).get_executor(pure=False)`` so that two equal runs are never merged
into one. A run's result must depend only on its arguments (explicit seeds, no
wall-clock decisions), never on which executor or worker ran it:
``tests/test_sweep.py`` compares a sweep's table from both.

:func:`run_unordered` keeps a bounded number of runs in flight (enough to keep
every worker busy), so a 10,000-run study does not queue 10,000 futures, the
submission order (longest first, see :func:`longest_first`) is the order in which
the workers start them, and Ctrl-C cancels what has not started.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

LOCAL_HELP = "local[:N] (processes on this machine; default N = cores) or dask://HOST:PORT (a Dask scheduler)"


class ExecutorSpecError(ValueError):
    """An ``--executor`` value that is not ``local``, ``local:N`` or ``dask://HOST:PORT``."""


@dataclass(frozen=True)
class ExecutorSpec:
    """Which executor: ``kind`` local (``workers`` processes) or dask (scheduler at ``address``, tcp)."""

    kind: Literal["local", "dask"]
    workers: int = 1
    address: str = ""

    def describe(self) -> str:
        return f"{self.workers} local process(es)" if self.kind == "local" else f"the Dask scheduler at {self.address}"


_DASK = re.compile(r"^dask://(?P<host>\[[0-9a-fA-F:.]+\]|[A-Za-z0-9_.-]+):(?P<port>[0-9]{1,5})$")


def parse_executor(text: str, default_workers: int | None = None) -> ExecutorSpec:
    """Parse ``local``, ``local:N`` or ``dask://HOST:PORT``; :class:`ExecutorSpecError` names what was wrong."""
    s = (text or "").strip()
    if s == "local" or s.startswith("local:"):
        n_text = s.partition(":")[2]
        if not n_text:
            return ExecutorSpec("local", max(1, default_workers or os.cpu_count() or 1))
        try:
            n = int(n_text)
        except ValueError:
            raise ExecutorSpecError(f"--executor {s!r}: N in local:N must be a whole number of processes, got {n_text!r}") from None
        if n < 1:
            raise ExecutorSpecError(f"--executor {s!r}: local:N needs N >= 1 processes, got {n}")
        return ExecutorSpec("local", n)
    m = _DASK.match(s)
    if m:
        port = int(m["port"])
        if not 0 < port < 65536:
            raise ExecutorSpecError(f"--executor {s!r}: port must be in 1..65535, got {port}")
        return ExecutorSpec("dask", address=f"tcp://{m['host']}:{port}")
    raise ExecutorSpecError(f"--executor {s!r}: expected {LOCAL_HELP}")


def _run_initializer(fn: Callable[[], None] | None) -> None:
    if fn is not None:
        fn()


@contextmanager
def open_executor(spec: ExecutorSpec, initializer: Callable[[], None] | None = None,
                  timeout_s: float = 30.0) -> Iterator[tuple[cf.Executor, int]]:
    """Open the executor; yield (executor, number of workers to keep busy), shut it down on exit.

    ``initializer``: a module-level function each worker runs once before its first
    run (local: the pool's initializer; Dask: ``Client.run`` on every worker present
    when the client connects). ``timeout_s``: how long to wait for a Dask scheduler.
    """
    if spec.kind == "local":
        ex = cf.ProcessPoolExecutor(max_workers=spec.workers, mp_context=mp.get_context("spawn"),
                                    initializer=_run_initializer, initargs=(initializer,))
        try:
            yield ex, spec.workers
        finally:
            ex.shutdown(wait=True, cancel_futures=True)
        return
    try:
        from distributed import Client
    except ImportError:
        raise ExecutorSpecError("--executor dask://...: the Dask client is not installed; pip install 'wavedrive[cluster]'") from None
    try:
        client = Client(spec.address, timeout=timeout_s, set_as_default=False)
    except OSError as e:
        raise ExecutorSpecError(f"--executor: cannot reach the Dask scheduler at {spec.address}: {e}") from None
    try:
        if initializer is not None:
            client.run(initializer)
        n = max(1, sum(int(w.get("nthreads", 1)) for w in client.scheduler_info(n_workers=-1)["workers"].values()))
        ex = client.get_executor(pure=False)
        try:
            yield ex, n
        finally:
            ex.shutdown(wait=True)
    finally:
        client.close()


#: CPU time of one simulated 20 ms period [µs] on this project's 2-core machine, the controller's step
#: aside: the composed simulator (60 km/h lane change, least of 3 runs: RBFN 115, PID 109, MPC 222,
#: direct teleoperation 91 µs a period).
SIM_PERIOD_US = 108.0
#: The controller's share of a period [µs] (the runs above; NMPC: its median step in `wavedrive bench
#: controllers --controllers nmpc,nmpc-ipopt,nmpc-sqp`, compiled to C: Newton 280-401, IPOPT 1471-1597,
#: SQP 563-814 µs); direct teleoperation has no controller, wave channel or trajectory module.
CONTROLLER_US = {"rbfn": 7.0, "pid": 1.0, "lqr": 3.0, "mpc": 114.0, "nmpc": 350.0, "nmpc-ipopt": 1500.0,
                 "nmpc-sqp": 600.0, "direct": -17.0}


def run_cost(controller: str, duration_s: float) -> float:
    """Expected wall time of one simulator run [µs]: its periods times the simulator's and the
    controller's cost per period. Studies order their runs by it (longest first) and estimate
    their time left from it."""
    return duration_s / 0.02 * (SIM_PERIOD_US + CONTROLLER_US.get(controller, CONTROLLER_US["rbfn"]))


def longest_first(items: Sequence[Any], cost: Callable[[Any], float]) -> list[int]:
    """Indices of ``items``, most expensive first (stable among equals): the pool then drains evenly."""
    return sorted(range(len(items)), key=lambda i: -cost(items[i]))


def run_unordered(executor: cf.Executor, fn: Callable[[Any], Any], items: Iterable[Any],
                  in_flight: int) -> Iterator[tuple[int, Any]]:
    """Submit ``fn(item)`` in the items' order, at most ``in_flight`` at once; yield (index, result) as they finish.

    An exception in a run is raised here (with the item's index in the message's
    context); the runs not yet started are cancelled.
    """
    it = iter(enumerate(items))
    pending: dict[cf.Future, int] = {}

    def top_up() -> None:
        while len(pending) < max(1, in_flight):
            try:
                i, item = next(it)
            except StopIteration:
                return
            pending[executor.submit(fn, item)] = i

    top_up()
    try:
        while pending:
            done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for fut in done:
                i = pending.pop(fut)
                try:
                    res = fut.result()
                except Exception as e:
                    raise RuntimeError(f"run {i} failed: {type(e).__name__}: {e}") from e
                yield i, res
            top_up()
    finally:
        for fut in pending:
            fut.cancel()


def run_study(spec: ExecutorSpec, fn: Callable[[Any], Any], items: Sequence[Any],
              initializer: Callable[[], None] | None = None,
              progress: Callable[[int, Any], None] | None = None) -> list[Any]:
    """``fn`` over ``items`` on the executor ``spec`` opens (`open_executor` with
    ``initializer``, `run_unordered` with two runs in flight per worker); calls
    ``progress(i, result)`` (i counted from 1) as each finishes and returns the results
    in the order they finished. Raises `ExecutorSpecError` when the executor cannot open."""
    results: list[Any] = []
    with open_executor(spec, initializer=initializer) as (ex, width):
        for i, (_, r) in enumerate(run_unordered(ex, fn, items, in_flight=2 * width), 1):
            results.append(r)
            if progress is not None:
                progress(i, r)
    return results


def study_setup(out: str, executor: str) -> tuple[Path, ExecutorSpec]:
    """A study's output directory (created) and its executor (`parse_executor`);
    `ExecutorSpecError` naming what was wrong with either."""
    spec = parse_executor(executor)
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ExecutorSpecError(f"cannot create {str(path)!r}: {e.strerror or e}") from None
    return path, spec


def add_executor_argument(p, default: str = "local") -> None:
    """The ``--executor`` option every study takes."""
    p.add_argument("--executor", default=default, metavar="SPEC",
                   help=f"where the runs execute: {LOCAL_HELP} (default {default})")
