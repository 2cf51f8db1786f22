"""Tire linearizations against central finite differences of the force laws."""
import itertools

import numpy as np
import pytest

import vehicle as V
from tests.tolerances import TOL
from vehicle.tires import DUGOFF_S_FLOOR, DugoffTire, LinearTire, PacejkaTire

FZ = 2000.0
DUGOFF = [DugoffTire(8000.0, 10000.0, 1.0, "tan"), DugoffTire(47275.0, 80000.0, 1.0, "small_angle")]
# a grid that crosses alpha = 0, sigma = 0 and lambda = 1 (for the first tire at
# sigma = 0, lambda = 1 where C_alpha |tan alpha| = mu F_z / 2, alpha ~ 0.124)
ALPHAS = [-0.3, -0.124, -0.05, -1e-3, 0.0, 1e-3, 0.02, 0.1, 0.1245, 0.2, 0.4]
SIGMAS = [-0.2, -0.05, -1e-3, 0.0, 1e-3, 0.03, 0.15]


def _fd(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


def _lam(tire, a, s):
    t = np.tan(a) if tire.form == "tan" else a
    S = np.sqrt((tire.C_sigma * s) ** 2 + (tire.C_alpha * t) ** 2 + DUGOFF_S_FLOOR**2)
    return tire.mu * FZ * (1 + s) / (2 * S)


@pytest.mark.parametrize("tire", DUGOFF + [PacejkaTire(8000.0, 10000.0, 1.0), LinearTire(8000.0, 10000.0)],
                         ids=["dugoff_tan", "dugoff_small", "pacejka", "linear"])
def test_partials_match_finite_differences(tire):
    h = 1e-7
    checked = 0
    for a, s in itertools.product(ALPHAS, SIGMAS):
        lin = tire.linearize(a, s, FZ)
        Fx, Fy = tire.forces(a, s, FZ)
        assert lin.F_x == pytest.approx(Fx) and lin.F_y == pytest.approx(Fy)
        if isinstance(tire, DugoffTire):
            # the law has a kink of its 2nd derivative at lambda = 1 and the S floor
            # near zero slip; skip points within one FD step of either
            lam_a = [_lam(tire, a + d, s) for d in (-h, h)]
            lam_s = [_lam(tire, a, s + d) for d in (-h, h)]
            if (min(lam_a) < 1 < max(lam_a)) or (min(lam_s) < 1 < max(lam_s)):
                continue
        dfy = _fd(lambda x: tire.forces(x, s, FZ)[1], a, h)
        dfx = _fd(lambda x: tire.forces(a, x, FZ)[0], s, h)
        scale_a, scale_s = tire.C_alpha, tire.C_sigma
        assert abs(lin.c_alpha - dfy) <= TOL["fd_rel"] * scale_a, (a, s, lin.c_alpha, dfy)
        assert abs(lin.c_sigma - dfx) <= TOL["fd_rel"] * scale_s, (a, s, lin.c_sigma, dfx)
        checked += 1
    assert checked >= len(ALPHAS) * len(SIGMAS) - 6


@pytest.mark.parametrize("tire", DUGOFF, ids=["tan", "small"])
def test_grid_really_crosses_lambda_one(tire):
    lams = [_lam(tire, a, s) for a, s in itertools.product(ALPHAS, SIGMAS)]
    assert min(lams) < 1 < max(l for l in lams if np.isfinite(l))


@pytest.mark.parametrize("tire", DUGOFF, ids=["tan", "small"])
def test_dugoff_special_cases(tire):
    # zero slip: S = 0 gives c~ = C_alpha and dF_x/dsigma = C_sigma
    lin = tire.linearize(0.0, 0.0, FZ)
    assert lin.c_alpha == pytest.approx(tire.C_alpha, rel=1e-12)
    assert lin.c_sigma == pytest.approx(tire.C_sigma, rel=1e-12)
    # pure lateral slip below saturation (lambda < 1): rho = 1, closed form
    # c~ = C_alpha J (lambda(2 - lambda) - 2 lambda (1 - lambda)) = C_alpha J lambda^2
    a = 0.2
    lam = _lam(tire, a, 0.0)
    assert lam < 1
    J = 1 / np.cos(a) ** 2 if tire.form == "tan" else 1.0
    assert tire.linearize(a, 0.0, FZ).c_alpha == pytest.approx(tire.C_alpha * J * lam**2, rel=1e-9)
    # continuity of c~ across lambda = 1 (the authors' branch was discontinuous)
    a_star = np.arctan(tire.mu * FZ / (2 * tire.C_alpha)) if tire.form == "tan" else tire.mu * FZ / (2 * tire.C_alpha)
    lo, hi = tire.linearize(a_star * (1 + 1e-9), 0.0, FZ), tire.linearize(a_star * (1 - 1e-9), 0.0, FZ)
    assert lo.c_alpha == pytest.approx(hi.c_alpha, rel=1e-6)
    # deep saturation (lambda << 1): f = lambda (2 - lambda) with b = S, so F_y = mu F_z (1 - lambda/2)
    # -> mu F_z, and c~ = C_alpha J lambda^2 -> 0 (closed forms at the point)
    a_deep = 1.2 if tire.form == "tan" else 3.0
    sat = tire.linearize(a_deep, 0.0, FZ)
    lam = _lam(tire, a_deep, 0.0)
    J = 1 / np.cos(a_deep) ** 2 if tire.form == "tan" else 1.0
    assert lam < 0.2
    assert sat.F_y == pytest.approx(tire.mu * FZ * (1 - lam / 2), rel=1e-6)
    assert sat.c_alpha == pytest.approx(tire.C_alpha * J * lam**2, rel=1e-6)
    assert sat.c_alpha < 0.05 * tire.C_alpha * J


def test_pacejka_small_slip_stiffness_equals_file_value():
    tire = PacejkaTire(8000.0, 10000.0, 1.0)
    for fz in (1000.0, 3000.0):
        lin = tire.linearize(0.0, 0.0, fz)
        assert lin.c_alpha == pytest.approx(8000.0) and lin.c_sigma == pytest.approx(10000.0)


@pytest.mark.parametrize("model", ["dugoff", "dugoff_small_angle", "pacejka", "pacejka_load", "linear"])
def test_make_tire_builds_each_law_from_the_vehicle_file(model):
    """Every field from the file (friction scaled by mu_scale); the load-scaled Pacejka's reference
    loads are the static per-wheel loads m g (l_other / l) / 2, worked out here."""
    from vehicle.tires import DugoffTire, LinearTire, PacejkaTire
    p = V.load_vehicle("dallara_av21").replace(dugoff_form="small_angle", pacejka_C=1.4, pacejka_E=-0.3)
    t = V.make_tire(p, model, mu_scale=0.5)
    cls = {"dugoff": DugoffTire, "dugoff_small_angle": DugoffTire, "pacejka": PacejkaTire,
           "pacejka_load": PacejkaTire, "linear": LinearTire}[model]
    assert type(t) is cls
    assert t.C_alpha == p.cornering_stiffness and t.C_sigma == p.C_sigma
    if model != "linear":
        assert t.mu == pytest.approx(0.5 * p.mu_y)
    if model.startswith("dugoff"):
        assert t.form == "small_angle"           # the file's form, and the forced one
    if model.startswith("pacejka"):
        assert (t.C, t.E) == (1.4, -0.3)
        l = p.l_f + p.l_r
        front, rear = p.m * 9.81 * p.l_r / l / 2, p.m * 9.81 * p.l_f / l / 2
        if model == "pacejka":
            assert t.F_z0 is None
        else:
            assert t.F_z0 == pytest.approx((front, front, rear, rear), rel=1e-4)


def test_unknown_tire_model_is_refused_naming_the_known_ones():
    p = V.load_vehicle("dallara_av21")
    with pytest.raises(ValueError, match="unknown tire model 'magic'; expected dugoff, dugoff_small_angle, "
                                         "pacejka, pacejka_load or linear"):
        V.make_tire(p, "magic")


def test_linear_tire_linearization_is_its_own_forces_and_constant_stiffness():
    t = V.LinearTire(5e4, 7e4)
    lin = t.linearize([0.01, -0.02], [0.05, 0.0], [3000.0, 4000.0])
    np.testing.assert_array_equal(lin.alpha, [0.01, -0.02])
    np.testing.assert_array_equal(lin.sigma, [0.05, 0.0])
    np.testing.assert_array_equal(lin.F_z, [3000.0, 4000.0])
    np.testing.assert_allclose(lin.F_x, [3500.0, 0.0])
    np.testing.assert_allclose(lin.F_y, [500.0, -1000.0])
    np.testing.assert_array_equal(lin.c_alpha, [5e4, 5e4])
    np.testing.assert_array_equal(lin.c_sigma, [7e4, 7e4])
    assert lin.F_x.shape == lin.c_alpha.shape == (2,)


def test_zero_slip_gives_zero_force_not_nan():
    """At alpha = sigma = 0 the Dugoff law's S is its floor alone: finite, and the forces are 0."""
    for tire in DUGOFF:
        fx, fy = tire.forces(0.0, 0.0, FZ)
        assert fx == 0.0 and fy == 0.0
        lin = tire.linearize(0.0, 0.0, FZ)
        assert np.isfinite(lin.c_alpha) and np.isfinite(lin.c_sigma)


@pytest.mark.parametrize("tire", [DugoffTire(8000.0, 10000.0, 1.0), PacejkaTire(8000.0, 10000.0, 1.0)])
def test_linearization_records_its_operating_point(tire):
    lin = tire.linearize([0.01, 0.02], [0.03, -0.01], [1500.0, 2500.0])
    np.testing.assert_array_equal(lin.alpha, [0.01, 0.02])
    np.testing.assert_array_equal(lin.sigma, [0.03, -0.01])
    np.testing.assert_array_equal(lin.F_z, [1500.0, 2500.0])


@pytest.mark.parametrize("cls", [DugoffTire, PacejkaTire, LinearTire])
def test_per_wheel_parameters_give_each_wheel_its_own_law(cls):
    front, rear = 9000.0, 7000.0
    tire = cls((front, front, rear, rear), 10000.0, 1.0) if cls is not LinearTire else cls((front, front, rear, rear), 10000.0)
    assert [tire.wheel(i).C_alpha for i in range(4)] == [front, front, rear, rear]
    assert tire.wheel(2).forces(0.01, 0.0, FZ)[1] == cls(*((rear, 10000.0, 1.0) if cls is not LinearTire
                                                           else (rear, 10000.0))).forces(0.01, 0.0, FZ)[1]
