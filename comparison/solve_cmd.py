"""``latstab solve``: one reference problem at a scenario's step K, as a table."""
from __future__ import annotations

import numpy as np
import pandas as pd

from vehicle.plant import plant_states
from vehicle.scenarios import load_scenario

from .closed_loop import ReferenceGenerator, run_closed_loop
from .controllers import make_controller
from .crosscheck import RecordingController
from .tables import format_frame


def solve_at_step(scenario, step: int, formulation: str = "cftoc"):
    """Drive the realtime controller to step K, then solve that step's problem by the reference.

    Returns (solution, problem, table) where table has one row per horizon
    stage with the states and decisions.
    """
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if not 0 <= step < sc.steps:
        raise ValueError(f"--step must be in 0..{sc.steps - 1} for {sc.name}, got {step}")
    rec = RecordingController(sc.vehicle, sc.settings)
    traj = run_closed_loop(sc, rec, steps=step + 1)
    prob = rec.record[step].problem
    if formulation == "cftoc":
        from reference.cftoc import CFTOC
        sol = CFTOC().solve(prob)
    elif formulation == "nmpc":
        row = traj.iloc[step]
        x = row[list(plant_states(sc.vehicle))].to_numpy(dtype=float)
        # the reference line as the closed loop formed it at this step
        ref = ReferenceGenerator(sc)({k: row[k] for k in ("x", "y", "psi", "v_y")})
        sol = make_controller("nmpc", sc).solver.solve(prob, x, y_ref=ref["y_ref"], psi_ref=ref["psi_ref"])
    else:
        raise ValueError(f"formulation must be cftoc or nmpc, got {formulation!r}")
    stages = pd.DataFrame(sol.x, columns=list(sol.states))
    stages.index.name = "stage"
    for i, name in enumerate(prob.decisions):
        stages[name] = np.append(sol.u[:, i], np.nan)
    stages.insert(0, "t", np.arange(prob.N + 1) * prob.dt + step * prob.dt)
    return sol, prob, stages


def run(args) -> int:
    sol, prob, stages = solve_at_step(args.scenario, args.step, args.formulation)
    print(format_frame(stages, f"{args.formulation} at step {args.step} of {args.scenario} "
                               f"(N = {prob.N}, dt = {prob.dt:g} s)", 5))
    print(f"\nIpopt: {sol.status} ({sol.message}); {sol.iterations} iterations, {sol.solve_time * 1e3:.1f} ms; "
          f"cost {sol.cost:.8g}; largest slack {sol.slack.max(initial=0.0):.3g}")
    if args.out:
        stages.to_csv(args.out)
        print(f"wrote {args.out}")
    return 0 if sol.ok else 1
