"""One stage's linearization, three ways, in one run: the hand-written C kernel
(``realtime.kernel.stage``: slips, loads, tire laws and partials, model assembly, ZOH, torque
caps), the numpy path it mirrors (``vehicle.problem.numpy_stage``), and the plant's own Jacobian
as generated C (``linearization = "jacobian"``: CasADi codegen of the one model, then the ZOH).

    python bench/bench_stage.py [--repeats 2000]
"""
import argparse
import dataclasses
import os
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402


def cases():
    import vehicle as V
    from vehicle.problem import paper_settings
    out = []
    for name in ("dallara_av21", "general_ev"):
        p = V.load_vehicle(name)
        tire = V.make_tire(p)
        plant = V.Plant(p, tire)
        if p.model == "general_ev":
            s = paper_settings(p, N=10)
            x = plant.state_vector(u=22.0, v_y=0.3, r=0.3, phi=0.02)
            W = np.array([100.0, 0.03, 100.0, 0.03, 200.0, 0.0, 200.0, 0.0])
        else:
            s = paper_settings(p, N=50, path_model=True)
            x = plant.state_vector(u=50.0, v_y=0.2, r=0.1, phi=-0.01)
            W = np.array([0.0, 0.02, 0.0, 0.02, 0.0, 0.0, 0.0, 0.0])
        out.append((name, p, s, tire, x, W))
    return out


def timed(f, repeats):
    f()
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return np.array(t) * 1e6


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2000)
    args = ap.parse_args()
    from realtime import kernel
    from vehicle.problem import numpy_stage
    from comparison.bench_realtime import machine
    print(machine(), "| kernel:", kernel.status if kernel.available() else kernel.status)
    print(f"{'vehicle':14s} {'path':34s} {'p50_us':>8s} {'p99_us':>8s}")
    for name, p, s, tire, x, W in cases():
        sj = dataclasses.replace(s, linearization="jacobian")
        ways = {"C kernel (paper model)": lambda: kernel.stage(p, s, x, W, tire, 0.0, None),
                "numpy (paper model)": lambda: numpy_stage(p, s, x, W, tire, 0.0, None, kernel.zoh),
                "generated C Jacobian + ZOH": lambda: numpy_stage(p, sj, x, W, tire, 0.0, None, kernel.zoh)}
        res = {}
        for _ in range(2):                       # alternate the three, twice; the second pass is reported
            for label, f in ways.items():
                res[label] = timed(f, args.repeats // 2)
        for label, t in res.items():
            print(f"{name:14s} {label:34s} {np.median(t):8.1f} {np.percentile(t, 99):8.1f}")


if __name__ == "__main__":
    main()
