"""Dataset schema 2 and the Rerun recordings as other tools take them: Parquet field metadata, nulls, list columns,
JSON event details, absolute UTC time; Pinhole, plane transform, one image per frame, one entity tree; the v1 reader
on datasets/sample; docs/dataset.md generated from the schema."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from rig.data import RunLog, open_dataset
from rig.data._schema import TABLES
from rig.run import config_from_dict, run_experiment

ROOT = Path(__file__).parent.parent
SAMPLE = ROOT / "datasets" / "sample"


def rig(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "rig", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def _rows(rrd: Path) -> Counter:
    from rerun.chunk import RrdReader
    rows = Counter()
    for chunk in RrdReader(rrd).stream():
        rows[chunk.entity_path] += chunk.num_rows
    return rows


def _columns(rrd: Path, entity: str, column: str) -> list:
    """Every row's value of ``column`` (e.g. "Pinhole:image_from_camera") at ``entity``, in file order."""
    from rerun.chunk import RrdReader
    out = []
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            if column in batch.schema.names:
                out += batch.column(column).to_pylist()
    return out


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """The issue's dataset: `rig run --sim --fast --duration 3` (180 frames at 60 fps), then its replay."""
    out = tmp_path_factory.mktemp("cli") / "ds"
    p = rig("run", "--sim", "--fast", "--duration", "3", "--out", out, "--json")
    assert p.returncode == 0, p.stderr
    rep = out.parent / "report"
    p = rig("analyze", out, "--no-fit", "--report", rep, "--json")
    assert p.returncode == 0, p.stderr
    return out, rep / "replay.rrd"


@pytest.fixture(scope="module")
def occluded(tmp_path_factory):
    """A short run with J3 occluded in every frame (the renderer's own occlusion)."""
    out = tmp_path_factory.mktemp("occl") / "ds"
    cfg = config_from_dict({"sim": {"fps": 30.0, "render": {"noise_sigma": 1.0, "occlude": ["J3"]}},
                            "profile": {"duration_s": 1.0}}, "<test>")
    result = run_experiment(cfg, sim=True, fast=True, out_dir=out, duration_s=1.0)
    assert result.status == "complete", result.reason
    return out


def test_every_parquet_field_of_every_table_carries_its_unit_or_description(cli_run):
    ds, _ = cli_run
    seen = 0
    for name in TABLES:
        schema = pq.read_schema(ds / "tables" / f"{name}.parquet")
        assert schema.metadata[b"rig.schema_version"] == b"2" and schema.metadata[b"rig.table"] == name.encode()
        assert schema.names == list(TABLES[name])
        for field in schema:
            meta = field.metadata or {}
            assert meta.get(b"description") or meta.get(b"unit"), f"{name}.{field.name} has no metadata"
            seen += 1
    assert seen == sum(len(c) for c in TABLES.values())
    frames = pq.read_schema(ds / "tables" / "frames.parquet")
    units = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in frames}
    assert units["t_s"] == "s" and units["theta2_deg"] == "deg" and units["stroke_mm"] == "mm"
    assert units["TIP_y"] == "px" and units["t_utc"] == "UTC" and units["missing"] == ""
    assert frames.field("missing").type == pa.list_(pa.string()) and frames.field("flags").type == pa.list_(pa.string())


def test_an_occluded_marker_is_null_not_nan_and_named_in_the_missing_list(occluded):
    table = pq.read_table(occluded / "tables" / "frames.parquet")
    n = table.num_rows
    assert n == 30
    assert table["J3_x"].null_count == n and table["J3_y"].null_count == n
    assert table["J2_x"].null_count == 0                        # the others were found
    for name in table.column_names:                             # no NaN anywhere: unknown is null
        if pa.types.is_floating(table[name].type):
            assert pc.sum(pc.is_nan(table[name]).cast(pa.int64())).as_py() in (0, None), name
    assert all("J3" in m for m in table["missing"].to_pylist())
    assert table["theta2_deg"].null_count == n and table["theta3_deg"].null_count == n   # J3 needed for both
    assert table["truth_theta1_deg"].null_count == 0
    ds = open_dataset(occluded)          # pandas: NaN as usual, lists of names
    assert ds.frames["J3_x"].isna().all() and all(m == ["J3"] for m in ds.frames["missing"])


