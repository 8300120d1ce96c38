"""rig.data: the dataset writer and reader, crash safety, a full disk, the Rerun recording."""

import errno
import json
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from rig.data import DatasetWriter, FRAME_COLUMNS, RunLog, open_dataset

from _pipes import LineReader
from rig.errors import DatasetError


def _image(i, shape=(48, 64, 3)):
    rng = np.random.default_rng(i)
    return rng.integers(0, 256, shape, dtype=np.uint8)


def _row(i):
    return {"frame": i, "t_s": i / 60, "phase": "extend", "cycle": 0, "stroke_cmd_mm": 0.1 * i,
            "theta1_deg": float(i), "J1_x": 10.0, "missing": "", "flags": ""}


def test_a_written_dataset_reads_back_with_every_column_and_lossless_frames(tmp_path):
    w = DatasetWriter(tmp_path / "ds", {"config": {"profile": "test"}}, flush_rows=4)
    for i in range(10):
        w.add_frame(_row(i), _image(i))
    w.add_telemetry([{"t_s": 0.05, "device_t_s": 1.0, "position_mm": 1.5, "target_mm": 2.0, "output": 0.3,
                      "state": "MOVING", "faults": 0}])
    w.add_event(0.0, "start", "hello")
    w.close("complete", "profile finished")
    ds = open_dataset(tmp_path / "ds")
    assert ds.status == "complete" and ds.problems == []
    assert list(ds.frames.columns) == list(FRAME_COLUMNS)
    assert ds.frames["frame"].tolist() == list(range(10))
    assert np.isnan(ds.frames.loc[0, "theta2_deg"]) and ds.frames.loc[3, "theta1_deg"] == 3.0
    assert np.array_equal(ds.read_image(7), _image(7))
    assert np.array_equal(ds.read_image(ds.frames.iloc[2]), _image(2))
    assert ds.telemetry.loc[0, "state"] == "MOVING" and ds.events.loc[0, "kind"] == "start"
    assert ds.manifest["config"] == {"profile": "test"} and ds.manifest["reason"] == "profile finished"
    # merged on close: no part files left behind
    assert not list((tmp_path / "ds" / "tables").glob("*/part-*.parquet"))


