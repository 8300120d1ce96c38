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


def _log_frames(log, n, start=0):
    rng = np.random.default_rng(start)
    for i in range(start, start + n):
        log.set_frame(i, i / 60 + 1e-10 * i)
        if i % 3:     # the camera's JPEG, or a raw frame the sender encodes
            log.log_image(None, encoded=_jpeg(i))
        else:
            log.log_image(_image(i))
        log.log_markers({"J1": (1.0 + i, 2.0), "TIP": (30.0, 4.0 - i)} if i % 7 else {})
        log.log_linkage("rig/camera/linkage", [rng.normal(size=(3, 2))] if i % 4 else [], (0, 255, 255))
        log.log_linkage("rig/linkage/model", [rng.normal(size=(4, 2)), rng.normal(size=(2, 2))], (255, 0, 255))
        log.log_scalar("rig/angles/theta1/measured", float(i) if i % 5 else float("nan"))   # NaN: not logged
        log.log_scalar("rig/errors/theta2", i * 0.1)
        for k in range(3):
            log.log_telemetry(i / 60 + k / 180, i / 60 + k / 180 + 5, 1.0 + i, 2.0, 0.5 * k)


def _jpeg(i):
    import cv2
    return cv2.imencode(".jpg", _image(i), [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()


def _logged(path):
    """{(entity, component): {(index values): value}} of every non-null cell of a recording (log_time left out)."""
    from rerun.chunk import RrdReader
    out = {}
    for chunk in RrdReader(path).stream():
        rb = chunk.to_record_batch()
        idx = [f.name for f in rb.schema if (f.metadata or {}).get(b"rerun:kind") == b"index" and f.name != "log_time"]
        for f in rb.schema:
            if (f.metadata or {}).get(b"rerun:kind") != b"data":
                continue
            cells = out.setdefault((chunk.entity_path, f.metadata[b"rerun:component"].decode()), {})
            keys = list(zip(*[rb.column(i).to_pylist() for i in idx]))
            for key, value in zip(keys, rb.column(f.name).to_pylist()):
                if value is not None:
                    cells[key] = (value, str(f.type))
    return out


def test_the_batched_recording_holds_what_the_sdks_own_columns_would(tmp_path):
    # RunLog builds each batch's Arrow columns itself (one SDK call a batch): the same cells, of the same Arrow
    # types, as the SDK's archetype columns sent entity by entity and row by row
    import rerun as rr

    from rig.data._rerun import FLUSH_EVERY, _strips_column, strips_3d
    n = 2 * FLUSH_EVERY + 7
    log = RunLog(path=tmp_path / "batched.rrd", image_every=1, jpeg_quality=80)
    _log_frames(log, n)
    log.close()
    assert sorted(log.sender_cpu_s) == list(range(n)) and all(v > 0 for v in log.sender_cpu_s.values())

    rec = rr.RecordingStream("rig", send_properties=False)
    rec.set_sinks(rr.FileSink(str(tmp_path / "sdk.rrd")))
    rng = np.random.default_rng(0)

    def send(path, i, cols):
        rec.send_columns(path, indexes=[rr.TimeColumn("frame", sequence=[i]),
                                        rr.TimeColumn("time", duration=[i / 60 + 1e-10 * i])], columns=cols)
    for i in range(n):
        send("rig/camera/image", i, rr.EncodedImage.columns(blob=[_jpeg(i)], media_type=["image/jpeg"]))
        pts = {"J1": (1.0 + i, 2.0), "TIP": (30.0, 4.0 - i)} if i % 7 else {}
        from rig.data._rerun import MARKER_COLORS
        names = [k for k in MARKER_COLORS if k in pts]
        send("rig/camera/markers", i, rr.Points2D.columns(
            positions=np.array([pts[k] for k in names], np.float32).reshape(-1, 2), labels=names,
            colors=np.array([MARKER_COLORS[k] for k in names], np.uint8).reshape(-1, 3),
            radii=np.full(len(names), 4.0, np.float32)).partition([len(names)]))
        strips = [rng.normal(size=(3, 2)).astype(np.float32)] if i % 4 else []
        send("rig/camera/linkage", i, rr.LineStrips2D.columns(
            strips=_strips_column(strips, rr.components.LineStrip2DBatch),
            colors=np.array([(0, 255, 255)] * len(strips), np.uint8).reshape(-1, 3),
            radii=np.full(len(strips), 1.5, np.float32)).partition([len(strips)]))
        mm = strips_3d([rng.normal(size=(4, 2)), rng.normal(size=(2, 2))])
        send("rig/linkage/model", i, rr.LineStrips3D.columns(
            strips=_strips_column(mm, rr.components.LineStrip3DBatch),
            colors=np.array([(255, 0, 255)] * 2, np.uint8)).partition([2]))
        if i % 5:
            send("rig/angles/theta1/measured", i, rr.Scalars.columns(scalars=[float(i)]))
        send("rig/errors/theta2", i, rr.Scalars.columns(scalars=[i * 0.1]))
        t = [i / 60 + k / 180 for k in range(3)]
        for path, values in (("rig/actuator/position", [1.0 + i] * 3), ("rig/actuator/target", [2.0] * 3),
                             ("rig/actuator/output", [0.5 * k for k in range(3)])):
            rec.send_columns(path, indexes=[rr.TimeColumn("time", duration=t),
                                            rr.TimeColumn("device_time", duration=[v + 5 for v in t])],
                             columns=rr.Scalars.columns(scalars=values))
    rec.flush()
    rec.disconnect()
    batched, sdk = _logged(tmp_path / "batched.rrd"), _logged(tmp_path / "sdk.rrd")
    # (a raw frame JPEG-encoded by the sender at quality 80 is the same bytes as the reference's encoding)
    assert batched.keys() == sdk.keys()
    for k in sdk:
        assert batched[k] == sdk[k], k
    assert len(sdk[("/rig/angles/theta1/measured", "Scalars:scalars")]) == n - len(range(0, n, 5))


def test_the_loop_files_its_frames_and_one_sender_thread_sends_them_a_batch_at_a_time(tmp_path, monkeypatch):
    # the loop's thread never calls the SDK for a frame: every FLUSH_EVERY frames one call for the frames' rows and
    # one for the telemetry, from the sender thread; close() sends the rest; nothing is lost
    import threading

    import rerun as rr

    from rig.data._rerun import FLUSH_EVERY
    calls = []
    send = rr.send_record_batch
    monkeypatch.setattr(rr, "send_record_batch",
                        lambda batch, **kw: calls.append((threading.current_thread().name, batch.num_rows))
                        or send(batch, **kw))
    log = RunLog(path=tmp_path / "r.rrd", image_every=0)
    n = 3 * FLUSH_EVERY + 7
    _log_frames(log, n)
    log.close()
    assert {name for name, _ in calls} == {"rig-rerun-sender_0"}
    assert [r for _, r in calls][0::2] == [FLUSH_EVERY] * 3 + [7]           # frames: a batch of FLUSH_EVERY, the rest
    assert [r for _, r in calls][1::2] == [3 * FLUSH_EVERY] * 3 + [21]      # telemetry samples since the last batch
    cells = _logged(tmp_path / "r.rrd")
    assert len(cells[("/rig/errors/theta2", "Scalars:scalars")]) == n
    assert len(cells[("/rig/camera/markers", "Points2D:positions")]) == n
    assert len(cells[("/rig/actuator/position", "Scalars:scalars")]) == 3 * n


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


def test_the_model_overlay_is_drawn_by_the_sender_at_each_frames_theta1_in_mm_and_in_pixels(tmp_path):
    # log_model files θ1; the sender solves the batch's poses at once and reprojects them: the same strips as the
    # pose at that θ1 alone and Calibration.plane_to_pixel; a θ1 the design cannot reach draws nothing
    import math

    from rig.data._rerun import FLUSH_EVERY
    from rig.model import forward, load_design
    from rig.sim._render import default_sim_calibration
    design, cal = load_design(), default_sim_calibration()
    log = RunLog(path=tmp_path / "r.rrd")
    log.log_static(run_info={}, calibration=cal, design=design)
    angles = [0.0, 5.5, 21.0, 179.0, 33.3] * (FLUSH_EVERY // 5 + 1)
    for i, th1 in enumerate(angles):
        log.set_frame(i, i / 60)
        log.log_model(th1)
    log.close()
    cells = _logged(tmp_path / "r.rrd")
    mm, px = cells[("/rig/linkage/model", "LineStrips3D:strips")], cells[("/rig/camera/model_linkage",
                                                                          "LineStrips2D:strips")]
    assert len(mm) == len(px) == len(angles) - angles.count(179.0)
    for key, (strips, _) in mm.items():
        frame = key[0]
        pose = forward(design, math.radians(angles[frame]), check=False)
        chain = np.array([pose.points[n] for n in ("J1", "J2", "J3", "TIP")]).reshape(4, 2)
        assert np.allclose(np.array(strips[0])[:, :2], chain, atol=1e-5) and np.allclose(np.array(strips[0])[:, 2], 0)
        assert np.allclose(np.array(strips[1])[:, :2], np.array([pose.points["C1A"], pose.points["C1B"]]).reshape(2, 2),
                           atol=1e-5)
        assert np.allclose(np.array(px[key][0][0]), cal.plane_to_pixel(chain), atol=1e-3)
