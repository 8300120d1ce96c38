"""Marker identity (rig.vision._identify.assign) on hand-placed points: the chain's bend gates, one at a time.

The points are built here from link lengths and relative joint angles (plain trigonometry), not from the detector,
so each gate is exercised on its own: the bend direction (a link may not fold against flexion), and the distance of
the chain's relative joint angles from the model's curve of them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.vision._identify import assign

LENGTHS = (44.0, 27.0, 20.0)        # the default design's l1, l2, l3 (mm)
TOL_MM = 4.0                        # VisionConfig.identity_tol_mm
BEND_TOL_DEG = 8.0                  # VisionConfig.bend_tol_deg (calibrated)


def chain(theta1_deg, beta1_deg, beta2_deg, lengths=LENGTHS):
    """J1 at the origin, then links at absolute angles θ1, θ1+β1, θ1+β1+β2 (flexion positive, counter-clockwise)."""
    pts = [np.zeros(2)]
    a = 0.0
    for length, da in zip(lengths, (theta1_deg, beta1_deg, beta2_deg)):
        a += math.radians(da)
        pts.append(pts[-1] + length * np.array([math.cos(a), math.sin(a)]))
    return np.array(pts)


def bend_curve():
    """A stand-in model curve of (β1, β2): β2 grows with β1, as on the linkage (rad)."""
    b1 = np.radians(np.linspace(10.0, 70.0, 241))
    return b1, 0.8 * b1 + math.radians(20.0), math.radians(BEND_TOL_DEG)


def ids_of(points, **kw):
    kw = {"j1_prior": np.zeros(2), "j1_tol": 8.0, "flexion_sign": 1.0, **kw}
    return assign(points, LENGTHS, TOL_MM, **kw)


def test_a_tip_at_the_right_distance_but_folded_against_flexion_is_never_named():
    # The true TIP is 3 mm short of l3 (within the 4 mm tolerance); a distractor sits at exactly l3 from J3 with the
    # last link folded 40° backwards. Only the bend direction tells them apart (no model curve given).
    j1, j2, j3, tip = chain(20.0, 30.0, 40.0)
    d = (tip - j3) / np.linalg.norm(tip - j3)
    true_tip = j3 + (LENGTHS[2] - 3.0) * d
    back = chain(20.0, 30.0, -40.0)[3]
    points = np.array([j1, j2, j3, back, true_tip])
    assert np.isclose(np.linalg.norm(back - j3), LENGTHS[2])
    assert ids_of(points, bends=None) == {"J1": 0, "J2": 1, "J3": 2, "TIP": 4}
    # Alone, the backwards blob is not taken either: TIP is reported missing.
    assert ids_of(np.array([j1, j2, j3, back]), bends=None) == {"J1": 0, "J2": 1, "J3": 2}


def test_a_bend_just_past_the_extension_stop_is_refused_and_one_inside_accepted():
    # the direction gate is (-20°, 175°) of relative joint angle: -25° is outside, -15° inside
    for beta2, named in ((-25.0, False), (-15.0, True)):
        pts = chain(20.0, 30.0, beta2)
        assert ("TIP" in ids_of(pts, bends=None)) is named, beta2


def curve_distance_deg(beta1_deg, beta2_deg):
    """Brute force: the largest of |Δβ1|, |Δβ2| to the nearest point of the curve (the gate's metric), degrees."""
    b1c, b2c, _ = bend_curve()
    return math.degrees(np.min(np.maximum(np.abs(b1c - math.radians(beta1_deg)),
                                          np.abs(b2c - math.radians(beta2_deg)))))


@pytest.mark.parametrize("factor, named", [(0.5, True), (0.9, True), (1.2, False), (2.5, False)])
def test_a_chain_off_the_models_bend_curve_by_more_than_the_tolerance_loses_its_tip(factor, named):
    # β2 off by δ: the nearest curve point (slope 0.8) is max(|Δβ1|, |δ − 0.8 Δβ1|) away, least at δ / 1.8
    beta1 = 40.0
    off_deg = 1.8 * factor * BEND_TOL_DEG
    on_curve_beta2 = math.degrees(0.8 * math.radians(beta1)) + 20.0
    # link lengths exact: only the bend is off (β2 here; β1 on the curve)
    pts = chain(15.0, beta1, on_curve_beta2 + off_deg)
    assert curve_distance_deg(beta1, on_curve_beta2 + off_deg) == pytest.approx(factor * BEND_TOL_DEG, abs=0.2)
    ids = ids_of(pts, bends=bend_curve())
    assert ids.get("J3") == 2 and ("TIP" in ids) is named, (off_deg, ids)   # a wrong TIP is worse than none


def test_the_bend_cost_prefers_the_blob_nearer_the_models_curve():
    # two TIP candidates at the exact link length, 2° and 6° off the curve: the nearer wins, whatever the order
    beta1 = 40.0
    on = math.degrees(0.8 * math.radians(beta1)) + 20.0
    near, far = chain(15.0, beta1, on + 2.0)[3], chain(15.0, beta1, on - 6.0)[3]
    base = chain(15.0, beta1, on)[:3]
    for order in ((near, far), (far, near)):
        pts = np.vstack([base, *order])
        ids = ids_of(pts, bends=bend_curve())
        assert np.allclose(pts[ids["TIP"]], near)


def mirrored(points):
    return points * np.array([1.0, -1.0])


def test_a_mirrored_image_is_named_when_the_sense_is_unknown_and_refused_when_it_is_fixed():
    pts = mirrored(chain(20.0, 30.0, 40.0))
    assert assign(pts, LENGTHS, TOL_MM, j1_prior=np.zeros(2), j1_tol=8.0, flexion_sign=None) == \
        {"J1": 0, "J2": 1, "J3": 2, "TIP": 3}
    fixed = assign(pts, LENGTHS, TOL_MM, j1_prior=np.zeros(2), j1_tol=8.0, flexion_sign=1.0)
    assert "J3" not in fixed and len(fixed) < 4               # its bends are against flexion in this sense


def test_j1_is_named_only_within_its_tolerance_of_the_prior():
    pts = chain(20.0, 30.0, 40.0) + np.array([5.0, 0.0])    # the whole chain 5 mm off the calibrated origin
    assert assign(pts, LENGTHS, TOL_MM, j1_prior=np.zeros(2), j1_tol=8.0)["J1"] == 0
    far = assign(pts, LENGTHS, TOL_MM, j1_prior=np.zeros(2), j1_tol=4.0)
    assert "J1" not in far


def test_a_link_off_its_length_by_more_than_the_tolerance_is_not_named():
    for extra, named in ((0.8 * TOL_MM, True), (1.2 * TOL_MM, False)):
        lengths = (LENGTHS[0], LENGTHS[1], LENGTHS[2] + extra)
        pts = chain(20.0, 30.0, 40.0, lengths)
        assert ("TIP" in ids_of(pts, bends=None)) is named, extra


def test_the_prediction_breaks_a_tie_between_two_equally_good_tips():
    j1, j2, j3, tip = chain(20.0, 30.0, 40.0)
    other = chain(20.0, 30.0, 60.0)[3]                      # also at l3 and bending the right way
    pts = np.array([j1, j2, j3, other, tip])
    for want in (3, 4):
        ids = assign(pts, LENGTHS, TOL_MM, j1_prior=np.zeros(2), j1_tol=8.0, predicted={"TIP": pts[want]},
                     predict_tol=3.0)
        assert ids["TIP"] == want


def test_with_the_tip_missing_j3_must_bend_within_the_models_range_of_the_first_bend():
    b1c, _, _ = bend_curve()
    lo, hi = math.degrees(b1c.min()), math.degrees(b1c.max())
    inside = chain(15.0, 0.5 * (lo + hi), 0.0)[:3]
    outside = chain(15.0, hi + 2 * BEND_TOL_DEG, 0.0)[:3]
    assert ids_of(inside, bends=bend_curve()) == {"J1": 0, "J2": 1, "J3": 2}
    assert "J3" not in ids_of(outside, bends=bend_curve())


def test_without_a_prior_a_chain_with_a_gap_is_not_named_across_it_when_strict():
    # mirrored-or-not (uncalibrated): J2 missing, J1 and J3 at the right range apart are not named as such
    j1, j2, j3, tip = chain(20.0, 30.0, 40.0)
    ids = assign(np.array([j1, j3, tip]), LENGTHS, TOL_MM, j1_prior=None, j1_tol=8.0, flexion_sign=None)
    assert not ({"J1", "J3"} <= set(ids) and ids.get("J1") == 0 and ids.get("J3") == 1)
    # with the calibrated sense the range-only naming across the gap is allowed
    ids = assign(np.array([j1, j3, tip]), LENGTHS, TOL_MM, j1_prior=np.zeros(2), j1_tol=8.0, flexion_sign=1.0)
    assert ids.get("J1") == 0 and ids.get("J3") == 1 and ids.get("TIP") == 2


# --- the rest of the search's rules, one at a time (from the mutmut survivors) ------------------------------------
def unit(deg):
    return np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg))])


