"""rig.analysis._identify unit by unit, on one-cycle plants of tests/test_analysis_plant.py (the as-built linkage
solved by the tests' own solver, tests/_linkage_independent.py) with the true engagement and velocity:

* the variance inflation (Bartlett sum, cluster design effect) against sums written here;
* a fit linear in its variables (φ2 is a pure offset of θ2, a play width a ±½ step) against its closed-form
  generalised least-squares estimate, interval, data share and singular value;
* the full fit's 95 % intervals for coverage of the truth over seeds, and the bookkeeping (channels without a
  stroke, too few frames, unknown names, held variables, subsampling, the JSON form).
(Recovery inside the whole analysis is tests/test_analysis_core.py.)"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from rig.analysis._identify import (BACKLASH_CI_DEG, IDENTIFIED_SHARE, MAX_FIT_FRAMES, POSE_BINS, TOLERANCES,
                                    _design_effect, identify, residual_inflation)
from rig.errors import ConfigError

from _linkage_independent import theta1_from_stroke
from test_analysis_plant import plant_theta2, plant_theta3, synthetic_frames

#: Frames after a phase start that are left out: the play is taken up by then. θ1 moves ~0.3° a frame, so 20 frames
#: are ~6° of θ1, several times the largest width taken up (1.5°, and θ2's 1.2° behind θ1's).
SKIP_FRAMES = 20


def prepared(seed=0, skip=SKIP_FRAMES, **plant):
    """(frame table with direction and stroke velocity, nominal design, nominal crank, truth, engaged masks)."""
    df, nominal, crank, truth = synthetic_frames(cycles=1, seed=seed, **plant)
    phase = df["phase"].to_numpy()
    direction = np.where(phase == "extend", 1, np.where(phase == "retract", -1, 0))
    df["direction"] = direction
    df["stroke_velocity_mm_s"] = np.gradient(df["stroke_cmd_mm"].to_numpy(), df["t_s"].to_numpy())
    since = np.zeros(len(df), int)
    for i in range(1, len(df)):
        since[i] = 0 if phase[i] != phase[i - 1] else since[i - 1] + 1
    engaged = (direction != 0) & (since >= skip)
    return df, nominal, crank, truth, {j: engaged for j in (1, 2, 3)}


def true_values(truth):
    return {**truth["design"], **truth["actuator_geometry"], "latency_s": 0.0,
            **{f"b{j}_deg": truth["backlash_deg"][f"theta{j}"] for j in (1, 2, 3)}}


# --- the variance inflation --------------------------------------------------------------------------------------
def bartlett(x, max_lag=200):
    """1 + 2·Σ w_k ρ_k with the autocovariances from np.correlate (not the module's loop)."""
    x = np.asarray(x, float) - np.mean(x)
    lags = min(max_lag, x.size // 4)
    acov = np.correlate(x, x, "full")[x.size - 1:]
    k = np.arange(1, lags + 1)
    return 1.0 + 2.0 * float(np.sum((1 - k / (lags + 1)) * acov[k] / acov[0]))


def design_effect(x, groups):
    """1 + (m − 1)·ICC by a one-way ANOVA over the groups of ≥ 2 frames, written out group by group."""
    x, groups = np.asarray(x, float), np.asarray(groups)
    members = [x[groups == g] for g in np.unique(groups)]
    members = [v for v in members if v.size >= 2]
    if len(members) < 2:
        return 1.0
    m = sum(v.size for v in members) / len(members)
    within = sum(np.var(v, ddof=1) for v in members) / len(members)
    means = [v.mean() for v in members]
    between = np.var(means, ddof=1) - within / m
    if within <= 0 or between <= 0:
        return 1.0
    return 1.0 + (m - 1.0) * between / (between + within)


def ar1(n, phi, rng):
    x = np.empty(n)
    x[0] = rng.normal()
    for i in range(1, n):
        x[i] = phi * x[i - 1] + rng.normal()
    return x


def test_the_inflation_of_a_drift_is_its_bartlett_sum_worst_channel_and_never_below_one():
    rng = np.random.default_rng(1)
    drift, iid = ar1(2000, 0.9, rng), rng.normal(size=2000)
    expected = bartlett(drift)
    # an AR(1) of φ = 0.9 has 1 + 2Σρ_k = (1 + φ)/(1 − φ) = 19; estimated from 2000 frames it scatters widely
    assert 10.0 < expected < 40.0
    assert residual_inflation(drift) == pytest.approx(expected, rel=1e-9)
    assert residual_inflation(np.column_stack([iid, drift])) == pytest.approx(expected, rel=1e-9)
    assert residual_inflation(np.column_stack([drift, iid])) == pytest.approx(expected, rel=1e-9)
    assert residual_inflation(drift, max_lag=5) == pytest.approx(bartlett(drift, 5), rel=1e-9)
    assert residual_inflation(drift[:40]) == pytest.approx(bartlett(drift[:40]), rel=1e-9)     # n // 4 = 10 lags
    alternating = np.tile([1.0, -1.0], 50)                   # negative correlation: the sum is below 1, kept at 1
    assert bartlett(alternating) < 0.5 and residual_inflation(alternating) == 1.0
    assert residual_inflation(np.column_stack([np.full(100, 3.0), alternating])) == 1.0     # a constant channel
    # a constant channel is skipped, not the end of the search
    assert residual_inflation(np.column_stack([np.full(2000, 3.0), drift])) == pytest.approx(expected, rel=1e-9)
    # the sum is scale-free: small residuals count as large ones
    assert residual_inflation(drift * 1e-3) == pytest.approx(expected, rel=1e-9)
    ramp = np.array([0.0, 1.0, 2.0, 3.0, 4.0])                   # 5 frames: one lag, ρ_1 = 0.4, weight ½
    assert bartlett(ramp) == pytest.approx(1.4) and residual_inflation(ramp) == pytest.approx(1.4)
    assert residual_inflation(drift[:3]) == 1.0                                              # too short for a lag
    assert residual_inflation(np.full(3, 2.0), groups=[0, 0, 1]) == 1.0


def test_the_design_effect_is_one_plus_m_minus_one_times_the_icc_of_the_pose_groups():
    rng = np.random.default_rng(2)
    groups = np.repeat(np.arange(10), 12)
    x = rng.normal(0, 1.0, 10)[groups] + rng.normal(0, 0.5, groups.size)    # ICC ≈ 1/(1 + 0.25) = 0.8
    expected = design_effect(x, groups)
    assert 1 + 11 * 0.6 < expected < 1 + 11 * 0.95
    assert _design_effect(x, groups) == pytest.approx(expected, rel=1e-9)
    shuffled = rng.permutation(groups.size)
    assert residual_inflation(x[shuffled], groups[shuffled]) == pytest.approx(expected, rel=1e-9)  # above Bartlett
    assert residual_inflation(x[shuffled]) < 2.0
    # groups of one frame are left out, and of unequal size m is their mean size
    uneven = np.r_[groups[:-5], 10 + np.arange(5)]
    assert _design_effect(x, uneven) == pytest.approx(design_effect(x, uneven), rel=1e-9)
    uneven2 = np.r_[np.zeros(3, int), np.ones(5, int), np.full(9, 2), 3]
    y = rng.normal(0, 1.0, 4)[uneven2] + rng.normal(0, 0.3, uneven2.size)
    assert _design_effect(y, uneven2) == pytest.approx(design_effect(y, uneven2), rel=1e-9)
    assert design_effect(y, uneven2) > 1.5
    pairs = np.r_[0, 0, 1, 1, 2, 2, 2]                           # groups of exactly two count
    z = np.array([0.0, 0.2, 5.0, 5.3, -4.0, -4.1, -3.8])
    assert _design_effect(z, pairs) == pytest.approx(design_effect(z, pairs), rel=1e-9) and design_effect(z, pairs) > 2
    two = np.r_[0, 0, 0, 1, 1, 1]                                # two groups are enough for an ANOVA
    assert _design_effect(z[1:], two) == pytest.approx(design_effect(z[1:], two), rel=1e-9)
    assert design_effect(z[1:], two) > 2
    # one group of two or more is no ANOVA; equal means (no between-group variance) or no within spread give 1
    assert _design_effect(x[:14], np.r_[np.zeros(12), 1, 2]) == 1.0
    same_means = np.tile([1.0, -1.0, 2.0, -2.0], 5)
    assert _design_effect(same_means, np.repeat(np.arange(5), 4)) == 1.0
    assert _design_effect(np.repeat([1.0, 2.0, 3.0], 4), np.repeat(np.arange(3), 4)) == 1.0


# --- a fit linear in its variables: the closed form --------------------------------------------------------------
@pytest.fixture(scope="module")
def linear():
    """Only φ2 deviates (+1°) and only joint 2 has play (1.2°): fitting (φ2, b2) is linear (θ2 = g(θ1) + φ2 in the
    loop-closure equations, a play width a −s·b/2 step), the other channels plain noise."""
    df, nominal, crank, truth, engaged = prepared(seed=4, deviations={"phi2": 1.0}, crank_deviations={},
                                                  backlash_deg={1: 0.0, 2: 1.2, 3: 0.0})
    r = np.flatnonzero(engaged[2])
    th1, th2, th3 = (df[f"theta{j}_deg"].to_numpy()[r] for j in (1, 2, 3))
    stroke = df["stroke_mm"].to_numpy()[r]
    # the nominal predictors by the tests' own solver (flexion-positive degrees)
    pred1 = np.degrees(theta1_from_stroke(crank, stroke))
    pred2 = np.degrees(plant_theta2(nominal, np.radians(th1)))
    pred3 = np.degrees(plant_theta3(nominal, np.radians(th1), np.radians(th2)))
    shifted = nominal.with_variables([getattr(nominal, k) + (1.0 if k == "phi2" else 0.0)
                                      for k in ("d1", "d2", "d3", "d4", "phi1", "phi2", "phi3", "phi4")])
    offset = np.degrees(plant_theta2(shifted, np.radians(th1))) - pred2
    base = np.column_stack([th1 - pred1, th2 - pred2, th3 - pred3])
    return df, nominal, crank, engaged, r, base, offset


def whitening(ident):
    sigma = np.array([ident.sigma_deg[f"theta{j}"] for j in (1, 2, 3)])
    cov = np.asarray(ident.frames_used["residual_correlation"]) * np.outer(sigma, sigma)
    return cov, np.linalg.inv(np.linalg.cholesky(cov))


def gls(base, sgn, cov, inflation, tau):
    """Minimiser and covariance of Σ_i r_iᵀ C⁻¹ r_i / inflation + (Δφ2/τ)², r_i = base_i − (Δφ2 − s_i·b2/2)·e2,
    in (Δφ2, b2) degrees."""
    a = np.column_stack([-np.ones(sgn.size), sgn / 2])          # ∂r_i[θ2] / ∂(Δφ2, b2)
    w = np.linalg.inv(cov)[1, 1]
    cross = np.linalg.inv(cov)[1] @ base.T                       # (C⁻¹ base_i)[θ2]
    normal = w * a.T @ a / inflation + np.diag([1 / tau ** 2, 0.0])
    q = np.linalg.solve(normal, -a.T @ cross / inflation)
    return q, np.linalg.inv(normal)


def test_phi2_is_a_pure_offset_of_theta2_in_the_tests_solver(linear):
    *_, offset = linear
    assert np.allclose(offset, 1.0, atol=1e-9)


def test_a_linear_fit_is_its_closed_form_estimate_interval_share_and_singular_value(linear):
    df, nominal, crank, engaged, r, base, _ = linear
    ident = identify(df, nominal, crank, engaged, fit=("phi2", "b2_deg"))
    assert ident.success and ident.frames_used["frames"] == r.size
    assert ident.frames_used["channels"] == ["theta1", "theta2", "theta3"]
    cov, wh = whitening(ident)
    inflation = ident.frames_used["variance_inflation"]
    sgn = df["direction"].to_numpy()[r].astype(float)
    tau = TOLERANCES["phi2"]
    q, qcov = gls(base, sgn, cov, inflation, tau)
    phi2, b2 = ident.variables["phi2"], ident.variables["b2_deg"]
    std = np.sqrt(np.diag(qcov))
    # the reported correlation is rounded to 3 decimals: 1 % on the interval, a tenth of a σ on the value
    assert phi2["value"] - nominal.phi2 == pytest.approx(q[0], abs=0.1 * std[0])
    assert b2["value"] == pytest.approx(q[1], abs=0.1 * std[1])
    assert phi2["std"] == pytest.approx(std[0], rel=0.01) and b2["std"] == pytest.approx(std[1], rel=0.01)
    for v in (phi2, b2):
        assert v["ci95"] == pytest.approx([v["value"] - 1.96 * v["std"], v["value"] + 1.96 * v["std"]], rel=1e-12)
    assert phi2["deviation"] == pytest.approx(phi2["value"] - nominal.phi2, abs=1e-12)
    assert phi2["nominal"] == nominal.phi2 and phi2["tolerance"] == tau
    assert b2["nominal"] is None and b2["deviation"] is None and b2["tolerance"] is None
    assert phi2["data_share"] == pytest.approx(1 - qcov[0, 0] / tau ** 2, abs=0.01) and phi2["identified"]
    assert b2["data_share"] == 1.0 and b2["identified"]                     # both directions, 1.96σ < 0.5°
    # the truth (+1°, 1.2°) within the interval
    assert phi2["ci95"][0] < nominal.phi2 + 1.0 < phi2["ci95"][1] and b2["ci95"][0] < 1.2 < b2["ci95"][1]
    # singular values of the data-only Jacobian in tolerance units (b2's unit is 1°), largest first
    a = np.column_stack([-tau * np.ones(sgn.size), sgn / 2])
    expected_sv = np.sqrt(np.linalg.eigvalsh(np.linalg.inv(cov)[1, 1] * a.T @ a / inflation))[::-1]
    assert ident.singular_values == pytest.approx(expected_sv.tolist(), rel=0.01)
    weakest = ident.weakest_directions
    assert [w["singular_value"] for w in weakest] == pytest.approx(sorted(ident.singular_values), rel=1e-12)
    for w in weakest:
        assert set(w["combination"]) == {"phi2", "b2_deg"}
        assert sum(c ** 2 for c in w["combination"].values()) == pytest.approx(1.0, abs=2e-3)   # unit, rounded
        assert all(c == round(c, 3) for c in w["combination"].values())
    assert np.array_equal(ident.frames_used["residual_correlation"],
                          np.round(ident.frames_used["residual_correlation"], 3))
    # the cost: half the sum of squares of the whitened residuals (over the inflation) and the prior term
    resid = base.copy()
    resid[:, 1] -= phi2["deviation"] - sgn * b2["value"] / 2
    quad = np.einsum("ij,jk,ik->", resid, np.linalg.inv(cov), resid)
    assert ident.cost == pytest.approx(0.5 * (quad / inflation + (phi2["deviation"] / tau) ** 2), rel=0.01)


def test_the_number_of_evaluations_is_the_total_over_every_fit(linear, monkeypatch):
    import rig.analysis._identify as module
    calls, results = [], []

    def counted(*args, **kwargs):
        out = module_least_squares(*args, **kwargs)
        calls.append(out.nfev)
        results.append(out)
        return out
    module_least_squares = module.least_squares
    monkeypatch.setattr(module, "least_squares", counted)
    df, nominal, crank, engaged, *_ = linear
    ident = identify(df, nominal, crank, engaged, fit=("phi2", "b2_deg"))
    # at least a first fit, a refit with the residual covariance and the final one; at most 4 + 2
    assert 3 <= len(calls) <= 6 and ident.nfev == sum(calls)
    # success, message and cost are the last fit's
    assert ident.success is bool(results[-1].success) and ident.message == results[-1].message
    assert isinstance(ident.message, str) and ident.cost == float(results[-1].cost)


def expected_inflation(ident, df, r, base):
    """The inflation written out: the whitened residuals at the optimum before the inflation was applied, their
    Bartlett sums and design effects over direction × 20 bins of the measured θ1, the worst, at least 1."""
    cov, wh = whitening(ident)
    sgn = df["direction"].to_numpy()[r].astype(float)
    q, _ = gls(base, sgn, cov, 1.0, TOLERANCES["phi2"])
    resid = base.copy()
    resid[:, 1] -= q[0] - sgn * q[1] / 2
    white = resid @ wh.T
    th1 = df["theta1_deg"].to_numpy()[r]
    edges = np.linspace(th1.min(), th1.max(), 21)
    groups = np.array([min(int(np.searchsorted(edges, a, "right")) - 1, 19) for a in th1]) * 2 + (sgn > 0)
    return max([1.0] + [bartlett(white[:, c]) for c in range(3)] + [design_effect(white[:, c], groups)
                                                                    for c in range(3)])


def test_the_inflation_is_that_of_the_whitened_residuals_over_time_and_pose_groups(linear):
    df, nominal, crank, engaged, r, base, _ = linear
    ident = identify(df, nominal, crank, engaged, fit=("phi2", "b2_deg"))
    assert ident.frames_used["variance_inflation"] == pytest.approx(expected_inflation(ident, df, r, base), rel=0.01)
    # the same frames with a pose-dependent error on θ3 (the same every cycle): the design effect dominates
    bump = 0.3 * np.sin(np.radians(df["theta1_deg"].to_numpy()) * 40)
    bumped = df.assign(theta3_deg=df["theta3_deg"] + bump)
    pose = identify(bumped, nominal, crank, engaged, fit=("phi2", "b2_deg"))
    base3 = base.copy()
    base3[:, 2] += bump[r]
    assert pose.frames_used["variance_inflation"] == pytest.approx(expected_inflation(pose, bumped, r, base3),
                                                                   rel=0.01)
    assert pose.frames_used["variance_inflation"] > 3 * ident.frames_used["variance_inflation"]
    assert pose.variables["phi2"]["std"] > 1.5 * ident.variables["phi2"]["std"]


def test_frames_with_uncorrelated_errors_are_not_inflated_and_fit_as_they_are(linear):
    """The plant without noise, then an error of alternating sign frame to frame (and no pose pattern): the Bartlett
    sum and the design effect are below 1, the inflation exactly 1, and the fit the closed form without it."""
    _, nominal, crank, engaged, r, *_ = linear
    exact, *_ = prepared(seed=4, deviations={"phi2": 1.0}, crank_deviations={}, backlash_deg={1: 0.0, 2: 1.2, 3: 0.0},
                         noise_deg=0.0, stroke_noise_mm=0.0)
    alternating = np.where(np.arange(len(exact)) % 2 == 0, 1.0, -1.0)
    rng = np.random.default_rng(3)
    for j in (1, 2, 3):
        exact[f"theta{j}_deg"] += alternating * 0.05 * (1 + 0.2 * rng.random(len(exact)))
    ident = identify(exact, nominal, crank, engaged, fit=("phi2", "b2_deg"))
    assert ident.frames_used["variance_inflation"] == 1.0
    cov, _ = whitening(ident)
    # the nominal predictors at these measured angles, by the tests' solver
    th1, th2, th3 = (exact[f"theta{j}_deg"].to_numpy()[r] for j in (1, 2, 3))
    pred2 = np.degrees(plant_theta2(nominal, np.radians(th1)))
    pred3 = np.degrees(plant_theta3(nominal, np.radians(th1), np.radians(th2)))
    pred1 = np.degrees(theta1_from_stroke(crank, exact["stroke_mm"].to_numpy()[r]))
    fresh = np.column_stack([th1 - pred1, th2 - pred2, th3 - pred3])
    sgn = exact["direction"].to_numpy()[r].astype(float)
    q, qcov = gls(fresh, sgn, cov, 1.0, TOLERANCES["phi2"])
    std = np.sqrt(np.diag(qcov))
    assert ident.variables["phi2"]["std"] == pytest.approx(std[0], rel=0.01)
    assert ident.variables["b2_deg"]["std"] == pytest.approx(std[1], rel=0.01)
    assert ident.variables["phi2"]["deviation"] == pytest.approx(q[0], abs=0.1 * std[0])


def test_backlash_start_values_are_held_when_the_widths_are_not_fitted(linear):
    df, nominal, crank, engaged, r, base, _ = linear
    held = identify(df, nominal, crank, engaged, {2: 1.2}, fit=("phi2",))
    without = identify(df, nominal, crank, engaged, {1: None, 2: -1.2}, fit=("phi2",))   # clipped to 0
    unset = identify(df, nominal, crank, engaged, fit=("phi2",))
    # the θ2 residual's spread: with the play held at its truth the noise alone, without it ± b2/2 more
    s_held, s_without = held.sigma_deg["theta2"], without.sigma_deg["theta2"]
    assert s_without == pytest.approx(math.sqrt(s_held ** 2 + 0.6 ** 2), rel=0.05)
    assert without.sigma_deg == unset.sigma_deg and without.variables == unset.variables
    # θ1's and θ3's plays are 0 here and held at 0: those channels are the noise alone (0.05°, ×~2 through loop 2)
    assert without.sigma_deg["theta1"] < 0.1 and without.sigma_deg["theta3"] < 0.2
    assert list(held.variables) == ["phi2"]
    assert held.variables["phi2"]["ci95"][0] < nominal.phi2 + 1.0 < held.variables["phi2"]["ci95"][1]


def test_a_tight_tolerance_holds_a_variable_near_nominal_and_leaves_it_unidentified(linear):
    df, nominal, crank, engaged, *_ = linear
    tight = identify(df, nominal, crank, engaged, {2: 1.2}, tolerances={"phi2": 1e-3}, fit=("phi2",))
    v = tight.variables["phi2"]
    # the prior's weight (1/τ²) is ~30 times the data's: the 1° offset moves it by about a thirtieth
    assert v["tolerance"] == 1e-3 and 0 < v["deviation"] < 0.1 and v["std"] < 1e-3
    assert v["data_share"] < IDENTIFIED_SHARE and not v["identified"]
    loose = identify(df, nominal, crank, engaged, {2: 1.2}, fit=("phi2",)).variables["phi2"]
    assert loose["deviation"] == pytest.approx(1.0, abs=4 * loose["std"]) and loose["identified"]


# --- the full fit ------------------------------------------------------------------------------------------------
#: Measured on seeds 0-19 (one cycle, 0.05° noise): 329 of 340 (variable, seed) pairs inside their 95 % interval
#: (96.8 %), the largest miss 2.6 σ (φ2). Four seeds (68 pairs) must reach 85 %: about four binomial σ below 96.8 %.
COVERAGE_SEEDS = (0, 1, 2, 3)
MIN_COVERAGE = 0.85


@pytest.fixture(scope="module")
def plants():
    """The plants only: a test calls identify itself (mutmut links a test to the code its own body reaches)."""
    return [prepared(seed) for seed in COVERAGE_SEEDS]


def test_the_full_fit_covers_the_truth_with_its_95_percent_intervals(plants):
    inside = total = 0
    for df, nominal, crank, truth, engaged in plants:
        ident = identify(df, nominal, crank, engaged)
        assert ident.success and ident.frames_used["variance_inflation"] >= 1.0
        for name, v in ident.variables.items():
            t = true_values(truth)[name]
            inside += v["ci95"][0] <= t <= v["ci95"][1]
            total += 1
            assert abs(v["value"] - t) < 4 * v["std"], (name, v, t)
    assert total == 17 * len(COVERAGE_SEEDS) and inside / total >= MIN_COVERAGE, (inside, total)


def test_the_full_fit_reports_what_the_data_determine(plants):
    df, nominal, crank, truth, engaged = plants[0]
    ident = identify(df, nominal, crank, engaged)
    v = ident.variables
    # lc is held by its prior (docs/analysis.md); the loops' offsets and angles and u0 are pinned by the data
    assert not v["lc_mm"]["identified"] and v["lc_mm"]["data_share"] < IDENTIFIED_SHARE
    assert all(v[k]["identified"] for k in ("d1", "d2", "d3", "d4", "phi1", "phi2", "phi3", "phi4", "u0_mm"))
    for k, row in v.items():
        if row["tolerance"] is not None:
            assert row["data_share"] == pytest.approx(1 - (row["std"] / row["tolerance"]) ** 2, abs=1e-9)
            assert row["identified"] == (row["data_share"] >= IDENTIFIED_SHARE)
    assert len(ident.singular_values) == 17 and ident.singular_values == sorted(ident.singular_values, reverse=True)
    assert len(ident.weakest_directions) == 3
    assert [w["singular_value"] for w in ident.weakest_directions] == ident.singular_values[:-4:-1]
    assert "lc_mm" in ident.weakest_directions[0]["combination"]
    for w in ident.weakest_directions:
        coeffs = list(w["combination"].values())
        assert len(coeffs) == 4 and [abs(c) for c in coeffs] == sorted((abs(c) for c in coeffs), reverse=True)
        # the 4 largest components of a unit vector, to 3 decimals
        assert sum(c ** 2 for c in coeffs) <= 1 + 2e-3 and all(c == round(c, 3) for c in coeffs)
        assert any(c != round(c) for c in coeffs)
    # a delay looks like θ1's play at constant speed: the two trade off (posterior correlation)
    c = ident.correlations
    assert set(c) == {"latency_s:b1_deg", "latency_s:u0_mm"} and all(-1 <= x <= 1 for x in c.values())
    assert c["latency_s:b1_deg"] < -0.3
    assert ident.cost > 0 and ident.nfev > 17
    assert ident.design.name == f"{nominal.name}-as-built" and ident.design.d1 == v["d1"]["value"]
    assert ident.slider_crank.rb_mm == v["rb_mm"]["value"]
    sc_sigma = ident.sigma_deg
    assert set(sc_sigma) == {"theta1", "theta2", "theta3"} and all(0.03 < s < 0.3 for s in sc_sigma.values())
    corr = np.asarray(ident.frames_used["residual_correlation"])
    assert np.allclose(np.diag(corr), 1.0, atol=1e-3) and np.allclose(corr, corr.T)


def test_the_json_form_lists_identified_and_held_variables(plants):
    df, nominal, crank, _, engaged = plants[0]
    ident = identify(df, nominal, crank, engaged)
    j = ident.to_json()
    assert j["success"] is True and j["message"] == ident.message
    # the method in words, as a reader of the JSON sees it (the module's docstring says the same at length)
    assert j["method"] == ("regularised least squares toward nominal (prior sigma = tolerance); 95% CI = 1.96 sigma "
                           "from (J^T J)^-1 of whitened residuals + prior at the optimum")
    assert j["identified"] == [k for k, v in ident.variables.items() if v["identified"]]
    assert j["held_by_prior"] == [k for k, v in ident.variables.items() if not v["identified"]] and j["held_by_prior"]
    assert j["variables"] is ident.variables and j["residual_sigma_deg"] == ident.sigma_deg
    assert j["data_singular_values"] == ident.singular_values and j["weakest_directions"] == ident.weakest_directions
    assert j["frames_used"] == ident.frames_used and j["correlations"] == ident.correlations
    assert j["design"] == ident.design.to_json() and j["actuator_geometry"] == ident.slider_crank.to_json()


def test_without_a_latency_the_correlations_are_not_reported(plants):
    df, nominal, crank, _, engaged = plants[1]
    ident = identify(df, nominal, crank, engaged, fit=("u0_mm", "b1_deg", "phi2"))
    assert ident.correlations == {} and list(ident.variables) == ["u0_mm", "b1_deg", "phi2"]
    no_velocity = identify(df.drop(columns=["stroke_velocity_mm_s"]), nominal, crank, engaged,
                           fit=("latency_s", "u0_mm"))
    lat = no_velocity.variables["latency_s"]           # no velocity: the latency has no effect, its prior alone
    assert lat["value"] == pytest.approx(0.0, abs=1e-9) and lat["data_share"] == pytest.approx(0.0, abs=1e-6)
    both = identify(df, nominal, crank, engaged, fit=("latency_s", "u0_mm"))
    assert both.variables["latency_s"]["data_share"] > 0.9 and "latency_s:u0_mm" in both.correlations


# --- bookkeeping -------------------------------------------------------------------------------------------------
def test_an_unknown_variable_is_a_config_error_naming_it():
    df, nominal, crank, _, engaged = prepared(0)
    with pytest.raises(ConfigError, match=r"unknown variable\(s\) nope, zz; expected d1, d2"):
        identify(df, nominal, crank, engaged, fit=("phi2", "zz", "nope"))


def test_without_a_stroke_only_the_linkage_and_its_plays_are_fitted(plants):
    df, nominal, crank, truth, engaged = plants[2]
    for stroke in (np.nan, np.r_[1.0, 2.0, np.full(len(df) - 2, np.nan)]):       # none, or fewer than 3 readings
        ident = identify(df.assign(stroke_mm=stroke), nominal, crank, engaged)
        assert ident.frames_used["channels"] == ["theta2", "theta3"] and set(ident.sigma_deg) == {"theta2", "theta3"}
        assert list(ident.variables) == ["d1", "d2", "d3", "d4", "phi1", "phi2", "phi3", "phi4", "b2_deg", "b3_deg"]
        assert ident.frames_used["frames"] == int(engaged[2].sum()) and ident.correlations == {}
        assert np.asarray(ident.frames_used["residual_correlation"]).shape == (2, 2)
        assert ident.variables["b2_deg"]["ci95"][0] < 1.2 < ident.variables["b2_deg"]["ci95"][1]
    lost = df.copy()
    lost.loc[np.flatnonzero(engaged[2])[0], "theta1_deg"] = np.nan        # θ1 is still needed (θ2's predictor)
    ident = identify(lost.assign(stroke_mm=np.nan), nominal, crank, engaged, fit=("phi2",))
    assert ident.frames_used["frames"] == int(engaged[2].sum()) - 1
    three = df["stroke_mm"].where(np.isin(np.arange(len(df)), np.flatnonzero(engaged[1])[:3]))
    ident = identify(df.assign(stroke_mm=three), nominal, crank, engaged, fit=("b1_deg",))
    assert ident.frames_used["channels"] == ["theta1", "theta2", "theta3"] and ident.frames_used["frames"] == 3


def test_too_few_frames_is_a_failure_that_says_how_many_are_needed(plants):
    df, nominal, crank, _, engaged = plants[0]
    few = {j: engaged[j] & (np.cumsum(engaged[j]) <= 3) for j in (1, 2, 3)}
    ident = identify(df, nominal, crank, few, fit=("phi2", "b2_deg"))
    assert ident.success is False and ident.variables == {} and ident.design is None
    j = ident.to_json()
    assert j["design"] is None and j["actuator_geometry"] is None and j["identified"] == j["held_by_prior"] == []
    assert ident.message == "only 3 frame(s) with all measured angles past the play take-up; need at least 4"
    assert ident.frames_used == {"frames": 3, "channels": ["theta1", "theta2", "theta3"]}
    four = {j: engaged[j] & (np.cumsum(engaged[j]) <= 4) for j in (1, 2, 3)}
    enough = identify(df, nominal, crank, four, fit=("phi2", "b2_deg"))     # two frames a variable: a fit
    assert enough.success is True and enough.frames_used["frames"] == 4 and set(enough.variables) == {"phi2", "b2_deg"}
    # a frame counts only when every channel has it, engaged and measured
    for j in (1, 2, 3):
        one_off = dict(engaged)
        one_off[j] = engaged[j] & (np.arange(len(df)) != np.flatnonzero(engaged[j])[0])
        assert identify(df, nominal, crank, one_off, fit=("phi2",)).frames_used["frames"] == engaged[1].sum() - 1
    # masks of 0/1 (a table's int column) select the same frames
    ints = {j: engaged[j].astype(int) for j in (1, 2, 3)}
    assert identify(df, nominal, crank, ints, fit=("phi2",)).frames_used["frames"] == engaged[1].sum()
    lost = df.copy()
    lost.loc[np.flatnonzero(engaged[1])[:2], "theta1_deg"] = np.nan
    lost.loc[np.flatnonzero(engaged[1])[2], "theta2_deg"] = np.nan
    lost.loc[np.flatnonzero(engaged[1])[3], "theta3_deg"] = np.nan
    lost.loc[np.flatnonzero(engaged[1])[4], "stroke_mm"] = np.nan
    assert identify(lost, nominal, crank, engaged, fit=("phi2",)).frames_used["frames"] == engaged[1].sum() - 5
    empty = identify(df, nominal, crank, {j: np.zeros(len(df), bool) for j in (1, 2, 3)}, fit=("phi2",))
    assert not empty.success and empty.frames_used["frames"] == 0


def test_more_frames_than_the_limit_are_subsampled_evenly_from_first_to_last(linear, monkeypatch):
    import rig.analysis._identify as module
    assert MAX_FIT_FRAMES == 20000
    limit = 1000                                   # the limit lowered, so the test stays fast
    monkeypatch.setattr(module, "MAX_FIT_FRAMES", limit)
    df, nominal, crank, engaged, r, *_ = linear
    used = df.iloc[r].reset_index(drop=True)
    big = pd.concat([used] * (limit // len(used) + 2), ignore_index=True)
    # the first and the last frame carry a 20° error: both are in an even subsample from first to last
    big.loc[[0, len(big) - 1], "theta2_deg"] += 20.0
    ident = identify(big, nominal, crank, {j: np.ones(len(big), bool) for j in (1, 2, 3)}, {2: 1.2}, fit=("phi2",))
    assert ident.frames_used["frames"] == limit
    clean = identify(used, nominal, crank, {j: np.ones(len(used), bool) for j in (1, 2, 3)}, {2: 1.2}, fit=("phi2",))
    s0 = clean.sigma_deg["theta2"]
    assert ident.sigma_deg["theta2"] == pytest.approx(math.sqrt(s0 ** 2 + 2 * 20.0 ** 2 / limit), rel=0.05)
    exact = big.iloc[1:limit + 1]                                     # exactly the limit: every frame
    once = identify(exact, nominal, crank, {j: np.ones(limit, bool) for j in (1, 2, 3)}, {2: 1.2}, fit=("phi2",))
    assert once.frames_used["frames"] == limit


def test_the_documented_thresholds():
    assert (BACKLASH_CI_DEG, IDENTIFIED_SHARE, POSE_BINS) == (0.5, 0.5, 20)


def test_each_play_width_alone_is_its_truth():
    """The linkage and crank exact and held, the other widths held at their truth: each width is the ± step between
    the directions, tightly pinned."""
    df, nominal, crank, truth, engaged = prepared(seed=8, deviations={}, crank_deviations={})
    start = {j: truth["backlash_deg"][f"theta{j}"] for j in (1, 2, 3)}
    for j in (1, 2, 3):
        b = identify(df, nominal, crank, engaged, start, fit=(f"b{j}_deg",)).variables[f"b{j}_deg"]
        true = truth["backlash_deg"][f"theta{j}"]
        assert b["ci95"][0] < true < b["ci95"][1] and b["std"] < 0.1 * true, (j, b)


def test_a_camera_latency_is_recovered_with_its_sign():
    """Telemetry 30 ms ahead of the camera: the camera saw the stroke at u(t − L)."""
    df, nominal, crank, _, engaged = prepared(seed=5, deviations={}, crank_deviations={},
                                              backlash_deg={1: 0.0, 2: 0.0, 3: 0.0})
    t, u = df["t_s"].to_numpy(), df["stroke_cmd_mm"].to_numpy()
    df["stroke_mm"] = np.interp(t + 0.03, t, u) + np.random.default_rng(0).normal(0, 0.005, len(t))
    lat = identify(df, nominal, crank, engaged, fit=("latency_s",)).variables["latency_s"]
    assert lat["ci95"][0] < 0.03 < lat["ci95"][1] and lat["std"] < 0.002 and lat["identified"]


def test_a_play_width_is_identified_only_from_both_directions_and_a_tight_enough_interval():
    plant = dict(deviations={"phi2": 1.0}, crank_deviations={}, backlash_deg={1: 0.0, 2: 1.2, 3: 0.0})
    # one direction: the width alone (φ2 exact and held) is an offset, pinned down tightly, but it is not a play
    df, nominal, crank, _, engaged = prepared(seed=6, **dict(plant, deviations={}))
    one_way = {j: engaged[j] & (df["direction"].to_numpy() > 0) for j in (1, 2, 3)}
    b2 = identify(df, nominal, crank, one_way, fit=("b2_deg",)).variables["b2_deg"]
    assert 1.96 * b2["std"] < 0.1 * BACKLASH_CI_DEG and b2["data_share"] == 0.0 and not b2["identified"]
    # frames at rest (direction 0) are no second direction, with either one
    direction = df["direction"].to_numpy()
    for moving in (1, -1):
        with_rest = {j: (engaged[j] & (direction == moving)) | (direction == 0) for j in (1, 2, 3)}
        b2 = identify(df, nominal, crank, with_rest, fit=("b2_deg",)).variables["b2_deg"]
        assert b2["data_share"] == 0.0 and not b2["identified"], moving
    # 2° of noise: the interval's half-width just below the 0.5° bound (seed 6: 0.42°; seeds 6-9 scatter 0.36-0.51°)
    df, nominal, crank, _, engaged = prepared(seed=6, noise_deg=2.0, **plant)
    b2 = identify(df, nominal, crank, engaged, fit=("phi2", "b2_deg")).variables["b2_deg"]
    assert 0.6 * BACKLASH_CI_DEG < 1.96 * b2["std"] < 0.95 * BACKLASH_CI_DEG and b2["identified"]
    df, nominal, crank, _, engaged = prepared(seed=6, noise_deg=4.0, **plant)     # 1.02-1.08° (seeds 6-9)
    b2 = identify(df, nominal, crank, engaged, fit=("phi2", "b2_deg")).variables["b2_deg"]
    assert 1.96 * b2["std"] > 1.1 * BACKLASH_CI_DEG and b2["data_share"] == 0.0 and not b2["identified"]


def test_frames_the_trial_linkage_cannot_assemble_weigh_a_constant_and_leave_the_fit_alone(linear):
    df, nominal, crank, engaged, r, *_ = linear
    clean = identify(df, nominal, crank, engaged, {2: 1.2}, fit=("phi2",))
    bad = df.copy()
    rows = r[:3]
    bad.loc[rows, "theta1_deg"] = 150.0             # no θ2 (loop 1 cannot close): a constant whitened residual
    ident = identify(bad, nominal, crank, engaged, {2: 1.2}, fit=("phi2",))
    assert ident.frames_used["frames"] == clean.frames_used["frames"]
    assert ident.sigma_deg["theta2"] == pytest.approx(clean.sigma_deg["theta2"], rel=0.05)   # those frames left out
    v, c = ident.variables["phi2"], clean.variables["phi2"]
    assert v["value"] == pytest.approx(c["value"], abs=0.3 * c["std"])
    # 3 frames × 3 channels of 30 (whitened) each: the cost holds at least 0.5·9·30²/inflation
    assert ident.cost > 0.5 * 9 * 30.0 ** 2 / ident.frames_used["variance_inflation"]
