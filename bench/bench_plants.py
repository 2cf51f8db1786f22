"""Plants and speed: what a closed loop on each plant costs, and the realtime step at a held and at
a varying speed (a plant with its own speed controller never holds u exactly).

1. The realtime controller's whole ``step()`` on the BMW overtake's model (N = 50) at 35 m/s, 400
   steps, once with u held and once with u drifting by 1 mm/s a step, in blocks of 50 in turn.
2. The bmw_overtake closed loop on each plant (latstab, commonroad-mb, -std, -st): wall time of the
   run, the plant's share (step and report), and the controller's step time.

    python bench/bench_plants.py [--repeats 400] [--skip-plants]
"""
import argparse
import os
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402


def speed_case(repeats: int) -> dict:
    import vehicle as V
    from realtime import RealtimeMPC
    from vehicle.scenarios import load_scenario
    sc = load_scenario("bmw_overtake")
    p = sc.vehicle
    mpc = RealtimeMPC(p, sc.settings)
    plant = V.Plant(p, V.make_tire(p))
    W, x_ref = np.zeros(8), np.zeros(6)
    times = {"held": [], "varying": []}
    k = 0
    for block in range(repeats // 50):
        for kind in ("held", "varying"):
            for _ in range(50):
                k += 1
                u = 35.0 + (1e-3 * k if kind == "varying" else 0.0)
                x = plant.state_vector(u=u, y=0.01, v_y=0.01)
                t0 = time.perf_counter()
                mpc.step(x, W, x_ref)
                times[kind].append(time.perf_counter() - t0)
    return {kind: np.array(v[5:]) * 1e3 for kind, v in times.items()}


def plant_case() -> list:
    from comparison.closed_loop import run_closed_loop
    from comparison.plants import make_plant
    from vehicle.scenarios import load_scenario
    sc = load_scenario("bmw_overtake")
    rows = []
    for kind in ("latstab", "commonroad-mb", "commonroad-std", "commonroad-st"):
        plant = make_plant(sc, kind)
        spent = [0.0]
        step, report = plant.step, plant.report

        def timed(f):
            def g(*a, **k):
                t0 = time.perf_counter()
                out = f(*a, **k)
                spent[0] += time.perf_counter() - t0
                return out
            return g
        plant.step, plant.report = timed(step), timed(report)
        t0 = time.perf_counter()
        df = run_closed_loop(sc, "realtime", plant=plant)
        wall = time.perf_counter() - t0
        rows.append((kind, wall, spent[0], df.step_time.median() * 1e3, len(df)))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=400)
    ap.add_argument("--skip-plants", action="store_true")
    args = ap.parse_args(argv)
    t = speed_case(args.repeats)
    print("realtime step() [ms], bmw_overtake model, N = 50")
    print(f"{'speed':>8} {'p50':>7} {'p99':>7} {'max':>7}")
    for kind, v in t.items():
        print(f"{kind:>8} {np.median(v):7.3f} {np.percentile(v, 99):7.3f} {v.max():7.3f}")
    print(f"varying / held (p50): {np.median(t['varying']) / np.median(t['held']):.2f}")
    if not args.skip_plants:
        print("\nbmw_overtake closed loop (200 steps) per plant")
        print(f"{'plant':>15} {'run s':>7} {'plant s':>8} {'step p50 ms':>12}")
        for kind, wall, spent, p50, n in plant_case():
            print(f"{kind:>15} {wall:7.2f} {spent:8.2f} {p50:12.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
