"""The CI subset of mutation testing for the firmware (benchmarks/mutation.py, docs/testing.md): every hand-made
C mutant (watchdog, limits, stall, parser length, CRC) must make the firmware's host tests fail.

A file of its own so that the test runner's workers take it beside the Python mutants (tests/test_mutation.py).
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks import mutation as mt  # noqa: E402


@pytest.mark.timeout(600)
def test_the_firmware_host_tests_catch_every_hand_made_c_mutant():
    if shutil.which("gcc") is None or shutil.which("make") is None:
        if os.environ.get("CI"):
            pytest.fail("gcc/make missing: the firmware host tests cannot run (tools/install-deps.sh)")
        pytest.skip("gcc/make missing (CI unset)")
    fast = (mt.FAST_CFLAGS,)
    used = tuple(sorted({p for m in mt.C_HAND for p in m.tests}))
    baseline = mt.run_c(None, make_args=fast, programs=used, nice=False)
    assert baseline["status"] == "survived", baseline          # the unmutated host tests pass
    for m in mt.C_HAND:
        r = mt.run_c(m, make_args=fast, nice=False)
        assert r["status"] == "killed", r
