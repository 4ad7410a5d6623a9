"""The paper's adaptive RBFN tracking controllers (§II-C).

Longitudinal (equ:hatf, equ:longctllaw, equ:laonglaw), E1 = [e1, ė1]::

    f̂   = W1ᵀ h(E1)
    F_c = 2/(1 + cos δ) (M v̇_xd + f̂ - k_p1 e1 - k_d1 ė1)
    Ẇ1  = -γ h(E1) E1ᵀ P1 B,      B = [0, 1/M]ᵀ

With e1 = actual - desired along-track position, the ideal closed loop is
Ė1 = A1 E1 - B W̃1ᵀ h with

    A1 = [[0, 1], [-k_p1/M, -k_d1/M]] = [[0, 1], [-ω1², -2 ζ1 ω1]]

i.e. the gains are set by a natural frequency ω1 and damping ζ1 (k_p1 = M ω1²,
k_d1 = 2 ζ1 ω1 M), and P1 solves A1ᵀP1 + P1A1 = -Q1.

Lateral (equ:hatg, equ:latctllaw, equ:laterallawa), E2 = [e2, ė2, e3, ė3]::

    ĝ   = W2ᵀ h(E2)
    δ_c = D† ([a_yd; ṙ_d] - H[v_y; r] - ĝ) - k_p2 e2 - k_d2 ė2 - k_p3 e3 - k_d3 ė3
    Ẇ2  = η h(E2) E2ᵀ P2 L D D†

D† = Dᵀ/(DᵀD) is the pseudo-inverse of D (equ:ddddd). The factor D D† (the
projection onto span D) is ours: one steering input can only cancel the part of
ĝ along D (only D†ĝ reaches δ_c), and with the paper's law as printed the
weights drift without bound along the null space of D† — in the bank test ĝ grew
to (-9, +14) m/s², (rad/s²) while D†ĝ, and so the compensation, stayed near zero.
Projected, the same Lyapunov argument holds for the matched part of the
uncertainty and the weights stay bounded. The heading error e3 feeds back
(k_p3) but is left out of the adaptation signal E2ᵀP2L: a car that holds a
lane on a banked road or in a cross-wind must crab (e3 ≠ 0 in steady state), so
adapting on e3 would settle with a lateral offset; adapting on (e2, ė2, ė3) drives
the lane error itself to zero. The nominal linear part
H[v_y; r] (equ:aaaaaa1, known from the vehicle's parameters) is not fed forward
by default (``RbfnConfig.feedforward_H = False``; no preset sets it): ĝ then
estimates the whole of H[v_y; r] + F_β + what the model misses (tyre saturation,
parameter error). With ``feedforward_H = True`` the nominal H is subtracted and ĝ
estimates only the remainder. L maps ĝ = [ĝ_y, ĝ_ψ] into the ë2 and ë3 rows:
L = [[0,0],[1,0],[0,0],[0,1]]. (The paper prints L = [[0,0,0,1],[0,1,0,0]]ᵀ,
which would feed the lateral component into the yaw row and contradicts the
ordering of [Ÿ_d; φ̈_d] in equ:latctllaw; we use the consistent ordering.)

A2 is the closed loop of the path-coordinate error model (Rajamani 2012 eq.
2.45) under the PD gains, A2(v_x) = A(v_x) - B1 K, K = [k_p2, k_d2, k_p3, k_d3].
It depends on speed, so P2 (A2ᵀP2 + P2A2 = -Q2) is precomputed on a speed grid
and looked up; the default gains keep A2 Hurwitz over the whole grid (checked at
construction).

Adaptation is frozen while the actuator saturates (anti-windup), and the RBF
inputs are clipped to the operating box; both are standard practice the paper
leaves implicit. Actuator limits are enforced by saturation (§III-A).

The step runs as the compiled kernel :func:`wavedrive.common.kernels.rbfn_step`
(the default where numba runs) or as the numpy code of ``RbfnController._step_reference``,
the reference it is tested against (``tests/test_kernels.py``: equal within 1e-9,
bit for bit where numba's and numpy's BLAS agree);
``impl`` at construction chooses (:class:`~wavedrive.common.kernels.Impl`).
"""

from __future__ import annotations

import functools
import math

import msgspec
import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from wavedrive.common import kernels
from wavedrive.common.kernels import Impl
from wavedrive.common.lateral import D_vector, error_model
from wavedrive.common.params import VehicleParams
from wavedrive.common.rbfn import GridSpec, RBFGrid
from wavedrive.common.signals import Command, Measurement, Reference
from wavedrive.vehicle.controllers.base import tracking_errors


class RbfnConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Design parameters of the RBFN controllers (defaults per preset: :func:`default_config`).

    long_omega [rad/s], long_zeta [-]: longitudinal closed-loop natural frequency
    and damping (k_p1 = M ω², k_d1 = 2ζωM). gamma_n [-]: normalised adaptation
    gain, γ = gamma_n · M². long_box: half-widths of the E1 operating box
    ([m, m/s]); long_n: centers per dimension.
    K: lateral PD gains [k_p2 rad/m, k_d2 rad s/m, k_p3 rad/rad, k_d3 rad s/rad].
    eta [-]: lateral adaptation gain. lat_box: half-widths of the E2 box
    ([m, m/s, rad, rad/s]); lat_n: centers per dimension. rho: width overlap.
    """

    long_omega: float = 1.0
    long_zeta: float = 1.0
    gamma_n: float = 15.0
    long_box: tuple[float, float] = (4.0, 2.0)
    long_n: tuple[int, int] = (5, 5)
    K: tuple[float, float, float, float] = (0.1, 0.05, 1.0, 0.1)
    eta: float = 30.0
    lat_box: tuple[float, float, float, float] = (1.0, 1.0, 0.1, 0.2)
    lat_n: tuple[int, int, int, int] = (3, 3, 3, 3)
    rho: float = 0.5
    feedforward_H: bool = False
    v_grid_max: float = 45.0
    v_grid_step: float = 1.0


def default_config(params: VehicleParams) -> RbfnConfig:
    """The fixed design used for every experiment with this preset (its `Design`)."""
    d = params.design
    return RbfnConfig(long_box=d.rbfn_long_box, K=d.rbfn_K, lat_box=d.rbfn_lat_box, v_grid_max=params.v_max,
                      v_grid_step=d.rbfn_grid_step)


class RbfnState:
    """Explicit controller state: the weights and the last saturation flags.

    With the projected law every update of W2 is along D†, so W2 = D†ᵀ ⊗ w2 at
    all times (from W2 = 0): the state stores the single vector w2, and
    ``W2(ctl)`` rebuilds the paper's (n × 2) matrix exactly.
    """

    __slots__ = ("W1", "w2", "sat_F", "sat_d", "f_hat", "g_hat")

    def __init__(self, n1: int, n2: int) -> None:
        self.W1 = np.zeros(n1)
        self.w2 = np.zeros(n2)
        self.sat_F = False
        self.sat_d = False
        self.f_hat = 0.0
        self.g_hat = (0.0, 0.0)

    def W2(self, ctl: "RbfnController") -> np.ndarray:
        """The lateral weight matrix W2 (n × 2), columns for ĝ_y and ĝ_ψ."""
        return np.outer(self.w2, ctl.Dpinv)


@functools.lru_cache(maxsize=32)
def _lateral_design(params: VehicleParams, K: tuple[float, ...], v_grid_max: float, v_grid_step: float):
    """(P2 L D per grid speed, the largest real part of A2's eigenvalues over the grid) for lateral
    gains ``K``: a pure function of its arguments, solved once per process (every run of a sweep builds
    a controller with the same design; 45 Lyapunov equations each). Raises ValueError when A2 is not
    Hurwitz at a grid speed."""
    D = D_vector(params)
    Kv = np.array(K, dtype=float)
    L = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    rows = []
    a2_max = -math.inf
    for v in np.arange(params.v_slip_min, v_grid_max + 1e-9, v_grid_step):
        A, B1, _ = error_model(params, float(v))
        A2 = A - np.outer(B1, Kv)
        lam = float(max(np.linalg.eigvals(A2).real))
        a2_max = max(a2_max, lam)
        if lam >= 0:
            raise ValueError(f"RBFN lateral gains {K} do not make A2 Hurwitz at v = {v:.2f} m/s (max Re λ = {lam:.3g})")
        P2 = solve_continuous_lyapunov(A2.T, -np.eye(4))
        c = P2 @ L @ D
        rows.append(tuple(float(x) for x in c))
    return tuple(rows), a2_max


class RbfnController:
    """Longitudinal + lateral adaptive RBFN controller behind the common step interface.

    ``impl``: the compiled kernel or the numpy reference (None: the process
    default, :func:`wavedrive.common.kernels.resolve`); both keep the same
    :class:`RbfnState`.
    """

    name = "rbfn"

    def __init__(self, params: VehicleParams, dt: float = 0.02, config: RbfnConfig | None = None,
                 impl: Impl | None = None) -> None:
        cfg = config or default_config(params)
        self.p, self.dt, self.cfg = params, dt, cfg
        m = params.m
        w, z = cfg.long_omega, cfg.long_zeta
        self.kp1, self.kd1 = m * w * w, 2.0 * z * w * m
        self.A1 = np.array([[0.0, 1.0], [-self.kp1 / m, -self.kd1 / m]])
        self.P1 = solve_continuous_lyapunov(self.A1.T, -np.eye(2))
        self.B = np.array([0.0, 1.0 / m])
        self.gamma = cfg.gamma_n * m * m
        self.grid1 = RBFGrid(GridSpec(tuple(-b for b in cfg.long_box), tuple(cfg.long_box), cfg.long_n, cfg.rho))
        self.grid2 = RBFGrid(GridSpec(tuple(-b for b in cfg.lat_box), tuple(cfg.lat_box), cfg.lat_n, cfg.rho))
        # E1ᵀ P1 B = c1 e1 + c2 ė1
        pb = self.P1 @ self.B
        self._pb = (float(pb[0]), float(pb[1]))
        D = D_vector(params)
        self.D = D
        self.Dpinv = D / float(D @ D)
        self.K = np.array(cfg.K, dtype=float)
        L = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
        self.L = L
        # E2ᵀ P2 L D D† = (E2ᵀ P2 L D) D†: the scalar row c = P2 L D on a speed grid.
        self.v_grid = np.arange(params.v_slip_min, cfg.v_grid_max + 1e-9, cfg.v_grid_step)
        rows, self.A2_max_real = _lateral_design(params, tuple(float(k) for k in cfg.K), cfg.v_grid_max, cfg.v_grid_step)
        self.P2LD: list[tuple[float, float, float, float]] = list(rows)
        self.impl = kernels.resolve(impl)
        self._step = self._step_compiled if self.impl is Impl.COMPILED else self._step_reference
        self._tables = self._kernel_tables()

    def _kernel_tables(self) -> np.ndarray:
        """The compiled kernel's data (kernels.rbfn_tables): constants, both grids' levels, P2 L D, scratch."""
        p, cfg = self.p, self.cfg
        constants = (p.m, self.kp1, self.kd1, self.gamma, self.dt, self._pb[0], self._pb[1], p.F_max, p.F_min,
                     p.delta_max, self.Dpinv[0], self.Dpinv[1], *cfg.K, cfg.eta, p.v_slip_min, cfg.v_grid_step,
                     1.0 if cfg.feedforward_H else 0.0, p.C_af, p.C_ar, p.lf, p.lr, p.Iz)  # the kernels.R_* order
        return kernels.rbfn_tables(constants, self.grid1.levels, (self.grid1.lo, self.grid1.hi, -self.grid1.inv_b2),
                                   self.grid2.levels, (self.grid2.lo, self.grid2.hi, -self.grid2.inv_b2), self.P2LD)

    def init_state(self) -> RbfnState:
        return RbfnState(self.grid1.size, self.grid2.size)

    def _p2ld(self, vx: float) -> tuple[float, float, float, float]:
        i = int((vx - self.p.v_slip_min) / self.cfg.v_grid_step + 0.5)
        if i < 0:
            i = 0
        elif i >= len(self.P2LD):
            i = len(self.P2LD) - 1
        return self.P2LD[i]

    def step(self, state: RbfnState, ref: Reference, meas: Measurement) -> tuple[RbfnState, Command]:
        """One control period: the command, with ``state``'s weights and diagnostics updated in place."""
        return self._step(state, ref, meas)

    def _step_compiled(self, state: RbfnState, ref: Reference, meas: Measurement) -> tuple[RbfnState, Command]:
        status, F, delta, f_hat, gy, gpsi, sat_F, sat_d = kernels.rbfn_step(
            meas.X, meas.Y, meas.psi, meas.vx, meas.vy, meas.r, meas.delta,
            ref.X_d, ref.Y_d, ref.psi_d, ref.v_xd, ref.v_yd, ref.r_d, ref.a_xd, ref.a_yd, ref.rdot_d,
            state.W1, state.w2, self._tables)
        if status != kernels.RBFN_SKIPPED:
            state.sat_F, state.sat_d = sat_F, sat_d
            state.f_hat, state.g_hat = f_hat, (gy, gpsi)
        return state, Command(F, delta)

    def _step_reference(self, state: RbfnState, ref: Reference, meas: Measurement) -> tuple[RbfnState, Command]:
        """The numpy implementation of :meth:`step` (the reference the compiled kernel is tested against)."""
        p = self.p
        dt = self.dt
        chk = (meas.X + meas.Y + meas.psi + meas.vx + meas.vy + meas.r + meas.delta
               + ref.X_d + ref.Y_d + ref.psi_d + ref.v_xd + ref.v_yd + ref.r_d + ref.a_xd + ref.a_yd + ref.rdot_d)
        if chk - chk != 0.0:
            # A non-finite input (NaN or inf): coast straight, keep the learned weights untouched.
            return state, Command(0.0, 0.0)
        # --- tracking errors (the compiled kernel computes the same in numba) ---
        e1, de1, e2, de2, e3, de3 = tracking_errors(ref, meas)

        # --- longitudinal: equ:hatf, equ:longctllaw, equ:laonglaw ---
        lo, hi = self.grid1.lo, self.grid1.hi  # RBF inputs clipped to the operating box
        h1 = self.grid1.activations((
            lo[0] if e1 < lo[0] else (hi[0] if e1 > hi[0] else e1),
            lo[1] if de1 < lo[1] else (hi[1] if de1 > hi[1] else de1),
        ))
        W1 = state.W1
        f_hat = float(W1 @ h1)
        cd = math.cos(meas.delta)
        F = 2.0 / (1.0 + cd) * (p.m * ref.a_xd + f_hat - self.kp1 * e1 - self.kd1 * de1)
        sat_F = F > p.F_max or F < p.F_min
        if not sat_F:
            # Ẇ1 = -γ h E1ᵀ P1 B, Euler over one period
            W1 -= (self.gamma * dt * (self._pb[0] * e1 + self._pb[1] * de1)) * h1

        # --- lateral: equ:hatg, equ:latctllaw, equ:laterallawa ---
        lo, hi = self.grid2.lo, self.grid2.hi
        h2 = self.grid2.activations((
            lo[0] if e2 < lo[0] else (hi[0] if e2 > hi[0] else e2),
            lo[1] if de2 < lo[1] else (hi[1] if de2 > hi[1] else de2),
            lo[2] if e3 < lo[2] else (hi[2] if e3 > hi[2] else e3),
            lo[3] if de3 < lo[3] else (hi[3] if de3 > hi[3] else de3),
        ))
        Dp = self.Dpinv
        gs = float(state.w2 @ h2)
        gy, gpsi = gs * Dp[0], gs * Dp[1]
        # Nominal H[v_y; r] (equ:aaaaaa1), speed floored like the plant's tyre model.
        v = meas.vx if meas.vx > p.v_slip_min else p.v_slip_min
        Cf, Cr, lf, lr, m, Iz = p.C_af, p.C_ar, p.lf, p.lr, p.m, p.Iz
        if self.cfg.feedforward_H:
            Hy = -(Cf + Cr) / (m * v) * meas.vy + (-v - (Cf * lf - Cr * lr) / (m * v)) * meas.r
            Hpsi = -(Cf * lf - Cr * lr) / (Iz * v) * meas.vy - (Cf * lf * lf + Cr * lr * lr) / (Iz * v) * meas.r
        else:
            Hy = Hpsi = 0.0
        K = self.cfg.K
        delta = (Dp[0] * (ref.a_yd - Hy - gy) + Dp[1] * (ref.rdot_d - Hpsi - gpsi)
                 - K[0] * e2 - K[1] * de2 - K[2] * e3 - K[3] * de3)
        sat_d = abs(delta) > p.delta_max
        if not sat_d:
            c = self._p2ld(meas.vx)
            # Ẇ2 = η h E2ᵀ P2 L D D† = (η E2ᵀ P2 L D) h ⊗ D†  (heading error left out, see above)
            state.w2 += (self.cfg.eta * dt * (c[0] * e2 + c[1] * de2 + c[3] * de3)) * h2

        state.sat_F, state.sat_d = sat_F, sat_d
        state.f_hat, state.g_hat = f_hat, (gy, gpsi)
        if F - F != 0.0 or delta - delta != 0.0:
            # Never let a non-finite value reach an actuator: coast straight, restart the learning.
            W1[:] = 0.0
            state.w2[:] = 0.0
            return state, Command(0.0, 0.0)
        if sat_F:
            F = p.F_max if F > 0 else p.F_min
        if sat_d:
            delta = p.delta_max if delta > 0 else -p.delta_max
        return state, Command(F, delta)
