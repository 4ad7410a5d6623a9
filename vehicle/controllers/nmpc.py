"""Nonlinear MPC baseline: N = 10, control horizon 2, CasADi; projected Newton (or IPOPT, or SQP + qrqp).

Prediction model: the plant's own nonlinear single-track model (``common/plant.py``:
longitudinal, lateral and yaw motion, Pacejka tyres per axle, rolling
resistance and still-air drag, first-order steering actuator) with nominal
parameters and without the unmodelled disturbances (no slope, wind or bank;
the steering-rate limit is left out because it is not differentiable).
State [X, Y, ψ, v_x, v_y, r, δ], inputs [F, δ_c], integrated by RK4 with 2
substeps per prediction step T_p = 0.04 s (horizon 0.4 s, the linear MPC's
choice, see ``mpc.py``).

The desired trajectory is extrapolated over the horizon from the trajectory
module's current reference at constant a_xd and δ_d (the kinematic bicycle of
``vehicle/trajectory.py``). Cost: the LQR/MPC weights (Bryson, ``lqr.py``) on
the tracking errors [e1, ė1, e2, ė2, e3, ė3] expressed in the desired frame at
each predicted step, the input weights on F - F_ff and δ_c - δ_d, and the
DARE terminal weight of the linear models (at 60 km/h; 1 m/s for the scale
preset) at the final step, so that NMPC and MPC differ only in the prediction
model. The force is scaled to units of M g inside the NLP (conditioning). Control horizon 2: the moves u_0, u_1
are free and u_k = u_1 for k >= 1; single shooting (4 decision variables, box
bounds at the actuator limits).

Solvers, all on the same problem and its compiled functions: ``nmpc`` (the default) is
projected Newton for bounds (`box_newton.BoxNewton`: the problem has 4 decision variables and
box bounds only; stopping at |z - P(z - ∇f)|∞ <= 1e-6, its Hessian carried from one period to
the next); ``nmpc-ipopt`` is IPOPT (MUMPS, exact Hessian by CasADi's AD, warm-started
from the previous solution and its bound multipliers, μ_init 1e-4 with the adaptive
barrier update, tol 1e-6, at most 30 iterations); ``nmpc-sqp`` is CasADi's ``sqpmethod``
with the ``qrqp`` active-set QP solver (exact Hessian, at most 10 SQP iterations),
warm-started the same way. ``wavedrive bench nmpc --newton`` runs the tables' NMPC runs with
IPOPT and with Newton and prints the largest change of a table metric.
``IPOPT_OPTS`` / ``SQP_OPTS`` hold the options, ``IPOPT_OPTS_V1`` / ``SQP_OPTS_V1`` the
previous ones; ``wavedrive bench nmpc`` runs every NMPC run of the tables with both
and prints the step times and the largest change of a table metric (``--ipopt-options``
/ ``--sqp-options`` try other options the same way). Not taken, because they were no
faster or slower there: IPOPT's limited-memory Hessian (many more iterations), a looser
tolerance, no NLP or MUMPS scaling, OSQP for the SQP's QPs; and, measured outside the
bench, the previous solution shifted by one period as the warm start (more iterations:
its multipliers no longer match, and the 20 ms period is half a 40 ms prediction step).
One solver per problem and options in a process: a run's new controller reuses it
instead of loading the library again.

Evaluation: by default the problem's functions (cost, gradient, Hessian of the
Lagrangian) are compiled to C once per machine (``nmpc_codegen.py``; the horizon
is built over MX so that the C code stays small) and the solver calls the
library; without a C compiler, or with ``codegen=False`` /
``WAVEDRIVE_NMPC_CODEGEN=0``, CasADi's virtual machine evaluates the same problem
built over SX (``backend`` says which). Median step on the bench's inputs
(``wavedrive bench controllers --controllers nmpc,nmpc-ipopt,nmpc-sqp``, this project's
2-core machine; ``WAVEDRIVE_NMPC_CODEGEN=0`` for the VM): Newton 1.3 ms in the VM,
0.28-0.40 ms compiled; IPOPT 3.6 ms and 1.5-1.6 ms; SQP 2.3 ms and 0.56-0.81 ms. Both backends drive the
same closed loop to rounding (``tests/test_baselines.py``: ~5e-10 N in F,
~2e-15 m in Y over a 4 s lane change); the problem is the same.
"""

