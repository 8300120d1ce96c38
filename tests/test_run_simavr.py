"""`rig run` with the real firmware in the loop: the simulated camera and linkage, the actuator firmware ELF in simavr.

Skipped when the AVR toolchain/simavr are missing and CI is unset; a failure when CI is set.
"""

import pytest

from rig.data import open_dataset
from rig.run import config_from_dict, run_experiment

pytestmark = [pytest.mark.simavr, pytest.mark.timeout(120)]

try:
    from fixtures_firmware import build_firmware, skip_or_fail_without_toolchain
except ImportError:  # pragma: no cover
    from tests.fixtures_firmware import build_firmware, skip_or_fail_without_toolchain  # type: ignore[no-redef]


def test_a_real_time_run_drives_the_real_firmware_in_simavr_and_records_a_complete_dataset(tmp_path):
    skip_or_fail_without_toolchain()
    build_firmware()
    cfg = config_from_dict({"sim": {"fps": 20.0, "render": {"noise_sigma": 1.0}},
                            "profile": {"to_mm": 4.0, "speed_mm_s": 4.0, "hold_s": 0.2}}, "<test>")
    result = run_experiment(cfg, sim=True, port="simavr://?start-mm=0", out_dir=tmp_path / "ds", duration_s=3.0)
    assert result.status == "complete", result.reason
    ds = open_dataset(tmp_path / "ds")
    assert ds.manifest["sources"]["actuator"].startswith("simavr://")
    assert ds.manifest["firmware"]["protocol"] is not None
    # Real time on a shared machine: exposures the run could not keep up with are dropped, never lost unseen.
    # Every exposure from the camera's first to its last (its sequence numbers: the camera starts after the
    # connect, later on a loaded machine) is either recorded or counted dropped; most are recorded.
    f = ds.frames
    assert len(f) == result.frames
    exposures = int(f["sequence"].max() - f["sequence"].min()) + 1
    assert result.frames + int(f["dropped"].iloc[1:].sum()) == exposures, (result.frames, result.dropped_frames)
    # and the sequence numbers agree with the frames' own time stamps (one exposure every 50 ms from the first
    # recorded to the last): a jump in the count, or a double count, would break this; a late run end would not
    span_s = float(f["t_s"].max() - f["t_s"].min())
    assert abs(exposures - (span_s * 20.0 + 1)) <= 1.5, (exposures, span_s)
    assert result.frames >= 2 * result.dropped_frames and result.frames >= 20
    assert f["theta1_deg"].max() > 15.0                 # the linkage really moved (4 mm of stroke ≈ 19°)
    assert set(ds.telemetry["state"]) >= {"MOVING"}
    assert ds.events["detail"].str.contains("actuator stopped").any()
    # the webcam twin draws the firmware's real D8 (the harness's LED log) and every frame measures it
    assert ds.manifest["truth"]["camera"]["led"] is not None and len(ds.led_edges) > 10
    level = ds.frames["led_level"]
    assert level.notna().all() and level.max() - level.min() > 100, level.describe()
