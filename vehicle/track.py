"""Reference lines: a banked oval, and a smooth line through checkpoints.

Both offer ``curvature(s)``, ``bank(s)``, ``pose(s)`` and ``project(x, y,
heading)``, which is all the closed loop needs to preview a line.

Model card (oval)
-----------------
Two straights of length ``straight`` [m] joined by two half-circle turns of
radius ``radius`` [m], driven counter-clockwise (left turns, kappa = +1/R).
Arc length s [m] starts at the beginning of the front straight, heading +x,
at the origin.  The bank [rad] is ``bank_turn`` in the turns, ``bank_front``
and ``bank_back`` on the straights (positive lowers the inside, left, edge).
The default geometry approximates the public figures of Las Vegas Motor
Speedway: 1.5 miles (2.41 km), 20 degree turns, 9 and 3 degree straights.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Oval:
    """Oval track geometry (lengths in m, angles in rad)."""

    radius: float = 300.0
    straight: float = 264.5
    bank_turn: float = math.radians(20.0)
    bank_front: float = math.radians(9.0)
    bank_back: float = math.radians(3.0)

    def __post_init__(self):
        if not (self.radius > 0 and self.straight >= 0):
            raise ValueError(f"oval needs radius > 0 and straight >= 0, got {self.radius}, {self.straight}")

    @property
    def length(self) -> float:
        """Lap length [m]."""
        return 2 * self.straight + 2 * math.pi * self.radius

    def _segment(self, s: float):
        s = s % self.length
        L, arc = self.straight, math.pi * self.radius
        if s < L:
            return 0, s
        if s < L + arc:
            return 1, s - L
        if s < 2 * L + arc:
            return 2, s - L - arc
        return 3, s - 2 * L - arc

    def curvature(self, s: float) -> float:
        """kappa(s) [1/m]."""
        seg, _ = self._segment(s)
        return 1.0 / self.radius if seg in (1, 3) else 0.0

    def bank(self, s: float) -> float:
        """Bank at arc length s [rad]."""
        seg, _ = self._segment(s)
        return {0: self.bank_front, 1: self.bank_turn, 2: self.bank_back, 3: self.bank_turn}[seg]

    def banks(self) -> tuple:
        """The banks [rad] along the line: the front straight's, the turns', the back straight's."""
        return (self.bank_front, self.bank_turn, self.bank_back)

    def pose(self, s: float) -> tuple[float, float, float]:
        """(x, y, heading) of the centre line at s."""
        seg, d = self._segment(s)
        L, R = self.straight, self.radius
        if seg == 0:
            return d, 0.0, 0.0
        if seg == 2:
            return L - d, 2 * R, math.pi
        th = d / R
        if seg == 1:  # centre (L, R), from angle -pi/2
            return L + R * math.sin(th), R - R * math.cos(th), th
        return -R * math.sin(th), R + R * math.cos(th), math.pi + th   # centre (0, R)

    def project(self, x: float, y: float, heading: float, s_hint: float | None = None) -> tuple[float, float, float]:
        """(s, e_y, e_psi): nearest centre-line point, offset to the left [m], heading error [rad]."""
        L, R = self.straight, self.radius
        cands = []
        # straights
        if 0 <= x <= L:
            cands.append((x, y))                                  # front: s = x, e_y = y
            cands.append((L + math.pi * R + (L - x), 2 * R - y))  # back: heading pi, left is -y
        # turns
        for cx, cy, start, s0 in ((L, R, -math.pi / 2, L), (0.0, R, math.pi / 2, 2 * L + math.pi * R)):
            ang = math.atan2(y - cy, x - cx)
            th = (ang - start) % (2 * math.pi)
            if th <= math.pi:
                cands.append((s0 + R * th, R - math.hypot(x - cx, y - cy)))
        if not cands:  # beyond a straight's end: nearest end point
            cands = [(0.0, y) if x < 0 else (L, y)]
        if s_hint is not None:
            best = min(cands, key=lambda c: (abs(c[1]), _arc_gap(c[0], s_hint, self.length)))
        else:
            best = min(cands, key=lambda c: abs(c[1]))
        s, e_y = best[0] % self.length, best[1]
        e_psi = (heading - self.pose(s)[2] + math.pi) % (2 * math.pi) - math.pi
        return s, e_y, e_psi


def _arc_gap(a: float, b: float, length: float) -> float:
    d = abs(a - b) % length
    return min(d, length - d)


