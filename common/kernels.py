"""Compiled kernels of the hot paths: the plant's RK4 period, the RBFN step and the state estimator's EKF.

Each kernel is the compiled twin of a reference implementation that stays
in its own module (and is what the equality test compares against):

- :func:`plant_step`: one control period of :class:`~wavedrive.common.plant.Plant`
  (command saturation, the disturbance terms, ``n`` classic RK4 substeps of the
  3-DOF single-track model with the Pacejka tyres, the standstill and
  no-reversing rules), with its derivative :func:`plant_derivative`.
- :func:`rbfn_step`: one step of
  :class:`~wavedrive.vehicle.controllers.rbfn.RbfnController` (tracking errors,
  Gaussian activations of both networks, the control laws and the Euler weight
  updates, anti-windup, the non-finite guards), weights updated in place.
- :func:`ekf_predict`, :func:`ekf_update1`, :func:`ekf_finite`: the
  prediction, the scalar Joseph-form update and the finiteness check of
  :class:`~wavedrive.common.estimator.StateEstimator`, which a late pose
  replays for every reading since it. Their 7 x 7 products are summed in index
  order, not by BLAS: on the estimator bench's runs the estimates differ from
  the reference by at most 2.2e-16 (``tests/test_kernels.py``), and the three
  compile in 1.6 s instead of 6.6 s with ``np.dot``. The pose update (2 or 3
  rows, a matrix inverse) stays numpy: compiled with numba's LAPACK it added
  5 s of compilation.

The plant's kernels do the reference's operations in the same order with IEEE
semantics (no fast-math, the same libm functions): on the machine they were
written on they equal it bit for bit. The RBFN kernel allocates nothing and
calls no BLAS (its sums run in index order, so its result does not depend on
which BLAS kernel the CPU selects), and it factorises each Gaussian over its
grid's levels: one exponential per level instead of one per center (22 instead
of 106 for the paper's grids; see the RBFN section below). Its step took 2.0–2.9
µs against 3.6 µs before the change (``wavedrive bench sim``, its
``rbfn_step_us_median``, three interleaved invocations each). Its rounding differs
from the reference's exponential of a sum; ``tests/test_kernels.py`` holds every
kernel to 1e-9 (measured: within 2e-12 over the paper's two 60 km/h runs).

Why numba and not CasADi-generated C: at this size the cost is the call, not
the arithmetic. Measured by ``wavedrive bench sim --casadi`` (one function of a
16-vector to a 9-vector, the plant period's shape, called from Python): a
CasADi ``Function`` 26-33 µs per call; the same function generated to C,
compiled with gcc and loaded with ``casadi.external`` 26 µs (CasADi's argument
conversion dominates); that C called through ctypes 3.1-3.3 µs; the same
function under numba 0.42 µs, and the whole compiled plant period (eight
tyre-model evaluations) 1.5-1.6 µs. Generated C would also need a C compiler
on the car; numba's wheel carries its own LLVM.

Selection (:class:`Impl`): every :class:`Plant` and :class:`RbfnController`
takes ``impl=`` at construction; ``None`` means the process default, which is
``WAVEDRIVE_KERNELS`` (``auto``: compiled when numba can run here, else the
reference; ``compiled``: required, an error otherwise; ``reference``) unless
:func:`use` overrides it. numba refuses to start where executable memory is
forbidden (systemd ``MemoryDenyWriteExecute=yes``, SELinux ``deny_execmem``);
:data:`JIT_ERROR` then says why and ``auto`` falls back to the reference.

Compilation is lazy and once per process: :func:`ready` (called through
:func:`resolve` by the constructors) compiles, or loads from numba's on-disk cache, the declared
signatures and then forbids further compilation, so no control period ever
waits for the compiler and a call with other argument types (an int state, say)
is converted to the declared one instead of compiling a new specialisation.
The cache is where numba puts it: ``$NUMBA_CACHE_DIR`` when set, else the
``__pycache__`` beside this file when writable (a checkout, an editable or a
user-writable install), else the user's cache directory
(``$XDG_CACHE_HOME/numba`` or ``~/.cache/numba``: a read-only site-packages, a
service with ``ProtectSystem=strict`` whose ``$HOME`` is its state directory).
Where none is writable the kernels are compiled in memory each start
(:data:`CACHE_ERROR` says so). Entries are keyed by a hash of this file's
contents, the numba version and the CPU, and every file is written under a
unique temporary name and renamed into place, so two processes compiling at
once both succeed and leave a valid cache (tested). Start-up in a fresh
process (``wavedrive bench sim --compile-time``, load average 5): cold 5.5 s (5.2 s
of it compiling), warm 0.8 s (0.3 s ``import numba``, 0.4 s loading the cache).

This module is pure numerics plus the selection above: it imports nothing
from wavedrive, reads no clock and does no I/O beyond numba's cache.
"""