def test_the_default_sense_is_flexion_positive():
    # relative joint angles in (-20°, 175°) when flexion_sign is left out: 100° and -15° bends are both inside
    for b1, b2 in ((100.0, 40.0), (30.0, -15.0)):
        pts = chain(20.0, b1, b2)
        assert assign(pts, LENGTHS, TOL_MM, j1_prior=np.zeros(2), j1_tol=8.0) == \
            {"J1": 0, "J2": 1, "J3": 2, "TIP": 3}, (b1, b2)


@pytest.mark.parametrize("beta2, named", [(-20.5, False), (-19.5, True), (174.5, True), (175.5, False)])
def test_the_direction_gate_is_minus_20_to_175_degrees(beta2, named):
    assert ("TIP" in ids_of(chain(20.0, 30.0, beta2), bends=None)) is named


def test_when_the_sense_is_unknown_either_sense_is_named():
    # a wide bend (100°) in both senses: each sense's chain must be searched with its own sign (and the tolerance)
    full = {"J1": 0, "J2": 1, "J3": 2, "TIP": 3}
    for pts in (chain(20.0, 100.0, 40.0), mirrored(chain(20.0, 100.0, 40.0))):
        assert assign(pts, LENGTHS, TOL_MM, j1_prior=np.zeros(2), j1_tol=8.0, flexion_sign=None) == full
    beta1 = 30.0
    on = math.degrees(0.8 * math.radians(beta1)) + 20.0
    for pts in (chain(20.0, beta1, on), mirrored(chain(20.0, beta1, on))):
        assert assign(pts, LENGTHS, TOL_MM, j1_prior=np.zeros(2), j1_tol=8.0, flexion_sign=None,
                      bends=bend_curve()) == full


