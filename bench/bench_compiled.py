"""The compiled plant and the whole realtime step, measured as a user meets them.

0. One plant step (dt = 0.1 s: 100 RK4 substeps for the EV, 20 for the Dallara) from an
   off-straight state, on each engine (Python floats, generated C, CasADi's virtual machine) in
   blocks of 40 calls, in turn, four times; each block's first five calls are dropped.
1. Closed loops of ``ev_torque_vectoring_limit`` and ``dallara_overtake_nominal`` on latstab's plant
   with the Python-float engine and the compiled one, alternating, after one warm-up run of each
   (compiling and the trim cache are set-up costs, reported apart): wall time per run.
2. The ``ci`` sweep (24 closed loops) on each engine: runs per minute, same scheduler and workers.
3. The whole ``RealtimeMPC.step()`` call, timed around the call in those closed loops (compiled
   plant): median, p99 and max [ms].

    python bench/bench_compiled.py [--repeats 3] [--skip-sweep]
"""
import argparse
import os
import tempfile
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402

SCENARIOS = ("ev_torque_vectoring_limit", "dallara_overtake_nominal")
ENGINES = ("latstab-python", "latstab")


def plant_steps(repeats: int = 40) -> list:
    import vehicle as V
    from vehicle import plant as P
    from vehicle.ops import compile_function
    rows = []
    for name in ("general_ev", "dallara_av21"):
        p = V.load_vehicle(name)
        tire = V.make_tire(p)
        env = V.Environment(bank=0.1)
        fast, slow = V.Plant(p, tire, env), V.Plant(p, tire, env, engine="python")
        x = slow.state_vector(u=30.0, r=0.1, v_y=0.3, phi=0.01)
        W = np.array([100, 0.03, 200, 0.03, -50, 0, 300, 0.0])
        n = int(np.ceil(0.1 / fast.max_step - 1e-9))
        vm = compile_function(P.step_symbolic(p, tire, True, n), use_c=False)
        ways = {"python": lambda: slow.step(x, W, 0.1), fast.engine: lambda: fast.step(x, W, 0.1),
                "vm": lambda: vm(x, W, 0.1, 0.1 / n)}
        res = {k: [] for k in ways}
        for _ in range(4):                   # blocks of repeats per engine, in turn; a block's first
            for k, f in ways.items():        # five calls (cold caches after the other engine) dropped
                for i in range(repeats):
                    t0 = time.perf_counter()
                    f()
                    if i >= 5:
                        res[k].append(time.perf_counter() - t0)
        med = {k: np.median(v) * 1e3 for k, v in res.items()}
        rows.append({"vehicle": name, "substeps": n, **{f"{k}_ms": v for k, v in med.items()},
                     "python/compiled": med["python"] / med[fast.engine]})
    return rows


def closed_loops(repeats: int) -> list:
    from comparison.closed_loop import run_closed_loop
    from vehicle.scenarios import load_scenario
    rows = []
    for name in SCENARIOS:
        sc = load_scenario(name)
        setup = {}
        for plant in ENGINES:
            t0 = time.perf_counter()
            run_closed_loop(sc, plant=plant)
            setup[plant] = time.perf_counter() - t0
        walls = {plant: [] for plant in ENGINES}
        for _ in range(repeats):
            for plant in ENGINES:
                t0 = time.perf_counter()
                run_closed_loop(sc, plant=plant)
                walls[plant].append(time.perf_counter() - t0)
        py, c = np.median(walls["latstab-python"]), np.median(walls["latstab"])
        rows.append({"scenario": name, "steps": sc.steps, "python_s": py, "compiled_s": c, "ratio": py / c,
                     "first_run_python_s": setup["latstab-python"], "first_run_compiled_s": setup["latstab"]})
    return rows


def sweep_rates() -> dict:
    from comparison.sweep import load_sweep, run_sweep
    from importlib import resources
    path = str(resources.files("latstab_data") / "sweeps" / "ci.toml")
    out = {}
    for plant in ENGINES + ENGINES:          # twice each, alternating; the second pass is reported
        spec = load_sweep(path, plant=plant)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            counts = run_sweep(spec, tmp, workers=2)
            wall = time.perf_counter() - t0
        out[plant] = {"runs": counts["ran"], "wall_s": wall, "runs_per_min": 60 * counts["ran"] / wall,
                      "errors": counts["errors"]}
    return out


def step_calls() -> list:
    from bench_step_ab import time_step_calls
    from vehicle.scenarios import load_scenario
    return [{"scenario": name, "N": load_scenario(name).settings.N, "p50_ms": v[0], "p99_ms": v[1], "max_ms": v[2]}
            for name, v in time_step_calls(SCENARIOS).items()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-sweep", action="store_true")
    args = ap.parse_args()
    import pandas as pd
    from comparison.bench_realtime import machine
    print(machine())
    print("\none plant step, dt = 0.1 s (median over blocks of 40 per engine, in turn)")
    print(pd.DataFrame(plant_steps()).to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print("\nclosed loops, latstab plant: Python floats vs compiled (median of", args.repeats, "runs)")
    print(pd.DataFrame(closed_loops(args.repeats)).to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    if not args.skip_sweep:
        r = sweep_rates()
        print("\nci sweep (24 runs, 2 process workers):")
        for plant, v in r.items():
            print(f"  {plant:15s} {v['runs']} runs in {v['wall_s']:.1f} s: {v['runs_per_min']:.0f} runs/min "
                  f"({v['errors']} errors)")
        print(f"  ratio {r['latstab']['runs_per_min'] / r['latstab-python']['runs_per_min']:.2f}x")
    print("\nwhole RealtimeMPC.step() call in closed loop (compiled plant):")
    print(pd.DataFrame(step_calls()).to_string(index=False, float_format=lambda v: f"{v:.3g}"))


if __name__ == "__main__":
    main()
