"""Trim and oval geometry against closed forms."""
import math

import numpy as np
import pytest

import vehicle as V
from vehicle.params import GRAVITY
from vehicle.track import CheckpointPath, Oval
from vehicle.trim import trim


def test_bank_trim_needs_the_slip_the_issue_quotes(dallara):
    t = trim(dallara, V.make_tire(dallara), 50.0, bank=0.4)
    # holding a straight line across a 23 degree bank: ~0.1 rad of slip at these stiffnesses
    assert 0.09 < t.max_abs_alpha < 0.12
    # the tires carry the downhill weight component: sum F_y = m g sin(bank)
    plant = V.Plant(dallara, V.make_tire(dallara), V.Environment(bank=0.4))
    x = plant.state_vector(u=50.0, v_y=t.v_y, phi=t.phi)
    w = np.zeros(8)
    w[1] = w[3] = t.steer
    d = plant.diagnostics(x, w)
    assert -d["F_Y"] == pytest.approx(dallara.m * GRAVITY * math.sin(0.4), rel=1e-6)
    assert t.e_psi == pytest.approx(-math.atan2(t.v_y, 50.0))


def test_turn_trim_balances_centripetal_force(dallara):
    u, kappa, bank = 30.0, 1 / 300, 0.35
    t = trim(dallara, V.make_tire(dallara), u, bank=bank, kappa=kappa)
    plant = V.Plant(dallara, V.make_tire(dallara), V.Environment(bank=bank))
    x = plant.state_vector(u=u, v_y=t.v_y, r=t.r, phi=t.phi)
    w = np.zeros(8)
    w[1] = w[3] = t.steer
    d = dict(zip(plant.states, plant.rhs_vector(x, w)))
    assert abs(d["v_y"]) < 1e-8 and abs(d["r"]) < 1e-8 and abs(d["phi_dot"]) < 1e-8
    f = plant.diagnostics(x, w)
    assert f["F_Y"] / dallara.m == pytest.approx(u * t.r - GRAVITY * math.sin(bank), rel=1e-6)


def test_impossible_trim_is_refused(dallara):
    with pytest.raises(ValueError, match="cannot hold"):
        trim(dallara, V.make_tire(dallara), 60.0, bank=0.0, kappa=1 / 100)


def test_oval_geometry():
    o = Oval()
    assert o.length == pytest.approx(2 * 264.5 + 2 * math.pi * 300)
    assert abs(o.length - 2414) < 1.0                      # 1.5 miles
    for s in np.linspace(0, o.length, 37)[:-1]:
        x, y, h = o.pose(s)
        for off in (-2.0, 0.0, 1.5):
            n = (-math.sin(h), math.cos(h))
            s2, e_y, e_psi = o.project(x + off * n[0], y + off * n[1], h + 0.05, s_hint=s)
            assert (s2 - s + o.length / 2) % o.length - o.length / 2 == pytest.approx(0, abs=1e-6)
            assert e_y == pytest.approx(off, abs=1e-9) and e_psi == pytest.approx(0.05, abs=1e-12)
    assert o.curvature(10.0) == 0 and o.curvature(300.0) == pytest.approx(1 / 300)
    assert o.bank(300.0) == pytest.approx(math.radians(20)) and o.bank(10.0) == pytest.approx(math.radians(9))


def test_checkpoint_path_passes_each_checkpoint_level():
    cps = [(150.0, -3.0), (350.0, 0.0)]
    path = CheckpointPath(cps)
    for x, y in cps:
        s, e_y, e_psi = path.project(x, y, 0.0)
        assert abs(e_y) < 1e-9 and abs(e_psi) < 1e-9           # on the line, heading +x
        assert path.y_at(x) == pytest.approx(y, abs=1e-12)
    # the quintic's midpoint and its closed-form peak slope 15/8 dy/dx
    assert path.y_at(75.0) == pytest.approx(-1.5, abs=1e-12)
    s_mid = path.project(75.0, -1.5, 0.0)[0]
    assert path.pose(s_mid)[2] == pytest.approx(math.atan(-3.0 / 150.0 * 15 / 8), rel=1e-6)


def test_checkpoint_path_curvature_is_the_heading_rate():
    path = CheckpointPath([(150.0, -3.0), (350.0, 0.0)])
    for s in (20.0, 60.0, 140.0, 200.0, 330.0):
        h = 0.5                                                # finite difference of heading in arc length
        fd = (path.pose(s + h)[2] - path.pose(s - h)[2]) / (2 * h)
        assert path.curvature(s) == pytest.approx(fd, rel=2e-3, abs=1e-8)
    assert path.curvature(400.0) == 0.0                        # straight after the last checkpoint


def test_checkpoint_path_projection_offsets_along_the_normal():
    path = CheckpointPath([(150.0, -3.0), (350.0, 0.0)])
    s0 = 100.0
    x, y, th = path.pose(s0)
    for d in (-0.7, 0.4):                                      # left of the line is positive
        px, py = x - d * math.sin(th), y + d * math.cos(th)
        s, e_y, e_psi = path.project(px, py, th + 0.01)
        assert s == pytest.approx(s0, abs=1e-3) and e_y == pytest.approx(d, abs=1e-5)
        assert e_psi == pytest.approx(0.01, abs=1e-6)
