"""Tire linearizations against central finite differences of the force laws."""
import itertools

import numpy as np
import pytest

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
