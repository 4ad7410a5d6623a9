"""A projected Newton method for a small problem with bounds only: min f(z), lb <= z <= ub.

The NMPC's problem (`wavedrive.vehicle.controllers.nmpc`) has 4 decision variables
and no constraint but their bounds, and most of an IPOPT step is IPOPT's own work,
not the problem (`wavedrive bench controllers` splits a step into both). This solver
does only what such a problem needs (Bertsekas 1982, "Projected Newton methods for
optimization problems with simple constraints"): at z, the variables at a bound with
the gradient pushing outward are held (the active set, with a margin ε that shrinks
with the projected gradient); the Newton step of the free ones solves H_ff d = -g_f
(H shifted to positive definite if it is not); the active ones step down their
gradient; an Armijo search backtracks along the projection onto the box,
f(P(z + t d)) <= f(z) + σ g·(P(z + t d) - z). It stops when the projected gradient's
largest component, |z - P(z - g)|∞, is at most ``tol``, when a step moves no
variable by more than 1e-12, or after ``max_iter`` iterations.

The Hessian costs about four gradients, so it is kept while it serves: a solve may
start from the previous solve's (the NMPC's problem moves little from one period to
the next), and a kept Hessian is replaced by the one at the current iterate when its
step has to be shortened or it shrinks the projected gradient less than tenfold. The
convergence test is the same either way; only the number of iterations changes.

The problem's functions are CasADi's, evaluated either through a compiled library
(the C that `nmpc_codegen` builds for the IPOPT problem: ``nlp_f``, ``nlp_grad_f``,
``nlp_hess_l``, called through ctypes) or, without one, as CasADi Function objects, whose
call from Python costs more (`wavedrive bench sim --casadi` times both paths).
"""

from __future__ import annotations

import ctypes
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from wavedrive.common.kernels import box_newton_direction

_D = ctypes.POINTER(ctypes.c_double)
_DD = ctypes.POINTER(_D)
_I = ctypes.POINTER(ctypes.c_longlong)


class CFunction:
    """One function of a CasADi-generated library, called through ctypes with numpy buffers.

    ``ins``/``outs``: the dense input buffers and the output buffers (an output's
    nonzeros, in its sparsity's order); fill the inputs, `__call__`, read the outputs.
    A length-0 input (an empty vector) is passed as NULL.
    """

    def __init__(self, lib: ctypes.CDLL, name: str, in_sizes: list[int], out_sizes: list[int]) -> None:
        self.name = name
        fn = getattr(lib, name)
        fn.restype = ctypes.c_int
        fn.argtypes = [_DD, _DD, _I, _D, ctypes.c_int]
        work = getattr(lib, name + "_work")
        work.restype = ctypes.c_int
        work.argtypes = [_I, _I, _I, _I]
        sz = [ctypes.c_longlong() for _ in range(4)]
        if work(*(ctypes.byref(s) for s in sz)) != 0:
            raise RuntimeError(f"{name}_work failed")
        sz_arg, sz_res, sz_iw, sz_w = (int(s.value) for s in sz)
        if sz_arg < len(in_sizes) or sz_res < len(out_sizes):
            raise RuntimeError(f"{name}: the library takes {sz_arg} inputs and {sz_res} outputs, "
                               f"expected at least {len(in_sizes)} and {len(out_sizes)}")
        incref = getattr(lib, name + "_incref", None)
        if incref is not None:
            incref.restype = None
            incref()
        checkout = getattr(lib, name + "_checkout", None)
        if checkout is not None:
            checkout.restype = ctypes.c_int
        self.mem = checkout() if checkout is not None else 0
        self.ins = [np.zeros(n) for n in in_sizes]
        self.outs = [np.zeros(n) for n in out_sizes]
        self._arg = (_D * max(sz_arg, 1))(*[b.ctypes.data_as(_D) if b.size else _D() for b in self.ins])
        self._res = (_D * max(sz_res, 1))(*[b.ctypes.data_as(_D) for b in self.outs])
        self._iw = (ctypes.c_longlong * max(sz_iw, 1))()
        self._w = (ctypes.c_double * max(sz_w, 1))()
        self._fn = fn

    def __call__(self) -> None:
        if self._fn(self._arg, self._res, self._iw, self._w, self.mem) != 0:
            raise RuntimeError(f"{self.name} failed")


class Solved(NamedTuple):
    """What `BoxNewton.solve` found: the point, its Newton iterations, whether it converged, the
    Hessian in use at the end (to start the next solve from) and the solve's time in the
    problem's function evaluations [µs]."""

    z: np.ndarray
    iters: int
    converged: bool
    H: np.ndarray | None
    eval_us: float


