"""The compiled plant takes the vehicle's and tire's numbers as an input: one function serves every
vehicle of one structure (a sweep's model errors compile nothing new), each answering as the
Python-float plant of its own vehicle; a law that needs a number to trace keeps it baked in."""
from dataclasses import dataclass

import numpy as np
import pytest

import vehicle as V
from vehicle import plant as P
from vehicle.models.jacobian import plant_jacobian, plant_jacobian_function
from vehicle.tires import DugoffTire


def _state(plant, ev):
    x = plant.state_vector(u=25.0 if ev else 45.0, v_y=0.4, r=0.2, phi=0.02, phi_dot=-0.05, psi=0.3)
    if ev:
        x[-4:] *= np.array([1.3, 0.8, 1.05, 1.4])
    return x


@pytest.mark.parametrize("name", ["general_ev", "dallara_av21"])
def test_one_function_serves_every_vehicle_of_a_structure(name):
    p = V.load_vehicle(name)
    q = p.replace(C_alpha=0.8 * p.C_alpha, m=1.1 * p.m, mu_y=0.9 * p.mu_y)      # a sweep's model error
    ev = p.model == "general_ev"
    env = V.Environment(bank=0.0 if ev else 0.15, hold_speed=not ev)
    w = np.array([250.0, 0.05, -120.0, 0.045, 400.0, 0.0, 30.0, 0.0])
    fns = []
    for vehicle in (p, q):
        tire = V.make_tire(vehicle)
        fast, slow = V.Plant(vehicle, tire, env), V.Plant(vehicle, tire, env, engine="python")
        x = _state(slow, ev)
        a, b = fast.step(x, w, 0.05), slow.step(x, w, 0.05)
        assert np.abs(a - b).max() <= 1e-12 * (1 + np.abs(b).max())
        da, db = fast.diagnostics(x, w), slow.diagnostics(x, w)
        for k in db:
            assert da[k] == pytest.approx(db[k], rel=1e-13, abs=1e-9), k
        fns.append((P._step_function(vehicle, tire, env.hold_speed, 50)[0], P._diagnostics_function(vehicle, tire)[0],
                    plant_jacobian_function(vehicle, tire)[0]))
    assert all(f is g for f, g in zip(*fns))
    # the two vehicles' steps differ: the numbers are inputs, not the first vehicle's constants
    x = _state(V.Plant(p, V.make_tire(p), env, engine="python"), ev)
    assert np.abs(V.Plant(p, V.make_tire(p), env).step(x, w, 0.05) - V.Plant(q, V.make_tire(q), env).step(x, w, 0.05)).max() > 1e-3


def test_the_jacobian_of_a_changed_vehicle_is_its_own():
    """The shared Jacobian function at the changed vehicle's numbers against central differences of
    that vehicle's Python-float right-hand side."""
    p = V.load_vehicle("general_ev")
    plant_jacobian(p, V.make_tire(p), _state(V.Plant(p, V.make_tire(p), engine="python"), True), np.zeros(8))
    q = p.replace(C_alpha=0.7 * p.C_alpha, I_zz=1.2 * p.I_zz)
    tire = V.make_tire(q)
    slow = V.Plant(q, tire, V.Environment(hold_speed=True), engine="python")
    x = _state(slow, True)
    W = np.array([250.0, 0.05, -120.0, 0.045, 400.0, 0.0, 30.0, 0.0])
    f, Jx, JW, _ = plant_jacobian(q, tire, x, W)
    assert np.allclose(f, slow.rhs_vector(x, W), rtol=1e-12, atol=1e-9)
    for j in range(len(x)):
        h = 1e-6 * max(1.0, abs(x[j]))
        e = np.zeros_like(x)
        e[j] = h
        fd = (slow.rhs_vector(x + e, W) - slow.rhs_vector(x - e, W)) / (2 * h)
        assert np.allclose(Jx[:, j], fd, rtol=1e-5, atol=1e-4 * max(1.0, np.abs(fd).max())), j


@dataclass(frozen=True)
class _SwitchedTire(DugoffTire):
    """A user's law that branches on its friction number in Python (no symbol can decide it)."""

    def forces(self, alpha, sigma, F_z, ops=None):
        scale = 0.9 if self.mu > 1.0 else 1.0
        fx, fy = super().forces(alpha, sigma, F_z, ops) if ops is not None else super().forces(alpha, sigma, F_z)
        return scale * fx, scale * fy


def test_a_law_that_branches_on_a_number_keeps_it_baked_in():
    p = V.load_vehicle("dallara_av21")
    base = V.make_tire(p)
    tire = _SwitchedTire(base.C_alpha, base.C_sigma, 1.2, base.form)
    env = V.Environment(bank=0.1)
    fast, slow = V.Plant(p, tire, env), V.Plant(p, tire, env, engine="python")
    assert fast.engine in ("c", "vm")
    x, w = _state(slow, False), np.array([0.0, 0.03, 0.0, 0.03, 0.0, 0.0, 0.0, 0.0])
    fn, extra = P._step_function(p, tire, True, 10)
    assert extra == ()                                   # baked: no numbers passed
    assert np.abs(fast.step(x, w, 0.05) - slow.step(x, w, 0.05)).max() <= 1e-12 * (1 + np.abs(x).max())


def test_the_parameter_vector_lists_every_number_once_in_field_order():
    p = V.load_vehicle("commonroad_bmw_320i")           # per-axle cornering stiffness: a tuple per wheel
    tire = V.make_tire(p)
    layout, numbers = P.plant_parameters(p, tire)
    floats = [v for v in vars(p).values() if isinstance(v, float)]
    assert isinstance(tire.C_alpha, tuple) and len(tire.C_alpha) == 4 and len(tire.F_z0) == 4
    assert list(numbers) == floats + [*tire.C_alpha, tire.C_sigma, tire.mu, tire.C, tire.E, *tire.F_z0]
    assert P.plant_parameters(p.replace(m=p.m + 1.0), tire)[0] == layout
    assert P.plant_parameters(p, V.make_tire(p, "pacejka"))[0] != layout
