"""The one-call step (realtime.fused) against the chain of separate calls, step by step.

The oracle is the chained path: the problem assembled by numpy (vehicle.problem.build_problem), the
QP condensed and solved by separate kernel calls and the plan rolled out again.  Every step of
whole closed loops is taken both ways from the same controller state; the plans, commands and costs
must agree to rounding, and the problem the one-call path hands back must be build_problem's.
"""
import copy

import numpy as np
import pytest

import vehicle as V
from comparison.closed_loop import run_closed_loop
from comparison.controllers import make_controller
from realtime import RealtimeMPC, fused
from vehicle.problem import build_problem, paper_settings
from vehicle.scenarios import load_scenario

ARRAYS = ("A", "B", "Ed", "Dd", "Cphi", "Ckap", "x0", "x_ref", "u_lb", "u_ub", "kappa", "W0", "H", "h_lb", "h_ub",
          "rho", "Q", "R", "P")


def _rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12)) if b.size else 0.0


def _twin_steps(name: str):
    """Run a scenario's closed loop; at every step, the chained path on a copy of the controller
    (taken before the step) gives the reference.  Returns [(one-call result, chained result, whether
    the one-call path answered)]."""
    sc = load_scenario(name)
    ctrl = make_controller("realtime", sc)
    mpc, inner, pairs = ctrl.mpc, ctrl.mpc.step, []

    def both(*a, **k):
        twin = copy.deepcopy(mpc)
        twin.fused = False
        ref = RealtimeMPC.step(twin, *a, **k)
        pairs.append((inner(*a, **k), ref, mpc._fused.last_answered))
        return pairs[-1][0]
    mpc.step = both
    run_closed_loop(sc, ctrl)
    return pairs


@pytest.mark.parametrize("name", ["dallara_overtake_nominal", "ev_torque_vectoring_limit", "dallara_overtake_bank23"])
def test_one_call_steps_equal_the_chained_steps(name):
    pairs = _twin_steps(name)
    answered = [f for _, _, f in pairs]
    # every step after the first (which computes the pre-stabilizing gain) takes the one-call path
    assert not answered[0] and all(answered[1:])
    for k, (r, ref, _) in enumerate(pairs):
        assert r.status == ref.status and r.flags == ref.flags, k
        assert (r.solution.phase if r.solution else None) == (ref.solution.phase if ref.solution else None), k
        assert _rel(r.plan_u, ref.plan_u) <= 1e-9, k
        assert _rel(r.plan_x, ref.plan_x) <= 1e-9, k
        assert _rel(r.command, ref.command) <= 1e-9 and _rel(r.increment, ref.increment) <= 1e-9, k
        assert r.max_slack.keys() == ref.max_slack.keys(), k
        assert all(abs(r.max_slack[c] - ref.max_slack[c]) <= 1e-9 * max(abs(ref.max_slack[c]), 1e-3) for c in r.max_slack)
        assert abs(r.cost - ref.cost) <= 1e-9 * max(abs(ref.cost), 1.0), k
        assert _rel(r.slack, ref.slack) <= 1e-9 or np.abs(r.slack - ref.slack).max() <= 1e-12, k
        assert sum(r.timings.values()) == pytest.approx(r.step_time, rel=1e-9)
        for f in ARRAYS:
            assert _rel(getattr(r.problem, f), getattr(ref.problem, f)) <= 1e-12, (k, f)
        assert r.problem.info["linearization"] == ref.problem.info["linearization"]
        assert _rel(r.problem.info["tires"].c_alpha, ref.problem.info["tires"].c_alpha) <= 1e-12
    phases = {r.solution.phase for r, _, _ in pairs if r.solution is not None}
    assert "unconstrained" in phases


def test_both_dual_attempts_and_the_slack_first_mode_match():
    """A yaw rate far outside its band, measured again at every step: the slack-free dual is
    infeasible or priced above rho, the full QP answers, and the following steps start from the full
    QP (plans need slack)."""
    p = V.load_vehicle("dallara_av21")
    plant = V.Plant(p, V.make_tire(p))
    s = paper_settings(p, path_model=True, slack_penalty=1e5)
    x = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=0.5)
    a, b = RealtimeMPC(p, s), RealtimeMPC(p, s)
    b.fused = False
    W = np.zeros(8)
    seen = set()
    for k in range(6):
        ra, rb = a.step(x, W, np.zeros(6)), b.step(x, W, np.zeros(6))
        assert ra.solution.raw_status == rb.solution.raw_status
        seen.add(ra.solution.raw_status)
        assert a.backend.last_dual == b.backend.last_dual and a.backend._needs_slack == b.backend._needs_slack
        assert _rel(ra.plan_u, rb.plan_u) <= 1e-9 and ra.flags == rb.flags and "slack" in ra.flags
        assert ra.max_slack == pytest.approx(rb.max_slack, rel=1e-9) and ra.max_slack["yaw_rate"] > 0.05
        assert _rel(ra.command, rb.command) <= 1e-9
        W = ra.command
    assert any("full QP" in r for r in seen)
    assert a._fused.last_answered