def test_a_tie_between_the_two_senses_goes_to_flexion_positive():
    # J1-J2-J3 straight along x, two TIP blobs mirror images of each other: +40° in one sense, +40° in the other,
    # exactly the same cost (same distances); the model's sense (+1) wins the tie
    j1, j2, j3 = np.array([0.0, 0.0]), np.array([44.0, 0.0]), np.array([71.0, 0.0])
    tip_pos = j3 + 20.0 * unit(40.0)
    tip_neg = tip_pos * np.array([1.0, -1.0])
    for pts, want in ((np.array([j1, j2, j3, tip_neg, tip_pos]), 4), (np.array([j1, j2, j3, tip_pos, tip_neg]), 3)):
        ids = assign(pts, LENGTHS, TOL_MM, j1_prior=np.zeros(2), j1_tol=8.0, flexion_sign=None)
        assert ids == {"J1": 0, "J2": 1, "J3": 2, "TIP": want}


def test_strict_a_locked_j1_may_stand_alone_but_no_other_marker_may():
    strict = dict(j1_prior=np.zeros(2), j1_tol=8.0, flexion_sign=None)
    assert assign(np.zeros((1, 2)), LENGTHS, TOL_MM, **strict) == {"J1": 0}
    # a blob fitting no link from J1 is not named as a lone J3 (or TIP) after the gap
    assert assign(np.array([[0.0, 0.0], 60.0 * unit(50.0)]), LENGTHS, TOL_MM, **strict) == {"J1": 0}


