"""``latstab model show``: the linearized and discretized model of a vehicle."""
from __future__ import annotations

import json

import numpy as np

import vehicle as V
from .tables import format_frame, matrix_frame


def model_matrices(vehicle: str, speed: float, variant: str = "corrected", dt: float | None = None,
                   method: str = "zoh", actuators: str | None = None, path: bool = False,
                   torque=(0.0, 0.0, 0.0, 0.0)) -> dict:
    """Continuous and discrete matrices of a vehicle's model at straight running.

    Returns a dict with ``states``, ``inputs``, ``A, E, B, D, C_phi, C_kappa``
    and ``Ad, Ed, Bd, Dd, Cd_phi, Cd_kappa`` (lists of rows / values), and the
    settings used.
    """
    p = V.load_vehicle(vehicle)
    op = V.straight_operating_point(p, speed, torque=torque)
    m = V.linear_model(p, op, actuators=actuators, variant=variant, path=path)
    dt = dt if dt is not None else (0.1 if p.model == "general_ev" else 0.05)
    d = V.discretize(m, dt, method)
    out = {"vehicle": p.name, "speed": float(speed), "variant": variant, "dt": dt, "method": method,
           "states": list(m.states), "inputs": list(m.inputs)}
    for key, val in (("A", m.A), ("E", m.E), ("B", m.B), ("D", m.D), ("C_phi", m.C_phi), ("C_kappa", m.C_kappa),
                     ("Ad", d.Ad), ("Ed", d.Ed), ("Bd", d.Bd), ("Dd", d.Dd), ("Cd_phi", d.Cd_phi),
                     ("Cd_kappa", d.Cd_kappa)):
        out[key] = np.asarray(val).tolist()
    out["eigenvalues_A"] = [[float(z.real), float(z.imag)] for z in np.linalg.eigvals(m.A)]
    out["spectral_radius_Ad"] = float(max(abs(np.linalg.eigvals(d.Ad))))
    return out


def render_table(mats: dict) -> str:
    """Text tables of every matrix with named rows and columns."""
    s, u = mats["states"], mats["inputs"]
    parts = [f"{mats['vehicle']} at u = {mats['speed']:g} m/s, variant {mats['variant']}, "
             f"{mats['method']} with dt = {mats['dt']:g} s"]
    for key, cols in (("A", s), ("E", u), ("B", u), ("Ad", s), ("Ed", u), ("Bd", u)):
        parts.append(format_frame(matrix_frame(mats[key], s, cols), f"\n{key}:"))
    vec = np.column_stack([mats[k] for k in ("D", "C_phi", "C_kappa", "Dd", "Cd_phi", "Cd_kappa")])
    parts.append(format_frame(matrix_frame(vec, s, ["D", "C_phi", "C_kappa", "Dd", "Cd_phi", "Cd_kappa"]),
                              "\naffine terms:"))
    eig = ", ".join(f"{re:.4g}{im:+.4g}j" if im else f"{re:.4g}" for re, im in mats["eigenvalues_A"])
    parts.append(f"\neigenvalues of A: {eig}\nspectral radius of Ad: {mats['spectral_radius_Ad']:.6g}")
    return "\n".join(parts)


def run(args) -> int:
    mats = model_matrices(args.vehicle, args.speed, args.variant, args.dt, args.method, args.actuators,
                          args.path, tuple(args.torque))
    print(json.dumps(mats, indent=1) if args.format == "json" else render_table(mats))
    return 0
