"""The plant's corner geometry on hand-worked cases: force rotation by the steer, lever arms, the
wheel-centre speeds, with a longitudinal force present (a linear tire makes each force known)."""
import math

import numpy as np
import pytest

import vehicle as V
from vehicle.geometry import ACTUATORS
from vehicle.ops import SCALAR
from vehicle.plant import corner_forces, plant_states

C_A, C_S = 60000.0, 80000.0         # N/rad, N


def _state(p, u, v_y=0.0, r=0.0, omega=None):
    x = dict.fromkeys(plant_states(p), 0.0)
    x.update(u=u, v_y=v_y, r=r)
    for w, om in (omega or {}).items():
        x[f"omega_{w}"] = om
    return x


def _inputs(**kw):
    w = dict.fromkeys(ACTUATORS, 0.0)
    w.update(kw)
    return w


@pytest.mark.parametrize("engine", ["python", "compiled"])
def test_one_steered_wheel_pulling_turns_its_forces_by_the_steer(engine):
    """Straight running, only the front-left wheel steered by 0.1 rad and driven to a slip ratio of
    0.0125 (f_x = 1000 N), the others rolling free: its slip angle is the steer, f_y = C_a delta, and
    the body sees (f_x, f_y) turned by delta, at the lever arms (l_f, t_f/2)."""
    p = V.load_vehicle("general_ev")
    u, d = 20.0, 0.1
    v_long = u * math.cos(d)                 # the wheel-centre speed along the steered wheel
    sigma = 1000.0 / C_S
    omega = {"fl": (1 + sigma) * v_long / p.R_w, "fr": u / p.R_w, "rl": u / p.R_w, "rr": u / p.R_w}
    x, w = _state(p, u, omega=omega), _inputs(steer_fl=d)
    tire = V.LinearTire(C_A, C_S)
    if engine == "python":
        f = corner_forces(x, w, p, tire, V.Environment(), SCALAR)
    else:
        plant = V.Plant(p, tire)
        f = plant.diagnostics(np.array([x[n] for n in plant.states]), np.array([w[a] for a in ACTUATORS]))
    fx, fy = 1000.0, C_A * d
    FX = fx * math.cos(d) - fy * math.sin(d)
    FY = fx * math.sin(d) + fy * math.cos(d)
    assert f["alpha_fl"] == pytest.approx(d, abs=1e-15)
    assert f["f_x_fl"] == pytest.approx(fx, rel=1e-12) and f["f_y_fl"] == pytest.approx(fy, rel=1e-12)
    for wh in ("fr", "rl", "rr"):
        assert abs(f[f"f_x_{wh}"]) < 1e-9 and abs(f[f"f_y_{wh}"]) < 1e-9
    assert f["F_X"] == pytest.approx(FX, rel=1e-12)
    assert f["F_Y"] == pytest.approx(FY, rel=1e-12)
    assert f["M_Z"] == pytest.approx(p.l_f * FY - (p.t_f / 2) * FX, rel=1e-12)


def test_pure_yaw_gives_slip_from_the_lever_arms_and_the_track():
    """v_y = 0, yaw rate r, no steer, free-rolling wheels: alpha_i = -atan(a_i r / (u - s_i r)) with
    a = +l_f / -l_r and s = +t/2 on the left; the yaw moment is the sum of a_i C_a alpha_i (no
    longitudinal force, so the track's lever arm carries nothing)."""
    p = V.load_vehicle("general_ev")
    u, r = 20.0, 0.4
    pos = {"fl": (p.l_f, p.t_f / 2), "fr": (p.l_f, -p.t_f / 2), "rl": (-p.l_r, p.t_r / 2), "rr": (-p.l_r, -p.t_r / 2)}
    omega = {wh: (u - s * r) / p.R_w for wh, (a, s) in pos.items()}     # rolling free: sigma = 0
    f = corner_forces(_state(p, u, r=r, omega=omega), _inputs(), p, V.LinearTire(C_A, C_S), V.Environment(), SCALAR)
    alpha = {wh: -math.atan(a * r / (u - s * r)) for wh, (a, s) in pos.items()}
    for wh in pos:
        assert f[f"alpha_{wh}"] == pytest.approx(alpha[wh], rel=1e-13)
        assert abs(f[f"sigma_{wh}"]) < 1e-13
    assert f["F_X"] == pytest.approx(0.0, abs=1e-9)
    assert f["F_Y"] == pytest.approx(C_A * sum(alpha.values()), rel=1e-12)
    assert f["M_Z"] == pytest.approx(C_A * sum(pos[wh][0] * alpha[wh] for wh in pos), rel=1e-12)
    # the outer (right, in a left turn) wheels see less slip: their centres move faster
    assert abs(alpha["fr"]) < abs(alpha["fl"]) and abs(alpha["rr"]) < abs(alpha["rl"])


def test_rotating_the_corner_columns_is_multiplying_by_the_rotation_blocks():
    """rotate_corner_columns(M, steer) = M L_w, L_w the block diagonal of each wheel's 2-D rotation
    (formed explicitly by rotation_blocks), for four different steers; L_w is orthogonal."""
    from vehicle.models.common import rotate_corner_columns, rotation_blocks
    M = np.random.default_rng(4).normal(size=(5, 8))
    steer = np.array([0.3, -0.2, 0.05, 0.0])
    L = rotation_blocks(steer)
    assert np.allclose(L @ L.T, np.eye(8), atol=1e-15)
    assert np.allclose(L[0:2, 0:2], [[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]], atol=1e-15)
    assert np.allclose(rotate_corner_columns(M, steer), M @ L, atol=1e-14)
