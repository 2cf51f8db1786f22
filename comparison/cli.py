"""The ``latstab`` command line.

Each subcommand lives in its own module and is wired here; errors a user
can fix (a bad file, field or value) print one line naming the cause and
exit with status 2, never a traceback from inside a solver.
"""
from __future__ import annotations

import argparse
import os
import sys

from . import cli_values as V
from .names import CONTROLLERS, PLANTS, START_METHODS
from vehicle.problem import LINEARIZATIONS


_positive = V.positive


def _controller(text: str) -> str:
    if text in CONTROLLERS or (":" in text and all(text.partition(":")[::2])):
        return text
    raise argparse.ArgumentTypeError(f"must be one of {', '.join(CONTROLLERS)} or a user's module:attr, got {text!r}")


def _plant(text: str) -> str:
    if text in PLANTS or (":" in text and all(text.partition(":")[::2])):
        return text
    raise argparse.ArgumentTypeError(f"must be one of {', '.join(PLANTS)} or a user's module:attr, got {text!r}")


CONTROLLER_HELP = (f"a shipped controller ({', '.join(CONTROLLERS)}) or a user's module:attr, attr(scenario) "
                   "returning an object with step() (see comparison.controllers and comparison.user_example)")
PLANT_HELP = (f"the plant driven: {', '.join(PLANTS)} or a user's module:attr, attr(scenario, vehicle) returning an "
              "object with reset/step/measure/report (see vehicle.plant_interface); default: the scenario's [plant], "
              "else latstab")


def _add_plant(parser) -> None:
    parser.add_argument("--plant", type=_plant, default=None, metavar="PLANT", help=PLANT_HELP)


