"""Tire force laws and their exact linearization (paper eq. 1, MODEL_NOTES 3).

Model card
----------
Inputs per tire: slip angle alpha [rad], slip ratio sigma = (R_w w - v_wx)/v_wx
[-] (driving positive), normal load F_z [N].  Outputs: longitudinal and
lateral force (F_x, F_y) [N] in the tire frame.

* :class:`DugoffTire`: combined slip, ``form="tan"`` (t = tan alpha) or
  ``"small_angle"`` (t = alpha).
* :class:`PacejkaTire`: magic formula, lateral and longitudinal, each pure
  slip, with D = mu F_z and B = C_stiffness/(C D) so that B C D equals the
  vehicle file's stiffness at every load.
* :class:`LinearTire`: F_y = C_alpha alpha, F_x = C_sigma sigma.

Per-axle tires: ``C_alpha`` may be four values, one per wheel in WHEELS order (fl, fr, rl, rr), and
the arrays of :meth:`linearize` broadcast over them; :meth:`wheel` gives wheel i's own law for the
scalar calls of the plant.  ``PacejkaTire(F_z0=...)`` (the vehicle file's ``tire_model =
"pacejka_load"``) takes B from each wheel's static load: its peak mu F_z and its stiffness
C_alpha F_z / F_z0 both follow the load, as the magic formula's do.

``forces`` is written against a math-ops namespace (see :mod:`vehicle.ops`)
so the plant and the NMPC evaluate the same law; ``linearize`` returns the
analytic partials dF_y/dalpha (the paper's c~) and dF_x/dsigma at an
operating point, as numpy arrays.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from .ops import NUMPY, MathOps

#: Regularization of the Dugoff slip magnitude S [N].  S = 0 at zero slip
#: would divide by zero and give Ipopt an infinite derivative of sqrt; with
#: this floor the force differs from the exact law by less than 1e-12 N for
#: any slip the controllers see, and zero slip gives c~ = C_alpha exactly.
DUGOFF_S_FLOOR = 1e-3


@dataclass(frozen=True)
class TireLinearization:
    """Tire forces and partial derivatives at an operating point.

    Attributes
    ----------
    alpha, sigma, F_z : ndarray
        Operating slip angle [rad], slip ratio [-], normal load [N].
    F_x, F_y : ndarray
        Forces at the operating point [N].
    c_alpha : ndarray
        dF_y/dalpha [N/rad], the paper's c~.
    c_sigma : ndarray
        dF_x/dsigma [N].
    """

    alpha: np.ndarray
    sigma: np.ndarray
    F_z: np.ndarray
    F_x: np.ndarray
    F_y: np.ndarray
    c_alpha: np.ndarray
    c_sigma: np.ndarray


@dataclass(frozen=True)
class DugoffTire:
    """Dugoff combined-slip tire (MODEL_NOTES section 3).

    Parameters
    ----------
    C_alpha : float
        Cornering stiffness [N/rad].
    C_sigma : float
        Longitudinal slip stiffness [N].
    mu : float
        Friction coefficient [-].
    form : str
        ``"tan"`` uses t = tan(alpha); ``"small_angle"`` uses t = alpha.
    """

    C_alpha: float
    C_sigma: float
    mu: float
    form: str = "tan"

    def wheel(self, i: int):
        """Wheel i's tire law (scalar parameters)."""
        return _wheel(self, i)

    def _t(self, alpha, ops):
        return ops.tan(alpha) if self.form == "tan" else alpha

    def forces(self, alpha, sigma, F_z, ops: MathOps = NUMPY):
        """(F_x, F_y) [N] at slip angle alpha [rad], slip ratio sigma [-], load F_z [N]."""
        t = self._t(alpha, ops)
        a = _arr(self.C_sigma) * sigma
        b = _arr(self.C_alpha) * t
        S = ops.sqrt(a * a + b * b + DUGOFF_S_FLOOR**2)
        lam = self.mu * F_z * (1 + sigma) / (2 * S)
        f = ops.if_else(lam < 1, lam * (2 - lam), 1.0)
        return a * f / (1 + sigma), b * f / (1 + sigma)

    def linearize(self, alpha, sigma, F_z) -> TireLinearization:
        """Forces and analytic partials at the operating point (arrays broadcast)."""
        alpha, sigma, F_z = (np.asarray(v, dtype=float) for v in (alpha, sigma, F_z))
        if self.form == "tan":
            t, J = np.tan(alpha), 1.0 / np.cos(alpha) ** 2
        else:
            t, J = alpha, np.ones_like(alpha)
        C_a, C_s = _arr(self.C_alpha), _arr(self.C_sigma)
        a = C_s * sigma
        b = C_a * t
        S2 = a * a + b * b + DUGOFF_S_FLOOR**2
        lam = self.mu * F_z * (1 + sigma) / (2 * np.sqrt(S2))
        sat = lam >= 1
        f = np.where(sat, 1.0, lam * (2 - lam))
        df = np.where(sat, 0.0, 2 * (1 - lam))
        one_s = 1 + sigma
        # dF_y/dalpha: C_alpha J/(1+s) [f - f'(lam) lam rho], rho = b^2/S^2
        rho = b * b / S2
        c_alpha = C_a * J / one_s * (f - df * lam * rho)
        # dF_x/dsigma = C_sigma (g + sigma dg/dsigma), g = f/(1+s)
        dlam = lam / one_s - lam * a * C_s / S2
        dg = df * dlam / one_s - f / one_s**2
        c_sigma = C_s * (f / one_s + sigma * dg)
        return TireLinearization(alpha, sigma, F_z, a * f / one_s, b * f / one_s, c_alpha, c_sigma)