from __future__ import annotations

import math

import numpy as np

from wavedrive.common.params import RHO_AIR, G, VehicleParams
from wavedrive.common.plant import V_EPS
from wavedrive.common.signals import Command, Measurement, Reference
from wavedrive.vehicle.controllers import nmpc_codegen
from wavedrive.vehicle.controllers.base import saturate, wrap
from wavedrive.vehicle.controllers.lqr import LqrWeights, default_weights, dlqr
from wavedrive.vehicle.controllers.models import lateral_dt, longitudinal_dt, nominal_resistance


def _model(ca, p: VehicleParams):
    """The nominal continuous dynamics f(x, u) as a CasADi SX function (plant.derivative without env)."""
    x = ca.SX.sym("x", 7)
    u = ca.SX.sym("u", 2)
    _, _, psi, vx, vy, r, delta = (x[i] for i in range(7))
    F, dc = u[0], u[1]
    Df, Dr = p.mu * p.Fz_f, p.mu * p.Fz_r
    Bf, Br = p.C_af / (p.pac_C * Df), p.C_ar / (p.pac_C * Dr)
    C, E = p.pac_C, p.pac_E

    def pac(a, B, D):
        Ba = B * a
        return D * ca.sin(C * ca.atan(Ba - E * (Ba - ca.atan(Ba))))

    vden = ca.fmax(vx, p.v_slip_min)
    af = delta - ca.atan2(vy + p.lf * r, vden)
    ar = -ca.atan2(vy - p.lr * r, vden)
    Fyf, Fyr = pac(af, Bf, Df), pac(ar, Br, Dr)
    cd, sd = ca.cos(delta), ca.sin(delta)
    Fres = p.f_roll * p.m * G * ca.tanh(vx / V_EPS) + 0.5 * RHO_AIR * p.CdA * vx * ca.fabs(vx)
    half = 0.5 * F
    latf = Fyf * cd + half * sd
    dx = ca.vertcat(
        vx * ca.cos(psi) - vy * ca.sin(psi),
        vx * ca.sin(psi) + vy * ca.cos(psi),
        r,
        (half * (1 + cd) - Fyf * sd - Fres) / p.m + vy * r,
        (latf + Fyr) / p.m - vx * r,
        (p.lf * latf - p.lr * Fyr) / p.Iz,
        (dc - delta) / p.tau_steer,
    )
    return ca.Function("f", [x, u], [dx])