def test_a_writer_killed_with_sigkill_leaves_a_dataset_readable_up_to_the_last_flush(tmp_path):
    script = textwrap.dedent(f"""
        import sys, time, numpy as np
        from rig.data import DatasetWriter
        w = DatasetWriter({str(tmp_path / 'ds')!r}, {{}}, flush_rows=5)
        for i in range(1000):
            w.add_frame({{"frame": i, "t_s": i * 0.01}}, np.full((8, 8, 3), i % 256, np.uint8))
            if i == 12:
                print("flushed", flush=True)
            time.sleep(0.002)
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        LineReader(proc.stdout).wait_for("flushed", timeout_s=120)
        # the parts are written off the adding thread: wait for the first two to be on disk, not for a fixed time
        deadline = time.monotonic() + 60
        while len(list((tmp_path / "ds" / "tables" / "frames").glob("part-*.parquet"))) < 2:
            assert time.monotonic() < deadline, "no part files written"
            time.sleep(0.01)
    finally:
        proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    ds = open_dataset(tmp_path / "ds")
    assert ds.status == "incomplete"
    assert any("killed" in p for p in ds.problems)
    assert len(ds.frames) >= 10 and len(ds.frames) % 5 == 0
    assert ds.frames["frame"].tolist() == list(range(len(ds.frames)))


def test_a_full_disk_is_reported_as_a_dataset_error_and_the_dataset_says_failed(tmp_path):
    written = []

    def write_bytes(path, data):
        if path.suffix == ".bmp" and len(written) >= 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        with open(path, "wb") as fh:
            fh.write(data)
        if path.suffix == ".bmp":
            written.append(path)

    w = DatasetWriter(tmp_path / "ds", {}, write_bytes=write_bytes, image_workers=1)
    for i in range(6):
        w.add_frame(_row(i), _image(i))
    w.sync()  # let the background writes finish before we ask
    with pytest.raises(DatasetError, match="no space left on device"):
        w.raise_if_failed()
    manifest = w.close("aborted", "stopped")
    assert manifest["status"] == "aborted" and "no space" in manifest["write_problems"][0]
    ds = open_dataset(tmp_path / "ds")
    assert len(ds.frames) == 6  # the rows are kept; missing images are listed, not hidden
    assert any("missing on disk" in p for p in ds.problems)
    assert ds.read_image(5) is None and ds.read_image(1) is not None


def test_a_failed_write_leaves_no_temp_file_behind(tmp_path):
    from rig.data._writer import atomic_write_bytes
    target = tmp_path / "frame.bmp"
    with pytest.raises(TypeError):
        atomic_write_bytes(target, 12345)   # fails inside the write, after the temp file was opened
    assert list(tmp_path.iterdir()) == []


def test_after_a_full_disk_no_more_images_are_attempted_so_tables_and_manifest_still_fit(tmp_path):
    attempts = []

    def write_bytes(path, data):
        if path.suffix == ".bmp":
            attempts.append(path.name)
            if len(attempts) > 2:
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
        with open(path, "wb") as fh:
            fh.write(data)

    w = DatasetWriter(tmp_path / "ds", {}, write_bytes=write_bytes, image_workers=1)
    for i in range(3):
        w.add_frame(_row(i), _image(i))
    w.sync()
    for i in range(3, 20):
        w.add_frame(_row(i), _image(i))
    w.sync()
    assert len(attempts) == 3          # the failed third write stopped every later one
    manifest = w.close("failed", "disk full")
    ds = open_dataset(tmp_path / "ds")
    assert manifest["status"] == "failed" and len(ds.frames) == 20
    assert ds.read_image(1) is not None and ds.read_image(19) is None


def test_a_corrupt_part_file_is_skipped_and_listed_in_problems(tmp_path):
    w = DatasetWriter(tmp_path / "ds", {}, flush_rows=3)
    for i in range(9):
        w.add_frame(_row(i), None)
    w.sync()
    part = tmp_path / "ds" / "tables" / "frames" / "part-000001.parquet"
    part.write_bytes(part.read_bytes()[:40])
    ds = open_dataset(tmp_path / "ds")
    assert ds.frames["frame"].tolist() == [0, 1, 2, 6, 7, 8]
    assert any("part-000001.parquet skipped" in p for p in ds.problems)


def test_open_dataset_rejects_what_is_not_a_dataset(tmp_path):
    with pytest.raises(DatasetError, match="not a dataset directory"):
        open_dataset(tmp_path / "nope")
    with pytest.raises(DatasetError, match="no manifest.json"):
        open_dataset(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(DatasetError, match=r"manifest.json: not valid JSON \("):
        open_dataset(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"schema": "rig.dataset", "schema_version": 99}))
    with pytest.raises(DatasetError, match=r"manifest.json: schema_version: 99 is not supported \(this rig reads 1, 2\)"):
        open_dataset(tmp_path)


def test_the_writer_refuses_a_non_empty_output_directory(tmp_path):
    (tmp_path / "keep.txt").write_text("precious")
    with pytest.raises(DatasetError, match="not empty"):
        DatasetWriter(tmp_path, {})
    assert (tmp_path / "keep.txt").read_text() == "precious"


def test_hand_edited_impossible_angles_become_nan_with_a_problem(tmp_path):
    w = DatasetWriter(tmp_path / "ds", {})
    w.add_frame({**_row(0), "theta1_deg": 9999.0}, None)
    w.add_frame(_row(1), None)
    w.close("complete")
    ds = open_dataset(tmp_path / "ds")
    assert np.isnan(ds.frames.loc[0, "theta1_deg"]) and ds.frames.loc[1, "theta1_deg"] == 1.0
    assert any("beyond ±360°" in p for p in ds.problems)


def test_the_rerun_recording_holds_the_rig_entity_paths(tmp_path):
    from rerun.chunk import RrdReader
    path = tmp_path / "recording.rrd"
    log = RunLog(path=path, image_every=1)
    log.log_static(run_info={"run": "test"})
    for i in range(3):
        log.set_frame(i, i / 60)
        log.log_image(_image(i))
        log.log_markers({"J1": (1.0, 2.0), "TIP": (30.0, 4.0)})
        log.log_linkage("rig/camera/model_linkage", [np.array([[0.0, 0.0], [10.0, 5.0]])], (255, 0, 255))
        log.log_linkage("rig/linkage/model", [np.array([[0.0, 0.0], [10.0, 5.0]])], (255, 0, 255))
        log.log_scalar("rig/angles/theta1/measured", float(i))
    log.log_telemetry(0.1, 5.0, 1.0, 2.0, 0.5)
    log.log_event(0.2, "stop", "done")
    log.close()
    paths = {c.entity_path for c in RrdReader(path).stream()}
    assert {"/rig/camera/image", "/rig/camera/markers", "/rig/camera/model_linkage", "/rig/linkage/model",
            "/rig/angles/theta1/measured",
            "/rig/actuator/position", "/rig/events"} <= paths


def test_buffered_entities_go_out_at_most_one_a_frame_and_none_is_lost(tmp_path):
    # no frame carries a whole flush: a frame sends at most one entity (telemetry: its three series), each entity
    # once it holds SEND_EVERY rows; close() sends the rest
    from rerun.chunk import RrdReader

    from rig.data._rerun import SEND_EVERY
    path = tmp_path / "recording.rrd"
    log = RunLog(path=path, image_every=0)
    sent = []
    send = log.rec.send_columns
    log.rec.send_columns = lambda p, **kw: sent.append(p) or send(p, **kw)
    per_frame, n = [], 3 * SEND_EVERY + 7
    for i in range(n):
        before = len(sent)
        log.set_frame(i, i / 60)
        per_frame.append(sent[before:])
        log.log_markers({"J1": (1.0, 2.0), "TIP": (30.0, 4.0)})
        log.log_linkage("rig/linkage/model", [np.array([[0.0, 0.0], [10.0, 5.0]])], (255, 0, 255))
        for j in (1, 2, 3):
            log.log_scalar(f"rig/angles/theta{j}/measured", float(i))
        log.log_telemetry(i / 60, i / 60, 1.0, 2.0, 0.5)
    assert max(len(s) for s in per_frame) <= 3 and not any(per_frame[:SEND_EVERY])
    assert sorted(set(sent)) == ["rig/actuator/output", "rig/actuator/position", "rig/actuator/target",
                                 "rig/angles/theta1/measured", "rig/angles/theta2/measured",
                                 "rig/angles/theta3/measured", "rig/camera/markers", "rig/linkage/model"]
    assert sent.count("rig/camera/markers") >= 2           # each entity again, once it has filled up again
    log.close()
    rows = {}
    for chunk in RrdReader(path).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/rig/angles/theta2/measured"] == n and rows["/rig/camera/markers"] == n
    assert rows["/rig/actuator/position"] == n


def test_the_flushs_own_columns_equal_the_sdks_conversion():
    # flush_series builds the time and line-strip columns itself (the SDK's element-by-element conversion was most
    # of a flush's CPU): the same Arrow values, times rounded to the ns as set_time rounds them
    import rerun as rr

    from rig.data._rerun import _strips_column, duration_column
    times = [0.0, 1 / 60, 12.345678912345, 0.5e-9, 1.5e-9, 2.5e-9, 599.99999999951]
    assert duration_column("time", times).times.equals(rr.TimeColumn("time", duration=times).times)
    rng = np.random.default_rng(1)
    for batch, dim in ((rr.components.LineStrip2DBatch, 2), (rr.components.LineStrip3DBatch, 3)):
        for lengths in ((2,), (4, 2, 2), (5, 3), ()):
            strips = [rng.normal(size=(n, dim)).astype(np.float32) for n in lengths]
            assert _strips_column(strips, batch).equals(batch(strips).as_arrow_array()), (dim, lengths)


@pytest.mark.parametrize("fmt, level", [("bmp", 0), ("png", 0), ("png", 6)])
def test_frames_are_stored_losslessly_as_bmp_or_png(tmp_path, fmt, level):
    w = DatasetWriter(tmp_path / "ds", {}, frame_format=fmt, png_compression=level)
    w.add_frame(_row(0), _image(0))
    w.close("complete")
    ds = open_dataset(tmp_path / "ds")
    assert ds.frames.loc[0, "image"] == f"frames/000000.{fmt}" and np.array_equal(ds.read_image(0), _image(0))
