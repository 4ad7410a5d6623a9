"""RBF grid (equ:rbfn1) and the adaptive controllers learning unknown forces."""

import math

import msgspec
import numpy as np
import pytest

from wavedrive.common.params import preset
from wavedrive.common.plant import Plant
from wavedrive.common.rbfn import GridSpec, RBFGrid
from wavedrive.common.signals import Environment
from wavedrive.vehicle.controllers import make
from wavedrive.vehicle.controllers.rbfn import RbfnConfig
from wavedrive.vehicle.trajectory import Trajectory


def test_width_rule_gives_rho_at_the_nearest_neighbour():
    g = RBFGrid(GridSpec(lo=(-1.0, -4.0), hi=(1.0, 4.0), n=(5, 3), rho=0.5))
    c = g.centers
    for j in range(g.size):
        h = g.activations(c[j]).copy()
        assert h[j] == pytest.approx(1.0)
        for d, spacing in enumerate((0.5, 4.0)):
            nb = c[j].copy()
            nb[d] += spacing
            match = np.nonzero(np.all(np.isclose(c, nb), axis=1))[0]
            if match.size:
                assert h[match[0]] == pytest.approx(0.5)


def test_grid_spec_rejects_bad_boxes():
    with pytest.raises(ValueError, match="lo < hi"):
        GridSpec(lo=(1.0,), hi=(0.0,), n=(3,))
    with pytest.raises(ValueError, match="n >= 2"):
        GridSpec(lo=(0.0,), hi=(1.0,), n=(1,))


def _track_speed_on_grade(gamma_n, seconds=40.0, grade_deg=4.0):
    p = preset("full")
    cfg = msgspec.structs.replace(RbfnConfig(), gamma_n=gamma_n)
    ctl = make("rbfn", p, 0.02, config=cfg)
    st = ctl.init_state()
    plant = Plant.at_speed(p, 20.0)
    traj = Trajectory(p)
    traj.reset(plant.measurement())
    env = Environment(slope=math.radians(grade_deg))
    errs = []
    for _ in range(int(seconds / 0.02)):
        m = plant.measurement()
        ref = traj.step(0.0, 0.0, 0.02)
        st, cmd = ctl.step(st, ref, m)
        plant.step(cmd, env, 0.02)
        errs.append(abs(m.vx - ref.v_xd) + abs(m.X - ref.X_d))
    return np.array(errs), st


def test_adaptive_network_learns_an_unmodelled_grade():
    errs, st = _track_speed_on_grade(15.0)
    n = len(errs)
    # the tracking error shrinks as the network learns the grade force
    assert errs[-n // 4:].max() < 0.2 * errs[: n // 4].max()
    # and the learned force is the grade + rolling resistance + drag (within 10 %)
    p = preset("full")
    th = math.radians(4.0)
    F_res = p.m * 9.81 * (math.sin(th) + p.f_roll * math.cos(th)) + 0.5 * 1.225 * p.CdA * 20.0**2
    assert st.f_hat == pytest.approx(F_res, rel=0.1)


def test_without_adaptation_the_grade_leaves_a_position_error():
    adaptive, _ = _track_speed_on_grade(15.0)
    fixed, _ = _track_speed_on_grade(0.0)
    assert fixed[-200:].mean() > 5 * adaptive[-200:].mean()


def test_lyapunov_matrices_are_positive_definite():
    for name in ("full", "scale"):
        ctl = make("rbfn", preset(name), 0.02)
        assert np.all(np.linalg.eigvalsh(ctl.P1) > 0)
        assert ctl.A2_max_real < 0


def test_non_finite_measurement_never_reaches_the_actuator():
    p = preset("full")
    ctl = make("rbfn", p, 0.02)
    st = ctl.init_state()
    traj = Trajectory(p)
    plant = Plant.at_speed(p, 10.0)
    traj.reset(plant.measurement())
    m = plant.measurement()
    m.vx = float("nan")
    st, cmd = ctl.step(st, traj.step(0.0, 0.0, 0.02), m)
    assert math.isfinite(cmd.F) and math.isfinite(cmd.delta)