from __future__ import annotations

import contextlib
import enum
import math
import os

import numpy as np

try:
    import numba
except (ImportError, OSError) as exc:  # no numba, or no executable memory (numba checks at import)
    numba = None
    #: Why the compiled kernels cannot run in this process (None: they can).
    JIT_ERROR: str | None = f"{type(exc).__name__}: {exc}"
else:
    JIT_ERROR = None

#: Why the kernels are not cached on disk in this process (None: they are, or numba is unavailable).
CACHE_ERROR: str | None = None

ENV = "WAVEDRIVE_KERNELS"


class Impl(enum.Enum):
    """Which implementation a Plant or RbfnController runs."""

    COMPILED = "compiled"
    REFERENCE = "reference"


def _parse_env(value: str | None) -> Impl | None:
    """The default named by WAVEDRIVE_KERNELS (None: auto)."""
    if value is None or value.strip().lower() in ("", "auto"):
        return None
    try:
        return Impl(value.strip().lower())
    except ValueError:
        raise ValueError(f"environment variable {ENV}={value!r}: expected one of auto, compiled, reference") from None


_default: Impl | None = _parse_env(os.environ.get(ENV))


def available() -> bool:
    """Whether the compiled kernels can run in this process."""
    return JIT_ERROR is None


def resolve(impl: Impl | None = None) -> Impl:
    """The implementation to use for ``impl`` (None: the process default); COMPILED kernels are made ready.

    Auto (no choice anywhere) takes COMPILED where it can run and compile,
    else REFERENCE (:data:`JIT_ERROR` then says why). An explicit COMPILED
    (argument or WAVEDRIVE_KERNELS=compiled) that cannot run raises
    RuntimeError with the reason.
    """
    global JIT_ERROR
    if impl is None:
        impl = _default
        if impl is None:
            if JIT_ERROR is None:
                try:
                    ready()
                    return Impl.COMPILED
                except Exception as e:  # a broken toolchain or cache must not stop the car: run the reference
                    JIT_ERROR = f"compilation failed: {type(e).__name__}: {e}"
            return Impl.REFERENCE
    if not isinstance(impl, Impl):
        raise TypeError(f"impl must be a wavedrive.common.kernels.Impl or None, got {impl!r}")
    if impl is Impl.COMPILED:
        if JIT_ERROR is not None:
            raise RuntimeError(f"compiled kernels unavailable ({JIT_ERROR}); "
                               f"set {ENV}=reference or auto to run the reference implementation")
        ready()
    return impl


@contextlib.contextmanager
def use(impl: Impl | None):
    """Make ``impl`` the process default while the block runs (None: back to auto).

    For code that builds its own Plant and controller (``simulate``): the
    benchmark's same-run baseline and the equality test.
    """
    global _default
    if impl is not None and not isinstance(impl, Impl):
        raise TypeError(f"impl must be a wavedrive.common.kernels.Impl or None, got {impl!r}")
    old = _default
    _default = impl
    try:
        yield
    finally:
        _default = old


def _kernel(signature: str):
    """numba.njit with the on-disk cache; the plain function where numba cannot run."""

    def wrap(fn):
        global CACHE_ERROR
        if numba is None:
            return fn
        try:
            disp = numba.njit(cache=True)(fn)
        except RuntimeError as e:  # numba found no writable cache location
            CACHE_ERROR = str(e)
            disp = numba.njit(cache=False)(fn)
        _SIGNATURES.append((disp, signature))
        return disp

    return wrap


_SIGNATURES: list = []
_status: dict[str, str] | None = None


def ready() -> dict[str, str]:
    """Compile (or load from the cache) every kernel once; returns name -> "cache" | "compiled".

    Idempotent (:func:`resolve` calls it). Afterwards no kernel compiles again in this process.
    """
    global _status
    if JIT_ERROR is not None:
        raise RuntimeError(f"compiled kernels unavailable: {JIT_ERROR}")
    if _status is None:
        status = {}
        for disp, sig in _SIGNATURES:
            disp.compile(sig)
            disp.disable_compile()
            status[disp.py_func.__name__] = "cache" if sum(disp.stats.cache_hits.values()) else "compiled"
        _status = status
    return dict(_status)


# --------------------------------------------------------------------------- plant
# Layout of the plant's constant vector k (float64[20]); built by Plant from its VehicleParams.
# Slip-model constants as in Plant._c, then the actuator limits and the RK4 substep.
(K_M, K_IZ, K_LF, K_LR, K_BF, K_C, K_DF, K_E, K_BR, K_DR, K_AERO, K_ROLL, K_MG, K_STEER, K_DDMAX, K_VMIN,
 K_FMIN, K_FMAX, K_DMAX, K_SUBSTEP) = range(20)
