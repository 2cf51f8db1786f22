"""A speed that is not held exactly (a plant with its own speed controller) costs no rebuild of the
settings' and the model's speed-independent parts, and changes no number."""
import numpy as np
import pytest

import vehicle as V
import vehicle.problem as problem_mod
from vehicle.models import general_ev, vhs
from vehicle.problem import build_problem, paper_settings


@pytest.mark.parametrize("name", ["dallara_av21", "general_ev"])
def test_varying_speed_rebuilds_nothing_speed_independent(name, monkeypatch):
    p = V.load_vehicle(name)
    settings = paper_settings(p, path_model=True) if p.model == "vhs" else paper_settings(p)
    mod = vhs if p.model == "vhs" else general_ev
    calls = {"body": 0, "decisions": 0}
    body, decisions = mod.body_matrices, problem_mod.decision_map

    def counted_body(*a, **k):
        calls["body"] += 1
        return body(*a, **k)

    def counted_decisions(*a, **k):
        calls["decisions"] += 1
        return decisions(*a, **k)
    monkeypatch.setattr(mod, "body_matrices", counted_body)
    monkeypatch.setattr(problem_mod, "decision_map", counted_decisions)
    plant = V.Plant(p, V.make_tire(p))
    n = 6 if p.model == "vhs" else 8
    speeds = 30.0 + 1e-3 * np.arange(40)
    for u in speeds:
        build_problem(p, settings, plant.state_vector(u=u, v_y=0.1), np.zeros(8), np.zeros(n))
    # once per vehicle and variant (three speeds split it into A0 + u A1), not once per speed
    assert calls["body"] <= 3 and calls["decisions"] <= 1, calls


@pytest.mark.parametrize("name, variants", [("dallara_av21", [("corrected", True), ("corrected", False),
                                                              ("paper", True), ("paper", False)]),
                                            ("general_ev", [("corrected",), ("paper",)])])
def test_speed_structure_equals_the_direct_build_bitwise(name, variants):
    p = V.load_vehicle(name)
    mod = vhs if p.model == "vhs" else general_ev
    for args in variants:
        for u in (3.7, 22.2, 50.0, 50.000001):
            a, b = mod.structure(p, u, *args), mod.build_structure(p, u, *args)
            for f in ("A_struct", "BL", "T_fixed", "E_direct", "C_phi", "C_kappa"):
                assert np.array_equal(getattr(a, f), getattr(b, f)), (args, u, f)