def test_strict_without_a_prior_two_neighbours_name_each_other():
    # J1 and J2 at l1 apart, nothing else: each has a named neighbour, so both are named (neither is lone)
    pts = np.array([[0.0, 0.0], 44.0 * unit(20.0)])
    assert assign(pts, LENGTHS, TOL_MM, j1_prior=None, j1_tol=8.0, flexion_sign=None) == {"J1": 0, "J2": 1}


def test_j1_is_measured_from_the_prior_wherever_it_is():
    prior = np.array([10.0, -5.0])
    pts = chain(20.0, 30.0, 40.0) + prior
    assert assign(pts, LENGTHS, TOL_MM, j1_prior=prior, j1_tol=8.0) == {"J1": 0, "J2": 1, "J3": 2, "TIP": 3}


def test_the_gates_are_inclusive_at_their_tolerances():
    # distances exact in floating point (3-4-5, along an axis): J1 at exactly j1_tol, a link at exactly its tol
    pts = chain(20.0, 30.0, 40.0) + np.array([3.0, 4.0])
    assert assign(pts, LENGTHS, TOL_MM, j1_prior=np.zeros(2), j1_tol=5.0)["J1"] == 0
    # (and J1's blob, within range of J2, is not taken again for the TIP across the missing J3)
    assert ids_of(np.array([[0.0, 0.0], [LENGTHS[0] + TOL_MM, 0.0]]), bends=None) == {"J1": 0, "J2": 1}


def test_a_tolerance_per_link():
    per_link = (4.0, 4.0, 1.0)
    long_tip = chain(20.0, 30.0, 40.0, (LENGTHS[0], LENGTHS[1], LENGTHS[2] + 2.0))
    assert "TIP" in assign(long_tip, LENGTHS, TOL_MM, j1_prior=np.zeros(2), j1_tol=8.0)
    assert "TIP" not in assign(long_tip, LENGTHS, per_link, j1_prior=np.zeros(2), j1_tol=8.0)
    long_j2 = chain(20.0, 30.0, 40.0, (LENGTHS[0] + 3.0, LENGTHS[1], LENGTHS[2]))
    assert assign(long_j2, LENGTHS, per_link, j1_prior=np.zeros(2), j1_tol=8.0) == \
        {"J1": 0, "J2": 1, "J3": 2, "TIP": 3}


@pytest.mark.parametrize("dist, want", [
    (3.0, {"J1": 0}),                        # under 0.2 l2 from J1 (and under 0.2 l3): nothing
    (0.2 * LENGTHS[1], {"J1": 0, "J3": 1}),  # exactly 0.2 l2: the range's lower end is inclusive
    (7.0, {"J1": 0, "J3": 1}),
    (20.0, {"J1": 0, "J3": 1}),
    (LENGTHS[0] + LENGTHS[1] + 2 * TOL_MM, {"J1": 0, "J3": 1}),     # exactly l1 + l2 + both tolerances
    (LENGTHS[0] + LENGTHS[1] + 2 * TOL_MM + 0.5, {"J1": 0, "TIP": 1}),   # past J3's range, inside TIP's
    (150.0, {"J1": 0}),
])
def test_across_a_missing_j2_only_a_range_names_j3(dist, want):
    # J2 not seen: J3 is named by its distance from J1 alone, within [0.2 l2, l1 + l2 + tol1 + tol2] (j1_tol under
    # 0.2 l2 here: a blob within j1_tol of the prior is J1's place, never J3)
    assert ids_of(np.array([[0.0, 0.0], [dist, 0.0]]), bends=None, j1_tol=3.0) == want