def _timeout(text: str) -> float:
    from .boundary import check_timeout
    try:
        return check_timeout(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--call-timeout: ")) from None


def _add_timeout(parser) -> None:
    from .boundary import DEFAULT_TIMEOUT
    parser.add_argument("--call-timeout", type=_timeout, default=None, metavar="SECONDS",
                        help="time limit of each call into the plant or the controller; a call past it ends the "
                             f"run with status error, the rows before it kept (default {DEFAULT_TIMEOUT:g} s)")


def build_parser() -> argparse.ArgumentParser:
    parser = V.Parser(
        prog="latstab",
        description="MPC for vehicle lateral stability: Pyomo/Ipopt reference vs fast OSQP realtime controller.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    model = sub.add_parser("model", help="inspect the linear MPC models")
    msub = model.add_subparsers(dest="model_command", metavar="ACTION")
    msub.required = True
    show = msub.add_parser(
        "show", help="print continuous and discrete matrices with named rows and columns",
        description="Linearize a vehicle's MPC model at straight running and print A, E, B, D, C_phi "
                    "and their discretization.")
    show.add_argument("vehicle", help="shipped vehicle name (general_ev, dallara_av21) or path to a TOML file")
    show.add_argument("--speed", type=V.bounded(1.0, 150.0), required=True, help="longitudinal speed u [m/s], 1..150")
    show.add_argument("--variant", choices=("corrected", "paper"), default="corrected",
                      help="corrected equations (MODEL_NOTES, default) or the paper as printed")
    show.add_argument("--format", choices=("table", "json"), default="table", help="output format")
    show.add_argument("--dt", type=V.bounded(1e-4, 1.0), default=None, help="sample time [s] (default 0.1 EV, 0.05 VHS)")
    show.add_argument("--method", choices=("zoh", "euler"), default="zoh", help="discretization")
    show.add_argument("--actuators", choices=("torque_vectoring", "front_steer", "all"), default=None,
                      help="actuator configuration T_w (default: the paper's for the vehicle)")
    show.add_argument("--path", action="store_true", help="VHS: 6-state path-tracking form")
    show.add_argument("--torque", type=V.bounded(-1e5, 1e5), nargs=4, default=(0.0, 0.0, 0.0, 0.0),
                      metavar=("FL", "FR", "RL", "RR"), help="operating wheel torques [N m]")
    show.set_defaults(handler="comparison.model_show")

    bench = sub.add_parser("bench", help="benchmarks")
    bsub = bench.add_subparsers(dest="bench_command", metavar="WHAT")
    bsub.required = True
    rt = bsub.add_parser(
        "realtime", help="per-step timing of the realtime MPC (p50/p99/p99.9/max, rate) vs a naive rebuild",
        description="Closed-loop timing of one control step (linearize + condense + update + solve), "
                    "one thread, per vehicle, horizon and QP backend, beside the naive rebuild-every-step "
                    "implementation measured in the same run.")
    rt.add_argument("--vehicle", nargs="+", default=["dallara_av21", "general_ev"], help="vehicles to time")
    rt.add_argument("--N", type=V.integer(1, 500), nargs="+", default=[10, 50], help="horizons")
    rt.add_argument("--backend", nargs="+",
                    default=["osqp", "osqp-numpy", "osqp-only", "casadi-osqp", "casadi-qpoases", "casadi-hpipm"],
                    choices=["osqp", "osqp-numpy", "osqp-only", "casadi-osqp", "casadi-qpoases", "casadi-hpipm"],
                    help="QP backends (osqp-numpy: osqp with the compiled kernel off, numpy throughout; "
                         "osqp-only: OSQP alone, without the exact shortcuts and the qpOASES rescue)")
    rt.add_argument("--steps", type=V.steps, default=300, help="closed-loop steps per case")
    rt.add_argument("--naive-steps", type=V.integer(0, 10000), default=30, help="steps of the naive baseline (0: skip)")
    rt.add_argument("--scenario", default=None,
                    help="time the controller through this shipped scenario's closed loop instead "
                         "(e.g. dallara_overtake_nominal; --vehicle, --N and --steps are then the scenario's)")
    rt.add_argument("--out", default=None, help="write the table as CSV")
    rt.set_defaults(handler="comparison.bench_realtime", single_thread=True)

    rf = bsub.add_parser(
        "reference", help="per-step CFTOC and NMPC re-solve times in closed loop vs rebuilding the model",
        description="Closed loops driven by the persistent CFTOC and NMPC (Ipopt each step), beside a "
                    "CFTOC rebuilt from scratch each step; then, per Ipopt route (casadi, cyipopt), the same "
                    "NLPs solved again by casadi.nlpsol('ipopt') from the same starts, in the same run.")
    rf.add_argument("--scenario", default="dallara_overtake_nominal", help="scenario")
    rf.add_argument("--skip-nlpsol", action="store_true", help="leave out the comparison with casadi.nlpsol")
    rf.add_argument("--steps", type=V.steps, default=60, help="closed-loop steps per controller")
    rf.add_argument("--rebuild-steps", type=V.integer(1, 10000), default=10, help="steps of the rebuild-every-step variant")
    rf.add_argument("--out", default=None, help="write the table as CSV")
    rf.set_defaults(handler="comparison.bench_reference")

    so = sub.add_parser(
        "solve", help="solve one reference problem at a scenario's step K and print the optimal trajectory",
        description="Run the realtime controller to step K of a scenario, then solve that step's problem "
                    "with the reference (Pyomo CFTOC or nonlinear NMPC, Ipopt) and print the plan and "
                    "Ipopt's statistics.  Exit status 1 unless Ipopt reports an optimal solution.")
    so.add_argument("scenario", help="scenario name or TOML path")
    so.add_argument("--step", type=V.integer(0, V.MAX_STEPS - 1), required=True, help="closed-loop step K")
    so.add_argument("--formulation", choices=("cftoc", "nmpc"), default="cftoc", help="reference formulation")
    so.add_argument("--ipopt", action="append", metavar="KEY=VALUE", type=V.ipopt_option,
                    help="an Ipopt option, e.g. tol=1e-10 or max_iter=50 (repeatable; default tol 1e-8, mumps)")
    so.add_argument("--transcription", choices=("collocation", "rk4"), default=None,
                    help="the NMPC's transcription (default the scenario's: collocation)")
    so.add_argument("--elements", type=V.integer(1, 20), default=None,
                    help="the NMPC's collocation elements per sample (default: 2 for the EV, 1 for the VHS car)")
    so.add_argument("--order", type=V.integer(1, 6), default=None,
                    help="the NMPC's collocation points per element (default: 3 for the EV, 2 for the VHS car, "
                         "4 with a servo model)")
    so.add_argument("--substeps", type=V.integer(1, 200), default=None,
                    help="RK4 steps per sample with --transcription rk4 (default enough for the EV's wheel spin)")
    so.add_argument("--out", default=None, help="write the trajectory as CSV")
    _add_plant(so)
    so.set_defaults(handler="comparison.solve_cmd")

    cc = sub.add_parser(
        "crosscheck", help="realtime QP vs Pyomo/Ipopt CFTOC on every step's problem of a scenario",
        description="Run the realtime controller on the nonlinear plant through scenarios; re-solve each "
                    "sampled step's problem with the reference CFTOC (Pyomo, Ipopt) and compare plans and costs. "
                    "Prints tables, writes PNG plots and CSV files; exits 1 on a disagreement.")
    cc.add_argument("scenario", nargs="+", help="scenario names (see 'latstab scenarios') or TOML paths")
    cc.add_argument("--steps", type=V.steps, default=None, help="closed-loop steps (default: the scenario's)")
    cc.add_argument("--every", type=V.integer(1, V.MAX_STEPS), default=1, help="compare every k-th step")
    cc.add_argument("--linearization", choices=LINEARIZATIONS, default="trajectory",
                    help="the stage models: the paper's along the previous plan (LTV, default) or at the current "
                         "state, or the plant's own Jacobian at the current state or along the previous plan")
    cc.add_argument("--realtime-tol", type=_positive, default=1e-8,
                    help="OSQP eps for the check (the realtime default is 1e-5; this compares formulations)")
    cc.add_argument("--controller", type=_controller, default=None, metavar="CONTROLLER",
                    help="check this controller's first move against the CFTOC on the problem it exposes (its "
                         "ControlStep.problem) instead of the realtime QP's whole plan; " + CONTROLLER_HELP)
    _add_plant(cc)
    _add_timeout(cc)
    cc.add_argument("--out-dir", default="out/crosscheck", help="folder for plots and CSV files")
    cc.set_defaults(handler="comparison.crosscheck")

    rg = sub.add_parser(
        "regress", help="recompute the closed-loop metric tables and compare them with data/golden",
        description="Run the CI-sized scenario suite (or the named scenarios), compare every metric with "
                    "its golden value and per-metric tolerance, print what moved, exit 1 on a regression. "
                    "--update rewrites the golden tables on purpose: review the diff before committing.")
    rg.add_argument("scenario", nargs="*", help="scenarios (default: the CI suite)")
    rg.add_argument("--update", action="store_true", help="rewrite the golden tables")
    rg.add_argument("--steps", type=V.steps, default=None,
                    help="closed-loop steps (default: the suite's, or what the golden table records)")
    rg.add_argument("--set", action="append", metavar="SETTING=VALUE", type=V.setting,
                    help="change an MPC setting for this run, e.g. R=120 (to see what a change moves)")
    rg.add_argument("--golden-dir", default=None, help="folder of golden tables (default: data/golden)")
    rg.add_argument("--controller", type=_controller, default="realtime", metavar="CONTROLLER",
                    help="controller whose closed loop is regressed (default realtime; others have their own "
                         "table, <scenario>__<controller>.csv); " + CONTROLLER_HELP)
    _add_plant(rg)
    rg.set_defaults(handler="comparison.regress")

    sw = sub.add_parser(
        "sweep", help="run a grid or random design of closed loops on Dask, rows to Parquet as they finish",
        description="Expand a sweep file (data/sweeps/*.toml or a path) into closed-loop runs, execute them as "
                    "Dask tasks on a LocalCluster (default) or the cluster at --scheduler, and write one Parquet "
                    "row per run as it finishes.  Rerunning skips rows already written; a failing run records "
                    "its error in its row.  The file's 'controllers' may name a user's controller as module:attr, "
                    "its 'plant' (or a grid over 'plant') a plant kind or a user's module:attr.")
    sw.add_argument("sweep", help="sweep file (name in data/sweeps or a path)")
    sw.add_argument("--scheduler", default=None, help="address of a running Dask scheduler (tcp://host:8786)")
    sw.add_argument("--workers", type=V.integer(1, 256), default=None,
                    help="LocalCluster worker processes, 1..256 (default: CPU count)")
    sw.add_argument("--start-method", choices=START_METHODS, default=None,
                    help="how LocalCluster workers start: fork (default on Linux: a worker starts with this "
                         "process's imports), spawn (default elsewhere) or forkserver")
    sw.add_argument("--out", default="results.parquet",
                    help="output Parquet dataset: a folder of part files, read with pandas.read_parquet(folder)")
    sw.add_argument("--plant", type=_plant, default=None, metavar="PLANT",
                    help="the plant of every run, overriding the sweep file's 'plant' and the scenarios' [plant]: "
                         + PLANT_HELP.partition(": ")[2])
    sw.add_argument("--trajectories", action="store_true",
                    help="also keep every run's trajectory under OUT/_trajectories/<run_id>.parquet")
    _add_timeout(sw)
    sw.set_defaults(handler="comparison.sweep")

    sr = sub.add_parser(
        "sweep-report", help="what a sweep says: outcomes per parameter, where the margins break, one HTML page",
        description="Read a sweep's rows (also while it runs) and print, per swept parameter (a grid's values, or "
                    "a continuous parameter's quantile bins), the runs, completed / diverged / error counts, the "
                    "share within margins with its 95 % Wilson interval and the worst and median metrics; the "
                    "parameters ranked by how much the share moves; the boundary of the margins over the two that "
                    "matter most (logistic fit, with its interval).  Writes a self-contained HTML page with the "
                    "plots (PNG) and tables (CSV) beside it.")
    sr.add_argument("results", help="the sweep's output folder")
    sr.add_argument("--out", default=None, metavar="FILE.html",
                    help="the page to write; its PNG and CSV files go beside it (default: <results>_report/report.html "
                         "next to the results folder)")
    sr.add_argument("--out-dir", default=None, metavar="DIR", help="or the folder to write report.html and the rest into")
    sr.add_argument("--bins", type=V.integer(2, 20), default=5,
                    help="quantile bins of a continuous parameter (one with more than 10 values), 2..20 (default 5)")
    sr.set_defaults(handler="comparison.sweep_report")

    ru = sub.add_parser("run", help="one controller through one scenario on the nonlinear plant",
                        description="Closed loop of one controller; prints its metrics, writes the trajectory "
                                    "CSV and the paper's plots.")
    ru.add_argument("scenario", help="scenario name or TOML path")
    ru.add_argument("--controller", type=_controller, default="realtime", metavar="CONTROLLER",
                    help=CONTROLLER_HELP + " (default realtime)")
    _add_plant(ru)
    ru.add_argument("--steps", type=V.steps, default=None, help="steps (default: the scenario's)")
    ru.add_argument("--noise", action="append", metavar="STATE=SD", type=V.noise,
                    help="measurement noise standard deviation on a plant state, e.g. v_y=0.05")
    ru.add_argument("--seed", type=V.integer(0, 2**32 - 1), default=0, help="noise seed")
    ru.add_argument("--out-dir", default="out/run", help="folder for CSV and plots")
    _add_timeout(ru)
    ru.set_defaults(handler="comparison.run_cmd")

    co = sub.add_parser(
        "compare", help="realtime vs CFTOC vs NMPC in closed loop: metrics, cost ratio, timings, overlays",
        description="Run each controller through the scenario on the nonlinear plant; print tracking, slip, "
                    "RI, constraint and timing figures side by side with the closed-loop cost ratio to the "
                    "NMPC, the open-loop agreement of the realtime QP with the CFTOC, and write overlay plots.")
    co.add_argument("scenario", help="scenario name or TOML path")
    co.add_argument("--controllers", nargs="+", default=["realtime", "cftoc", "nmpc"], type=_controller,
                    metavar="CONTROLLER", help="controllers (default realtime cftoc nmpc); each " + CONTROLLER_HELP)
    _add_plant(co)
    co.add_argument("--steps", type=V.steps, default=None, help="steps (default: the scenario's)")
    co.add_argument("--every", type=V.integer(0, V.MAX_STEPS), default=5,
                    help="open-loop agreement on every k-th step (0: skip)")
    co.add_argument("--out-dir", default="out/compare", help="folder for plots and CSV")
    _add_timeout(co)
    co.set_defaults(handler="comparison.compare")

    rp = sub.add_parser("report", help="one self-contained HTML report of the comparison tables and plots",
                        description="Run 'compare' for each scenario and write a single HTML file with the "
                                    "tables and the plots inlined.")
    rp.add_argument("scenario", nargs="+", help="scenarios")
    rp.add_argument("--controllers", nargs="+", default=["realtime", "cftoc", "nmpc"], type=_controller,
                    metavar="CONTROLLER", help="controllers (default realtime cftoc nmpc); each " + CONTROLLER_HELP)
    _add_plant(rp)
    rp.add_argument("--steps", type=V.steps, default=None, help="steps (default: each scenario's)")
    rp.add_argument("--out", default="out/report.html", help="the HTML file")
    rp.set_defaults(handler="comparison.report")

    cr = sub.add_parser(
        "commonroad-vehicle", help="write a latstab vehicle file from a CommonRoad parameter set",
        description="Build a latstab VHS vehicle file (each value with its source: cornering stiffness from the "
                    "Pacejka coefficients at the static axle load, roll stiffness from the suspension and tire "
                    "springs, ...) from a CommonRoad parameter set.  Needs the extra latstab[commonroad].")
    cr.add_argument("vehicle", choices=("bmw_320i", "ford_escort", "vw_vanagon"), help="CommonRoad parameter set")
    cr.add_argument("--out", default=None, help="file to write (default: print it)")
    cr.set_defaults(handler="comparison.commonroad_cmd")

    pc = sub.add_parser(
        "plant-check", help="hold a plant to the plant interface's conventions (run it on your adapter first)",
        description="Drive a plant open loop through manoeuvres of the check's own (straight running, steady "
                    "left and right turns, a steer step, a sine steer, torque steps where it has wheel speeds) "
                    "and check its outputs against each other and the vehicle file: kinematic identities, slip "
                    "angles, signs, units, loads, the steady yaw gain, reproducibility.  One line per check with "
                    "its measured value and tolerance; exit 1 naming every failed check.")
    pc.add_argument("plant", type=_plant, metavar="PLANT",
                    help=f"{', '.join(PLANTS)} or a user's module:attr, attr(scenario, vehicle) returning a plant")
    pc.add_argument("--vehicle", default=None,
                    help="the latstab vehicle file the plant is (shipped name or path; default commonroad_bmw_320i "
                         "for CommonRoad plants, else dallara_av21)")
    pc.add_argument("--speed", type=V.bounded(1.0, 100.0), default=None,
                    help="speed of the manoeuvres [m/s] (default 20, or 70 %% of an oversteering car's critical speed)")
    pc.set_defaults(handler="comparison.plant_check_cmd")

    sb = sub.add_parser(
        "stability", help="the closed loop linearized at the scenario's steady trims: spectral radius, mode, delay margin",
        description="Linearize the closed loop (plant behind its actuators, the controller's filter, dead-time "
                    "prediction, target and unconstrained MPC law) at each steady condition of the scenario (the "
                    "straight, the turn) and report the spectral radius, the dominant mode's frequency and damping, "
                    "and the delay margin (the further plant dead time that makes the loop unstable).  Exit 1 when a "
                    "condition has spectral radius >= 1.")
    sb.add_argument("scenario", help="scenario name or TOML path")
    sb.add_argument("--controller", type=_controller, default="realtime", metavar="CONTROLLER",
                    help="a controller that exposes its loop state (realtime, cftoc, or a user's module:attr with "
                         "loop_state/set_loop_state; default realtime)")
    _add_plant(sb)
    sb.add_argument("--no-delay-margin", action="store_true", help="leave out the delay margin (about 5 linearizations)")
    sb.add_argument("--modes", action="store_true", help="also print the largest eigenvalues of each condition")
    sb.set_defaults(handler="comparison.stability_cmd")

    sc = sub.add_parser("scenarios", help="list the shipped scenarios",
                        description="List the scenarios in data/scenarios with their vehicle and settings.")
    sc.set_defaults(handler="comparison.scenario_list")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "single_thread", False):  # before numpy loads its BLAS
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[var] = "1"
    import importlib
    from vehicle import VehicleFileError
    from vehicle.scenarios import ScenarioFileError
    module = importlib.import_module(args.handler)
    try:
        return module.run(args)
    except (VehicleFileError, ScenarioFileError, ValueError, FileNotFoundError, ImportError) as exc:
        print(f"latstab {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return V.interrupted(getattr(module, "INTERRUPT_HINT", ""))
    except BrokenPipeError:  # output piped into head and the like
        sys.stderr.close()
        return 0


def _one_line(exc) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":
    sys.exit(main())
