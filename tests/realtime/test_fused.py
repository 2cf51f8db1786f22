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
          "rho", "Q", "R", "P", "G")


def _same_problem(a, b, where=None) -> None:
    """Two steps' problems hold the same numbers (to 1e-12) in every field, as read-only stage arrays."""
    for f in ARRAYS:
        assert _rel(getattr(a, f), getattr(b, f)) <= 1e-12, (where, f)
        assert np.asarray(getattr(a, f)).dtype == np.asarray(getattr(b, f)).dtype == float, (where, f)
    for f in ("A", "B", "Ed", "Dd", "Cphi", "Ckap"):
        assert not getattr(a, f).flags.writeable and getattr(a, f).shape == getattr(b, f).shape, (where, f)
    assert (a.states, a.decisions, a.constraint_names, a.N, a.dt, a.bank) == \
        (b.states, b.decisions, b.constraint_names, b.N, b.dt, b.bank), where
    assert (a.rho_quadratic is None) == (b.rho_quadratic is None)
    for f in ("linearization", "speed", "time_invariant"):
        assert a.info[f] == b.info[f], (where, f)
    assert np.array_equal(a.info["start_x"], b.info["start_x"]) and a.info["start_x"].dtype == float
    for f in ("alpha", "sigma", "F_z", "F_x", "F_y", "c_alpha", "c_sigma"):
        assert _rel(getattr(a.info["tires"], f), getattr(b.info["tires"], f)) <= 1e-12, (where, f)
        assert getattr(a.info["tires"], f).shape == (4,)