PLANT_K_SIZE = 20
V_EPS = 0.05  # m/s, as common/plant.py


@_kernel("UniTuple(float64, 7)(float64, float64, float64, float64, float64, float64, float64,"
         " float64, float64, float64, float64, float64[::1])")
def plant_derivative(psi, vx, vy, r, delta, F, delta_c, roll, gx, gy, wind, k):
    """d(state)/dt, the twin of ``Plant._deriv``: (Ẋ, Ẏ, ψ̇, v̇x, v̇y, ṙ, δ̇) in SI units.

    F [N], delta_c [rad] already saturated; roll, gx, gy [N] the per-period
    disturbance terms (rolling factor, gravity along x and y); wind [m/s]; k the
    plant's constant vector (K_* layout above).
    """
    m = k[K_M]
    lf = k[K_LF]
    lr = k[K_LR]
    C = k[K_C]
    E = k[K_E]
    vmin = k[K_VMIN]
    ddmax = k[K_DDMAX]
    vden = vx if vx > vmin else vmin
    Ba = k[K_BF] * (delta - math.atan2(vy + lf * r, vden))
    Fyf = k[K_DF] * math.sin(C * math.atan(Ba - E * (Ba - math.atan(Ba))))
    Ba = k[K_BR] * -math.atan2(vy - lr * r, vden)
    Fyr = k[K_DR] * math.sin(C * math.atan(Ba - E * (Ba - math.atan(Ba))))
    cd = math.cos(delta)
    sd = math.sin(delta)
    vrel = vx + wind
    F_res = roll * math.tanh(vx / V_EPS) + k[K_AERO] * vrel * abs(vrel) + gx
    half = 0.5 * F
    lat_f = Fyf * cd + half * sd
    ddelta = k[K_STEER] * (delta_c - delta)
    if ddelta > ddmax:
        ddelta = ddmax
    elif ddelta < -ddmax:
        ddelta = -ddmax
    cpsi = math.cos(psi)
    spsi = math.sin(psi)
    return (vx * cpsi - vy * spsi, vx * spsi + vy * cpsi, r,
            (half * (1.0 + cd) - Fyf * sd - F_res) / m + vy * r,
            (lat_f + Fyr - gy) / m - vx * r,
            (lf * lat_f - lr * Fyr) / k[K_IZ],
            ddelta)


def _inline(fn):
    """A helper compiled into its callers (their cache entries carry it)."""
    return fn if numba is None else numba.njit(inline="always")(fn)


@_inline
def _clip(x, lo, hi):
    """min(max(x, lo), hi) with Python's min/max semantics (the first argument wins ties)."""
    if lo > x:
        x = lo
    if hi < x:
        x = hi
    return x


@_kernel("UniTuple(float64, 9)(UniTuple(float64, 7), float64, float64, float64, float64, float64, float64,"
         " float64[::1])")
