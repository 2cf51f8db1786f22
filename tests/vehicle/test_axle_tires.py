"""Tires per axle and load: per-wheel laws against the single-law closed forms, the load-scaled
magic formula's stiffness by finite differences, the front slip-angle constraint binding both ways."""
import dataclasses

import numpy as np
import pytest

import vehicle as V
from vehicle.tires import PacejkaTire
from vehicle.geometry import WHEELS

from tests.tolerances import TOL


@pytest.fixture(scope="module")
def bmw():
    return V.load_vehicle("commonroad_bmw_320i")


def test_per_axle_stiffness_is_each_axles_own_law(bmw):
    tire = V.make_tire(bmw)
    assert bmw.C_alpha_f == pytest.approx(64.1e3, rel=2e-3) and bmw.C_alpha_r == pytest.approx(53.4e3, rel=2e-3)
    alpha, F_z = np.array([0.02, 0.03, 0.01, 0.04]), np.array([2500.0, 3300.0, 2100.0, 2800.0])
    lin = tire.linearize(alpha, np.zeros(4), F_z)
    for i, w in enumerate(WHEELS):
        C = bmw.C_alpha_f if w[0] == "f" else bmw.C_alpha_r
        F0 = tire.F_z0[i]
        one = PacejkaTire(C, bmw.C_sigma, bmw.mu_y, bmw.pacejka_C, bmw.pacejka_E, F_z0=F0)
        # the closed form: D sin(C atan(B a - E (B a - atan(B a)))), B = C_alpha/(C mu F_z0)
        B = C / (bmw.pacejka_C * bmw.mu_y * F0)
        phi = B * alpha[i] - bmw.pacejka_E * (B * alpha[i] - np.arctan(B * alpha[i]))
        closed = bmw.mu_y * F_z[i] * np.sin(bmw.pacejka_C * np.arctan(phi))
        assert lin.F_y[i] == pytest.approx(closed, rel=TOL["oracle"])
        assert tire.wheel(i).forces(alpha[i], 0.0, F_z[i])[1] == pytest.approx(closed, rel=TOL["oracle"])
        assert one.forces(alpha[i], 0.0, F_z[i])[1] == pytest.approx(closed, rel=TOL["oracle"])


def test_load_scaled_stiffness_follows_the_load(bmw):
    """dF_y/dalpha at zero slip is C_alpha F_z / F_z0 (finite differences), and the peak is mu F_z."""
    tire = V.make_tire(bmw).wheel(0)
    h = 1e-7
    for F_z in (1500.0, tire.F_z0, 4500.0):
        slope = (tire.forces(h, 0.0, F_z)[1] - tire.forces(-h, 0.0, F_z)[1]) / (2 * h)
        assert slope == pytest.approx(bmw.C_alpha_f * F_z / tire.F_z0, rel=TOL["fd_rel"])
        peak = max(tire.forces(a, 0.0, F_z)[1] for a in np.linspace(0.0, 0.4, 4001))
        assert peak == pytest.approx(bmw.mu_y * F_z, rel=1e-4)


def test_one_stiffness_files_stay_as_they_were(dallara):
    assert dallara.C_alpha_f is None and dallara.cornering_stiffness == dallara.C_alpha
    with pytest.raises(V.VehicleFileError, match="both C_alpha_f and C_alpha_r"):
        dallara.replace(C_alpha_f=9000.0)


@pytest.mark.ipopt
def test_front_slip_constraint_binds_on_both_sides(bmw):
    from realtime import RealtimeMPC
    from reference.cftoc import CFTOC
    from vehicle.problem import SettingsError, paper_settings
    p = bmw.replace(alpha_front_max=0.02)
    s = paper_settings(p, path_model=True, Q=(100.0, 30.0, 10.0, 10.0, 20.0, 5.0), R=(1000.0,),
                       steer_rate_max=0.4, constraints=("rear_slip", "yaw_rate", "front_slip"))
    x = V.Plant(p, V.make_tire(p)).state_vector(u=35.0, y=2.0)
    out = RealtimeMPC(p, s, tol=1e-9).step(x, np.zeros(8), np.zeros(6))
    prob = out.problem
    i = prob.constraint_names.index("front_slip_front")
    # the front slip of the plan, from its own definition: steer - (v_y + l_f r)/u at each stage
    X = out.plan_x[1:]
    steer = prob.increments(out.plan_u)[:, 0]
    v, r = X[:, prob.states.index("v_y")], X[:, prob.states.index("r")]
    alpha_f = steer - (v + p.l_f * r) / 35.0
    assert alpha_f.max() == pytest.approx(0.02, abs=1e-9) and alpha_f.min() == pytest.approx(-0.02, abs=1e-9)
    assert np.allclose(X @ prob.H[i] + prob.W0[1] * 0, alpha_f, atol=1e-12)
    sol = CFTOC().solve(prob)
    assert sol.status == "optimal" and np.abs(sol.u - out.plan_u).max() < 1e-8
    with pytest.raises(SettingsError, match="front_slip constraint needs steer_rate_max"):
        dataclasses.replace(s, steer_rate_max=None)
