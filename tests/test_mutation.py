"""The CI subset of mutation testing (benchmarks/mutation.py, docs/testing.md): hand-made mutants of the bugs that
matter, each applied to a throw-away copy of the tree, must make the tests named for it fail.

The full mutmut run over the listed modules is a benchmark (`python -m benchmarks.mutation mutmut`); this runs the
few mutants of the most critical code, each against the one test that must catch it.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks import mutation as mt  # noqa: E402

# (mutant, the test that must kill it): one node each keeps every mutant to a few seconds of CPU.
CI_SUBSET = {
    "identity-no-bend-direction-gate":
        "tests/test_vision_identify.py::test_a_tip_at_the_right_distance_but_folded_against_flexion_is_never_named",
    "identity-bend-tolerance-tripled": "tests/test_vision_identify.py::"
                                       "test_a_chain_off_the_models_bend_curve_by_more_than_the_tolerance_loses_its_tip",
    "writer-not-atomic":
        "tests/test_data_crash_safety.py::test_a_write_that_dies_half_way_leaves_the_old_file_whole",
    "writer-no-timed-flush": "tests/test_data_crash_safety.py::"
                             "test_slow_rows_become_part_files_after_the_flush_interval_even_below_the_row_count",
    "backlash-ci-over-n": "tests/test_analysis_backlash_ci.py::test_curve_gap_interval_shrinks_as_one_over_root_bins",
    "twin-watchdog-half-timeout": "tests/test_twin_watchdog.py::"
                                  "test_the_watchdog_stops_the_motor_after_its_timeout_of_host_silence_and_not_before[200]",
    "framing-crc-not-checked": "tests/test_hardware_framing.py::test_a_frame_with_its_crc_bytes_swapped_is_a_crc_error",
    "framing-runt-accepted":
        "tests/test_hardware_framing.py::test_a_body_of_three_bytes_with_a_valid_crc_is_a_runt_not_a_frame",
}
BY_NAME = {m.name: m for m in mt.HAND}


def test_every_hand_mutant_still_matches_the_code_it_targets(tmp_path):
    # A mutant whose pattern no longer matches would "pass" by testing nothing: it must fail loudly instead.
    for m in (*mt.HAND, *mt.C_HAND):
        f = tmp_path / m.path
        f.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / m.path, f)
        m.apply(tmp_path)
        assert f.read_text() != (ROOT / m.path).read_text(), m.name
    assert set(CI_SUBSET) <= set(BY_NAME)


def test_a_mutant_whose_pattern_is_gone_fails_loudly(tmp_path):
    (tmp_path / "x.py").write_text("a = 1\n")
    with pytest.raises(mt.MutantPatternError, match="mutant pattern not found"):
        mt.Mutant("gone", "x.py", r"b = 2", "b = 3", (), "").apply(tmp_path)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", list(CI_SUBSET))
def test_the_hand_mutant_is_killed_by_its_test(name):
    m = BY_NAME[name]
    result = mt.run_hand(mt.Mutant(m.name, m.path, m.pattern, m.replacement, (CI_SUBSET[name],), m.why, m.count),
                         timeout_s=240, nice=False)
    assert result["status"] == "killed", result