def test_with_j1_missing_the_prior_stands_in_with_its_tolerance_added():
    # J1 not seen: J2 must lie at l1 from the prior within tol + j1_tol (here 5 mm long: named)
    rest = chain(20.0, 30.0, 40.0)[1:]
    assert ids_of(rest + 5.0 * unit(20.0), bends=None) == {"J2": 0, "J3": 1, "TIP": 2}
    # 14 mm short of l1 is past tol + j1_tol: not J2 (J3 and TIP are then named by range, then link)
    ids = ids_of(rest - 14.0 * unit(20.0), bends=None)
    assert "J2" not in ids and ids == {"J3": 1, "TIP": 2}
    # the whole chain far from the prior: nothing
    assert ids_of(rest + np.array([300.0, 0.0]), bends=None) == {}
    # J3 by range from the prior: up to l1 + l2 + tol1 + tol2 + j1_tol (87 mm here)
    assert ids_of(np.array([[85.0, 0.0]]), bends=None) == {"J3": 0}


def test_across_a_missing_j3_the_tip_is_named_only_within_range_of_j2():
    j1, j2 = chain(20.0, 30.0, 40.0)[:2]
    for dist, named in ((40.0, True), (70.0, False), (200.0, False)):
        ids = ids_of(np.array([j1, j2, j2 + dist * unit(50.0)]), bends=None)
        assert ids == ({"J1": 0, "J2": 1, "TIP": 2} if named else {"J1": 0, "J2": 1}), dist


def test_the_blob_order_does_not_matter():
    j1, j2, j3, tip = chain(20.0, 30.0, 40.0)
    far = np.array([400.0, 400.0])
    pts = np.array([tip, j3, far, j2, j1])
    assert ids_of(pts, bends=None) == {"J1": 4, "J2": 3, "J3": 1, "TIP": 0}
    # across a gap too: a blob out of range listed before J3
    assert ids_of(np.array([j1, far, [30.0, 0.0]]), bends=None) == {"J1": 0, "J3": 2}


def test_a_blob_without_a_position_is_never_named_and_hides_no_other():
    pts = np.vstack([[np.nan, np.nan], chain(20.0, 30.0, 40.0)])
    assert ids_of(pts, bends=None) == {"J1": 1, "J2": 2, "J3": 3, "TIP": 4}


def test_the_prediction_is_off_without_a_tolerance_and_on_with_a_small_one():
    j1, j2, j3, tip = chain(20.0, 30.0, 40.0)
    other = chain(20.0, 30.0, 60.0)[3]
    pts = np.array([j1, j2, j3, other, tip])
    kw = dict(j1_prior=np.zeros(2), j1_tol=8.0, predicted={"TIP": pts[4]})
    assert assign(pts, LENGTHS, TOL_MM, **kw)["TIP"] == 3             # default: no prediction (the first blob)
    assert assign(pts, LENGTHS, TOL_MM, predict_tol=0.0, **kw)["TIP"] == 3
    assert assign(pts, LENGTHS, TOL_MM, predict_tol=0.5, **kw)["TIP"] == 4


def test_allowed_masks_which_blobs_may_take_a_name():
    j1, j2, j3, tip = chain(20.0, 30.0, 40.0)
    other = chain(20.0, 30.0, 60.0)[3]
    pts = np.array([j1, j2, j3, other, tip])
    mask = np.array([False, False, False, False, True])
    assert ids_of(pts, bends=None, allowed={"TIP": mask})["TIP"] == 4
    assert "TIP" not in ids_of(pts, bends=None, allowed={"TIP": ~mask & (np.arange(5) != 3)})


def test_a_blob_seen_twice_is_named_once_the_first():
    # the same TIP detected twice (identical positions), 2° off the curve (a bend cost > 0): the first is taken
    beta1 = 40.0
    on = math.degrees(0.8 * math.radians(beta1)) + 20.0
    pts = chain(15.0, beta1, on + 2.0)
    pts = np.vstack([pts, pts[3]])
    assert ids_of(pts, bends=bend_curve())["TIP"] == 3
    assert ids_of(pts, bends=None)["TIP"] == 3


def test_below_the_models_range_of_the_first_bend_j3_is_refused_too():
    b1c, _, _ = bend_curve()
    below = chain(15.0, math.degrees(b1c.min()) - 2 * BEND_TOL_DEG, 0.0)[:3]
    assert "J3" not in ids_of(below, bends=bend_curve())