def _nlp(ca, sym, p: VehicleParams, N: int, Nc: int, pred_dt: float, substeps: int,
         Qo, Ql, Po, Pl, Ro, Rl, F_s: float) -> dict:
    """The NLP {x: z, p: [x0, reference], f: J}, its symbols of type ``sym`` (``ca.SX`` or ``ca.MX``).

    One prediction step (``substeps`` RK4 substeps of the nominal model) and one stage
    cost are CasADi Functions over SX; the horizon calls them N times. Over SX the
    calls are inlined (one expression: fast in CasADi's virtual machine); over MX they
    stay calls (a small graph whose C code compiles in seconds, see nmpc_codegen.py).
    """
    f = _model(ca, p)
    h = pred_dt / substeps
    xs, us = ca.SX.sym("x", 7), ca.SX.sym("u", 2)
    x = xs
    for _ in range(substeps):
        k1 = f(x, us)
        k2 = f(x + 0.5 * h * k1, us)
        k3 = f(x + 0.5 * h * k2, us)
        k4 = f(x + h * k3, us)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("step", [xs, us], [x])
    # per predicted step k = 1..N: X_d, Y_d, ψ_d, v_xd, v_yd, r_d, F_ff, δ_d
    pk = ca.SX.sym("pk", 8)
    Xd, Yd, psid, vxd, vyd, rd, Fff, dd = (pk[i] for i in range(8))
    c, s = ca.cos(psid), ca.sin(psid)
    dX, dY = xs[0] - Xd, xs[1] - Yd
    cp, sp = ca.cos(xs[2]), ca.sin(xs[2])
    VX = xs[3] * cp - xs[4] * sp - (vxd * c - vyd * s)
    VY = xs[3] * sp + xs[4] * cp - (vxd * s + vyd * c)
    e = ca.vertcat(c * dX + s * dY, xs[3] - vxd, -s * dX + c * dY, -s * VX + c * VY, xs[2] - psid, xs[5] - rd)
    Q6 = np.zeros((6, 6))
    Q6[:2, :2] = Qo
    Q6[2:, 2:] = Ql
    P6 = np.zeros((6, 6))
    P6[:2, :2] = Po
    P6[2:, 2:] = Pl
    inputs = Ro[0, 0] * (us[0] - Fff) ** 2 + Rl[0, 0] * (us[1] - dd) ** 2
    stage = ca.Function("stage", [xs, us, pk], [ca.mtimes([e.T, Q6, e]) + inputs])
    final = ca.Function("final", [xs, us, pk], [ca.mtimes([e.T, P6, e]) + inputs])
    x0 = sym.sym("x0", 7)
    z = sym.sym("z", 2 * Nc)  # [F_0, δ_0, F_1, δ_1, ...]
    prm = sym.sym("p", 8 * N)
    x, J = x0, 0
    for k in range(N):
        j = min(k, Nc - 1)
        u = ca.vertcat(F_s * z[2 * j], z[2 * j + 1])
        x = step(x, u)
        J = J + (final if k == N - 1 else stage)(x, u, prm[8 * k:8 * k + 8])
    return {"x": z, "p": ca.vertcat(x0, prm), "f": J}


#: The solvers' options before `wavedrive bench nmpc` measured the current ones (kept to compare against).
IPOPT_OPTS_V1 = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 30,
                 "ipopt.tol": 1e-6, "ipopt.warm_start_init_point": "yes",
                 "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
                 "ipopt.mu_init": 1e-4}
SQP_OPTS_V1 = {"qpsol": "qrqp", "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
               "print_header": False, "print_iteration": False, "print_status": False, "print_time": False,
               "max_iter": 10, "error_on_fail": False}
#: The options in use. ``calc_lam_p`` off: CasADi no longer computes the multipliers of the
#: parameters after each solve (nothing reads them; the solution is bit-identical). IPOPT's
#: adaptive barrier update (``mu_strategy adaptive``, Nocedal, Wächter & Waltz 2009) instead of the
#: monotone one: from the warm start it needs fewer iterations to the same tolerance (1e-6).
#: Measured by `wavedrive bench nmpc` (its docstring has the numbers).
IPOPT_OPTS = {**IPOPT_OPTS_V1, "calc_lam_p": False, "ipopt.mu_strategy": "adaptive"}
SQP_OPTS = {**SQP_OPTS_V1, "calc_lam_p": False}
#: The projected Newton solver's stopping tolerance on |z - P(z - ∇f)|∞ (z: the decision
#: variables scaled to O(1), as IPOPT's ``tol`` 1e-6 is on its scaled optimality error).
NEWTON_TOL = 1e-6
_solvers: dict[str, object] = {}  # one CasADi solver per problem and options in a process (see NmpcController)


class NmpcState:
    """The warm start and the last solve's outcome. ``eval_us``: of the last solve's wall time, the
    part spent evaluating the problem's functions (cost, gradient, Hessian: CasADi's ``t_wall_nlp_*``
    stats), so a step's time splits into the problem's evaluations and the solver's own work
    (`wavedrive bench controllers` reports both)."""

    __slots__ = ("z", "lam_x", "lam_g", "status", "iters", "fails", "eval_us", "H")

    def __init__(self, z0: np.ndarray) -> None:
        self.z = z0
        self.lam_x = np.zeros(4)
        self.lam_g = np.zeros(0)
        self.status = ""
        self.iters = 0
        self.fails = 0
        self.eval_us = 0.0
        self.H = None  # the newton solver's Hessian, kept from step to step (`box_newton.BoxNewton.solve`)


