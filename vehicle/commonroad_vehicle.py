"""A latstab vehicle file from a CommonRoad parameter set, each value with its source.

Model card
----------
CommonRoad's multi-body parameters (Althoff and Wuersching, "CommonRoad: Vehicle
Models", 2020; ``vehiclemodels.parameters``) describe a car as masses, springs and
magic-formula tire coefficients.  latstab's VHS model needs lumped values; each is
computed here and written with the formula that gave it:

* the whole car's CoG from the sprung CoG (a, b) with the unsprung masses at the axles;
  I_zz = I_z of the sprung mass plus the unsprung masses' m d^2 about that CoG;
* heights: roll axis h_ra = (h_raf + h_rar)/2, sprung CoG above it h_s = HS - h_ra
  (CommonRoad's HS is the sprung CoG above ground), unsprung CoG at the wheel centre;
* roll stiffness: per axle the suspension springs K_s T^2/2 less the auxiliary
  torsion K_ts (CommonRoad's K_ts enters the roll moment with a minus sign), in series
  with the tire springs K_zt T^2/2; damping K_sd T^2/2 per axle;
* cornering stiffness per axle from the magic formula's K_y = |p_ky1| F_z at each axle's static
  load per tire (``C_alpha_f``, ``C_alpha_r``; ``C_alpha`` their mean), slip stiffness
  K_x = p_kx1 F_z likewise (their mean); friction p_dy1, p_dx1; the Pacejka shape and curvature
  factors p_cy1, p_ey1, with ``tire_model = "pacejka_load"``: B from each wheel's static load, so
  that stiffness and peak follow the load as CommonRoad's do;
* the steer limit ``delta_max`` is the parameter set's ``steering.max`` (the plant's own limit).

``latstab commonroad-vehicle NAME --out FILE`` writes the file; the shipped
``data/vehicles/commonroad_bmw_320i.toml`` is its output for ``bmw_320i``.
"""
from __future__ import annotations

from .commonroad_plant import commonroad_parameters
from .params import GRAVITY

REF = "CommonRoad parameters_vehicle{id} ({vehicle})"


