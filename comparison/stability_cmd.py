"""``latstab stability``: the closed loop of a scenario linearized at its steady trims (:mod:`comparison.stability`)."""
from __future__ import annotations

from vehicle.scenarios import load_scenario

from .stability import closed_loop_stability


def run(args) -> int:
    from .progress import Progress
    sc = load_scenario(args.scenario)
    bar = Progress(f"stability {sc.name}")
    report = closed_loop_stability(sc, plant=args.plant, controller=args.controller,
                                   delay_margin=not args.no_delay_margin, progress=bar.update)
    bar.close()
    print(report.table())
    if args.modes:
        for c in report.conditions:
            print(f"{c.label}: the {len(c.modes)} largest eigenvalues of the {c.coordinates}-coordinate loop "
                  f"(fixed-point residual {c.residual:.1e}, e_y at the steady state {c.e_y:.2e} m)")
            for m in c.modes:
                print(f"  {m.eigenvalue.real:+.6f} {m.eigenvalue.imag:+.6f}j  |l| {m.magnitude:.6f}  "
                      f"{m.frequency(c.dt):6.3f} Hz  zeta {m.damping:+.4f}")
    return 0 if report.stable else 1