def test_a_step_the_exact_phases_cannot_answer_goes_through_the_chain():
    """With a dual budget of one iteration the one-call path declines the EV's constrained steps; the
    chain then runs its later phases (the previous working set, its QP built on demand from the
    one-call step's buffers, or OSQP) and each step equals a controller that never took the path."""
    sc = load_scenario("ev_torque_vectoring_limit")
    a, b = make_controller("realtime", sc).mpc, make_controller("realtime", sc).mpc
    b.fused = False
    plant = V.Plant(a.params, a.tire)
    x = plant.state_vector(u=30.0, r=0.1, v_y=0.3)
    x_ref = np.zeros(len(a.settings.Q))
    x_ref[1] = 0.25                       # a yaw rate the limit case's constraints hold it from
    W = np.zeros(8)
    later = 0
    for k in range(14):
        if k == 6:
            a.backend.DUAL_MAX_ITER = b.backend.DUAL_MAX_ITER = 1
        ra, rb = a.step(x, W, x_ref), b.step(x, W, x_ref)
        phase = rb.solution.phase if rb.solution is not None else "fallback"
        assert (ra.solution.phase if ra.solution is not None else "fallback") == phase, k
        assert ra.status == rb.status and _rel(ra.plan_u, rb.plan_u) <= 1e-8, k
        if phase not in ("unconstrained", "dual"):
            later += 1
            assert not a._fused.last_answered
        W = ra.command
        x = plant.step(x, W, a.settings.dt)
    assert later >= 3


@pytest.mark.parametrize("bad, field", [
    (dict(plant_x=lambda x: np.where(np.arange(x.size) == 2, np.nan, x)), "not finite"),
    (dict(W0=lambda w: np.where(np.arange(8) == 1, 2.0, w)), "delta_max"),
    (dict(bank=0.9), "bank"),
    (dict(kappa=2.0), "kappa"),
    (dict(y_ref=1e8), "y_ref"),
    (dict(x_ref=lambda r: np.full_like(r, np.nan)), "x_ref"),
    (dict(x_ref=lambda r: np.zeros(3)), "x_ref"),
    (dict(plant_x=lambda x: x[:-1]), "shape"),
    (dict(plant_x=lambda x: np.where(np.arange(x.size) == 3, 0.5, x)), "minimum"),
    (dict(actuation=np.full(8, np.nan)), "actuation"),
])
def test_refusals_are_the_chained_paths(bad, field):
    """Bad inputs raise the same error, word for word, with and without the one-call path (its
    checks in C only decide whether the full checks must name the fault)."""
    p = V.load_vehicle("dallara_av21")
    plant = V.Plant(p, V.make_tire(p))
    s = paper_settings(p, path_model=True)
    x = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=0.05)
    messages = []
    for use in (True, False):
        mpc = RealtimeMPC(p, s)
        mpc.fused = use
        first = mpc.step(x, np.zeros(8), np.zeros(6))
        args = dict(plant_x=x, W0=first.command, x_ref=np.zeros(6), bank=0.0, kappa=0.0, y_ref=0.0)
        for k, v in bad.items():
            args[k] = v(args[k]) if callable(v) else v
        with pytest.raises(ValueError) as err:
            mpc.step(args.pop("plant_x"), args.pop("W0"), args.pop("x_ref"), **args)
        messages.append(str(err.value))
    assert messages[0] == messages[1] and field in messages[0]


@pytest.mark.parametrize("change", [dict(linearization="trajectory"), dict(dead_time=0.02),
                                    dict(steer_rate_max=0.5), dict(offset_free=True), dict(P="dare")])
def test_settings_it_does_not_reproduce_take_the_chain(change):
    p = V.load_vehicle("dallara_av21")
    plant = V.Plant(p, V.make_tire(p))
    s = paper_settings(p, path_model=True, **change)
    x = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=0.05)
    mpc = RealtimeMPC(p, s)
    first = mpc.step(x, np.zeros(8), np.zeros(6))
    mpc.step(x, first.command, np.zeros(6))
    assert not mpc._fused.last_answered