def test_event_details_are_json_row_by_row_in_the_table_and_in_the_recording(cli_run):
    ds, _ = cli_run
    details = pq.read_table(ds / "tables" / "events.parquet")["detail"].to_pylist()
    parsed = [json.loads(d) for d in details]                   # every row
    assert all(isinstance(d, dict) and "message" in d for d in parsed)
    assert not any("DeviceEvent(" in d or "<Event." in d for d in details)
    device = [d["device_event"] for d in parsed if "device_event" in d]
    assert device[0] == {"type": "DeviceEvent", "event": "REACHED", "t_device_s": device[0]["t_device_s"],
                         "t_host_s": device[0]["t_host_s"]} and isinstance(device[0]["t_device_s"], float)
    moves = [d for d in parsed if d.get("step") == "move"]
    assert moves and {"target_mm", "speed_mm_s", "phase", "cycle"} <= set(moves[0])
    texts = [t for row in _columns(ds / "recording.rrd", "/rig/events", "TextLog:text") for t in row]
    logged = [json.loads(t) for t in texts]
    # The same events and JSON in both (the .rrd orders events of one time stamp its own way: compare as sets).
    kinds = pq.read_table(ds / "tables" / "events.parquet")["kind"].to_pylist()
    assert len(logged) == len(parsed) and sorted(e.pop("kind") for e in logged) == sorted(kinds)
    key = lambda e: json.dumps(e, sort_keys=True)  # noqa: E731
    assert sorted(map(key, logged)) == sorted(map(key, parsed))
    info = json.loads(_columns(ds / "recording.rrd", "/rig/info", "TextDocument:text")[0][0])
    assert info["run"] == json.loads((ds / "manifest.json").read_text())["uid"] and info["sources"]["camera"]


def test_t_utc_is_the_utc_origin_plus_t_s_in_every_time_stamped_table(cli_run):
    ds, _ = cli_run
    origin = json.loads((ds / "manifest.json").read_text())["time_origin"]
    assert {"t0_utc", "t0_unix_s", "utc_offset_s", "utc_offset_uncertainty_s", "clock"} <= set(origin)
    t0_us = round(origin["t0_unix_s"] * 1e6)
    for name in TABLES:
        table = pq.read_table(ds / "tables" / f"{name}.parquet")
        assert table.schema.field("t_utc").type == pa.timestamp("us", tz="UTC")
        assert table["t_utc"].null_count == 0 and table.num_rows > 0
        utc = table["t_utc"].cast(pa.int64()).to_numpy()
        expect = t0_us + np.round(table["t_s"].to_numpy() * 1e6).astype(np.int64)
        assert np.array_equal(utc, expect), name
    frames = open_dataset(ds).frames
    assert str(frames["t_utc"].dtype) == "datetime64[us, UTC]" and frames["t_utc"].is_monotonic_increasing


def test_a_real_time_clock_origin_is_measured_against_the_host_utc_clock(tmp_path):
    import time

    from rig.hardware import MonotonicClock
    from rig.hardware._clock import utc_offset
    t, offset, unc = utc_offset(MonotonicClock())
    assert abs(t + offset - time.time()) < 0.05 and 0 <= unc < 0.05


def test_the_v1_sample_dataset_still_reads_and_analyses(tmp_path):
    ds = open_dataset(SAMPLE)
    assert ds.manifest["schema_version"] == 1 and ds.schema_version == 1 and ds.problems == []
    assert len(ds.frames) == 6 and all(isinstance(m, list) for m in ds.frames["missing"])
    assert ds.frames["t_utc"].isna().all()                      # v1 had no absolute time
    p = rig("analyze", SAMPLE, "--json", "--no-fit", "--report", tmp_path / "rep")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["frames"] == 6
    assert "[]" not in (tmp_path / "rep" / "frames.csv").read_text()   # names, not list reprs, in the CSV


@pytest.mark.parametrize("which", ["recording", "replay"])
def test_rerun_rrd_verify_passes_on_both_recordings(cli_run, which):
    ds, replay = cli_run
    path = ds / "recording.rrd" if which == "recording" else replay
    p = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr + p.stdout
    assert "without error" in p.stderr + p.stdout