def plant_step(s, F_cmd, delta_cmd, slope, bank, wind, dt, k):
    """One control period of ``Plant.step``: the new state (7) then the applied (F, delta_c).

    s: (X, Y, psi, vx, vy, r, delta); F_cmd [N], delta_cmd [rad]: the command
    (non-finite values become 0); slope, bank [rad], wind [m/s]: the
    environment; dt [s]: the period, integrated in ceil(dt / substep) RK4 steps.
    """
    if not math.isfinite(dt):
        raise ValueError("Plant.step: dt must be finite")
    F = F_cmd if math.isfinite(F_cmd) else 0.0
    dc = delta_cmd if math.isfinite(delta_cmd) else 0.0
    F = _clip(F, k[K_FMIN], k[K_FMAX])
    dc = _clip(dc, -k[K_DMAX], k[K_DMAX])
    n = max(1, int(math.ceil(dt / k[K_SUBSTEP] - 1e-9)))
    h = dt / n
    h2 = 0.5 * h
    h6 = h / 6.0
    roll = k[K_ROLL] * math.cos(slope)
    gx = k[K_MG] * math.sin(slope)
    gy = k[K_MG] * math.sin(bank)
    w = wind
    X, Y, psi, vx, vy, r, d = s
    if vx <= 0.0 and F <= 0.0 and abs(vy) < 1e-3 and abs(r) < 1e-3:
        # Standstill with the brakes on: only the steering moves (see Plant.step).
        ks = k[K_STEER]
        ddmax = k[K_DDMAX]
        for _ in range(n):
            d += h * _clip(ks * (dc - d), -ddmax, ddmax)
        return (X, Y, psi, 0.0, 0.0, 0.0, d, F, dc)
    for _ in range(n):
        a1, b1, c1, d1, e1, f1, g1 = plant_derivative(psi, vx, vy, r, d, F, dc, roll, gx, gy, w, k)
        a2, b2, c2, d2, e2, f2, g2 = plant_derivative(psi + h2 * c1, vx + h2 * d1, vy + h2 * e1, r + h2 * f1,
                                                      d + h2 * g1, F, dc, roll, gx, gy, w, k)
        a3, b3, c3, d3, e3, f3, g3 = plant_derivative(psi + h2 * c2, vx + h2 * d2, vy + h2 * e2, r + h2 * f2,
                                                      d + h2 * g2, F, dc, roll, gx, gy, w, k)
        a4, b4, c4, d4, e4, f4, g4 = plant_derivative(psi + h * c3, vx + h * d3, vy + h * e3, r + h * f3,
                                                      d + h * g3, F, dc, roll, gx, gy, w, k)
        X += h6 * (a1 + 2.0 * (a2 + a3) + a4)
        Y += h6 * (b1 + 2.0 * (b2 + b3) + b4)
        psi += h6 * (c1 + 2.0 * (c2 + c3) + c4)
        vx += h6 * (d1 + 2.0 * (d2 + d3) + d4)
        vy += h6 * (e1 + 2.0 * (e2 + e3) + e4)
        r += h6 * (f1 + 2.0 * (f2 + f3) + f4)
        d += h6 * (g1 + 2.0 * (g2 + g3) + g4)
    if vx < 0.0 and F <= 0.0:
        vx = 0.0
    return (X, Y, psi, vx, vy, r, d, F, dc)


# --------------------------------------------------------------------------- RBFN
# The controller's data travel as one float64 vector: numba's dispatch cost grows with every
# array argument, and at this size the call is a large part of a step. Layout: the constants
# below (R_*: 25 values, the three sizes n1, n2, n_v, the grids' levels per dimension), then
# levels1 (the first grid's levels, dimension by dimension), box1 (3 x 2), levels2, box2 (3 x 4),
# P2LD (n_v x 4), each row-major (a box's rows are lo, hi and -1/b² per dimension), and last the
# step's scratch: h1 (n1), h2 (n2) and one exponential per level (written by every step, so a
# tables vector belongs to one controller, stepped from one thread).
#
# A grid is the tensor product of its levels (RBFGrid: numpy's meshgrid, "ij" order, the last
# dimension fastest), so a Gaussian factorises: h_j = Π_d exp(-(c_jd - z_d)² / b_d²). The kernel
# takes one exponential per level (10 and 12 for the paper's 5 x 5 and 3⁴ grids, not 25 and 81)
# and the products, in dimension order. The reference (RBFGrid.activations) takes the exponential
# of the sum: the same function, rounded differently (~1e-16 relative per activation).
(R_M, R_KP1, R_KD1, R_GAMMA, R_DT, R_PB0, R_PB1, R_FMAX, R_FMIN, R_DMAX, R_DP0, R_DP1,
 R_K0, R_K1, R_K2, R_K3, R_ETA, R_VMIN, R_VSTEP, R_FFH, R_CF, R_CR, R_LF, R_LR, R_IZ,
 R_N1, R_N2, R_NV, R_L10, R_L11, R_L20, R_L21, R_L22, R_L23) = range(34)
RBFN_K_SIZE = 34

#: rbfn_step's status: a normal step; inputs not finite (nothing changed, coast);
#: outputs not finite (weights reset to zero, coast).
RBFN_OK, RBFN_SKIPPED, RBFN_RESET = 0, 1, 2