def commonroad_entries(vehicle: str = "bmw_320i") -> dict:
    """{key: (value, unit, source)} of a latstab vehicle file for a CommonRoad parameter set."""
    from .commonroad_plant import VEHICLES
    p = commonroad_parameters(vehicle)
    ref = REF.format(id=VEHICLES[vehicle], vehicle=vehicle)
    m, m_s, m_uf, m_ur = p.m, p.m_s, p.m_uf, p.m_ur
    # whole-car CoG, measured from the sprung CoG forward
    dx = (m_uf * p.a - m_ur * p.b) / m
    l_f, l_r = p.a - dx, p.b + dx
    I_zz = p.I_z + m_s * dx**2 + m_uf * l_f**2 + m_ur * l_r**2
    h_ra = 0.5 * (p.h_raf + p.h_rar)
    h_s = p.h_s - h_ra
    roll_susp_f = p.K_sf * p.T_f**2 / 2 - p.K_tsf
    roll_susp_r = p.K_sr * p.T_r**2 / 2 - p.K_tsr
    roll_tire_f, roll_tire_r = p.K_zt * p.T_f**2 / 2, p.K_zt * p.T_r**2 / 2
    k_f = 1 / (1 / roll_susp_f + 1 / roll_tire_f)
    k_r = 1 / (1 / roll_susp_r + 1 / roll_tire_r)
    c_phi = p.K_sdf * p.T_f**2 / 2 + p.K_sdr * p.T_r**2 / 2
    Fz_f = (m_s * GRAVITY * p.b / (p.a + p.b) + m_uf * GRAVITY) / 2
    Fz_r = (m_s * GRAVITY * p.a / (p.a + p.b) + m_ur * GRAVITY) / 2
    t = p.tire
    Cy_f, Cy_r = abs(t.p_ky1) * Fz_f, abs(t.p_ky1) * Fz_r
    Cx_f, Cx_r = t.p_kx1 * Fz_f, t.p_kx1 * Fz_r
    e = {
        "m": (m, "kg", f"{ref}: m"),
        "m_s": (m_s, "kg", f"{ref}: m_s"),
        "l_f": (l_f, "m", f"derived: whole-car CoG to front axle, a = {p.a:.4f} m from the sprung CoG moved by the unsprung masses at the axles"),
        "l_r": (l_r, "m", f"derived: whole-car CoG to rear axle, b = {p.b:.4f} m moved likewise"),
        "t_f": (p.T_f, "m", f"{ref}: T_f"),
        "t_r": (p.T_r, "m", f"{ref}: T_r"),
        "h_ra": (h_ra, "m", f"{ref}: (h_raf + h_rar)/2, the roll axis at ground level"),
        "h_s": (h_s, "m", f"derived: {ref} h_s = {p.h_s:.4f} m (sprung CoG above ground) less h_ra"),
        "h_u": (p.R_w, "m", "assumed: unsprung CoG at the wheel centre (R_w)"),
        "I_xx": (p.I_Phi_s, "kg m^2", f"{ref}: I_Phi_s, the sprung mass's roll inertia about its CoG"),
        "I_zz": (I_zz, "kg m^2", f"derived: {ref} I_z = {p.I_z:.1f} kg m^2 plus the unsprung masses' m d^2 about the CoG"),
        "k_phi": (k_f + k_r, "N m/rad", f"derived: per axle K_s T^2/2 - K_ts in series with K_zt T^2/2 (front {k_f:.0f}, rear {k_r:.0f})"),
        "c_phi": (c_phi, "N m s/rad", "derived: K_sdf T_f^2/2 + K_sdr T_r^2/2 (the tires' damping left out)"),
        "R_w": (p.R_w, "m", f"{ref}: R_w"),
        "I_w": (p.I_y_w, "kg m^2", f"{ref}: I_y_w"),
        "C_alpha": ((Cy_f + Cy_r) / 2, "N/rad", "derived: the mean of C_alpha_f and C_alpha_r (what a one-stiffness model would take)"),
        "C_alpha_f": (Cy_f, "N/rad", "derived: |p_ky1| F_z at the front axle's static load per tire"),
        "C_alpha_r": (Cy_r, "N/rad", "derived: |p_ky1| F_z at the rear axle's static load per tire"),
        "C_sigma": ((Cx_f + Cx_r) / 2, "N", f"derived: p_kx1 F_z at the static load per tire, front {Cx_f:.0f}, rear {Cx_r:.0f} N; their mean"),
        "mu_x": (t.p_dx1, "-", f"{ref} tire: p_dx1"),
        "mu_y": (t.p_dy1, "-", f"{ref} tire: p_dy1"),
        "pacejka_C": (t.p_cy1, "-", f"{ref} tire: p_cy1"),
        "pacejka_E": (t.p_ey1, "-", f"{ref} tire: p_ey1"),
        "Q_max": (0.0, "N m", "assumed: steer-only control (CommonRoad takes one acceleration, not wheel torques)"),
        "Q_min": (0.0, "N m", "assumed: steer-only control"),
        "delta_max": (p.steering.max, "rad", f"{ref}: steering.max, the road wheels' angle limit"),
        "RI_max": (0.7, "-", "assumed: the general EV's bound"),
        "lambda_max": (0.1, "-", "assumed: the general EV's bound"),
        "alpha_max": (0.10471975511965977, "rad", "assumed: the paper's 6 deg, below this tire's force peak near 0.15 rad"),
        "k_us_d": (0.0, "s^2/m", "assumed: neutral desired response"),
    }
    return {k: (float(v), unit, src) for k, (v, unit, src) in e.items()}


def commonroad_vehicle_toml(vehicle: str = "bmw_320i") -> str:
    """The text of a latstab vehicle file (VHS model, Pacejka tires) for a CommonRoad parameter set."""
    lines = [f'name = "commonroad_{vehicle}"', 'model = "vhs"',
             f'description = "CommonRoad {vehicle} (commonroad-vehicle-models) as a latstab VHS car; written by '
             f'latstab commonroad-vehicle {vehicle}"', "",
             '# the magic formula with B from each wheel\'s static load: stiffness |p_ky1| F_z, peak p_dy1 F_z, as CommonRoad\'s',
             'tire_model = "pacejka_load"', ""]
    for key, (value, unit, source) in commonroad_entries(vehicle).items():
        about = ', about = "cg"' if key == "I_xx" else ""
        src = source.replace('"', "'")
        lines.append(f'{key:<10} = {{ value = {value!r}, unit = "{unit}"{about}, source = "{src}" }}')
    return "\n".join(lines) + "\n"