def _rel(a, b) -> float:
    """Largest difference relative to b's largest finite entry; equal infinities agree, a NaN or an
    infinity on one side only is an infinite difference."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return np.inf
    if not b.size:
        return 0.0
    with np.errstate(invalid="ignore"):
        d = np.where(a == b, 0.0, np.abs(a - b))
    if np.isnan(d).any():
        return np.inf
    return float(d.max() / max(np.abs(b[np.isfinite(b)]).max(initial=0.0), 1e-12))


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
        chains = (mpc.backend, twin.backend)
        assert len({(c.last_hard, c.last_dual, c._needs_slack, c._ws is None) for c in chains}) == 1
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
    for k, (r, ref, one_call) in enumerate(pairs):
        assert r.status == ref.status and r.flags == ref.flags, k
        assert (r.solution.phase if r.solution else None) == (ref.solution.phase if ref.solution else None), k
        assert _rel(r.plan_u, ref.plan_u) <= 1e-9, k
        assert _rel(r.plan_x, ref.plan_x) <= 1e-9, k
        assert _rel(r.command, ref.command) <= 1e-9 and _rel(r.increment, ref.increment) <= 1e-9, k
        assert r.max_slack.keys() == ref.max_slack.keys(), k
        assert all(abs(r.max_slack[c] - ref.max_slack[c]) <= 1e-9 * max(abs(ref.max_slack[c]), 1e-3)
                   for c in r.max_slack)
        assert abs(r.cost - ref.cost) <= 1e-9 * max(abs(ref.cost), 1.0), k
        assert _rel(r.slack, ref.slack) <= 1e-9 or np.abs(r.slack - ref.slack).max() <= 1e-12, k
        assert sum(r.timings.values()) == pytest.approx(r.step_time, rel=1e-9)
        assert min(r.timings.values()) >= 0.0, k
        if one_call and "Riccati" in r.solution.raw_status:     # nothing condensed
            assert r.timings["condense"] == 0.0 and r.timings["build"] > 0.0, k
        assert r.solution.raw_status == ref.solution.raw_status, k
        assert r.solution.iterations == ref.solution.iterations and r.iterations == ref.iterations, k
        assert isinstance(r.solution.solve_time, float) and 0.0 < r.solution.solve_time < r.step_time, k
        assert _rel(r.solution.z, ref.solution.z) <= 1e-9 and _rel(r.solution.y, ref.solution.y) <= 1e-6, k
        assert not one_call or (r.solution.x is not None and _rel(r.solution.x, r.plan_x) == 0.0), k
        _same_problem(r.problem, ref.problem, k)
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
        assert ra.cost == pytest.approx(rb.cost, rel=1e-9)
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
    (dict(actuation=np.zeros(7)), "actuation"),
    (dict(W0=lambda w: w[:7]), "W0"),
    (dict(kappa=np.zeros(3)), "kappa"),
    (dict(bank="0.1"), "bank"),
    (dict(psi_ref=None), "psi_ref"),
    (dict(plant_x=lambda x: np.where(np.arange(x.size) == 3, 151.0, x)), "beyond"),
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
        args = dict(plant_x=x, W0=first.command, x_ref=np.zeros(6), bank=0.0, kappa=0.0, y_ref=0.0, psi_ref=0.0)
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
    for skip in ({"dual"}, {"unconstrained"}):        # phases the one call would run
        mpc.backend.skip = frozenset(skip)
        mpc.step(x, out.command, np.zeros(6))
        assert not mpc._fused.last_answered
    mpc.backend.skip = frozenset({"rescue"})          # one it never runs
    mpc.step(x, out.command, np.zeros(6))
    assert mpc._fused.last_answered
    timed = RealtimeMPC(p, s, time_limit=0.05)        # a budget per step: the chain keeps it
    first = timed.step(x, np.zeros(8), np.zeros(6))
    timed.step(x, first.command, np.zeros(6))
    assert not timed._fused.last_answered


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


@pytest.mark.parametrize("quadratic", [0.01, 0.0])
def test_an_infeasible_slack_free_qp_is_answered_by_the_full_one_in_the_same_call(quadratic):
    """After a step whose plan needed no slack, a state the slack-free QP cannot hold (yaw rate 0.5
    rad/s at 50 m/s): the dual method finds it infeasible (code 1) and the full exact-penalty QP
    answers, both inside the one call; the chain gives the same plan and the same two attempts."""
    p = V.load_vehicle("dallara_av21")
    plant = V.Plant(p, V.make_tire(p))
    s = paper_settings(p, path_model=True, slack_penalty=1e5, slack_quadratic=quadratic)
    benign = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=0.05)
    extreme = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=0.5)
    a, b = RealtimeMPC(p, s), RealtimeMPC(p, s)
    b.fused = False
    W = np.zeros(8)
    for k in range(6):
        x = benign if k % 2 == 0 else extreme
        ra, rb = a.step(x, W, np.zeros(6)), b.step(x, W, np.zeros(6))
        assert _rel(ra.plan_u, rb.plan_u) <= 1e-9 and ra.flags == rb.flags
        assert ra.cost == pytest.approx(rb.cost, rel=1e-9) and ra.status == rb.status
        assert a.backend.last_dual == b.backend.last_dual
        if k % 2 and not quadratic:         # without the slack's curvature the dual method declines it
            assert not a._fused.last_answered and ra.solution.phase not in ("unconstrained", "dual")
        elif k % 2:
            assert a._fused.last_answered and a.backend.last_dual[0][0] == 1 and len(a.backend.last_dual) == 2
            assert "slack" in ra.flags and "full QP" in ra.solution.raw_status


def _dallara(**changes):
    p = V.load_vehicle("dallara_av21")
    plant = V.Plant(p, V.make_tire(p))
    return p, plant, paper_settings(p, path_model=True, **changes)


def test_integer_inputs_are_taken_as_floats():
    """Lists of integers for the state, W0 and the reference: the problem holds floats, as the chain's."""
    p, plant, s = _dallara()
    x = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=0.05)
    a, b = RealtimeMPC(p, s), RealtimeMPC(p, s)
    b.fused = False
    for m in (a, b):
        m.step(x, np.zeros(8), np.zeros(6))
    xi = [int(round(v)) for v in x]
    xi[plant_index(p, "u")] = 50
    for kappa in (0, [0] * s.N):
        ra = a.step(xi, [0] * 8, [0] * 6, bank=0, kappa=kappa, y_ref=0, psi_ref=0)
        rb = b.step(xi, [0] * 8, [0] * 6, bank=0, kappa=kappa, y_ref=0, psi_ref=0)
        assert a._fused.last_answered
        _same_problem(ra.problem, rb.problem)
        assert _rel(ra.plan_u, rb.plan_u) <= 1e-9


@pytest.mark.parametrize("speed", [1.0, 150.0])
def test_the_speed_limits_of_the_checks_are_inclusive(speed):
    """At exactly the models' minimum speed and the state check's limit the step is taken in one call."""
    p, plant, s = _dallara()
    x = plant.state_vector(u=speed, y=0.1, v_y=0.0, r=0.0)
    a, b = RealtimeMPC(p, s), RealtimeMPC(p, s)
    b.fused = False
    for m in (a, b):
        m.step(x, np.zeros(8), np.zeros(6))
    ra, rb = a.step(x, np.zeros(8), np.zeros(6)), b.step(x, np.zeros(8), np.zeros(6))
    assert a._fused.last_answered and _rel(ra.plan_u, rb.plan_u) <= 1e-9


