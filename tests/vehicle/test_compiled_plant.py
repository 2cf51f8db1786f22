"""The plant's compiled engine against its Python-float oracle (the same equations, two engines)."""
import numpy as np
import pytest

import vehicle as V
from vehicle import plant as P
from vehicle.ops import compile_function


def _case(name, tire_model):
    p = V.load_vehicle(name)
    tire = V.make_tire(p, tire_model)
    ev = p.model == "general_ev"
    env = V.Environment(bank=0.0 if ev else 0.15, hold_speed=not ev)
    x = V.Plant(p, tire, env, engine="python").state_vector(u=25.0 if ev else 45.0, v_y=0.4, r=0.2, phi=0.02,
                                                              phi_dot=-0.05, psi=0.3)
    if ev:
        x[-4:] *= np.array([1.3, 0.8, 1.05, 1.4])       # wheel slips up to 0.4, both signs
    w = np.array([250.0, 0.05, -120.0, 0.045, 400.0, 0.0, 30.0, 0.0])
    return p, tire, env, x, w


CASES = [("general_ev", "dugoff"), ("general_ev", "pacejka"), ("dallara_av21", "dugoff"),
         ("dallara_av21", "pacejka_load"), ("commonroad_bmw_320i", None)]


@pytest.mark.parametrize("name, tire_model", CASES)
def test_compiled_step_equals_python_step(name, tire_model):
    p, tire, env, x, w = _case(name, tire_model)
    fast, slow = V.Plant(p, tire, env), V.Plant(p, tire, env, engine="python")
    assert fast.engine in ("c", "vm") and slow.engine == "python"
    a, b = x.copy(), x.copy()
    for _ in range(5):
        a, b = fast.step(a, w, 0.05), slow.step(b, w, 0.05)
    assert np.abs(b - x).max() > 1e-2                     # the state moved
    assert np.abs(a - b).max() <= 1e-12 * (1 + np.abs(b).max())
    da, db = fast.diagnostics(x, w), slow.diagnostics(x, w)
    assert da.keys() == db.keys()
    for k in db:
        assert da[k] == pytest.approx(db[k], rel=1e-13, abs=1e-9), k


def test_virtual_machine_engine_equals_compiled():
    """Without a C compiler CasADi's virtual machine runs the same function, to rounding."""
    p, tire, env, x, w = _case("general_ev", "dugoff")
    vm = compile_function(P.step_symbolic(p, tire, env.hold_speed, 20), use_c=False)
    assert vm.engine == "vm"
    h = 1e-3
    np.testing.assert_allclose(vm(x, w, env.bank, h)[0], V.Plant(p, tire, env, engine="python").step(x, w, 20 * h),
                               rtol=1e-12, atol=1e-12)


def test_bank_is_an_input_not_baked_in():
    """One compiled function serves every bank: the oval's bank changes along the track."""
    p, tire, env, x, w = _case("dallara_av21", "dugoff")
    fast, slow = V.Plant(p, tire, env), V.Plant(p, tire, env, engine="python")
    for bank in (0.0, -0.2, 0.4):
        e = V.Environment(bank=bank, hold_speed=True)
        np.testing.assert_allclose(fast.step(x, w, 0.04, e), slow.step(x, w, 0.04, e), rtol=1e-13, atol=1e-13)


def test_unhashable_tire_falls_back_to_python():
    """A user's tire law that cannot key the compiled-function cache runs on Python floats."""
    p, tire, env, x, w = _case("dallara_av21", "dugoff")

    class Mine:
        __hash__ = None

        def wheel(self, i):
            return tire.wheel(i)
    pl = V.Plant(p, Mine(), env)
    assert pl.engine == "python"
    np.testing.assert_array_equal(pl.step(x, w, 0.02), V.Plant(p, tire, env, engine="python").step(x, w, 0.02))


def test_unknown_engine_is_refused():
    p = V.load_vehicle("dallara_av21")
    with pytest.raises(ValueError, match="engine must be one of"):
        V.Plant(p, V.make_tire(p), engine="jax")
