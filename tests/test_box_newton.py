"""The projected Newton solver (vehicle/controllers/box_newton.py), the `nmpc` controller's.

The solver's answers are checked against closed forms on small problems and against IPOPT
on the NMPC's own problem; its direction kernel (common/kernels.py) on hand-made cases.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from wavedrive.common import kernels
from wavedrive.common import scenario as S
from wavedrive.common.params import preset
from wavedrive.netem.sim import simulate
from wavedrive.vehicle.controllers import make, names, nmpc_codegen
from wavedrive.vehicle.controllers.box_newton import BoxNewton
from wavedrive.vehicle.controllers.nmpc import NmpcController

FULL = preset("full")


def _nlpsol(f_of_z, n: int, n_p: int):
    z, p = ca.SX.sym("z", n), ca.SX.sym("p", n_p)
    return ca.nlpsol("t", "ipopt", {"x": z, "p": p, "f": f_of_z(z, p)},
                     {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"})


def test_direction_kernel_is_newton_on_the_free_variables_and_descent_on_the_held_ones():
    H = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]])
    g = np.array([1.0, -2.0, 0.5])
    lb, ub = np.full(3, -1.0), np.full(3, 1.0)
    d = np.empty(3)
    assert not kernels.box_newton_direction(H, g, np.zeros(3), lb, ub, 1.0, d)
    np.testing.assert_allclose(d, -np.linalg.solve(H, g), rtol=1e-14)
    # z0 at its lower bound with the gradient pushing down: held, and the others solve their block
    z = np.array([-1.0, 0.0, 0.0])
    assert not kernels.box_newton_direction(H, g, z, lb, ub, 1.0, d)
    assert d[0] == -g[0]
    np.testing.assert_allclose(d[1:], -np.linalg.solve(H[1:, 1:], g[1:]), rtol=1e-14)
    # at its lower bound with the gradient pulling it inward: free
    assert not kernels.box_newton_direction(H, -g, z, lb, ub, 1.0, d)
    np.testing.assert_allclose(d, np.linalg.solve(H, g), rtol=1e-14)


def test_direction_kernel_shifts_an_indefinite_hessian_to_a_descent_direction():
    H = np.array([[1.0, 0.0], [0.0, -2.0]])
    d = np.empty(2)
    for g in (np.array([1.0, 1.0]), np.array([-0.3, 2.0]), np.array([0.0, -1e-3])):
        assert kernels.box_newton_direction(H, g, np.zeros(2), np.full(2, -5.0), np.full(2, 5.0), 1.0, d)
        assert g @ d < 0.0, (g, d)


@pytest.mark.parametrize("p", [(0.3, -0.2), (2.0, 0.5), (-3.0, -4.0), (0.9, 1.5)])
def test_a_separable_quadratic_is_solved_to_its_clipped_minimiser(p):
    """min (z0 - p0)² + 4 (z1 - p1)² over [-1, 1]²: the minimiser is p clipped into the box."""
    solver = _nlpsol(lambda z, p: (z[0] - p[0]) ** 2 + 4 * (z[1] - p[1]) ** 2, 2, 2)
    bn = BoxNewton(solver, np.full(2, -1.0), np.full(2, 1.0), tol=1e-10)
    z, it, ok, _, _ = bn.solve(np.zeros(2), np.array(p))
    assert ok and it <= 3, (it, ok)
    np.testing.assert_allclose(z, np.clip(p, -1.0, 1.0), atol=1e-10)


def test_a_nonconvex_problem_converges_to_ipopts_answer():
    """Rosenbrock's function in a box that cuts off its minimum at (1, 1): the answer lies on
    the bound z1 = 0.5; from (0, 0.5), where the Hessian is indefinite (∂²f/∂z0² = 2 - 400 z1 + 1200 z0² < 0)."""
    solver = _nlpsol(lambda z, p: (p[0] - z[0]) ** 2 + 100 * (z[1] - z[0] ** 2) ** 2, 2, 1)
    lb, ub = np.array([-2.0, -2.0]), np.array([2.0, 0.5])
    bn = BoxNewton(solver, lb, ub, tol=1e-9, max_iter=200)
    z, it, ok, _, _ = bn.solve(np.array([0.0, 0.5]), np.array([1.0]))
    ref = np.asarray(solver(x0=[0.0, 0.5], p=1.0, lbx=lb, ubx=ub)["x"]).ravel()
    assert ok, (z, it)
    np.testing.assert_allclose(z, ref, atol=1e-6)
    assert abs(z[1] - 0.5) < 1e-12 and bn.shifted >= 1  # the bound holds it; the start needed the shift


def _recorded(n: int):
    from wavedrive.netem.studies.bench_controllers import recorded_inputs

    return recorded_inputs()[:n]


@pytest.mark.skipif(not nmpc_codegen.enabled(), reason="no C compiler: the NMPC problem is not compiled here")
def test_newton_solves_the_nmpc_problem_as_ipopt_does_compiled_or_not():
    """Over 400 periods of the lateral 60 km/h run, each solve from IPOPT's own warm start: the
    decision variables agree within 1e-6 (measured: 7.3e-9 over 1500 periods, warm Hessian),
    through the compiled library (ctypes) and through CasADi's Functions alike."""
    ipopt = NmpcController(FULL, 0.02, solver="ipopt")
    newton = NmpcController(FULL, 0.02)
    assert newton.name == "nmpc" and newton.newton._lib is not None and ipopt.name == "nmpc-ipopt"
    slow = BoxNewton(newton.solver, newton.lbz, newton.ubz, lib=None, tol=newton.newton.tol)
    st = ipopt.init_state()
    H = H_slow = None
    worst = worst_paths = 0.0
    for i, (ref, meas) in enumerate(_recorded(400)):
        z0 = np.clip(st.z, ipopt.lbz, ipopt.ubz)
        st, _ = ipopt.step(st, ref, meas)
        p = ipopt._prm.copy()
        z, _, ok, H, _ = newton.newton.solve(z0, p, H)
        assert ok, i
        worst = max(worst, float(np.max(np.abs(z - st.z))))
        if i % 10 == 0:  # the CasADi path is slow: every tenth period
            zs, _, ok, H_slow, _ = slow.solve(z0, p, H_slow)
            assert ok, i
            worst_paths = max(worst_paths, float(np.max(np.abs(zs - z))))
    assert worst < 1e-6, worst
    assert worst_paths < 1e-6, worst_paths


