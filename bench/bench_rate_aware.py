"""The realtime MPC's whole step() with the rate-aware form and dead-time compensation, in closed loop.

Each row is one closed loop of a shipped scenario (plant steps between control steps, as a user runs
it); the step times are ``StepResult.step_time`` over the run less the first step:

* ``dallara_overtake_nominal`` as shipped, and with ``steer_rate_max = 0.4`` (the Dallara's paper
  case; the target: median <= 1 ms, p99 <= 2 ms);
* ``bmw_double_lane_change_06g`` and ``bmw_curve_06g`` (rate-aware, dead time 20 ms, behind the
  0.4 rad/s servo) and their ``_rate_unaware`` twins.

    python bench/bench_rate_aware.py [--repeats 3]
"""
import argparse
import dataclasses
import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402


def main(argv=None) -> int:
    from comparison.closed_loop import run_closed_loop
    from vehicle.scenarios import load_scenario
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    base = load_scenario("dallara_overtake_nominal")
    cases = [("dallara_overtake_nominal", base),
             ("dallara_overtake_nominal + steer_rate_max 0.4",
              base.replace(settings=dataclasses.replace(base.settings, steer_rate_max=0.4))),
             ("dallara_overtake_nominal + rate 0.4 + dead time 0.02",
              base.replace(settings=dataclasses.replace(base.settings, steer_rate_max=0.4, dead_time=0.02)))]
    for name in ("bmw_double_lane_change_06g", "bmw_double_lane_change_06g_rate_unaware", "bmw_curve_06g",
                 "bmw_curve_06g_rate_unaware"):
        cases.append((name, load_scenario(name)))
    print(f"{'case':<55} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7}")
    for label, sc in cases:
        for _ in range(args.repeats):
            df = run_closed_loop(sc, "realtime")
            t = df.step_time.to_numpy()[1:] * 1e3
            print(f"{label:<55} {np.median(t):7.3f} {np.percentile(t, 99):7.3f} {t.max():7.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
