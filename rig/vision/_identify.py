"""Which blob is J1, J2, J3, TIP: the kinematic chain decides, never the blob order.

Positions are compared in the plane (mm) when there is a calibration, otherwise in "pseudo-mm" (pixels divided by
the marker's apparent scale, with a relative tolerance). The chain J1 → J2 → J3 → TIP must match the design's link
lengths l1, l2, l3; J1 is fixed (near the plane origin when calibrated, near its locked position when tracking),
and a blob within ``j1_tol`` of that place is J1 or no marker (J2 is l1 from J1, J3 and the TIP over 40 mm on the
default design; ``tests/test_vision_identify.py`` checks that the design keeps them clear of it);
the chain bends one way, and its relative joint angles (θ2−θ1, θ3−θ2) must lie near the design's curve of them;
with a calibration each marker must also lie near the path the model sweeps for it (the caller's ``allowed``).
A marker may be missing: it then costs a fixed penalty larger than any gated match, so a present marker is always
preferred, but a blob that fits no link is never taken. The search is a small branch-and-bound over the few
candidates; costs are squared residuals in units of a third of each tolerance.
"""

from __future__ import annotations

import numpy as np

NAMES: tuple[str, ...] = ("J1", "J2", "J3", "TIP")
_MISSING_COST = 30.0
# A marker named only by a distance range (the one before it is missing) costs more than any gated link match
# (at most 9: 3 sigma), so the chain prefers "J3 here, TIP missing" to "J3 missing, TIP here".
_RANGE_ONLY_COST = 12.0


def assign(points: np.ndarray, lengths: tuple[float, float, float], tol, *,
           j1_prior: np.ndarray | None, j1_tol: float, predicted: dict[str, np.ndarray] | None = None,
           predict_tol: float = 0.0, flexion_sign: float | None = 1.0,
           allowed: dict[str, np.ndarray] | None = None, bends=None) -> dict[str, int]:
    """Best assignment name → index into ``points`` (N, 2); names left out are missing.

    ``tol`` is the link-length tolerance in the units of ``points`` (one number, or one per link); ``flexion_sign`` +1 means relative joint
    angles lie in (-20°, 175°) (model convention, calibrated); None means the image may be mirrored: both senses
    are tried and the cheaper chain wins (each chain bends one way only).
    ``predicted`` (from tracking) adds a cost for straying from each marker's predicted position.
    ``allowed``: per name, a boolean mask of the points that may take it (e.g. near the model's path of J3).
    ``bends``: (β1, β2) arrays (rad) of the relative joint angles θ2−θ1, θ3−θ2 the linkage can take, with a
    tolerance ``(.., .., tol_rad)``: a chain whose bends are off that curve is rejected (scale- and rotation-free,
    so it also holds without a calibration).
    """
    # Uncalibrated (mirrored-or-not image, pseudo-mm): no naming across a gap, and no lone markers.
    kw = dict(j1_prior=j1_prior, j1_tol=j1_tol, predicted=predicted, predict_tol=predict_tol,
              strict=flexion_sign is None, allowed=allowed or {}, bends=bends)
    if flexion_sign is None:
        a = _assign(points, lengths, tol, flexion_sign=1.0, **kw)
        b = _assign(points, lengths, tol, flexion_sign=-1.0, **kw)
        return (a if a[1] <= b[1] else b)[0]
    return _assign(points, lengths, tol, flexion_sign=flexion_sign, **kw)[0]


def _lone(j: int, ids: dict, j1_anchored: bool) -> bool:
    """A named marker with no named chain neighbour (J1 counts as anchored when its position is locked)."""
    if j == 0 and j1_anchored:
        return False
    return not ((j > 0 and NAMES[j - 1] in ids) or (j < 3 and NAMES[j + 1] in ids))


def _bend_cost(named: dict[str, np.ndarray], sign: float, bends) -> float:
    """How far the chain's relative joint angles lie from the model's (β1, β2) curve: (dev / (tol/3))², inf past tol.

    With only one bend measurable it must lie within the model's range of that bend (cost 0 inside).
    """
    b1_curve, b2_curve, tol = bends

    def bend(a, b, c):
        if not all(n in named for n in (a, b, c)):
            return None
        u, v = named[b] - named[a], named[c] - named[b]
        return sign * np.arctan2(u[0] * v[1] - u[1] * v[0], u @ v)
    b1, b2 = bend("J1", "J2", "J3"), bend("J2", "J3", "TIP")
    if b1 is not None and b2 is not None:
        dev = float(np.min(np.maximum(np.abs(b1_curve - b1), np.abs(b2_curve - b2))))
    elif b1 is not None:
        dev = max(0.0, b1_curve.min() - b1, b1 - b1_curve.max())
    elif b2 is not None:
        dev = max(0.0, b2_curve.min() - b2, b2 - b2_curve.max())
    else:
        return 0.0
    return (3 * dev / tol) ** 2 if dev <= tol else np.inf


