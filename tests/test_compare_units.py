"""The measured-vs-model comparison (rig.analysis._compare, rig.run._compare) unit by unit: the % error's floor, the
per-frame model and predictor columns against the tests' own loop-closure solver (tests/_linkage_independent.py),
the stroke velocity against its closed form on a sine, and the statistics against plain numpy on hand-made frames."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from rig.analysis._compare import (PERCENT_FLOOR_DEG, REVERSAL_EPS_DEG, REVERSAL_EPS_MM, add_model_columns,
                                   comparison, error_stats, percent_errors, stroke_velocity, truth_errors)
from rig.model import SliderCrank, load_design
from rig.run._compare import max_percent_error, model_angles_deg, run_summary

from _linkage_independent import crank_nut_s, loop1, loop2, physical_root, theta1_from_stroke

DESIGN = load_design("paper-optimized")
CRANK = SliderCrank()


def independent_pose_deg(theta1_deg, theta2_deg=None):
    """(θ2 of loop 1, θ3 of loop 2 at θ1 and the given θ2, or loop 1's) in degrees, flexion-positive."""
    t1 = -math.radians(theta1_deg)
    t2 = physical_root(*loop1(DESIGN, t1))
    t2_in = t2 if theta2_deg is None else -math.radians(theta2_deg)
    t3 = physical_root(*loop2(DESIGN, t1, t2_in))
    return -math.degrees(t2), -math.degrees(t3)


def test_the_floor_and_the_reversal_thresholds_are_the_documented_ones():
    assert (PERCENT_FLOOR_DEG, REVERSAL_EPS_MM, REVERSAL_EPS_DEG) == (10.0, 0.05, 0.3)


def test_percent_error_is_relative_to_the_model_and_only_at_or_above_the_floor():
    pe = percent_errors([11.0, -22.0, 9.0, 12.0, np.nan, 5.0], [10.0, -20.0, 9.99, np.inf, 10.0, 10.0])
    assert pe[0] == pytest.approx(10.0) and pe[1] == pytest.approx(10.0)      # |model| = floor counts
    assert np.isnan(pe[2]) and np.isnan(pe[3]) and np.isnan(pe[4]) and pe[5] == pytest.approx(50.0)
    assert percent_errors([3.0], [2.0], floor_deg=2.0)[0] == pytest.approx(50.0)
    assert percent_errors(np.array([[1.0, 2.0]]), np.array([[20.0, 20.0]])).shape == (1, 2)


def test_max_percent_error_is_the_largest_finite_one_or_none():
    assert max_percent_error([11.0, 13.0, 1.0], [10.0, 10.0, 1.0]) == pytest.approx(30.0)
    assert max_percent_error([1.0, 2.0], [1.5, 2.5]) is None                 # all below the floor
    assert max_percent_error([1.0, 2.0], [1.5, 2.5], min_model_deg=1.0) == pytest.approx(100 / 3)


def frames_table(theta1_deg, stroke=None, t=None, noise=None):
    th1 = np.asarray(theta1_deg, float)
    n = th1.size
    th2 = np.array([independent_pose_deg(a)[0] for a in th1]) + (0 if noise is None else noise)
    th3 = np.array([independent_pose_deg(a)[1] for a in th1]) + 0.5
    if stroke is None:
        stroke = np.array([crank_nut_s(CRANK, math.radians(a)) - crank_nut_s(CRANK, 0.0) + CRANK.u0_mm for a in th1])
    return pd.DataFrame({"t_s": np.arange(n) / 60 if t is None else t, "stroke_mm": stroke, "theta1_deg": th1 + 0.2,
                         "theta2_deg": th2, "theta3_deg": th3})


def test_model_columns_errors_and_predictors_agree_with_an_independent_solution():
    th1 = np.r_[np.linspace(5, 35, 31), np.linspace(35, 5, 31)]
    df = add_model_columns(frames_table(th1), DESIGN, CRANK)
    true_th1 = theta1_from_stroke(CRANK, df["stroke_mm"].to_numpy())
    assert np.allclose(df["theta1_model_deg"], np.degrees(true_th1), atol=1e-7)
    for i in (0, 17, 40):
        m = df.iloc[i]
        t2, t3 = independent_pose_deg(m["theta1_deg"])              # the model at the *measured* θ1
        assert m["theta2_model_deg"] == pytest.approx(t2, abs=1e-7) and m["theta3_model_deg"] == pytest.approx(t3, abs=1e-7)
        _, p3 = independent_pose_deg(m["theta1_deg"], m["theta2_deg"])   # θ3 given the measured θ1 and θ2
        assert m["pred3_deg"] == pytest.approx(p3, abs=1e-7)
    assert np.array_equal(df["pred1_deg"], df["theta1_model_deg"]) and np.array_equal(df["pred2_deg"],
                                                                                       df["theta2_model_deg"])
    assert np.allclose(df["err1_deg"], 0.2, atol=1e-6)                        # θ1 was measured 0.2° high
    for j in (1, 2, 3):
        assert np.allclose(df[f"err{j}_deg"], df[f"theta{j}_deg"] - df[f"theta{j}_model_deg"])
        assert np.allclose(df[f"resid{j}_deg"], df[f"theta{j}_deg"] - df[f"pred{j}_deg"])
        expected = 100 * (df[f"err{j}_deg"].abs() / df[f"theta{j}_model_deg"].abs())
        expected[df[f"theta{j}_model_deg"].abs() < 10.0] = np.nan
        assert np.allclose(df[f"pct{j}"], expected, equal_nan=True)
    # direction from the stroke: up then down; travel measured from the reversal
    assert (df["direction"].iloc[:30] == 1).all() and (df["direction"].iloc[32:] == -1).all()
    assert df["reversal_index"].iloc[-1] in (30, 31)
    # travel since the reversal (smoothed over 15 frames by rig.analysis._frames): each joint's own predictor
    from rig.analysis._frames import travel_since_reversal
    for j in (1, 2, 3):
        assert np.array_equal(df[f"travel{j}_deg"], travel_since_reversal(df[f"pred{j}_deg"].to_numpy(),
                                                                          df["reversal_index"].to_numpy()))
    assert 20.0 < df["travel1_deg"].iloc[-1] < 30.0


def test_the_percent_floor_can_be_set():
    df = add_model_columns(frames_table(np.linspace(5, 35, 20)), DESIGN, CRANK, percent_floor_deg=1000.0)
    assert df[["pct1", "pct2", "pct3"]].isna().all().all()


def test_a_small_stroke_reversal_counts_and_without_a_stroke_theta1_decides_the_direction():
    up = np.linspace(5.0, 30.0, 40)
    th1 = np.r_[up, np.linspace(30.0, 29.0, 5), np.linspace(29.0, 31.0, 5)]    # back by 1°, ~0.3 mm of stroke
    df = add_model_columns(frames_table(th1), DESIGN, CRANK)
    back_mm = df["stroke_mm"].iloc[39] - df["stroke_mm"].iloc[44]
    assert 0.1 < back_mm < 1.0
    assert (df["direction"].iloc[41:44] == -1).all()
    # no stroke: θ1 decides, with its own threshold (0.3°): a 0.5° wiggle is a reversal
    th1b = np.r_[up, np.linspace(30.0, 29.5, 5), np.linspace(29.5, 31.0, 5)]
    nostroke = frames_table(th1b, stroke=np.full(th1b.size, np.nan))
    df2 = add_model_columns(nostroke, DESIGN, CRANK)
    assert (df2["direction"].iloc[42:44] == -1).all() and (df2["direction"].iloc[:39] == 1).all()
    one = frames_table(th1b, stroke=np.r_[1.0, np.full(th1b.size - 1, np.nan)])   # one reading is not enough
    assert np.array_equal(add_model_columns(one, DESIGN, CRANK)["direction"], df2["direction"])


def test_the_stroke_velocity_is_the_smoothed_central_difference_in_closed_form():
    h, w = 0.01, 2 * math.pi * 1.3
    t = np.arange(200) * h
    v = stroke_velocity(t, np.sin(w * t))
    # central difference of sin: cos·sin(wh)/h; centred 5-frame mean of cos(w(t + kh)): cos·(1 + 2cos wh + 2cos 2wh)/5
    expected = w * np.cos(w * t) * (math.sin(w * h) / (w * h)) * (1 + 2 * math.cos(w * h) + 2 * math.cos(2 * w * h)) / 5
    assert np.allclose(v[3:-3], expected[3:-3], atol=1e-9)
    v3 = stroke_velocity(t, np.sin(w * t), smooth_frames=3)
    assert np.allclose(v3[2:-2], (w * np.cos(w * t) * (math.sin(w * h) / (w * h))
                                  * (1 + 2 * math.cos(w * h)) / 3)[2:-2], atol=1e-9)


def test_the_stroke_velocity_fills_gaps_inside_and_is_zero_where_unknown():
    t = np.arange(10) * 0.1
    u = 2.0 * t
    u[4] = np.nan                                          # inside: interpolated
    assert np.allclose(stroke_velocity(t, u), 2.0)
    u2 = 2.0 * t
    u2[:3] = np.nan                                        # before the first reading: 0, not NaN
    v2 = stroke_velocity(t, u2)
    assert np.all(np.isfinite(v2)) and v2[0] == 0.0 and np.allclose(v2[5:], 2.0)
    assert np.array_equal(stroke_velocity(t[:2], u[:2]), np.zeros(2))
    assert np.array_equal(stroke_velocity(t, np.r_[1.0, 2.0, np.full(8, np.nan)]), np.zeros(10))   # < 3 readings
    assert np.array_equal(stroke_velocity(np.r_[0.0, 0.0, 1.0, 1.0], [0.0, 1.0, 2.0, 3.0]), np.zeros(4))
    same_t = stroke_velocity(np.r_[0.0, 0.0, 0.1, 0.2], [0.0, 0.0, 0.2, 0.4])            # a repeated stamp: no inf
    assert np.all(np.isfinite(same_t))


def stats_frame():
    return pd.DataFrame({"err2_deg": [1.0, -2.0, np.nan, 0.5, 3.0], "pct2": [10.0, np.nan, np.nan, 2.0, np.nan],
                         "theta2_model_deg": [10.0, 5.0, 20.0, 25.0, np.nan], "direction": [1, 1, -1, -1, 1]})


def test_error_statistics_over_the_finite_errors():
    s = error_stats(stats_frame(), 2)
    errs = np.array([1.0, -2.0, 0.5, 3.0])
    assert s == {"frames": 4, "rms_error_deg": pytest.approx(math.sqrt(np.mean(errs ** 2))),
                 "max_abs_error_deg": 3.0, "mean_error_deg": pytest.approx(0.625), "max_error_percent": 10.0,
                 "mean_error_percent": 6.0, "percent_excluded_frames": 1}   # row 1: model below the floor
    m = error_stats(stats_frame(), 2, np.array([0, 1, 1, 0, 0]))
    assert m["frames"] == 1 and m["max_error_percent"] is None and m["mean_error_percent"] is None
    assert m["percent_excluded_frames"] == 1 and m["rms_error_deg"] == 2.0 and m["mean_error_deg"] == -2.0
    none = error_stats(stats_frame(), 2, np.array([0, 0, 1, 0, 0]))
    assert none == {"frames": 0, "rms_error_deg": None, "max_abs_error_deg": None, "mean_error_deg": None,
                    "max_error_percent": None, "mean_error_percent": None, "percent_excluded_frames": 0}


def test_the_comparison_splits_by_direction():
    df = stats_frame()
    for j in (1, 3):
        df[f"err{j}_deg"], df[f"pct{j}"], df[f"theta{j}_model_deg"] = 1.0 * j, np.nan, 30.0
    c = comparison(df)
    assert c["theta2"]["frames"] == 4 and c["theta2"]["extension"]["frames"] == 3
    assert c["theta2"]["retraction"]["frames"] == 1 and c["theta2"]["retraction"]["mean_error_deg"] == 0.5
    assert c["theta3"]["mean_error_deg"] == 3.0 and c["theta1"]["extension"]["frames"] == 3
    assert c["theta2"]["extension"]["percent_excluded_frames"] == 1


def test_truth_errors_are_none_on_a_real_rig_and_per_joint_in_a_sim():
    df = pd.DataFrame({f"theta{j}_deg": [1.0, 2.0, 3.0] for j in (1, 2, 3)})
    for j in (1, 2, 3):
        df[f"truth_theta{j}_deg"] = np.nan
    df["stroke_mm"], df["truth_stroke_mm"] = [1.0, 2.0, 3.0], np.nan
    assert truth_errors(df) is None
    df["truth_theta2_deg"] = [1.5, 2.0, np.nan]
    df["truth_stroke_mm"] = [1.0, 2.5, 3.0]
    t = truth_errors(df)
    assert t["theta2"] == {"frames": 2, "rms_error_deg": pytest.approx(math.sqrt(0.125)), "max_abs_error_deg": 0.5,
                           "mean_error_deg": -0.25}
    assert t["theta1"] == {"frames": 0, "rms_error_deg": None, "max_abs_error_deg": None, "mean_error_deg": None}
    assert t["stroke_mm"] == {"frames": 3, "rms_error_mm": pytest.approx(math.sqrt(0.25 / 3))}
    df["truth_stroke_mm"] = np.nan
    assert truth_errors(df)["stroke_mm"] == {"frames": 0, "rms_error_mm": None}
    only3 = df.assign(truth_theta2_deg=np.nan, truth_theta3_deg=[3.0, 2.0, 1.0])
    assert truth_errors(only3)["theta3"]["frames"] == 3


def test_run_model_angles_are_the_independent_solution_with_flags_where_undefined():
    stroke = crank_nut_s(CRANK, math.radians(20.0)) - crank_nut_s(CRANK, 0.0) + CRANK.u0_mm
    th1, th2, th3, flags = model_angles_deg(DESIGN, CRANK, stroke, 25.0)
    t2, t3 = independent_pose_deg(25.0)
    assert th1 == pytest.approx(20.0, abs=1e-7) and th2 == pytest.approx(t2, abs=1e-7)
    assert th3 == pytest.approx(t3, abs=1e-7) and flags == []
    for s in (None, float("nan")):
        th1, th2, _, flags = model_angles_deg(DESIGN, CRANK, s, 25.0)
        assert math.isnan(th1) and th2 == pytest.approx(t2, abs=1e-7) and flags == []
    th1, th2, th3, flags = model_angles_deg(DESIGN, CRANK, 1e4, None)
    assert math.isnan(th1) and math.isnan(th2) and math.isnan(th3) and flags == ["stroke_unreachable"]
    assert model_angles_deg(DESIGN, CRANK, None, float("nan"))[3] == []
    _, th2, th3, flags = model_angles_deg(DESIGN, CRANK, None, 150.0)
    assert flags == ["model_unassemblable"] and not (math.isfinite(th2) and math.isfinite(th3))


def test_the_run_summary_of_a_frame_table():
    frames = pd.DataFrame({"theta1_deg": [10.0, 20.0, np.nan, 30.0], "theta2_deg": [11.0, 18.0, 5.0, np.nan],
                           "theta2_model_deg": [10.0, 20.0, 4.0, 30.0], "theta3_deg": [20.0, 33.0, 1.0, 40.0],
                           "theta3_model_deg": [20.0, 30.0, 2.0, np.nan],
                           "phase": ["extend", "extend", "retract", "retract"]})
    s = run_summary(frames)
    assert s["frames"] == 4 and s["valid_frames"] == 3
    assert s["theta2_max_error_percent"] == pytest.approx(10.0) and s["theta2_max_abs_error_deg"] == 2.0
    assert s["theta2_rms_error_deg"] == pytest.approx(math.sqrt((1 + 4 + 1) / 3))
    assert s["theta3_max_error_percent"] == pytest.approx(10.0) and s["theta3_max_abs_error_deg"] == 3.0
    assert s["theta2_max_error_percent_extend"] == pytest.approx(10.0)
    assert s["theta2_max_error_percent_retract"] is None               # its one model angle is below the floor
    assert run_summary(frames, min_model_deg=1.0)["theta2_max_error_percent"] == pytest.approx(25.0)
    assert run_summary(frames, min_model_deg=1.0)["theta2_max_error_percent_retract"] == pytest.approx(25.0)
    no_phase = run_summary(frames.drop(columns=["phase"]))
    assert not any(k.endswith(("_extend", "_retract")) for k in no_phase)
    nan = frames.assign(theta3_deg=np.nan)
    assert run_summary(nan)["theta3_max_abs_error_deg"] is None and run_summary(nan)["theta3_rms_error_deg"] is None
    assert run_summary(frames.iloc[:0]) == {"frames": 0, "valid_frames": 0, "theta2_max_error_percent": None,
                                            "theta3_max_error_percent": None}


def test_missing_values_in_plain_lists_are_nan_not_an_error():
    pe = percent_errors([11.0, None], [10.0, 10.0])
    assert pe[0] == pytest.approx(10.0) and np.isnan(pe[1])
    assert np.isnan(percent_errors([11.0], [None])[0])


def test_a_repeated_time_stamp_gives_zero_velocity_not_an_infinite_one():
    t = [0.0, 0.0, 0.1, 0.2, 0.3]
    for u in ([0.0, 1.0, 2.0, 3.0, 4.0], [4.0, 3.0, 2.0, 1.0, 0.0]):      # +inf and -inf at the repeated stamp
        v = stroke_velocity(t, u)
        assert np.all(np.isfinite(v)) and np.all(np.abs(v) < 100.0)


def test_three_readings_and_three_stamps_are_enough_for_a_velocity():
    assert np.allclose(stroke_velocity([0.0, 0.5, 1.0], [0.0, 1.0, 2.0]), 2.0)
    t = np.arange(8) * 0.1
    u = np.r_[np.nan, np.nan, np.nan, 0.6, 0.8, 1.0, np.nan, np.nan]
    v = stroke_velocity(t, u)
    assert v[4] == pytest.approx(2.0) and v[0] == 0.0
    u2 = 2.0 * t
    u2[:3] = np.nan
    assert stroke_velocity(t, u2)[2] == pytest.approx(2.0)      # a window with one known velocity: that one


def test_the_velocity_column_is_added_to_the_frame_table():
    th1 = np.linspace(5, 35, 40)
    df = add_model_columns(frames_table(th1), DESIGN, CRANK)
    expected = stroke_velocity(df["t_s"].to_numpy(), df["stroke_mm"].to_numpy())
    assert np.array_equal(df["stroke_velocity_mm_s"], expected) and (df["stroke_velocity_mm_s"] > 0).all()


def test_frames_at_rest_count_in_neither_direction():
    df = stats_frame().assign(direction=[1, 0, -1, 0, 1])
    for j in (1, 3):
        df[f"err{j}_deg"], df[f"pct{j}"], df[f"theta{j}_model_deg"] = 1.0, np.nan, 30.0
    c = comparison(df)
    assert c["theta2"]["extension"]["frames"] == 2 and c["theta2"]["retraction"]["frames"] == 0
    assert c["theta1"]["extension"]["frames"] == 2 and c["theta1"]["retraction"]["frames"] == 1


def test_truth_of_theta1_alone_is_a_sim_run():
    df = pd.DataFrame({f"theta{j}_deg": [1.0, 2.0] for j in (1, 2, 3)})
    df["truth_theta1_deg"], df["truth_theta2_deg"], df["truth_theta3_deg"] = [1.0, 2.5], np.nan, np.nan
    df["stroke_mm"], df["truth_stroke_mm"] = [1.0, 2.0], np.nan
    t = truth_errors(df)
    assert t is not None and t["theta1"]["frames"] == 2 and t["theta1"]["max_abs_error_deg"] == 0.5


def test_the_models_angles_at_the_measured_theta1_are_the_independent_models_and_follow_the_design():
    for th1 in (0.5, 21.0, 22.0, 35.0):
        _, th2, th3, flags = model_angles_deg(DESIGN, CRANK, None, th1)
        assert not flags and th2 == pytest.approx(independent_pose_deg(th1)[0], abs=1e-7)
        assert th3 == pytest.approx(independent_pose_deg(th1)[1], abs=1e-7)
    other = DESIGN.with_variables([getattr(DESIGN, k) + (1.0 if k == "phi2" else 0.0)
                                   for k in ("d1", "d2", "d3", "d4", "phi1", "phi2", "phi3", "phi4")])
    assert model_angles_deg(other, CRANK, None, 21.0)[1] == pytest.approx(
        model_angles_deg(DESIGN, CRANK, None, 21.0)[1] + 1.0, abs=1e-7)     # another design: its own angles


def test_a_model_whose_second_loop_alone_cannot_close_is_flagged():
    long_d3 = DESIGN.with_variables([getattr(DESIGN, k) + (6.0 if k == "d3" else 0.0)
                                     for k in ("d1", "d2", "d3", "d4", "phi1", "phi2", "phi3", "phi4")])
    _, th2, th3, flags = model_angles_deg(long_d3, CRANK, None, 20.0)    # loop 1 closes, loop 2 does not
    assert math.isfinite(th2) and math.isnan(th3) and flags == ["model_unassemblable"]


def test_the_run_summarys_default_floor_is_ten_degrees():
    frames = pd.DataFrame({"theta1_deg": [10.0, 20.0], "theta2_deg": [12.1, 20.0], "theta2_model_deg": [10.5, 20.0],
                           "theta3_deg": [30.0, 30.0], "theta3_model_deg": [30.0, 30.0]})
    assert run_summary(frames)["theta2_max_error_percent"] == pytest.approx(100 * 1.6 / 10.5)


def test_the_run_summary_takes_missing_angles_of_an_object_column_as_nan():
    obj = pd.Series([10.0, None, 30.0], dtype=object)
    frames = pd.DataFrame({"theta1_deg": obj, "theta2_deg": obj, "theta2_model_deg": obj.copy(),
                           "theta3_deg": obj, "theta3_model_deg": pd.Series([10.0, 20.0, None], dtype=object)})
    s = run_summary(frames)
    assert s["valid_frames"] == 2 and s["theta2_max_abs_error_deg"] == 0.0 and s["theta3_rms_error_deg"] == 0.0


def test_a_missing_phase_in_a_string_column_is_in_no_phase():
    frames = pd.DataFrame({"theta1_deg": [10.0, 20.0, 30.0], "theta2_deg": [11.0, 25.0, 36.0],
                           "theta2_model_deg": [10.0, 20.0, 30.0], "theta3_deg": [20.0, 20.0, 20.0],
                           "theta3_model_deg": [20.0, 20.0, 20.0],
                           "phase": pd.Series(["extend", None, "retract"], dtype="string")})
    s = run_summary(frames)
    assert s["theta2_max_error_percent_extend"] == pytest.approx(10.0)
    assert s["theta2_max_error_percent_retract"] == pytest.approx(20.0)
    assert s["theta2_max_error_percent"] == pytest.approx(25.0)          # the frame without a phase still counts