def test_a_drifting_speed_and_a_reset_give_new_models_and_gains():
    """The speed changes every step (a new model structure, new rows and bounds, new constants packed),
    then is held while the controller is reset from another state (a new pre-stabilizing gain with
    the same rows): every step equals the chain's."""
    p, plant, s = _dallara()
    a, b = RealtimeMPC(p, s), RealtimeMPC(p, s)
    b.fused = False
    W = np.zeros(8)
    answered = 0
    for k in range(16):
        if k == 8:
            a.reset()
            b.reset()
        x = plant.state_vector(u=45.0 + 0.7 * min(k, 6), y=0.3 - 0.02 * k, psi=0.01, v_y=0.1, r=0.02 + 0.004 * k)
        ra, rb = a.step(x, W, np.zeros(6)), b.step(x, W, np.zeros(6))
        answered += a._fused.last_answered
        assert _rel(ra.plan_u, rb.plan_u) <= 1e-9 and _rel(ra.command, rb.command) <= 1e-9, k
        assert ra.cost == pytest.approx(rb.cost, rel=1e-9), k
        assert _rel(ra.solution.z, rb.solution.z) <= 1e-9, k       # v = u + K x: the gain in use
        _same_problem(ra.problem, rb.problem, k)
        W = ra.command
    assert answered == 14          # all but the two first steps


def test_a_copy_or_pickle_of_the_controller_holds_no_address_of_the_original():
    """deepcopy and pickle drop the one-call path's packed constants, pointer table and buffers; the
    copy builds its own and steps as the original does."""
    import pickle
    p, plant, s = _dallara()
    x = plant.state_vector(u=50.0, y=0.5, psi=0.01, v_y=0.2, r=0.05)
    mpc = RealtimeMPC(p, s)
    first = mpc.step(x, np.zeros(8), np.zeros(6))
    mpc.step(x, first.command, np.zeros(6))
    assert mpc._fused._bufs is not None and mpc._fused._ptrs is not None and mpc._fused._const is not None
    for twin in (copy.deepcopy(mpc), pickle.loads(pickle.dumps(mpc))):
        f = twin._fused
        assert f._bufs is None and f._ptrs is None and f._const is None and f._static_ok is None
        ra, rb = twin.step(x, first.command, np.zeros(6)), mpc.step(x, first.command, np.zeros(6))
        assert twin._fused.last_answered and _rel(ra.plan_u, rb.plan_u) <= 1e-12
        assert f._bufs[2] != mpc._fused._bufs[2] and f._ptrs[5] != mpc._fused._ptrs[5]


def test_a_steps_qp_stays_intact_through_the_next_step():
    """The working set the chain may shift at the next step is read off this step's QP: after the next
    one-call step (which condenses its own QP), the QP built on demand is still this step's."""
    from realtime.qp import build_qp
    sc = load_scenario("ev_torque_vectoring_limit")
    ctrl = make_controller("realtime", sc)
    mpc, inner, checked = ctrl.mpc, ctrl.mpc.step, []
    held = {}

    def step(*a, **k):
        r = inner(*a, **k)
        if held and mpc._fused.last_answered and r.solution.phase == "dual":
            qp, ref = held["lazy"](), build_qp(held["problem"], K=mpc._K)
            checked.append(max(_rel(getattr(qp, f), getattr(ref, f)) for f in
                               ("Hvv", "g", "Tv", "HSu", "lower", "upper", "free_u", "free", "Hss")))
            assert qp.structure is ref.structure and qp.constant == pytest.approx(ref.constant, rel=1e-9)
            assert qp.source[0] is held["problem"] and qp.source[1] is mpc._K
            L, info = qp.hvv_factor
            assert info == 0 and _rel(L @ L.T, ref.Hvv) <= 1e-9 and _rel(qp.condensed.Tv, ref.Tv) <= 1e-9
        held.clear()
        if mpc._fused.last_answered and r.solution.phase == "dual":
            held.update(lazy=mpc.backend._ws[1], problem=r.problem)
        return r
    ctrl.mpc.step = step
    run_closed_loop(sc, ctrl)
    assert len(checked) > 100 and max(checked) <= 1e-9