def test_the_recording_holds_the_pinhole_the_plane_transform_and_one_image_per_frame(cli_run):
    ds_path, _ = cli_run
    ds = open_dataset(ds_path)
    rrd = ds.recording_path
    K = np.asarray(ds.manifest["calibration"]["camera_matrix"])
    pinhole = _columns(rrd, "/rig/camera", "Pinhole:image_from_camera")
    assert len(pinhole) == 1
    assert np.allclose(np.asarray(pinhole[0][0]).reshape(3, 3).T, K)          # stored column-major
    assert _columns(rrd, "/rig/camera", "Pinhole:resolution")[0][0] == list(map(float, ds.calibration.image_size))
    # the camera in the plane frame: its centre is where the plane pose puts it (−Rᵀt), in mm
    cal = ds.calibration
    centre = _columns(rrd, "/rig/camera", "Transform3D:translation")[0][0]
    assert np.allclose(centre, -cal.plane.R.T @ np.asarray(cal.plane.tvec), atol=1e-3)
    rows = _rows(rrd)
    assert rows["/rig/camera/image"] == len(ds.frames) == 180
    blobs = [b for row in _columns(rrd, "/rig/camera/image", "EncodedImage:blob") if row for b in row]
    img = cv2.imdecode(np.frombuffer(bytes(blobs[0]), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (720, 1280, 3)


def test_recording_and_replay_share_one_entity_tree_with_the_linkage_in_mm_in_the_plane_frame(cli_run):
    ds_path, replay = cli_run
    ds = open_dataset(ds_path)
    rec_rows, rep_rows = _rows(ds.recording_path), _rows(replay)
    assert set(rep_rows) - set(rec_rows) == {"/rig/analysis/summary"}
    assert {"/rig/camera", "/rig/camera/markers", "/rig/camera/model_linkage", "/rig/linkage/measured",
            "/rig/linkage/model", "/rig/angles/theta2/measured"} <= set(rep_rows)
    d = ds.design
    for rrd in (ds.recording_path, replay):
        strips = _columns(rrd, "/rig/linkage/model", "LineStrips3D:strips")
        chain = np.asarray(strips[0][0])                                   # J1-J2-J3-TIP of the first frame
        assert chain.shape == (4, 3) and np.allclose(chain[0], 0) and np.allclose(chain[:, 2], 0)
        assert np.linalg.norm(chain[1] - chain[0]) == pytest.approx(d.l1, abs=1e-3)   # mm, not px
        px = np.asarray(_columns(rrd, "/rig/camera/model_linkage", "LineStrips2D:strips")[0][0])
        assert np.allclose(px, ds.calibration.plane_to_pixel(chain[:, :2]), atol=0.05)   # the same linkage, in px


def test_the_cameras_own_jpeg_bytes_go_into_the_recording_unchanged(tmp_path):
    path = tmp_path / "r.rrd"
    log = RunLog(path=path, image_every=2)
    images = [np.full((48, 64, 3), 40 * i, np.uint8) for i in range(4)]
    jpegs = [cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes() for im in images]
    for i, (im, jp) in enumerate(zip(images, jpegs)):
        log.set_frame(i, i / 30)
        log.log_image(im, encoded=jp)
    log.close()
    blobs = [bytes(b) for row in _columns(path, "/rig/camera/image", "EncodedImage:blob") if row for b in row]
    assert blobs == [jpegs[0], jpegs[2]]                       # every 2nd frame, the bytes as the camera sent them


def test_docs_dataset_md_is_the_text_generated_from_the_schema():
    from rig.data._dataset_doc import render
    assert (ROOT / "docs" / "dataset.md").read_text() == render(), \
        "docs/dataset.md is stale: python -m rig.data._dataset_doc > docs/dataset.md"


@pytest.mark.parametrize("skip", [True, False])
def test_a_slow_rerun_sender_never_stalls_a_real_time_run_and_a_fast_run_waits_for_it(tmp_path, monkeypatch, skip):
    import threading

    from rig.data._rerun import FLUSH_EVERY
    gate = threading.Event()
    original = RunLog._send

    def slow(self, *args):
        gate.wait(5)
        original(self, *args)

    monkeypatch.setattr(RunLog, "_send", slow)
    log = RunLog(path=tmp_path / "r.rrd", image_every=1, max_image_backlog=FLUSH_EVERY, skip_when_behind=skip)
    image = np.zeros((16, 16, 3), np.uint8)

    def frames(n):
        out = []
        for i in range(n):
            log.set_frame(i, i / 60)
            out.append(log.log_image(image))
            log.log_scalar("rig/errors/theta1", float(i))
        return out
    if skip:
        logged = frames(3 * FLUSH_EVERY)    # the sender is stuck on the first batch: the caller is not
        assert logged.count(True) == log.images_logged == FLUSH_EVERY and log.images_skipped == 2 * FLUSH_EVERY
        gate.set()
    else:
        threading.Timer(0.2, gate.set).start()
        assert all(frames(3 * FLUSH_EVERY))   # waited for the sender instead
        assert log.images_logged == 3 * FLUSH_EVERY and log.images_skipped == 0
    log.close()
    blobs = [b for row in _columns(tmp_path / "r.rrd", "/rig/camera/image", "EncodedImage:blob") if row for b in row]
    assert len(blobs) == log.images_logged
    assert len([v for v in _columns(tmp_path / "r.rrd", "/rig/errors/theta1", "Scalars:scalars") if v]) \
        == 3 * FLUSH_EVERY                    # only images are left out: the frames' other rows all go in