def rbfn_tables(constants, levels1, box1, levels2, box2, p2ld) -> np.ndarray:
    """Pack the controller's data into rbfn_step's ``tables`` vector (layout above), scratch zeroed.

    constants: the R_M..R_IZ values (25, in order); levels1 (2 sequences), levels2 (4):
    each grid's levels per dimension (its centers are their tensor product, the last
    dimension fastest); box1 (3, 2), box2 (3, 4): lo, hi, -1/b²; p2ld (n_v, 4): P2 L D
    on the speed grid.
    """
    lv1 = [np.asarray(x, dtype=np.float64).ravel() for x in levels1]
    lv2 = [np.asarray(x, dtype=np.float64).ravel() for x in levels2]
    parts = [np.asarray(a, dtype=np.float64) for a in (box1, box2, p2ld)]
    if (len(lv1) != 2 or len(lv2) != 4 or min(len(x) for x in lv1 + lv2) < 1
            or [a.shape[1:] for a in parts] != [(2,), (4,), (4,)] or parts[0].shape[0] != 3 or parts[1].shape[0] != 3):
        raise ValueError(f"rbfn_tables: expected 2 and 4 non-empty level sequences, box shapes (3, 2), (3, 4) "
                         f"and p2ld (n_v, 4); got {len(lv1)} and {len(lv2)} levels, "
                         f"{[a.shape for a in parts]}")
    head = np.asarray(constants, dtype=np.float64)
    if head.shape != (R_N1,):
        raise ValueError(f"rbfn_tables: expected {R_N1} constants, got shape {head.shape}")
    n1 = math.prod(len(x) for x in lv1)
    n2 = math.prod(len(x) for x in lv2)
    counts = [len(x) for x in lv1 + lv2]
    sizes = np.array([n1, n2, parts[2].shape[0], *counts], dtype=np.float64)
    scratch = np.zeros(n1 + n2 + sum(counts))
    return np.concatenate([head, sizes, *lv1, parts[0].ravel(), *lv2, parts[1].ravel(), parts[2].ravel(), scratch])


@_inline
def _level_exps(k, lv, n, z, nb, out):
    """k[out + i] = exp(-(level_i - z)² / b²) for the n levels at k[lv:] (nb = -1/b²)."""
    for i in range(n):
        a = k[lv + i] - z
        k[out + i] = math.exp(a * a * nb)


@_kernel("Tuple((int64, float64, float64, float64, float64, float64, boolean, boolean))("
         "float64, float64, float64, float64, float64, float64, float64,"
         " float64, float64, float64, float64, float64, float64, float64, float64, float64,"
         " float64[::1], float64[::1], float64[::1])")