@pytest.mark.parametrize("beta2, tip_named", [(50.0, True), (12.0, False), (92.0, False)])
def test_with_j1_missing_the_second_bend_alone_must_lie_within_the_models_range(beta2, tip_named):
    # J1 not seen: only θ3−θ2 is measurable; the model's range of it is [28°, 76°] (0.8 β1 + 20° over β1 10°-70°),
    # tolerance 8°: 50° inside, 12° and 92° 16° outside
    _, b2c, _ = bend_curve()
    assert (math.degrees(b2c.min()), math.degrees(b2c.max())) == pytest.approx((28.0, 76.0))
    pts = chain(15.0, 40.0, beta2)[1:]
    ids = ids_of(pts, bends=bend_curve())
    assert ids == ({"J2": 0, "J3": 1, "TIP": 2} if tip_named else {"J2": 0, "J3": 1})


def test_the_bend_cost_in_closed_form():
    from rig.vision._identify import _bend_cost
    # J1 (0,0), J2 (1,0), J3 (2,1): a first bend of exactly 45°; the TIP missing, so only its range counts
    named = {"J1": np.array([0.0, 0.0]), "J2": np.array([1.0, 0.0]), "J3": np.array([2.0, 1.0])}
    b1_curve, b2_curve = np.array([np.pi / 2, 2.0]), np.array([0.0, 1.0])
    dev = np.pi / 2 - np.pi / 4                                          # exact in floating point
    assert _bend_cost(named, 1.0, (b1_curve, b2_curve, 2 * dev)) == pytest.approx((3 * 0.5) ** 2)
    assert _bend_cost(named, 1.0, (b1_curve, b2_curve, dev)) == pytest.approx(9.0)   # at the tolerance: kept
    assert _bend_cost(named, 1.0, (b1_curve, b2_curve, 0.9 * dev)) == np.inf
    inside = (np.array([0.5, 1.0]), b2_curve, 0.1)
    assert _bend_cost(named, 1.0, inside) == 0.0
    assert _bend_cost({k: named[k] for k in ("J1", "J2")}, 1.0, (b1_curve, b2_curve, dev)) == 0.0   # none


def test_the_search_cost_in_closed_form():
    # costs (module docstring): squared residuals in units of a third of each tolerance, 30 a missing marker,
    # the prediction's (distance / predict_tol)² capped at 4, the bend's (dev / (tol/3))²
    from rig.vision._identify import _assign

    def cost(points, **kw):
        kw = {"j1_prior": np.zeros(2), "j1_tol": 8.0, "predicted": None, "predict_tol": 0.0, "flexion_sign": 1.0,
              "strict": False, "allowed": {}, "bends": None, **kw}
        return _assign(points, LENGTHS, TOL_MM, **kw)[1]

    j1 = 2.0 * unit(70.0)                                  # 2 mm off the prior
    j2 = j1 + (LENGTHS[0] + 1.0) * unit(20.0)              # l1 + 1
    j3 = j2 + (LENGTHS[1] - 2.0) * unit(50.0)              # l2 - 2, TIP not seen
    pts = np.array([j1, j2, j3])
    geometric = (2.0 / (8.0 / 3)) ** 2 + (3 * 1.0 / TOL_MM) ** 2 + (3 * 2.0 / TOL_MM) ** 2 + 30.0
    assert cost(pts) == pytest.approx(geometric)
    predicted = {"J2": j2 + np.array([1.5, 0.0]), "J3": j3 + np.array([10.0, 0.0])}
    assert cost(pts, predicted=predicted, predict_tol=3.0) == pytest.approx(geometric + (1.5 / 3.0) ** 2 + 4.0)
    # no prior: J1 is free
    assert cost(chain(20.0, 30.0, 40.0), j1_prior=None) == pytest.approx(0.0, abs=1e-9)
    # strict, J2 missing: J3 starts a new stretch, free; TIP at l3
    full = chain(20.0, 30.0, 40.0)
    assert cost(full[[0, 2, 3]], strict=True) == pytest.approx(30.0, abs=1e-9)
    # the bend's cost adds to the links'
    beta1 = 40.0
    on = math.degrees(0.8 * math.radians(beta1)) + 20.0
    pts = chain(15.0, beta1, on + 2.0, (LENGTHS[0] + 1.0, LENGTHS[1], LENGTHS[2]))
    dev = curve_distance_deg(beta1, on + 2.0)
    assert cost(pts, bends=bend_curve()) == pytest.approx((3 * 1.0 / TOL_MM) ** 2 + (3 * dev / BEND_TOL_DEG) ** 2,
                                                          rel=1e-6)