@dataclass(frozen=True)
class PacejkaTire:
    """Magic-formula tire, pure slip in each direction.

    Parameters
    ----------
    C_alpha, C_sigma : float
        Small-slip stiffnesses [N/rad], [N]; B = C_stiffness/(C mu F_z).
    mu : float
        Peak friction coefficient [-], D = mu F_z.
    C, E : float
        Shape and curvature factors [-].
    """

    C_alpha: float
    C_sigma: float
    mu: float
    C: float = 1.3
    E: float = -0.5
    F_z0: tuple | None = None

    def wheel(self, i: int):
        """Wheel i's tire law (scalar parameters)."""
        return _wheel(self, i)

    def _B(self, stiffness, F_z):
        return stiffness / (self.C * self.mu * (F_z if self.F_z0 is None else _arr(self.F_z0)))

    def _mf(self, s, stiffness, F_z, ops):
        D = self.mu * F_z
        B = self._B(stiffness, F_z)
        phi = B * s - self.E * (B * s - ops.atan(B * s))
        return D * ops.sin(self.C * ops.atan(phi))

    def _dmf(self, s, stiffness, F_z):
        D = self.mu * F_z
        B = self._B(stiffness, F_z)
        phi = B * s - self.E * (B * s - np.arctan(B * s))
        dphi = B - self.E * (B - B / (1 + (B * s) ** 2))
        return D * np.cos(self.C * np.arctan(phi)) * self.C * dphi / (1 + phi**2)

    def forces(self, alpha, sigma, F_z, ops: MathOps = NUMPY):
        """(F_x, F_y) [N] at slip angle alpha [rad], slip ratio sigma [-], load F_z [N]."""
        return self._mf(sigma, _arr(self.C_sigma), F_z, ops), self._mf(alpha, _arr(self.C_alpha), F_z, ops)

    def linearize(self, alpha, sigma, F_z) -> TireLinearization:
        """Forces and analytic partials at the operating point (arrays broadcast)."""
        alpha, sigma, F_z = (np.asarray(v, dtype=float) for v in (alpha, sigma, F_z))
        F_x, F_y = self.forces(alpha, sigma, F_z)
        return TireLinearization(
            alpha, sigma, F_z, np.asarray(F_x), np.asarray(F_y),
            self._dmf(alpha, _arr(self.C_alpha), F_z), self._dmf(sigma, _arr(self.C_sigma), F_z),
        )


