"""The plant interface: latstab's plant implements it, divergence is recognized, bad plants refused."""
import math

import numpy as np
import pytest

import vehicle as V
from vehicle.plant_interface import MEASURED, REPORTED, Start, check_plant, divergence


def test_latstab_plant_implements_the_interface(ev):
    plant = V.Plant(ev, V.make_tire(ev))
    check_plant(plant)
    x = plant.reset(Start(speed=22.0, v_y=0.1, phi=0.01), V.Environment())
    m = plant.measure(x)
    assert set(MEASURED) <= set(m) and m["u"] == 22.0 and m["v_y"] == 0.1 and m["phi"] == 0.01
    # unnamed wheel speeds roll without slip
    assert m["omega_fl"] == pytest.approx(22.0 / ev.R_w)
    rep = plant.report(x, np.zeros(8), V.Environment())
    assert set(REPORTED) <= set(rep)
    # RI is the load transfer it names: (F_z,right - F_z,left)/(m g)
    right = rep["F_z_fr"] + rep["F_z_rr"]
    left = rep["F_z_fl"] + rep["F_z_rl"]
    assert rep["RI"] == pytest.approx((right - left) / (ev.m * V.GRAVITY), rel=1e-12)


@pytest.mark.parametrize("state, why", [
    ({"v_y": math.nan}, "not finite"),
    ({"v_y": 20.0}, "side-slip"),           # atan(20/30) = 0.59 rad
    ({"r": -3.5}, "yaw rate"),
    ({"u": 0.5}, "below"),
])
def test_divergence_names_the_reason(state, why):
    base = dict.fromkeys(MEASURED, 0.0)
    base["u"] = 30.0
    assert divergence(base) == ""
    base.update(state)
    assert why in divergence(base)


def test_a_plant_without_the_interface_is_refused():
    class NotAPlant:
        def step(self, x, w, dt):
            return x
    with pytest.raises(ValueError, match="NotAPlant lacks reset, measure, report"):   # names the class
        check_plant(NotAPlant())