class NmpcController:
    """Nonlinear MPC for both axes behind the common step interface."""

    name = "nmpc"

    def __init__(self, params: VehicleParams, dt: float = 0.02, N: int = 10, Nc: int = 2,
                 pred_dt: float = 0.04, substeps: int = 2, solver: str = "newton",
                 weights: LqrWeights | None = None, codegen: bool | None = None,
                 solver_options: dict | None = None) -> None:
        import casadi as ca

        if not (1 <= Nc <= N):
            raise ValueError(f"NMPC needs 1 <= Nc <= N, got N={N}, Nc={Nc}")
        if solver not in ("ipopt", "sqp", "newton"):
            raise ValueError(f"NMPC solver must be 'ipopt', 'sqp' or 'newton', got {solver!r}")
        self.p, self.dt, self.N, self.Nc, self.Ts, self.solver_name = params, dt, N, Nc, pred_dt, solver
        if solver != "newton":
            self.name = f"nmpc-{solver}"
        newton = solver == "newton"
        if newton:  # the IPOPT problem's functions (its compiled library, shared), solved by `BoxNewton`
            if solver_options is not None:
                raise ValueError("the newton solver takes no solver_options")
            solver = "ipopt"
        p = params
        w = weights or default_weights(p)
        Ql, Rl, Qo, Ro = w.Q_lat(), w.R_lat(), w.Q_long(), w.R_long(p)
        v_nom = p.design.v_nom
        _, Pl = dlqr(*lateral_dt(p, v_nom, pred_dt)[:2], Ql, Rl)
        _, Po = dlqr(*longitudinal_dt(p, v_nom, pred_dt), Qo, Ro)
        self.F_s = p.m * G  # decision variables scaled to O(1): F = F_s z_F, δ = z_δ
        self.backend = "vm"
        plugin, sname = ("ipopt", "nmpc") if solver == "ipopt" else ("sqpmethod", "nmpc_sqp")
        # ``solver_options`` replaces the solver's options (IPOPT_OPTS / SQP_OPTS) as a whole
        opts = dict((IPOPT_OPTS if solver == "ipopt" else SQP_OPTS) if solver_options is None else solver_options)
        if codegen is None:
            codegen = nmpc_codegen.enabled()
        # The problem and the options name the solver; the options decide which functions it needs.
        key = repr((p, N, Nc, pred_dt, substeps, w, solver, sorted(opts.items())))
        lib = None
        if codegen:
            # The same problem over MX: the horizon calls one compiled step and stage cost
            # instead of an unrolled expression (the SX Hessian is 118k instructions, ~4 MB of C).
            lib = nmpc_codegen.library(key, lambda: ca.nlpsol(
                sname, plugin, _nlp(ca, ca.MX, p, N, Nc, pred_dt, substeps, Qo, Ql, Po, Pl, Ro, Rl, self.F_s), opts))
        # One solver per problem in a process: a simulator run makes a controller, and loading the
        # library into a new solver costs ~45 ms of CPU. The solver keeps nothing between calls
        # that a step does not pass in (warm start and multipliers are in NmpcState).
        memo = f"{key}/{lib is not None}"
        if memo not in _solvers:
            if lib is not None:
                _solvers[memo] = ca.nlpsol(sname, plugin, str(lib), opts)
            else:
                _solvers[memo] = ca.nlpsol(sname, plugin, _nlp(ca, ca.SX, p, N, Nc, pred_dt, substeps, Qo, Ql, Po, Pl,
                                                              Ro, Rl, self.F_s), opts)
        self.solver = _solvers[memo]
        if lib is not None:
            self.backend = "compiled"
        self.lbz = np.tile([p.F_min / self.F_s, -p.delta_max], Nc)
        self.ubz = np.tile([p.F_max / self.F_s, p.delta_max], Nc)
        self._prm = np.empty(7 + 8 * N)
        self.newton = None
        if newton:
            from wavedrive.vehicle.controllers.box_newton import BoxNewton

            self.newton = BoxNewton(self.solver, self.lbz, self.ubz, lib, tol=NEWTON_TOL)

    def init_state(self) -> NmpcState:
        return NmpcState(np.zeros(2 * self.Nc))

    def _reference(self, ref: Reference, out: np.ndarray) -> None:
        """Extrapolate the desired trajectory over the horizon (kinematic bicycle, constant a_xd, δ_d)."""
        p, Ts = self.p, self.Ts
        L, k = p.L, p.lr / p.L
        X, Y, psi, v, d = ref.X_d, ref.Y_d, ref.psi_d, ref.v_d, ref.delta_d
        a = ref.a_xd
        beta = math.atan(k * math.tan(d))
        cb, sb, td = math.cos(beta), math.sin(beta), math.tan(d)
        for i in range(self.N):
            v1 = max(0.0, v + a * Ts)
            vm = 0.5 * (v + v1)
            r = vm * cb * td / L
            psim = psi + 0.5 * r * Ts
            X += vm * math.cos(psim + beta) * Ts
            Y += vm * math.sin(psim + beta) * Ts
            psi += r * Ts
            v = v1
            vx = v * cb
            o = 8 * i
            out[o:o + 8] = (X, Y, psi, vx, v * sb, v * cb * td / L,
                            p.m * a + nominal_resistance(p, vx), d)

    def step(self, state: NmpcState, ref: Reference, meas: Measurement) -> tuple[NmpcState, Command]:
        p = self.p
        prm = self._prm
        # Express the pose relative to the reference so the NLP sees small numbers and unwrapped angles.
        prm[:7] = (meas.X - ref.X_d, meas.Y - ref.Y_d, ref.psi_d + wrap(meas.psi - ref.psi_d),
                   meas.vx, meas.vy, meas.r, meas.delta)
        self._reference(ref, prm[7:])
        prm[7::8] -= ref.X_d
        prm[8::8] -= ref.Y_d
        if not np.all(np.isfinite(prm)):
            return state, Command(0.0, 0.0)
        z0 = np.clip(state.z, self.lbz, self.ubz)
        lam = None
        if self.newton is not None:
            z, state.iters, ok, state.H, state.eval_us = self.newton.solve(z0, prm, state.H)
            state.status = "Solve_Succeeded" if ok else "Not_Converged"
        else:
            sol = self.solver(x0=z0, p=prm, lbx=self.lbz, ubx=self.ubz, lam_x0=state.lam_x)
            st = self.solver.stats()
            state.status = st.get("return_status", "")
            state.iters = int(st.get("iter_count", 0))
            state.eval_us = 1e6 * sum(v for k, v in st.items() if k.startswith("t_wall_nlp_"))
            z, lam, ok = np.asarray(sol["x"]).ravel(), sol["lam_x"], bool(st.get("success", False))
        if not np.all(np.isfinite(z)):
            ok = False
            z = z0
        elif lam is not None:
            state.lam_x = np.asarray(lam).ravel()
        if not ok:
            state.fails += 1
            state.H = None  # newton: the next step starts from the Hessian at its own start
        state.z = z
        return state, saturate(p, self.F_s * float(z[0]), float(z[1]))


def NmpcSqpController(params: VehicleParams, dt: float = 0.02, **kw) -> NmpcController:
    """The same NMPC problem solved by SQP (sqpmethod + qrqp)."""
    kw.setdefault("solver", "sqp")
    return NmpcController(params, dt, **kw)


def NmpcIpoptController(params: VehicleParams, dt: float = 0.02, **kw) -> NmpcController:
    """The same NMPC problem solved by IPOPT."""
    kw.setdefault("solver", "ipopt")
    return NmpcController(params, dt, **kw)