class BoxNewton:
    """Projected Newton for min f(z) over the box [lb, ub] (see the module docstring).

    ``solver``: a CasADi nlpsol of the problem (its functions ``nlp_f``, ``nlp_grad_f``
    and ``nlp_hess_l``, whose inputs are (z, p[, σ_f, λ_g])); ``lib``: the compiled
    library of those functions, or None to call them as CasADi Functions.
    `solve` returns a `Solved`; from one solve to the next the solver keeps only ``shifted``, its
    count of directions whose Hessian block had to be shifted.
    """

    def __init__(self, solver, lb: np.ndarray, ub: np.ndarray, lib: Path | None = None, tol: float = 1e-6,
                 max_iter: int = 30) -> None:
        self.shifted = 0  # directions whose Hessian block had to be shifted to positive definite
        self.lb, self.ub = np.asarray(lb, float), np.asarray(ub, float)
        self.n = self.lb.size
        self._d = np.empty(self.n)  # the direction's buffer (a solve uses one direction at a time)
        self.tol, self.max_iter = tol, max_iter
        if solver.size1_out("g") != 0:
            raise ValueError(f"BoxNewton solves problems with bounds only; this one has {solver.size1_out('g')} constraints")
        fh = solver.get_function("nlp_hess_l")
        sp = fh.sparsity_out(0)
        rows, colind = np.asarray(sp.row()), np.asarray(sp.colind())
        cols = np.repeat(np.arange(sp.size2()), np.diff(colind))
        self._rows, self._cols = rows, cols  # nonzero k of the upper triangle is H[rows[k], cols[k]]
        self.n_p = solver.get_function("nlp_f").size1_in(1)
        self._lib = None
        if lib is not None:
            cdll = ctypes.CDLL(str(lib))
            for what, want in (("int", 8), ("real", 8)):  # the C types the buffers here are made of
                size = getattr(cdll, f"nmpc_casadi_{what}_size", None)
                if size is not None and size() != want:
                    raise RuntimeError(f"{lib}: casadi_{what} has {size()} bytes, expected {want}")
            n, m = self.n, self.n_p
            self._f = CFunction(cdll, "nlp_f", [n, m], [1])
            self._g = CFunction(cdll, "nlp_grad_f", [n, m], [1, n])
            self._h = CFunction(cdll, "nlp_hess_l", [n, m, 1, 0], [sp.nnz()])
            self._h.ins[2][0] = 1.0  # σ_f: the Hessian of the cost alone (there are no constraints)
            self._lib = cdll
        else:
            self._cf, self._cg, self._ch = solver.get_function("nlp_f"), solver.get_function("nlp_grad_f"), fh

    # --- the problem's functions at (z, p) -------------------------------------------------

    def _set_p(self, p: np.ndarray) -> None:
        if self._lib is not None:
            self._f.ins[1][:] = p
            self._g.ins[1][:] = p
            self._h.ins[1][:] = p
        else:
            self._p = p

    def _fval(self, z: np.ndarray) -> float:
        if self._lib is not None:
            self._f.ins[0][:] = z
            self._f()
            return float(self._f.outs[0][0])
        return float(self._cf(z, self._p))

    def _grad(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        if self._lib is not None:
            self._g.ins[0][:] = z
            self._g()
            return float(self._g.outs[0][0]), self._g.outs[1].copy()
        f, g = self._cg(z, self._p)
        return float(f), np.asarray(g, float).ravel()

    def _hess(self, z: np.ndarray) -> np.ndarray:
        if self._lib is not None:
            self._h.ins[0][:] = z
            self._h()
            nz = self._h.outs[0]
        else:
            import casadi as ca

            nz = np.asarray(self._ch(z, self._p, 1.0, ca.DM()).nonzeros(), float)
        H = np.zeros((self.n, self.n))
        H[self._rows, self._cols] = nz
        H[self._cols, self._rows] = nz
        return H

    # --- the method ------------------------------------------------------------------------

    def _direction(self, H: np.ndarray, g: np.ndarray, z: np.ndarray, pg_max: float) -> np.ndarray:
        """The projected Newton direction at z (`wavedrive.common.kernels.box_newton_direction`)."""
        d = self._d
        if box_newton_direction(H, g, z, self.lb, self.ub, pg_max, d):
            self.shifted += 1
        return d

    def solve(self, z0: np.ndarray, p: np.ndarray, H0: np.ndarray | None = None) -> Solved:
        """Minimise from z0 (clipped into the box) for parameters p, from the Hessian H0 if given.

        The Hessian is computed at the first iterate and kept while its steps are taken
        whole and each shrinks the projected gradient tenfold at least; otherwise it is
        computed again at the current iterate (and a shortened step is redone with it)."""
        lb, ub, tol = self.lb, self.ub, self.tol
        clock = time.perf_counter_ns
        ev = 0
        self._set_p(p)
        z = np.minimum(np.maximum(z0, lb), ub)
        it = 0
        converged = False
        H, pg_last = H0, np.inf
        while True:
            t0 = clock()
            fz, g = self._grad(z)
            ev += clock() - t0
            pg_max = float(np.max(np.abs(z - np.minimum(np.maximum(z - g, lb), ub))))
            if not pg_max > tol:  # converged (NaN too: it stops, and the caller checks z)
                converged = pg_max <= tol
                break
            if it == self.max_iter:
                break
            if H is not None and pg_max > 0.1 * pg_last:
                H = None  # the kept Hessian gains less than a digit an iteration: a new one
            pg_last = pg_max
            it += 1
            fresh = H is None
            while True:
                if H is None:
                    t0 = clock()
                    H = self._hess(z)
                    ev += clock() - t0
                d = self._direction(H, g, z, pg_max)
                t = 1.0
                while True:
                    zn = np.minimum(np.maximum(z + t * d, lb), ub)
                    t0 = clock()
                    fn = self._fval(zn)
                    ev += clock() - t0
                    decreased = fn <= fz + 1e-4 * float(g @ (zn - z))
                    if decreased or t < 1e-12:
                        break
                    t *= 0.5
                if (decreased and t == 1.0) or fresh:
                    break
                H, fresh = None, True  # the kept Hessian gave a shortened step: once more with the one at z
            moved = float(np.max(np.abs(zn - z)))
            z = zn
            if not moved > 1e-12:
                converged = decreased  # no variable moves: the step is zero to rounding (or the search failed)
                break
        return Solved(z, it, converged, H, ev / 1e3)
