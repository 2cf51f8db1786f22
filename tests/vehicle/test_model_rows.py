"""The printed VHS body matrices entry by entry against the paper's print, the rollover row against
the plant's own rollover index on both vehicles, and the VHS module's default model."""
import numpy as np
import pytest

import vehicle as V
from vehicle.derived import rollover_index
from vehicle.models import model_state, model_structure, vhs
from vehicle.params import GRAVITY


def test_the_printed_vhs_body_is_the_papers_print(dallara):
    """Transcribed from the paper's printed VHS matrices (its D' = m (I_xx + h_s^2 m - h_s^2 m_s), with
    0.5 k_s l_s^2 = k_phi, b_s l_s^2 = 2 c_phi, and I_xx the roll inertia about the sprung CoG)."""
    p, u, g = dallara, 50.0, GRAVITY
    m, ms, hs, Ixx = p.m, p.m_s, p.h_s, p.I_xx_roll - p.m_s * p.h_s ** 2
    ksls2, bsls2 = 2 * p.k_phi, 2 * p.c_phi
    Dp = m * (Ixx + hs ** 2 * m - hs ** 2 * ms)
    A, B, C = vhs.body_matrices(p, u, "paper")
    assert A[1, 3] == pytest.approx((-g * hs ** 2 * m * ms + 0.5 * hs * ksls2 * ms) / Dp, rel=1e-12)
    assert A[1, 4] == pytest.approx(bsls2 * hs * ms / Dp, rel=1e-12)
    assert A[4, 3] == pytest.approx((g * hs * m ** 2 - 0.5 * ksls2 * m) / Dp, rel=1e-12)
    assert A[4, 4] == pytest.approx(-bsls2 * m / Dp, rel=1e-12)
    assert B[1, 1] == pytest.approx((Ixx + m * hs ** 2) / Dp, rel=1e-12)
    assert B[4, 1] == pytest.approx(m * hs / (2 * Dp), rel=1e-12)
    assert C[1] == pytest.approx((g * m ** 2 * hs ** 2 + g * Ixx * m) / Dp, rel=1e-12)
    assert C[4] == pytest.approx(-g * hs * m ** 2 / Dp, rel=1e-12)
    assert (A[0, 1], A[1, 2], A[3, 4], B[2, 2]) == (1.0, -u, 1.0, 1.0 / p.I_zz)


def test_the_vhs_modules_default_model_is_the_corrected_one(dallara):
    op = V.straight_operating_point(dallara, 50.0)
    direct, dispatched = vhs.linear_model(dallara, op), V.linear_model(dallara, op)
    for f in ("A", "B", "E", "C_phi"):
        np.testing.assert_array_equal(getattr(direct, f), getattr(dispatched, f))
    assert direct.variant == "corrected"


@pytest.mark.parametrize("name", ["general_ev", "dallara_av21"])
def test_the_rollover_row_is_the_plants_rollover_index(name):
    """H x of the rollover row at the model state of a rolling plant state is the plant's RI (the VHS
    model carries its roll angle with the opposite sign), and the row is named for it."""
    from vehicle.problem import build_problem, paper_settings
    p = V.load_vehicle(name)
    plant = V.Plant(p, V.make_tire(p))
    x = plant.state_vector(u=25.0, phi=0.03, phi_dot=-0.2)
    s = paper_settings(p, constraints=("rollover",))
    n = 8 if p.model == "general_ev" else 5
    prob = build_problem(p, s, x, np.zeros(8), np.zeros(n))
    i = prob.constraint_names.index("rollover")
    struct = model_structure(p, 25.0, s.variant, s.path_model)
    xm = model_state(p, x, struct)
    assert prob.H[i] @ xm == pytest.approx(rollover_index(p, 0.03, -0.2), rel=1e-12)
    assert (prob.h_lb[i], prob.h_ub[i]) == (-p.RI_max, p.RI_max)


def _quadratic_in_speed(p, u, *args):
    """The VHS structure at speed u^2 / 50: not affine in u, so it cannot be cached as A0 + u A1."""
    return vhs.build_structure(p, u * u / 50.0, *args)


def test_a_structure_not_affine_in_speed_is_built_at_each_speed(dallara):
    from vehicle.models.common import speed_structure
    for u in (40.0, 55.0):
        got = speed_structure(_quadratic_in_speed, dallara, u, "corrected", True)
        want = vhs.build_structure(dallara, u * u / 50.0, "corrected", True)
        np.testing.assert_array_equal(got.A_struct, want.A_struct)
        np.testing.assert_array_equal(got.C_kappa, want.C_kappa)


def test_a_structures_arrays_are_read_only(dallara):
    """A structure is cached and shared by every step at its speed: writing into it is refused."""
    s = vhs.structure(dallara, 50.0)
    fresh = vhs.build_structure(dallara, 50.0)
    for struct in (s, fresh):
        with pytest.raises(ValueError, match="read-only"):
            struct.A_struct[0, 0] = 1.0
        with pytest.raises(ValueError, match="read-only"):
            struct.BL[0, 0] = 1.0