def rbfn_step(X, Y, psi, vx, vy, r, delta, X_d, Y_d, psi_d, v_xd, v_yd, r_d, a_xd, a_yd, rdot_d, W1, w2, k):
    """One step of ``RbfnController.step``: (status, F, delta_c, f̂, ĝ_y, ĝ_ψ, sat_F, sat_d).

    Inputs: the measurement (X, Y [m], psi [rad], vx, vy [m/s], r [rad/s],
    delta [rad]) and the reference (X_d, Y_d, psi_d, v_xd, v_yd, r_d, a_xd,
    a_yd, rdot_d). W1 (n1,), w2 (n2,): the weights, updated in place. k: the
    tables vector (:func:`rbfn_tables`; its scratch is written). F_c and delta_c
    are saturated; on RBFN_SKIPPED nothing changed, on RBFN_RESET the weights
    were zeroed; both return F = delta_c = 0. No allocation and no BLAS call:
    the sums run in index order.
    """
    chk = (X + Y + psi + vx + vy + r + delta
           + X_d + Y_d + psi_d + v_xd + v_yd + r_d + a_xd + a_yd + rdot_d)
    if chk - chk != 0.0:
        return RBFN_SKIPPED, 0.0, 0.0, 0.0, 0.0, 0.0, False, False
    n1 = int(k[R_N1])
    n2 = int(k[R_N2])
    nv = int(k[R_NV])
    a0 = int(k[R_L10])
    a1 = int(k[R_L11])
    b0 = int(k[R_L20])
    b1 = int(k[R_L21])
    b2 = int(k[R_L22])
    b3 = int(k[R_L23])
    lv1 = RBFN_K_SIZE  # offsets into k
    box1 = lv1 + a0 + a1
    lv2 = box1 + 6
    box2 = lv2 + b0 + b1 + b2 + b3
    p2ld = box2 + 12
    h1 = p2ld + 4 * nv  # scratch
    h2 = h1 + n1
    x1 = h2 + n2
    x2 = x1 + a0 + a1

    # tracking errors (vehicle/controllers/base.py tracking_errors, wrap)
    c = math.cos(psi_d)
    s = math.sin(psi_d)
    dx = X - X_d
    dy = Y - Y_d
    e1 = c * dx + s * dy
    e2 = -s * dx + c * dy
    cp = math.cos(psi)
    sp = math.sin(psi)
    Vx = vx * cp - vy * sp - (v_xd * c - v_yd * s)
    Vy = vx * sp + vy * cp - (v_xd * s + v_yd * c)
    de2 = -s * Vx + c * Vy - r_d * e1
    de1 = vx - v_xd
    e3 = (psi - psi_d + math.pi) % (2.0 * math.pi) - math.pi
    de3 = r - r_d

    # longitudinal: equ:hatf, equ:longctllaw, equ:laonglaw (inputs clipped to the operating box)
    _level_exps(k, lv1, a0, _clip(e1, k[box1], k[box1 + 2]), k[box1 + 4], x1)
    _level_exps(k, lv1 + a0, a1, _clip(de1, k[box1 + 1], k[box1 + 3]), k[box1 + 5], x1 + a0)
    f_hat = 0.0
    j = 0
    for i0 in range(a0):
        g0 = k[x1 + i0]
        for i1 in range(a1):
            h = g0 * k[x1 + a0 + i1]
            k[h1 + j] = h
            f_hat += W1[j] * h
            j += 1
    cd = math.cos(delta)
    F = 2.0 / (1.0 + cd) * (k[R_M] * a_xd + f_hat - k[R_KP1] * e1 - k[R_KD1] * de1)
    sat_F = F > k[R_FMAX] or F < k[R_FMIN]
    if not sat_F:
        g = k[R_GAMMA] * k[R_DT] * (k[R_PB0] * e1 + k[R_PB1] * de1)
        for j in range(n1):
            W1[j] -= g * k[h1 + j]

    # lateral: equ:hatg, equ:latctllaw, equ:laterallawa
    o1 = x2 + b0
    o2 = o1 + b1
    o3 = o2 + b2
    _level_exps(k, lv2, b0, _clip(e2, k[box2], k[box2 + 4]), k[box2 + 8], x2)
    _level_exps(k, lv2 + b0, b1, _clip(de2, k[box2 + 1], k[box2 + 5]), k[box2 + 9], o1)
    _level_exps(k, lv2 + b0 + b1, b2, _clip(e3, k[box2 + 2], k[box2 + 6]), k[box2 + 10], o2)
    _level_exps(k, lv2 + b0 + b1 + b2, b3, _clip(de3, k[box2 + 3], k[box2 + 7]), k[box2 + 11], o3)
    gs = 0.0
    j = 0
    for i0 in range(b0):
        g0 = k[x2 + i0]
        for i1 in range(b1):
            g01 = g0 * k[o1 + i1]
            for i2 in range(b2):
                g012 = g01 * k[o2 + i2]
                for i3 in range(b3):
                    h = g012 * k[o3 + i3]
                    k[h2 + j] = h
                    gs += w2[j] * h
                    j += 1
    gy = gs * k[R_DP0]
    gpsi = gs * k[R_DP1]
    v = vx if vx > k[R_VMIN] else k[R_VMIN]
    if k[R_FFH] != 0.0:
        Cf = k[R_CF]
        Cr = k[R_CR]
        lf = k[R_LF]
        lr = k[R_LR]
        m = k[R_M]
        Iz = k[R_IZ]
        Hy = -(Cf + Cr) / (m * v) * vy + (-v - (Cf * lf - Cr * lr) / (m * v)) * r
        Hpsi = -(Cf * lf - Cr * lr) / (Iz * v) * vy - (Cf * lf * lf + Cr * lr * lr) / (Iz * v) * r
    else:
        Hy = 0.0
        Hpsi = 0.0
    dl = (k[R_DP0] * (a_yd - Hy - gy) + k[R_DP1] * (rdot_d - Hpsi - gpsi)
          - k[R_K0] * e2 - k[R_K1] * de2 - k[R_K2] * e3 - k[R_K3] * de3)
    sat_d = abs(dl) > k[R_DMAX]
    if not sat_d:
        fi = (vx - k[R_VMIN]) / k[R_VSTEP] + 0.5
        if fi < 0.0:
            i = 0
        elif fi >= nv:
            i = nv - 1
        else:
            i = int(fi)
        q = p2ld + 4 * i
        g = k[R_ETA] * k[R_DT] * (k[q] * e2 + k[q + 1] * de2 + k[q + 3] * de3)
        for j in range(n2):
            w2[j] += g * k[h2 + j]

    if F - F != 0.0 or dl - dl != 0.0:
        W1[:] = 0.0
        w2[:] = 0.0
        return RBFN_RESET, 0.0, 0.0, f_hat, gy, gpsi, sat_F, sat_d
    if sat_F:
        F = k[R_FMAX] if F > 0 else k[R_FMIN]
    if sat_d:
        dl = k[R_DMAX] if dl > 0 else -k[R_DMAX]
    return RBFN_OK, F, dl, f_hat, gy, gpsi, sat_F, sat_d


# --------------------------------------------------------------------------- state estimator
# The EKF of wavedrive.common.estimator: state (X, Y, psi, v, b_g, b_ax, b_ay), indices E_*.
# Layout of the prediction's constant vector (float64[9]), built by StateEstimator.
E_X, E_Y, E_PSI, E_V, E_BG, E_BA, E_BAY = range(7)
(EK_TAU_STEER, EK_DDMAX, EK_LR, EK_KAY, EK_Q_POS, EK_Q_PSI, EK_Q_V, EK_S_BG, EK_S_BA) = range(9)
EKF_K_SIZE = 9


