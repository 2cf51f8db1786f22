"""``latstab solve``: one reference problem at a scenario's step K, as a table."""
from __future__ import annotations

import numpy as np
import pandas as pd

from vehicle.plant import plant_states
from vehicle.scenarios import load_scenario

from .closed_loop import ReferenceGenerator, run_closed_loop
from .crosscheck import RecordingController
from .tables import format_frame, write_csv


def _only(options, where: str) -> str:
    """The refusal of options given where they do not apply: "--a --b apply to WHERE only"."""
    return f"--{' --'.join(options)} appl{'y' if len(options) > 1 else 'ies'} to {where} only"


def solve_at_step(scenario, step: int, formulation: str = "cftoc", options: dict | None = None, plant=None,
                  nmpc: dict | None = None):
    """Drive the realtime controller to step K, then solve that step's problem by the reference.

    Returns (solution, problem, table) where table has one row per horizon
    stage with the states and decisions.  ``options`` are Ipopt options
    (tol, max_iter, mumps_* ...) on top of the defaults; ``plant``: the plant driven to step K
    (default the scenario's); ``nmpc``: the NMPC's transcription settings (``transcription``,
    ``elements``, ``order``, ``substeps``; None: the scenario's).  The NMPC's solution carries its
    plan defect and grid (``sol.defect``, ``sol.grid``).
    """
    import dataclasses
    nmpc = {k: v for k, v in (nmpc or {}).items() if v is not None}
    if nmpc and formulation != "nmpc":
        raise ValueError(_only(sorted(nmpc), "--formulation nmpc"))
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if not 0 <= step < sc.steps:
        raise ValueError(f"--step must be in 0..{sc.steps - 1} for {sc.name}, got {step}")
    rec = RecordingController(sc.vehicle, sc.settings)
    traj = run_closed_loop(sc, rec, steps=step + 1, plant=plant)
    if len(rec.record) <= step:
        raise ValueError(f"{sc.name} diverged before step {step}: {traj.attrs.get('diverged_reason')}")
    prob = rec.record[step].problem
    if formulation == "cftoc":
        from reference.cftoc import CFTOC
        sol = CFTOC(options).solve(prob)
    elif formulation == "nmpc":
        row = traj.iloc[step]
        x = row[list(plant_states(sc.vehicle))].to_numpy(dtype=float)
        # the reference line as the closed loop formed it at this step
        ref = ReferenceGenerator(sc)({k: row[k] for k in ("x", "y", "psi", "v_y")})
        from reference.nmpc import NMPC
        settings = sc.settings
        transcription = nmpc.get("transcription", settings.nmpc_transcription)
        if "substeps" in nmpc and transcription != "rk4":
            raise ValueError(_only(["substeps"], "--transcription rk4"))
        grid = sorted(k for k in ("elements", "order") if k in nmpc)
        if grid and transcription != "collocation":
            raise ValueError(_only(grid, "--transcription collocation"))
        settings = dataclasses.replace(settings, nmpc_transcription=transcription,
                                       nmpc_elements=nmpc.get("elements", settings.nmpc_elements),
                                       nmpc_order=nmpc.get("order", settings.nmpc_order))
        solver = NMPC(sc.vehicle, settings, bank=sc.bank, options=options, speed=sc.speed,
                      substeps=nmpc.get("substeps"), transcription=transcription)
        # started as the closed loop's first NMPC step: the realtime plan simulated on the NMPC's model
        from .controllers import NMPCController
        sol = solver.solve(prob, x, y_ref=ref["y_ref"], psi_ref=ref["psi_ref"], guess=NMPCController._realtime_plan(prob))
    else:
        raise ValueError(f"formulation must be cftoc or nmpc, got {formulation!r}")
    stages = pd.DataFrame(sol.x, columns=list(sol.states))
    stages.index.name = "stage"
    for i, name in enumerate(prob.decisions):
        stages[name] = np.append(sol.u[:, i], np.nan)
    stages.insert(0, "t", np.arange(prob.N + 1) * prob.dt + step * prob.dt)
    return sol, prob, stages


def ipopt_options(items) -> dict:
    """Ipopt options from ``(key, value)`` pairs (the CLI's, typed by ``cli_values.ipopt_option``) or
    ``KEY=VALUE`` strings (numbers where they parse as numbers)."""
    out = {}
    for item in items or []:
        if isinstance(item, tuple):
            out[item[0]] = item[1]
            continue
        key, sep, val = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--ipopt takes KEY=VALUE, got {item!r}")
        for cast in (int, float):
            try:
                out[key] = cast(val)
                break
            except ValueError:
                continue
        else:
            out[key] = val
    return out


def run(args) -> int:
    from .cli_values import output_file
    if args.out:
        output_file(args.out, "--out")
    nmpc = {k: getattr(args, k, None) for k in ("transcription", "elements", "order", "substeps")}
    sol, prob, stages = solve_at_step(args.scenario, args.step, args.formulation, ipopt_options(args.ipopt),
                                      plant=args.plant, nmpc=nmpc)
    print(format_frame(stages, f"{args.formulation} at step {args.step} of {args.scenario} "
                               f"(N = {prob.N}, dt = {prob.dt:g} s)", 5))
    print(f"\nIpopt: {sol.status} ({sol.message}); {sol.iterations} iterations, {sol.solve_time * 1e3:.1f} ms; "
          f"cost {sol.cost:.8g}; largest slack {sol.slack.max(initial=0.0):.3g}")
    if args.formulation == "nmpc":
        print(f"transcription {sol.grid} per sample; plan defect {sol.defect:.2g} (its inputs re-run by CVODES "
              f"at rtol 1e-10, largest state error over the state's scale; accepted up to "
              f"{load_scenario(args.scenario).settings.nmpc_defect_tol:g})")
    if args.out:
        write_csv(stages, args.out)
        print(f"wrote {args.out}")
    return 0 if sol.ok else 1
