"""The compiled stage kernel (realtime.kernel.stage) against vehicle's numpy path.

The numpy path is itself checked against finite differences of the plant and an ODE
solve (tests/vehicle); here the compiled one must give its numbers, for every tire
law the kernel knows, both vehicles, both model variants and the path form, at
states with steer, roll, bank and slip, and must hand back what it does not know.
"""
import numpy as np
import pytest

import vehicle as V
from realtime import kernel
from vehicle.models import model_state, model_structure
from tests.tolerances import TOL
from vehicle.problem import build_problem, numpy_stage, paper_settings

pytestmark = pytest.mark.skipif(not kernel.available(), reason=f"no compiled kernel: {kernel.status}")

TIRES = ("dugoff", "dugoff_small_angle", "pacejka", "linear")


def _states(p, plant, rng, k=6):
    """Plant states and actuations around high-speed cornering, steer on all four wheels."""
    out = []
    for _ in range(k):
        u = 20.0 + 40.0 * rng.random()
        x = plant.state_vector(u=u, v_y=rng.normal() * 0.8, r=rng.normal() * 0.3, phi=rng.normal() * 0.02,
                               phi_dot=rng.normal() * 0.1)
        names = V.plant_states(p)
        for w in ("fl", "fr", "rl", "rr"):
            if f"omega_{w}" in names:
                x[names.index(f"omega_{w}")] = u / p.R_w * (1 + rng.normal() * 0.05)
        W = np.zeros(8)
        W[0::2] = rng.normal(size=4) * 200.0
        W[1::2] = rng.normal(size=4) * 0.03
        out.append((x, W, float(rng.normal() * 0.1)))
    return out


def _close(a, b, what):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape, what
    scale = max(1.0, float(np.abs(b).max(initial=0.0)))
    assert np.allclose(a, b, rtol=TOL["compiled"], atol=TOL["compiled"] * scale), (what, np.abs(a - b).max())


@pytest.mark.parametrize("tire_model", TIRES)
@pytest.mark.parametrize("case", [("general_ev", "corrected", False), ("general_ev", "paper", False),
                                  ("dallara_av21", "corrected", False), ("dallara_av21", "paper", False),
                                  ("dallara_av21", "corrected", True)])
def test_stage_kernel_equals_the_numpy_path(tire_model, case):
    name, variant, path = case
    p = V.load_vehicle(name)
    plant = V.Plant(p, V.make_tire(p))
    tire = V.make_tire(p, tire_model, mu_scale=0.8)
    s = paper_settings(p, variant=variant, **({"path_model": True} if path else {}))
    rng = np.random.default_rng(hash((tire_model, case)) % 2**32)
    for x, W, bank in _states(p, plant, rng):
        struct = model_structure(p, x[V.plant_states(p).index("u")], variant, path)
        x0 = model_state(p, x, struct, y_ref=0.3)
        op_c, d_c, caps_c = kernel.stage(p, s, x, W, tire, bank, x0)
        op_n, d_n, caps_n = numpy_stage(p, s, x, W, tire, bank, x0)
        for f in ("alpha", "sigma", "F_z", "F_x", "F_y", "c_alpha", "c_sigma"):
            _close(getattr(op_c.tires, f), getattr(op_n.tires, f), f)
        _close(op_c.omega, op_n.omega, "omega")
        assert op_c.yaw_rate == pytest.approx(op_n.yaw_rate, rel=1e-15)
        for f in ("A", "E", "B", "D", "C_phi", "C_kappa", "T_w"):
            _close(getattr(d_c.model, f), getattr(d_n.model, f), f)
        for f in ("Ad", "Ed", "Bd", "Dd", "Cd_phi", "Cd_kappa"):
            _close(getattr(d_c, f), getattr(d_n, f), f)
        assert d_c.states == d_n.states and d_c.model.kind == d_n.model.kind
        for k, what in enumerate(("drive", "brake", "circle")):
            _close(caps_c[k], caps_n[k], what)
        assert kernel.stage(p, s, x, W, tire, bank)[2] is None       # no model state: no caps


@pytest.mark.parametrize("linearization", ["paper", "trajectory"])
def test_problems_built_with_and_without_the_stage_kernel_agree(linearization):
    p = V.load_vehicle("general_ev")
    plant = V.Plant(p, V.make_tire(p))
    s = paper_settings(p, linearization=linearization)
    rng = np.random.default_rng(3)
    ref = np.array([0, 0.3, 0, 0, *(4 * [25.0 / p.R_w])])
    ltv = 0
    for x, W, bank in _states(p, plant, rng, 4):
        W[1::2] = 0.0
        first = build_problem(p, s, x, W, ref, bank=bank)
        u_prev = rng.normal(size=(s.N, first.m)) * 20.0          # a previous plan: the stages differ
        plan = (first.simulate(u_prev), u_prev, W)
        a = build_problem(p, s, x, W, ref, bank=bank, stage=kernel.stage, zoh=kernel.zoh, previous_plan=plan)
        b = build_problem(p, s, x, W, ref, bank=bank, previous_plan=plan)
        assert a.info["linearization"] == b.info["linearization"]
        assert a.info["time_invariant"] == (a.info["linearization"] != "trajectory")
        ltv += a.info["linearization"] == "trajectory"
        for f in ("A", "B", "Ed", "Dd", "Cphi", "x0", "x_ref", "u_lb", "u_ub", "P"):
            _close(getattr(a, f), getattr(b, f), f)
    assert ltv >= 1 or linearization == "paper"       # the LTV branch was exercised


def test_the_stage_kernel_hands_back_what_it_does_not_know():
    p = V.load_vehicle("dallara_av21")
    plant = V.Plant(p, V.make_tire(p))
    x = plant.state_vector(u=50.0)
    s = paper_settings(p)

    class OwnTire(V.DugoffTire):            # a user's law: the kernel cannot know its forces
        pass
    assert kernel.stage(p, s, x, np.zeros(8), OwnTire(1e5, 1e5, 1.0)) is None
    euler = paper_settings(p, discretization="euler")
    assert kernel.stage(p, euler, x, np.zeros(8), V.make_tire(p)) is None
    # a state the models divide by zero at: the numpy path decides what happens
    bad = x.copy()
    bad[V.plant_states(p).index("u")] = 1e-300
    assert kernel.stage(p, s, bad, np.zeros(8), V.make_tire(p)) is None