@_inline
def _ekf_sandwich(A, P, out):
    """out = (A @ P) @ A.T for 7 x 7 arrays (the reference's ``A @ P @ A.T``), summed in
    index order (BLAS may sum in another: equal within the 1e-9 the tests hold)."""
    AP = np.empty((7, 7))
    for i in range(7):
        for j in range(7):
            acc = 0.0
            for m in range(7):
                acc += A[i, m] * P[m, j]
            AP[i, j] = acc
    for i in range(7):
        for j in range(7):
            acc = 0.0
            for m in range(7):
                acc += AP[i, m] * A[j, m]
            out[i, j] = acc


@_kernel("float64(float64[::1], float64[:, ::1], float64, float64, boolean, boolean, float64, float64, float64,"
         " float64, float64[::1])")
def ekf_predict(x, P, delta, delta_cmd, stationary, have_imu, gyro, acc_x, acc_y, dt_total, k):
    """``StateEstimator._predict``: x (7,) and P (7, 7) predicted over ``dt_total`` [s] in
    steps of at most 10 ms, in place; returns the steering angle [rad] after the
    actuator's lag. The filter's inputs: the commanded steering, the standstill flag,
    whether an IMU reading is held and its gyro [rad/s] and accelerations [m/s²].
    k: the EK_* constants."""
    if dt_total <= 0.0:
        return delta
    n = max(1, math.ceil(dt_total / 0.01 - 1e-9))
    h = dt_total / n
    lr = k[EK_LR]
    ka = k[EK_KAY]
    F = np.empty((7, 7))
    for _ in range(n):
        dd = (delta_cmd - delta) / k[EK_TAU_STEER]
        dd = dd if dd < k[EK_DDMAX] else k[EK_DDMAX]  # max(-d, min(d, dd)) as Python evaluates it
        dd = dd if dd > -k[EK_DDMAX] else -k[EK_DDMAX]
        delta += dd * h if abs(dd * h) < abs(delta_cmd - delta) else (delta_cmd - delta)
        if stationary:
            P[E_BG, E_BG] += k[EK_S_BG] * h
            P[E_BA, E_BA] += k[EK_S_BA] * h
            P[E_BAY, E_BAY] += k[EK_S_BA] * h
            continue
        psi = x[E_PSI]
        v = x[E_V]
        bg = x[E_BG]
        w = gyro - bg if have_imu else 0.0
        a = acc_x - x[E_BA] if have_imu else 0.0
        ay = acc_y - x[E_BAY] if have_imu else 0.0
        cs = math.cos(psi)
        sn = math.sin(psi)
        vy = lr * w - v * ka * ay
        dvy_dv = -ka * ay
        x[E_X] += (v * cs - vy * sn) * h
        x[E_Y] += (v * sn + vy * cs) * h
        x[E_PSI] += w * h
        x[E_V] += (a + vy * w) * h
        F[:, :] = 0.0
        for i in range(7):
            F[i, i] = 1.0
        F[E_X, E_PSI] = (-v * sn - vy * cs) * h
        F[E_X, E_V] = (cs - sn * dvy_dv) * h
        F[E_Y, E_PSI] = (v * cs - vy * sn) * h
        F[E_Y, E_V] = (sn + cs * dvy_dv) * h
        if have_imu:
            F[E_V, E_V] += w * dvy_dv * h
            F[E_X, E_BG] = lr * sn * h
            F[E_Y, E_BG] = -lr * cs * h
            F[E_PSI, E_BG] = -h
            F[E_V, E_BG] = (-vy - lr * w) * h
            F[E_V, E_BA] = -h
            F[E_X, E_BAY] = -sn * v * ka * h
            F[E_Y, E_BAY] = cs * v * ka * h
            F[E_V, E_BAY] = w * v * ka * h
        _ekf_sandwich(F, P, P)
        P[E_X, E_X] += k[EK_Q_POS] * h
        P[E_Y, E_Y] += k[EK_Q_POS] * h
        P[E_PSI, E_PSI] += k[EK_Q_PSI] * h
        P[E_V, E_V] += k[EK_Q_V] * h
        P[E_BG, E_BG] += k[EK_S_BG] * h
        P[E_BA, E_BA] += k[EK_S_BA] * h
        P[E_BAY, E_BAY] += k[EK_S_BA] * h
    return delta


