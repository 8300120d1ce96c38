"""Per-point numerical solution of the loop closures: the independent cross-check of the closed form (and the
baseline of `rig bench model`).

It never uses the closed form's atan2/acos: each loop residual |C?B(θ) − C?A| − c is scanned over a full turn for
sign changes, the roots on the physical assembly branch (mirrored cross product < 0) are kept, and brentq refines
them.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from rig.errors import UnreachablePoseError
from rig.model._design import Design

_SCAN = np.linspace(-math.pi, 3 * math.pi, 145)


def _e(a: float) -> np.ndarray:
    return np.array([math.cos(a), math.sin(a)])


def _cross(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _root(residual, branch_ok) -> float:
    vals = [residual(t) for t in _SCAN]
    for a, b, fa, fb in zip(_SCAN[:-1], _SCAN[1:], vals[:-1], vals[1:]):
        if fa == 0 or fa * fb < 0:
            t = brentq(residual, a, b, xtol=1e-15, rtol=4 * np.finfo(float).eps)
            if branch_ok(t):
                return math.remainder(t, 2 * math.pi)   # in [-π, π]; compare angles modulo 2π
    return math.nan


def solve_numeric(design: Design, theta1: float) -> tuple[float, float]:
    """θ2, θ3 (rad) at one θ1 (rad) by root finding on the raw distance equations."""
    p1, p2, p3, p4 = (math.radians(v) for v in (design.phi1, design.phi2, design.phi3, design.phi4))
    j2 = design.l1 * _e(theta1)
    c1a = design.d1 * _e(math.pi / 2 - p1)

    def c1b(t2):
        return j2 + design.d2 * _e(t2 - p2 - math.pi / 2)
    th2 = _root(lambda t: float(np.linalg.norm(c1b(t) - c1a)) - design.c1,
                lambda t: _cross(j2 - c1a, c1b(t) - j2) < 0)
    if not math.isfinite(th2):
        raise UnreachablePoseError(f"numeric: loop c1 does not close at theta1 = {math.degrees(theta1):.3f} deg")
    j3 = j2 + design.l2 * _e(th2)
    c2a = j2 + design.d3 * _e(theta1 - p3 + math.pi / 2)

    def c2b(t3):
        return j3 + design.d4 * _e(t3 - p4 - math.pi / 2)
    th3 = _root(lambda t: float(np.linalg.norm(c2b(t) - c2a)) - design.c2,
                lambda t: _cross(j3 - c2a, c2b(t) - j3) < 0)
    if not math.isfinite(th3):
        raise UnreachablePoseError(f"numeric: loop c2 does not close at theta1 = {math.degrees(theta1):.3f} deg")
    return th2, th3
