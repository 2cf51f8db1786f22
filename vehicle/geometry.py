"""Wheel naming and corner geometry (ISO 8855: x forward, y left, z up).

Wheels 1..4 of the paper are ``fl, fr, rl, rr``.  ``a_i`` is the longitudinal
offset of wheel i from the CoG (l_f front, -l_r rear, paper eq. 3) and
``s_i`` its lateral offset (+t/2 left, -t/2 right).  The per-wheel actuation
vector W of the paper (eq. 8 and the concatenated W) is ordered
``torque_fl, steer_fl, torque_fr, steer_fr, ...`` as printed.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

WHEELS = ("fl", "fr", "rl", "rr")
FRONT = ("fl", "fr")
LEFT = ("fl", "rl")

#: The paper's W / U ordering: [Q_1, delta_1, Q_2, delta_2, Q_3, delta_3, Q_4, delta_4].
ACTUATORS = tuple(f"{kind}_{w}" for w in WHEELS for kind in ("torque", "steer"))


def longitudinal_offsets(p) -> dict[str, float]:
    """a_i [m]: l_f for front wheels, -l_r for rear wheels (paper eq. 3)."""
    return {w: (p.l_f if w in FRONT else -p.l_r) for w in WHEELS}


def lateral_offsets(p) -> dict[str, float]:
    """s_i [m]: +t/2 for left wheels, -t/2 for right wheels."""
    half = {"fl": p.t_f / 2, "fr": -p.t_f / 2, "rl": p.t_r / 2, "rr": -p.t_r / 2}
    return half


@lru_cache(maxsize=64)
def corner_to_cog_matrix(p) -> np.ndarray:
    """L_c (3 x 8): stacked corner forces [F_x1, F_y1, ...] to [F_X, F_Y, M_Z] (paper); read-only."""
    a, s = longitudinal_offsets(p), lateral_offsets(p)
    cols = []
    for w in WHEELS:
        cols.append([1.0, 0.0, -s[w]])
        cols.append([0.0, 1.0, a[w]])
    L = np.array(cols).T.copy()
    L.setflags(write=False)
    return L


#: The largest road-wheel steering rate any table accepts [rad/s]: ``[actuators] steer_rate_max``, a
#: CommonRoad ``[plant] steering_rate_max``, the controller's ``steer_rate_max`` and a sweep's values of
#: them (one rule wherever the value is given).  Road cars reach about 1 rad/s at the road wheel.
STEER_RATE_LIMIT = 10.0