# --- proven_chain: naming without a calibration or a locked J1 ----------------------------------------------------
REL_TOL = 0.12 * np.asarray(LENGTHS)     # VisionConfig.uncalibrated_tol, per link


def proven(points, bends=bend_curve(), sign=None):
    from rig.vision._identify import proven_chain
    return proven_chain(np.asarray(points, float), LENGTHS, REL_TOL, bends, sign)


def test_three_consecutive_markers_are_named_whichever_stretch_and_order():
    beta1 = 40.0
    on = math.degrees(0.8 * math.radians(beta1)) + 20.0
    pts = chain(15.0, beta1, on)
    assert proven(pts[:3]) == {"J1": 0, "J2": 1, "J3": 2}
    assert proven(pts[1:]) == {"J2": 0, "J3": 1, "TIP": 2}
    assert proven(pts[[2, 0, 1]]) == {"J1": 1, "J2": 2, "J3": 0}
    assert proven(pts[[3, 1, 2]]) == {"J2": 1, "J3": 2, "TIP": 0}


def test_a_chain_is_proven_only_with_exactly_three_candidates():
    pts = chain(15.0, 40.0, 52.0)
    assert proven(pts) == {}
    assert proven(pts[:2]) == {}
    assert proven(np.vstack([pts[:3], [[300.0, 300.0]]])) == {}


def test_two_stretches_through_the_same_three_blobs_prove_nothing():
    # sides 44, 27, 20: A-B-C fits J1-J2-J3 (44, 27), B-C-A fits J2-J3-TIP (27, 20)
    a, b = np.array([0.0, 0.0]), np.array([44.0, 0.0])
    # C at 27 from B and 20 from A (law of cosines)
    x = (44.0 ** 2 + 20.0 ** 2 - 27.0 ** 2) / (2 * 44.0)
    c = np.array([x, math.sqrt(20.0 ** 2 - x ** 2)])
    assert np.hypot(*(c - b)) == pytest.approx(27.0) and np.hypot(*c) == pytest.approx(20.0)
    assert proven([a, b, c], bends=None) == {}


@pytest.mark.parametrize("which", [0, 1])
@pytest.mark.parametrize("factor, named", [(0.9, True), (1.1, False)])
def test_a_link_off_by_more_than_its_tolerance_proves_nothing(which, factor, named):
    lengths = list(LENGTHS)
    lengths[which] += factor * REL_TOL[which]
    pts = chain(15.0, 40.0, 52.0, tuple(lengths))[:3]
    assert (proven(pts) == {"J1": 0, "J2": 1, "J3": 2}) is named
    lengths = list(LENGTHS)
    lengths[which + 1] -= factor * REL_TOL[which + 1]
    pts = chain(15.0, 40.0, 52.0, tuple(lengths))[1:]
    assert (proven(pts) == {"J2": 0, "J3": 1, "TIP": 2}) is named


@pytest.mark.parametrize("stretch", ["first", "second"])
@pytest.mark.parametrize("past_deg, named", [(-0.5, True), (0.5, False)])
def test_the_bend_between_the_two_links_must_lie_within_the_models_range(stretch, past_deg, named):
    b1c, b2c, tol = bend_curve()
    curve = b1c if stretch == "first" else b2c
    for edge, outward in ((math.degrees(curve.max()), 1.0), (math.degrees(curve.min()), -1.0)):
        bend = edge + outward * (math.degrees(tol) + past_deg)
        pts = chain(15.0, bend, 0.0)[:3] if stretch == "first" else chain(15.0, 40.0, bend)[1:]
        want = {"J1": 0, "J2": 1, "J3": 2} if stretch == "first" else {"J2": 0, "J3": 1, "TIP": 2}
        assert (proven(pts) == want) is named, (stretch, bend)