@dataclass(frozen=True)
class LinearTire:
    """Linear tire: F_y = C_alpha alpha, F_x = C_sigma sigma (no saturation)."""

    C_alpha: float
    C_sigma: float

    def wheel(self, i: int):
        """Wheel i's tire law (scalar parameters)."""
        return _wheel(self, i)

    def forces(self, alpha, sigma, F_z, ops: MathOps = NUMPY):
        """(F_x, F_y) [N]; F_z [N] is accepted for a common signature and unused."""
        return _arr(self.C_sigma) * sigma, _arr(self.C_alpha) * alpha

    def linearize(self, alpha, sigma, F_z) -> TireLinearization:
        """Forces and (constant) partials at the operating point."""
        alpha, sigma, F_z = (np.asarray(v, dtype=float) for v in (alpha, sigma, F_z))
        ones = np.ones_like(alpha + sigma + F_z)
        C_a, C_s = _arr(self.C_alpha), _arr(self.C_sigma)
        return TireLinearization(
            alpha, sigma, F_z, C_s * sigma * ones, C_a * alpha * ones, C_a * ones, C_s * ones,
        )


def _arr(v):
    """A per-wheel parameter (tuple) as an array that broadcasts over the wheels; a scalar as it is."""
    return np.asarray(v, float) if isinstance(v, tuple) else v


_WHEELS_CACHE: dict = {}


def _wheel(tire, i: int):
    """Wheel i's copy of a tire law whose parameters may be per wheel (cached; the law itself when
    none is)."""
    key = (id(tire), i)
    hit = _WHEELS_CACHE.get(key)
    if hit is None or hit[0] is not tire:
        if not any(isinstance(getattr(tire, f.name), tuple) for f in fields(tire)):
            law = tire
        else:
            law = replace(tire, **{f.name: (getattr(tire, f.name)[i] if isinstance(getattr(tire, f.name), tuple)
                                            else getattr(tire, f.name)) for f in fields(tire)})
        if len(_WHEELS_CACHE) > 256:
            _WHEELS_CACHE.clear()
        hit = _WHEELS_CACHE[key] = (tire, law)
    return hit[1]


def make_tire(params, model: str | None = None, mu_scale: float = 1.0):
    """The tire law a vehicle's file selects (or ``model`` to override).

    Parameters
    ----------
    params : VehicleParams
        Vehicle; its C_alpha [N/rad], C_sigma [N], mu_y [-] and tire fields are used.
    model : str, optional
        ``"dugoff"``, ``"dugoff_small_angle"``, ``"pacejka"`` or ``"linear"``.
    mu_scale : float
        Multiplies the friction coefficient [-] (a low-friction road).
    """
    model = model or params.tire_model
    mu = params.mu_y * mu_scale
    C_a = params.cornering_stiffness          # one value, or per wheel when the axles differ
    if model == "dugoff":
        return DugoffTire(C_a, params.C_sigma, mu, params.dugoff_form)
    if model == "dugoff_small_angle":
        return DugoffTire(C_a, params.C_sigma, mu, "small_angle")
    if model == "pacejka":
        return PacejkaTire(C_a, params.C_sigma, mu, params.pacejka_C, params.pacejka_E)
    if model == "pacejka_load":
        from .derived import normal_loads
        from .geometry import WHEELS
        loads = normal_loads(params, 0.0, 0.0)
        return PacejkaTire(C_a, params.C_sigma, mu, params.pacejka_C, params.pacejka_E,
                           F_z0=tuple(float(loads[w]) for w in WHEELS))
    if model == "linear":
        return LinearTire(C_a, params.C_sigma)
    raise ValueError(f"unknown tire model {model!r}; expected dugoff, dugoff_small_angle, pacejka, pacejka_load "
                     "or linear")