def _assign(points, lengths, tol, *, j1_prior, j1_tol, predicted, predict_tol, flexion_sign, strict, allowed,
            bends):
    n = len(points)
    tols = np.broadcast_to(np.asarray(tol, float), (3,))
    best = {"cost": np.inf, "ids": {}}

    def rel_ok(prev_dir, d):
        if prev_dir is None:
            return True
        a = np.arctan2(prev_dir[0] * d[1] - prev_dir[1] * d[0], prev_dir @ d)
        return np.radians(-20) < flexion_sign * a < np.radians(175)

    def pred_cost(name, i):
        if not predicted or name not in predicted or predict_tol <= 0:
            return 0.0
        dd = float(np.hypot(*(points[i] - predicted[name])))
        return min((dd / predict_tol) ** 2, 4.0)      # a preference, never a gate: the linkage may have jumped

    def search(k, last_pt, last_k, extra_tol, prev_dir, used, cost, ids):
        # last_pt: position of the last named marker (index last_k), or of J1's prior when J1 is missing.
        if cost >= best["cost"]:
            return
        if k == 4:
            if strict and any(_lone(j, ids, j1_prior is not None) for j, nm in enumerate(NAMES) if nm in ids):
                return
            if bends is not None:
                cost += _bend_cost({nm: points[i] for nm, i in ids.items()}, flexion_sign, bends)
                if cost >= best["cost"]:
                    return
            best["cost"], best["ids"] = cost, dict(ids)
            return
        name = NAMES[k]
        ok = allowed.get(name)
        for i in range(n):
            if i in used or (ok is not None and not ok[i]):
                continue
            if k > 0 and j1_prior is not None and float(np.hypot(*(points[i] - j1_prior))) < j1_tol:
                continue     # J1's place (module docstring): J1's or nobody's
            if k == 0:
                if j1_prior is not None:
                    r = float(np.hypot(*(points[i] - j1_prior)))
                    if r > j1_tol:
                        continue
                    c = (r / (j1_tol / 3)) ** 2
                else:
                    c = 0.0
                d = None
            elif last_pt is None:                       # nothing named before: unconstrained
                c, d = 0.0, None
            else:
                d = points[i] - last_pt
                dist = float(np.hypot(*d))
                if last_k == k - 1:                      # consecutive: the link length itself
                    res = dist - lengths[k - 1]
                    t = tols[k - 1] + extra_tol
                    if abs(res) > t or not rel_ok(prev_dir, d):
                        continue
                    c = (3 * res / t) ** 2
                else:                                   # a marker in between is missing: only a range
                    if strict:
                        continue
                    if dist > sum(lengths[last_k:k]) + tols[last_k:k].sum() + extra_tol or dist < 0.2 * lengths[k - 1]:
                        continue
                    c, d = _RANGE_ONLY_COST, None
            c += pred_cost(name, i)
            if not np.isfinite(c):
                continue
            ids[name] = i
            search(k + 1, points[i], k, 0.0, d, used | {i}, cost + c, ids)
            del ids[name]
        # This marker missing (J1 missing: its fixed prior stands in for the next link).
        if k == 0 and j1_prior is not None:
            search(1, j1_prior, 0, j1_tol, None, used, cost + _MISSING_COST, ids)
        elif strict:       # the next marker starts a new, unanchored stretch of the chain
            search(k + 1, None, None, 0.0, None, used, cost + _MISSING_COST, ids)
        else:
            search(k + 1, last_pt, last_k, extra_tol, None, used, cost + _MISSING_COST, ids)

    search(0, None, None, 0.0, None, frozenset(), 0.0, {})
    return best["ids"], best["cost"]


def proven_chain(points: np.ndarray, lengths: tuple[float, float, float], tol, bends,
                 flexion_sign: float | None = None) -> dict[str, int]:
    """Without a calibration or a locked J1, the names a partial chain proves (or {}): three consecutive markers.

    ``points`` are in pseudo-mm (pixels over the scale the marker size gives), so a link's length is absolute:
    J1-J2-J3 needs links of l1 then l2 (44, 27 mm), J2-J3-TIP l2 then l3 (27, 20 mm), each within ``tol`` — with
    the default 12 % these ranges are disjoint, and the reversed order never fits — and the bend between the two
    links must lie within the model's range of it (``bends`` as for :func:`assign`; either sense when
    ``flexion_sign`` is None). Named only when there are exactly three candidates and exactly one such chain
    through them: with any other marker-sized blob in view (a distractor could complete a wrong chain) nothing
    is named.
    """
    pts = np.asarray(points, float)
    n = len(pts)
    if n != 3:   # another marker-sized blob could be the missing marker or complete a wrong chain: no proof
        return {}
    tols = np.broadcast_to(np.asarray(tol, float), (3,))
    curves = (bends[0], bends[1]) if bends is not None else (None, None)
    bend_tol = bends[2] if bends is not None else np.inf
    dist = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    fits = []
    for start in (0, 1):                      # J1-J2-J3, or J2-J3-TIP
        la, lb = lengths[start], lengths[start + 1]
        ta, tb = tols[start], tols[start + 1]
        curve = curves[start]
        for i in range(n):
            for j in range(n):
                if j == i or abs(dist[i, j] - la) > ta:
                    continue
                for k in range(n):
                    if k in (i, j) or abs(dist[j, k] - lb) > tb:
                        continue
                    u, v = pts[j] - pts[i], pts[k] - pts[j]
                    b = float(np.arctan2(u[0] * v[1] - u[1] * v[0], u @ v))
                    if curve is not None:
                        senses = (flexion_sign,) if flexion_sign is not None else (1.0, -1.0)
                        if not any(curve.min() - bend_tol <= s * b <= curve.max() + bend_tol for s in senses):
                            continue
                    fits.append(dict(zip(NAMES[start:start + 3], (i, j, k))))
                    if len(fits) > 1:
                        return {}
    return fits[0] if fits else {}
