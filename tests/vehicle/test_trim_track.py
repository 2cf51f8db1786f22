"""Trim and oval geometry against closed forms."""
import dataclasses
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
            for hint in (s, None):        # with a hint and, as a first projection, without
                s2, e_y, e_psi = o.project(x + off * n[0], y + off * n[1], h + 0.05, s_hint=hint)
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


def _scan_steer_root(p, tire, speed, kappa, steps=400, delta_hi=0.1):
    """Brute force, independent of trim(): walk the front steer away from 0 in small steps (both
    ways: an oversteering car above its critical speed counter-steers), holding v_y_dot = phi_ddot = 0
    by continuation, and return the nearest steer where r_dot changes sign (refined by bisection):
    the trim on the unsaturated side of the tire curve."""
    from scipy.optimize import brentq, fsolve
    from vehicle.geometry import ACTUATORS
    from vehicle.plant import Environment, plant_rhs, plant_states
    env, names, r = Environment(), plant_states(p), speed * kappa
    guess = [0.0, 0.0]

    def balance(delta):
        def f(z):
            x = dict.fromkeys(names, 0.0)
            x.update(u=speed, v_y=z[0], r=r, phi=z[1])
            w = dict.fromkeys(ACTUATORS, 0.0)
            w["steer_fl"] = w["steer_fr"] = delta
            d = plant_rhs(x, w, p, tire, env)
            return d, [d["v_y"], d["phi_dot"]]
        z = fsolve(lambda z: f(z)[1], guess, xtol=1e-13)
        guess[:] = z
        return f(z)[0]["r"]

    roots = []
    for sign in (1.0, -1.0):
        guess[:] = [0.0, 0.0]
        grid = sign * np.linspace(0.0, delta_hi, steps)
        prev = balance(grid[0])
        for lo, hi in zip(grid, grid[1:]):
            cur = balance(hi)
            if prev * cur <= 0:
                roots.append(brentq(balance, min(lo, hi), max(lo, hi), xtol=1e-12))
                break
            prev = cur
    return min(roots, key=abs) if roots else None


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("vehicle", ["commonroad_bmw_320i", "dallara_av21"])
def test_trim_is_the_unsaturated_root_up_to_the_tire_limit(vehicle):
    """Over a curvature grid up to where the tires give out, trim() returns the steer a brute-force
    scan from zero finds first (the stable side of the curve), not a root on the saturated side."""
    p = V.load_vehicle(vehicle)
    tire = V.make_tire(p)
    speed = 35.0
    limit = p.mu_y * V.GRAVITY / speed**2
    checked, prev = 0, None
    # up to 85 % of mu g / u^2: beyond it the Dallara's Dugoff tires run at over 0.5 rad of slip
    # (no state a car drives in) and the scan's continuation itself stalls
    for kappa in np.linspace(0.05, 0.85, 9) * limit:
        try:
            t = trim(p, tire, speed, 0.0, kappa)
        except ValueError:
            continue
        root = _scan_steer_root(p, tire, speed, kappa)
        assert root is not None and t.steer == pytest.approx(root, abs=1e-7), (kappa, t.steer, root)
        if prev is not None:     # continued from the grid's previous trim (a tenth of the limit away)
            assert trim(p, tire, speed, 0.0, kappa, near=prev).steer == pytest.approx(root, abs=1e-7), kappa
        prev = t
        checked += 1
    assert checked >= 6


def test_trim_continued_from_a_root_on_the_saturated_side_falls_back_to_every_start():
    """A ``near`` trim on the saturated side of the curve (the BMW's 0.73 rad steer root of the
    reported case) converges to that root again; trim() refuses it and finds the stable one."""
    p = V.load_vehicle("commonroad_bmw_320i")
    tire = V.make_tire(p)
    saturated = trim(p, tire, 35.0, 0.0, 0.0049)
    saturated = dataclasses.replace(saturated, steer=0.73, v_y=-0.75 * 35.0 * 0.5)
    t = trim(p, tire, 35.0, 0.0, 0.0049, near=saturated)
    root = _scan_steer_root(p, tire, 35.0, 0.0049)
    assert t.steer == pytest.approx(root, abs=1e-7) and t.max_abs_alpha < 0.1


def test_trim_bmw_reported_case():
    """The case that returned the saturated side: 0.0049 1/m at 35 m/s (steer 0.73 rad, slip 0.75 rad)."""
    p = V.load_vehicle("commonroad_bmw_320i")
    t = trim(p, V.make_tire(p), 35.0, 0.0, 0.0049)
    assert t.steer < 0.05 and t.max_abs_alpha < 0.1
