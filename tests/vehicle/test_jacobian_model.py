"""linearization = "jacobian": the MPC model is the plant's own Jacobian, checked against central
finite differences of the Python-float plant (an engine independent of the AD that builds it)."""
import numpy as np
import pytest

import vehicle as V
from vehicle.models import model_structure
from vehicle.models.jacobian import jacobian_model
from vehicle.models.vhs import ROLL_SIGN
from vehicle.plant import plant_states

SOURCE = {"y": "y", "e_y": "y", "e_psi": "psi"}


def _fd(fun, x0, h):
    cols = []
    for i in range(len(x0)):
        e = np.zeros(len(x0))
        e[i] = h[i]
        cols.append((fun(x0 + e) - fun(x0 - e)) / (2 * h[i]))
    return np.array(cols).T


def _points():
    ev = V.load_vehicle("general_ev")
    da = V.load_vehicle("dallara_av21")
    pe = V.Plant(ev, V.make_tire(ev), engine="python")
    x_ev = pe.state_vector(u=22.0, v_y=0.5, r=0.35, phi=0.03, phi_dot=0.1)
    x_ev[-4:] = x_ev[plant_states(ev).index("u")] / ev.R_w * np.array([1.4, 0.9, 1.2, 1.05])   # slip up to 0.4
    w_ev = np.array([300.0, 0.04, -150.0, 0.04, 500.0, 0.0, 200.0, 0.0])
    pd_ = V.Plant(da, V.make_tire(da), engine="python")
    x_da = pd_.state_vector(u=50.0, v_y=-0.6, r=0.12, phi=-0.02, phi_dot=0.05, psi=0.2)
    w_da = np.array([0.0, 0.02, 0.0, 0.02, 0.0, 0.0, 0.0, 0.0])
    return [("ev curve, wheel slip 0.4", ev, x_ev, w_ev, 0.0, False, "torque_vectoring", 0.0),
            ("dallara curve on a 23 deg bank", da, x_da, w_da, 0.4, False, "front_steer", 0.0),
            ("dallara path model, line at 0.15 rad", da, x_da, w_da, 0.4, True, "front_steer", 0.15)]


@pytest.mark.parametrize("case", _points(), ids=lambda c: c[0])
def test_jacobian_model_equals_finite_differences(case):
    _, p, x, W, bank, path, act, psi_ref = case
    tire = V.make_tire(p)
    struct = model_structure(p, x[plant_states(p).index("u")], "corrected", path)
    roll = ROLL_SIGN if p.model == "vhs" else 1.0
    lm = jacobian_model(p, tire, struct, x, W, act, bank, psi_ref, roll)
    names = plant_states(p)
    idx = [names.index(SOURCE.get(s, s)) for s in lm.states]
    S = np.array([roll if s in ("phi", "phi_dot") else 1.0 for s in lm.states])
    xl = x.copy()
    xl[names.index("psi")] -= psi_ref

    def rhs(xp, w=W, b=bank):
        return V.Plant(p, tire, V.Environment(bank=b, hold_speed=True), engine="python").rhs_vector(xp, w)

    def model_rhs_of_state(xm):
        xp = xl.copy()
        xp[idx] = S * xm
        return S * rhs(xp)[idx]
    xm0 = S * xl[idx]
    A_fd = _fd(model_rhs_of_state, xm0, 1e-6 * np.maximum(1.0, np.abs(xm0)))
    E_fd = _fd(lambda w: S * rhs(xl, w)[idx], W, 1e-6 * np.maximum(1.0, np.abs(W)))
    C_fd = _fd(lambda b: S * rhs(xl, W, b[0])[idx], np.array([bank]), np.array([1e-6]))[:, 0]
    for name, got, ref in (("A", lm.A, A_fd), ("E", lm.E, E_fd), ("C_phi", lm.C_phi, C_fd)):
        scale = np.maximum(np.abs(ref), 1e-3 * np.abs(ref).max())
        err = np.abs(got - ref) / scale
        assert err.max() < 1e-6, (name, np.unravel_index(err.argmax(), err.shape), err.max())
    # the model's derivative at the operating point is the plant's there
    xm = xm0.copy()
    np.testing.assert_allclose(lm.A @ xm + lm.E @ W + lm.D + lm.C_phi * bank, S * rhs(xl)[idx], rtol=1e-12, atol=1e-9)


def test_ev_jacobian_sees_load_transfer_the_paper_model_freezes():
    """Off straight running the paper's EV model keeps the tire loads of the operating point: its
    d(omega_dot)/d(phi) is 0 where the plant's is large (the issue's 1.6e4 1/s^2 at slip 0.4)."""
    _, p, x, W, bank, path, act, _ = _points()[0]
    tire = V.make_tire(p)
    struct = model_structure(p, x[plant_states(p).index("u")])
    lm = jacobian_model(p, tire, struct, x, W, act)
    paper = V.linear_model(p, V.operating_point(p, x, W, tire), act)
    i_phi, i_w = lm.states.index("phi"), lm.states.index("omega_fl")
    assert abs(lm.A[i_w, i_phi]) > 1e3
    assert abs(paper.A[i_w, i_phi]) < 1e-9 * abs(lm.A[i_w, i_phi])