class CheckpointPath:
    """A smooth racing line through planner checkpoints (the overtake's reference).

    Model card
    ----------
    From ``start`` (x, y) [m], heading +x, the line runs through each
    checkpoint (x_i, y_i) in turn as the graph y(x) of a quintic smoothstep,
    y = y_a + (y_b - y_a) (10 t^3 - 15 t^4 + 6 t^5), t = (x - x_a)/(x_b - x_a),
    whose slope and curvature vanish at every checkpoint: the line is C2, it
    passes through each checkpoint exactly, level with the x axis, and
    continues straight after the last one (``tail`` [m]).  The paper steers
    straight at the next checkpoint instead; ``reference.path = "lines"`` in a
    scenario keeps a straight-segment variant of that.

    The curve is sampled every ``spacing`` m in x; arc length, heading and
    curvature come from the closed-form derivatives at the samples, and
    :meth:`project` finds the nearest point on the sampled polyline (chord
    error below kappa h^2 / 8, micrometres here).
    """

    #: curvature varies continuously along the line (the oval's is piecewise constant)
    continuous = True

    def __init__(self, checkpoints, start=(0.0, 0.0), bank: float = 0.0, tail: float = 2000.0,
                 spacing: float = 0.25):
        pts = [tuple(map(float, start))] + [tuple(map(float, c)) for c in checkpoints]
        xs = [p[0] for p in pts]
        if any(b <= a for a, b in zip(xs, xs[1:])):
            raise ValueError(f"checkpoint x must increase from the start {start}, got {xs[1:]}")
        self.points = tuple(pts)
        self._bank = float(bank)
        x = np.arange(xs[0], xs[-1] + tail + spacing, spacing)
        y, dy, ddy = self._graph(x)
        ds = np.hypot(np.diff(x), np.diff(y))
        self._x, self._y = x, y
        self._s = np.concatenate([[0.0], np.cumsum(ds)])
        self._heading = np.arctan(dy)
        self._kappa = ddy / (1.0 + dy**2) ** 1.5

    def _graph(self, x):
        """y, y', y'' of the graph at x (array)."""
        x = np.asarray(x, float)
        y, dy, ddy = np.full_like(x, self.points[-1][1]), np.zeros_like(x), np.zeros_like(x)
        for (xa, ya), (xb, yb) in zip(self.points, self.points[1:]):
            m = (x >= xa) & (x < xb)
            L, h = xb - xa, yb - ya
            t = (x[m] - xa) / L
            y[m] = ya + h * t**3 * (10 - 15 * t + 6 * t**2)
            dy[m] = h / L * 30 * t**2 * (1 - t) ** 2
            ddy[m] = h / L**2 * 60 * t * (1 - t) * (1 - 2 * t)
        y[x < self.points[0][0]] = self.points[0][1]
        return y, dy, ddy

    @property
    def length(self) -> float:
        """Arc length of the sampled line [m]."""
        return float(self._s[-1])

    def y_at(self, x: float) -> float:
        """The line's y [m] at x."""
        return float(self._graph(np.array([x]))[0][0])

    def curvature(self, s: float) -> float:
        """kappa(s) [1/m] (positive turns left)."""
        return float(np.interp(s, self._s, self._kappa))

    def curvatures(self, s: np.ndarray) -> np.ndarray:
        """kappa [1/m] at each arc length of ``s`` (one interpolation for a horizon's stages)."""
        return np.interp(s, self._s, self._kappa)

    def bank(self, s: float) -> float:
        """Road bank [rad] (constant along this line)."""
        return self._bank

    def banks(self) -> tuple:
        """The banks [rad] along the line."""
        return (self._bank,)

    def pose(self, s: float) -> tuple[float, float, float]:
        """(x, y, heading) of the line at arc length s."""
        return (float(np.interp(s, self._s, self._x)), float(np.interp(s, self._s, self._y)),
                float(np.interp(s, self._s, self._heading)))

    def project(self, x: float, y: float, heading: float, s_hint: float | None = None) -> tuple[float, float, float]:
        """(s, e_y, e_psi): nearest point of the line, offset to its left [m], heading error [rad]."""
        X, Y = self._x, self._y
        i = int(np.clip(np.searchsorted(X, x), 1, len(X) - 1))
        # the line is a graph y(x): its nearest point lies within |e_y| of x along x, so 60 samples
        # (15 m) either side cover any offset below 15 m
        lo, hi = max(0, i - 60), min(len(X) - 1, i + 60)
        dx, dy = np.diff(X[lo:hi + 1]), np.diff(Y[lo:hi + 1])
        px, py = x - X[lo:hi], y - Y[lo:hi]
        t = np.clip((px * dx + py * dy) / (dx**2 + dy**2), 0.0, 1.0)
        d2 = (px - t * dx) ** 2 + (py - t * dy) ** 2
        j = int(np.argmin(d2))
        seg = self._s[lo + j + 1] - self._s[lo + j]
        s = float(self._s[lo + j] + t[j] * seg)
        cross = dx[j] * py[j] - dy[j] * px[j]                   # > 0: the point is left of the line
        e_y = float(np.sign(cross) * math.sqrt(d2[j]))
        e_psi = (heading - float(np.interp(s, self._s, self._heading)) + math.pi) % (2 * math.pi) - math.pi
        return s, e_y, e_psi
