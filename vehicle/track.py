"""A banked oval: centre line, curvature, bank, and projection onto it.

Model card
----------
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