@_kernel("float64(float64[::1], float64[:, ::1], float64, float64[::1], float64)")
def ekf_update1(x, P, y, h, R):
    """``StateEstimator._update1``: the scalar Joseph-form update with innovation y, row
    h (7,) and variance R, x and P in place; returns the NIS y²/S."""
    Ph = np.empty(7)
    for i in range(7):
        acc = 0.0
        for j in range(7):
            acc += P[i, j] * h[j]
        Ph[i] = acc
    S = 0.0
    for i in range(7):
        S += h[i] * Ph[i]
    S += R
    K = Ph / S
    for i in range(7):
        x[i] = x[i] + K[i] * y
    IKH = np.empty((7, 7))
    for i in range(7):
        for j in range(7):
            IKH[i, j] = (1.0 if i == j else 0.0) - K[i] * h[j]
    _ekf_sandwich(IKH, P, P)
    for i in range(7):
        for j in range(7):
            P[i, j] += K[i] * K[j] * R
    return y * y / S


@_kernel("boolean(float64[::1], float64[:, ::1])")
def ekf_finite(x, P):
    """Whether x and P are finite (the reference: the sum of each is finite)."""
    s = 0.0
    for i in range(x.shape[0]):
        s += x[i]
    t = 0.0
    for i in range(P.shape[0]):
        for j in range(P.shape[1]):
            t += P[i, j]
    return math.isfinite(s + t)


# --------------------------------------------------------------------------- bound-constrained Newton
@_inline
def _cholesky_solve(A, b, n, out):
    """out = A⁻¹ b by Cholesky for the leading n x n block of A (overwritten by its factor); False if A
    is not positive definite (a pivot at most 1e-14 of the largest diagonal entry)."""
    scale = 0.0
    for i in range(n):
        if abs(A[i, i]) > scale:
            scale = abs(A[i, i])
    floor = 1e-14 * scale if scale > 0.0 else 1e-300
    for j in range(n):
        s = A[j, j]
        for m in range(j):
            s -= A[j, m] * A[j, m]
        if not s > floor:
            return False
        A[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            t = A[i, j]
            for m in range(j):
                t -= A[i, m] * A[j, m]
            A[i, j] = t / A[j, j]
    for i in range(n):  # L y = b
        t = b[i]
        for m in range(i):
            t -= A[i, m] * out[m]
        out[i] = t / A[i, i]
    for i in range(n - 1, -1, -1):  # Lᵀ x = y
        t = out[i]
        for m in range(i + 1, n):
            t -= A[m, i] * out[m]
        out[i] = t / A[i, i]
    return True


@_kernel("boolean(float64[:, ::1], float64[::1], float64[::1], float64[::1], float64[::1], float64, float64[::1])")
def box_newton_direction(H, g, z, lb, ub, pg_max, d):
    """The projected Newton direction d at z for min f over [lb, ub] (`wavedrive.vehicle.controllers.box_newton`):
    the variables at a bound (within min(pg_max, 1e-6)) with the gradient g pushing outward step
    down the gradient; the free ones take the Newton step on H's free block, shifted to positive
    definite first when it is not (by its Gershgorin bound: then its least eigenvalue is at least
    1e-8 of its scale). Returns whether the block needed the shift."""
    n = z.shape[0]
    eps = pg_max if pg_max < 1e-6 else 1e-6
    free = np.empty(n, np.int64)
    nf = 0
    for i in range(n):
        d[i] = -g[i]
        if not ((z[i] <= lb[i] + eps and g[i] > 0.0) or (z[i] >= ub[i] - eps and g[i] < 0.0)):
            free[nf] = i
            nf += 1
    if nf == 0:
        return False
    A = np.empty((nf, nf))
    b = np.empty(nf)
    x = np.empty(nf)
    for a in range(nf):
        b[a] = g[free[a]]
        for c in range(nf):
            A[a, c] = H[free[a], free[c]]
    shifted = False
    if not _cholesky_solve(A, b, nf, x):
        shifted = True
        low, scale = np.inf, 0.0  # Gershgorin: every eigenvalue is at least min_i (H_ii - sum_j |H_ij|)
        for a in range(nf):
            r = 0.0
            for c in range(nf):
                if c != a:
                    r += abs(H[free[a], free[c]])
            h = H[free[a], free[a]]
            if h - r < low:
                low = h - r
            if abs(h) + r > scale:
                scale = abs(h) + r
        shift = 1e-8 * (scale if scale > 1.0 else 1.0) - (low if low < 0.0 else 0.0)
        for a in range(nf):
            for c in range(nf):
                A[a, c] = H[free[a], free[c]] + (shift if a == c else 0.0)
        if not _cholesky_solve(A, b, nf, x):  # rounding at the margin: the gradient's descent, unscaled
            for a in range(nf):
                x[a] = b[a]
    for a in range(nf):
        d[free[a]] = -x[a]
    return shifted