def test_the_bend_sense_when_it_is_known_and_either_when_it_is_not():
    pts = chain(15.0, 40.0, 52.0)[:3]
    want = {"J1": 0, "J2": 1, "J3": 2}
    assert proven(pts, sign=1.0) == want and proven(pts, sign=None) == want
    assert proven(mirrored(pts), sign=None) == want
    assert proven(mirrored(pts), sign=1.0) == {}
    assert proven(mirrored(pts), sign=-1.0) == want
    assert proven(pts, sign=-1.0) == {}


def test_proven_chain_gates_are_inclusive():
    from rig.vision._identify import proven_chain
    tol4 = (4.0, 4.0, 4.0)                   # exact in floating point, as are the distances along the axes here
    first = np.array([[0.0, 0.0], [LENGTHS[0] + 4.0, 0.0], [48.0 + 27.0 * math.cos(0.7), 27.0 * math.sin(0.7)]])
    assert proven_chain(first, LENGTHS, tol4, None, 1.0) == {"J1": 0, "J2": 1, "J3": 2}
    second = np.array([[0.0, 0.0], [LENGTHS[0], 0.0], [LENGTHS[0], LENGTHS[1] + 4.0]])
    assert proven_chain(second, LENGTHS, tol4, None, 1.0) == {"J1": 0, "J2": 1, "J3": 2}
    # a bend of exactly 45° (u = (44, 0), v = (a, a)) at either end of the model's range, no tolerance
    a = LENGTHS[1] / math.sqrt(2.0)
    bent = np.array([[-LENGTHS[0], 0.0], [0.0, 0.0], [a, a]])
    for curve in (np.array([math.pi / 4, 1.2]), np.array([0.2, math.pi / 4])):
        assert proven_chain(bent, LENGTHS, tol4, (curve, np.array([0.0, 1.0]), 0.0), 1.0) == \
            {"J1": 0, "J2": 1, "J3": 2}


def test_a_blob_at_the_locked_j1_is_j1_or_nothing():
    # J1 is fixed to the stand and no other marker comes near it (J2 is l1 away, J3 and TIP over 40 mm on the
    # default design). Uncalibrated, with the bend sense still unknown, a blob within j1_tol of the locked J1 was
    # named J3, with a blob 20 mm (l3) away as TIP: two named markers cost less than one.
    strict = dict(j1_prior=np.zeros(2), j1_tol=8.0, flexion_sign=None)
    pts = np.array([[1.0, 0.5], 20.0 * unit(30.0)])
    assert assign(pts, LENGTHS, TOL_MM, **strict) == {"J1": 0}
    assert assign(pts[::-1], LENGTHS, TOL_MM, **strict) == {"J1": 1}
    # from j1_tol out it may be another marker (the chain decides; at exactly j1_tol it could still be J1)
    out = np.array([[8.0, 0.0], [8.0, 0.0] + 20.0 * unit(30.0)])
    assert assign(out, LENGTHS, TOL_MM, **strict) == {"J3": 0, "TIP": 1}
    # the same two blobs away from the locked J1 are named J3 and TIP as before
    far = pts + np.array([0.0, 60.0])
    assert assign(far, LENGTHS, TOL_MM, **strict) == {"J3": 0, "TIP": 1}


def test_the_default_design_keeps_every_other_marker_clear_of_j1():
    # the rule above holds only if no pose brings J2, J3 or the TIP within j1_tol of J1 (with room for the
    # uncalibrated 12 % scale tolerance)
    from rig.model import load_design
    from rig.model._kinematics import assembly_range, forward
    from rig.vision._config import MarkerConfig
    design, cfg = load_design(), MarkerConfig()
    lo, hi = assembly_range(design)
    pose = forward(design, np.radians(np.arange(lo + 1e-6, hi, 0.1)), check=False)
    for name in ("J2", "J3", "TIP"):
        p = pose.points[name]
        ok = np.all(np.isfinite(p), axis=1)
        nearest = float(np.hypot(*(p[ok] - pose.points["J1"][ok]).T).min())
        assert nearest * (1 - cfg.uncalibrated_tol) > 2 * cfg.j1_tol_mm, name