def test_nmpc_is_newton_and_drives_the_lane_change_as_ipopt_does():
    """The closed loop with every command applied: 6 s of the 60 km/h lane change (into the
    change). Measured (`wavedrive bench nmpc --newton`, the tables' 12 NMPC runs): every table
    metric within 1.6e-8 of IPOPT's; here the trajectories within 1e-5 m / 1e-3 N."""
    assert {"nmpc", "nmpc-ipopt"} <= set(names()) and "nmpc-newton" not in names()
    assert make("nmpc", FULL).newton is not None and make("nmpc-ipopt", FULL).newton is None
    runs = [simulate(S.lateral(60.0, duration=6.0), controller=c, params=FULL, record=True, hold_on_overrun=False)
            for c in ("nmpc-ipopt", "nmpc")]
    a, b = runs
    assert np.max(np.abs(a.traces["Y"] - b.traces["Y"])) < 1e-5
    assert np.max(np.abs(a.traces["F"] - b.traces["F"])) < 1e-3
    assert np.max(np.abs(a.traces["Y"])) > 0.5  # it did change lanes


def test_newton_takes_no_solver_options():
    with pytest.raises(ValueError, match="the newton solver takes no solver_options"):
        NmpcController(FULL, 0.02, solver="newton", solver_options={"ipopt.tol": 1e-4})
    with pytest.raises(ValueError, match="'ipopt', 'sqp' or 'newton', got 'bfgs'"):
        NmpcController(FULL, 0.02, solver="bfgs")


def test_a_problem_with_constraints_is_refused():
    z = ca.SX.sym("z", 2)
    solver = ca.nlpsol("c", "ipopt", {"x": z, "f": z[0] ** 2 + z[1] ** 2, "g": z[0] + z[1]},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"})
    with pytest.raises(ValueError, match="bounds only; this one has 1 constraints"):
        BoxNewton(solver, np.zeros(2), np.ones(2))


def test_bench_nmpc_newton_pairs_each_ipopt_run_with_its_newton_run():
    from wavedrive.netem.studies.bench_nmpc import _key, jobs

    js = jobs(newton=True)
    assert len(js) == 24  # the tables' 12 NMPC runs, twice
    prev = [j for j in js if j["variant"] == "previous"]
    cur = [j for j in js if j["variant"] == "current"]
    assert {j["controller"] for j in prev} == {"nmpc-ipopt"} and {j["controller"] for j in cur} == {"nmpc"}
    assert all("controller_options" not in j for j in js)
    assert sorted(_key(j) for j in prev) == sorted(_key(j) for j in cur)
    assert len({_key(j) for j in js}) == 12