def test_kernel_off_takes_the_chain(monkeypatch):
    from realtime import kernel
    p = V.load_vehicle("dallara_av21")
    plant = V.Plant(p, V.make_tire(p))
    s = paper_settings(p, path_model=True)
    x = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=0.05)
    mpc = RealtimeMPC(p, s)
    first = mpc.step(x, np.zeros(8), np.zeros(6))
    monkeypatch.setattr(kernel, "enabled", False)
    out = mpc.step(x, first.command, np.zeros(6))
    assert not mpc._fused.last_answered and out.status == "optimal"
    monkeypatch.setattr(kernel, "enabled", True)
    mpc.backend.skip = frozenset({"dual"})
    mpc.step(x, out.command, np.zeros(6))
    assert not mpc._fused.last_answered


def test_the_problem_handed_back_is_build_problems():
    """The one-call step's problem against build_problem on the same inputs, from a state with wheel
    slip, roll and a bank (the EV, torque caps and friction circle in its bounds)."""
    sc = load_scenario("ev_torque_vectoring_limit")
    ctrl = make_controller("realtime", sc)
    mpc = ctrl.mpc
    p = mpc.params
    plant = V.Plant(p, mpc.tire)
    x = plant.state_vector(u=30.0, r=0.2, v_y=0.5, phi=0.02)
    x[plant_index(p, "omega_fl")] *= 1.05
    W = np.array([50.0, 0.02, 60.0, 0.02, -40.0, 0.0, 30.0, 0.0])
    x_ref = np.zeros(len(mpc.settings.Q))
    mpc.step(x, W, x_ref, bank=0.05)
    r = mpc.step(x, W, x_ref, bank=0.05)
    assert mpc._fused.last_answered
    ref = build_problem(p, mpc.settings, x, W, x_ref, tire=mpc.tire, bank=0.05)      # numpy stage, no kernel
    for f in ARRAYS:
        assert _rel(getattr(r.problem, f), getattr(ref, f)) <= 1e-9, f
    assert r.problem.states == ref.states and r.problem.decisions == ref.decisions


def plant_index(p, name):
    from vehicle.plant import plant_states
    return plant_states(p).index(name)


def test_layout_offsets_tile_the_buffers():
    lay = fused._layout(10, 8, 4, 7, 12)
    spans = sorted((s.start, s.stop) for s in lay["out"].values())
    assert all(a[1] == b[0] for a, b in zip(spans, spans[1:])) and spans[-1][1] == lay["out_size"]
    spans = sorted((s.start, s.stop) for s in lay["qp"].values())
    assert spans[0][0] == 0 and all(a[1] == b[0] for a, b in zip(spans, spans[1:]))


def test_a_lagging_servos_actuation_is_checked_and_the_step_still_takes_one_call():
    """Without dead time or the rate form the actuation (what a lagging servo does) only has to be
    valid; the step is the chained one."""
    p = V.load_vehicle("dallara_av21")
    plant = V.Plant(p, V.make_tire(p))
    s = paper_settings(p, path_model=True)
    x = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=0.05)
    a, b = RealtimeMPC(p, s), RealtimeMPC(p, s)
    b.fused = False
    W = np.zeros(8)
    for k in range(4):
        lagging = 0.5 * W
        ra, rb = a.step(x, W, np.zeros(6), actuation=lagging), b.step(x, W, np.zeros(6), actuation=lagging)
        assert _rel(ra.plan_u, rb.plan_u) <= 1e-9 and _rel(ra.command, rb.command) <= 1e-9
        assert a._fused.last_answered == (k > 0)
        W = ra.command
        x = plant.step(x, W, s.dt)


def test_an_infeasible_slack_free_qp_is_answered_by_the_full_one_in_the_same_call():
    """After a step whose plan needed no slack, a state the slack-free QP cannot hold (yaw rate 0.5
    rad/s at 50 m/s): the dual method finds it infeasible (code 1) and the full exact-penalty QP
    answers, both inside the one call; the chain gives the same plan and the same two attempts."""
    p = V.load_vehicle("dallara_av21")
    plant = V.Plant(p, V.make_tire(p))
    s = paper_settings(p, path_model=True, slack_penalty=1e5)
    benign = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=0.05)
    extreme = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=0.5)
    a, b = RealtimeMPC(p, s), RealtimeMPC(p, s)
    b.fused = False
    W = np.zeros(8)
    for k in range(6):
        x = benign if k % 2 == 0 else extreme
        ra, rb = a.step(x, W, np.zeros(6)), b.step(x, W, np.zeros(6))
        assert _rel(ra.plan_u, rb.plan_u) <= 1e-9 and ra.flags == rb.flags
        assert a.backend.last_dual == b.backend.last_dual
        if k % 2:
            assert a._fused.last_answered and a.backend.last_dual[0][0] == 1 and len(a.backend.last_dual) == 2
            assert "slack" in ra.flags and "full QP" in ra.solution.raw_status
