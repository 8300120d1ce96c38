"""Issue 14: each fault or hostile input that got through, reproduced (one test or a few per item), and the fix held.

Most commands run in-process through ``rig.cli.main`` (``cli``), which sees exactly what a user sees: stdout, the
one ``rig: error:`` line, the exit code; an exception that escapes ``main`` is the traceback a user would get and
fails the test. Signals, hangs and full disks run a real subprocess.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from test_analysis_cli import write_dataset

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "datasets" / "sample"


@dataclass
class Result:
    code: int
    out: str
    err: str


def cli(*args) -> Result:
    """Run `rig ARGS` in this process: (exit code, stdout, stderr). An escaping exception fails the test."""
    from rig.cli import main
    out, err = io.StringIO(), io.StringIO()
    old = sys.argv
    sys.argv = ["rig", *map(str, args)]
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.argv = old
    return Result(code, out.getvalue(), err.getvalue())


def one_error_line(r: Result, *words: str) -> str:
    """The run failed with exit 2 and exactly one `rig: error:` line naming ``words``; returns that line."""
    assert r.code == 2, (r.code, r.out, r.err)
    assert "Traceback" not in r.err
    lines = [ln for ln in r.err.splitlines() if ln.startswith("rig: error:")]
    assert len(lines) == 1, r.err
    for w in words:
        assert w.lower() in lines[0].lower(), lines[0]
    return lines[0]


def edit_manifest(ds: Path, edit) -> None:
    m = json.loads((ds / "manifest.json").read_text())
    edit(m)
    (ds / "manifest.json").write_text(json.dumps(m))


@pytest.fixture
def sample(tmp_path) -> Path:
    """A private copy of datasets/sample (6 PNG frames, a calibration, complete)."""
    dst = tmp_path / "sample"
    shutil.copytree(SAMPLE, dst)
    return dst


# -- 1. a manifest without `design` -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def original_ds(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("orig") / "ds", design_name="paper-original", cycles=1)


def test_1_manifest_without_design_is_an_error_not_the_default_design(original_ds, tmp_path):
    good = cli("analyze", original_ds, "--json", "--no-fit")
    assert good.code == 0, good.err
    truth = json.loads(good.out)
    ds = tmp_path / "nodesign"
    shutil.copytree(original_ds, ds)
    edit_manifest(ds, lambda m: m.pop("design"))
    one_error_line(cli("analyze", ds, "--json", "--no-fit"), "no design", "--design")
    # The user names it: the same numbers as the intact dataset, and the choice is in the output.
    named = cli("analyze", ds, "--json", "--no-fit", "--design", "paper-original")
    assert named.code == 0, named.err
    s = json.loads(named.out)
    assert s["theta2"]["max_abs_error_deg"] == pytest.approx(truth["theta2"]["max_abs_error_deg"])
    assert any("no design" in p and "paper-original" in p for p in s["skipped"])
    # Naming another design than the recorded one is allowed, and said.
    other = json.loads(cli("analyze", original_ds, "--json", "--no-fit", "--design", "paper-optimized").out)
    assert any("instead of the recorded 'paper-original'" in p for p in other["skipped"])
    assert other["theta2"]["max_abs_error_deg"] > 5 * truth["theta2"]["max_abs_error_deg"]
    # In a batch, the dataset without a design is an error entry, the other is analysed.
    batch = cli("analyze", ds, original_ds, "--json", "--no-fit")
    assert batch.code == 2
    entries = json.loads(batch.out)["datasets"]
    assert entries[0]["status"] == "error" and "no design" in entries[0]["error"]
    assert entries[1]["status"] == "complete"


# -- subprocess runs ----------------------------------------------------------------------------------------------
SMALL_TOML = """schema = "rig.config"
schema_version = 1
[sim]
fps = 30.0
[sim.render]
noise_sigma = 1.0
[profile]
duration_s = 60.0
"""


class RigProcess:
    """`rig ARGS` in a subprocess, its stderr read line by line on a thread (so a test can wait for a line)."""

    def __init__(self, *args, env=None):
        import queue
        import threading
        self.proc = subprocess.Popen([sys.executable, "-m", "rig", *map(str, args)], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, cwd=ROOT,
                                     env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})
        self.lines: list[str] = []
        self._q: queue.Queue = queue.Queue()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self):
        for line in self.proc.stderr:
            self.lines.append(line)
            self._q.put(line)
        self._q.put(None)

    def wait_line(self, text: str, timeout: float = 120) -> str:
        """Block until a stderr line contains ``text`` (fails on timeout or if the process ends first)."""
        import queue
        import time
        t_end = time.monotonic() + timeout
        for line in self.lines:
            if text in line:
                return line
        while True:
            try:
                line = self._q.get(timeout=max(0.01, t_end - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f"no stderr line with {text!r} within {timeout} s: {''.join(self.lines)}")
            if line is None:
                raise AssertionError(f"process ended without {text!r}: {''.join(self.lines)}")
            if text in line:
                return line

    def wait_for(self, predicate, timeout: float = 120, what: str = "condition"):
        import time
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if predicate():
                return
            if self.proc.poll() is not None and not predicate():
                raise AssertionError(f"process ended (rc {self.proc.returncode}) before {what}: {''.join(self.lines)}")
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}")

    def finish(self, timeout: float = 120) -> Result:
        out = self.proc.stdout.read() if self.proc.stdout else ""
        code = self.proc.wait(timeout=timeout)
        self._t.join(timeout=10)
        return Result(code, out, "".join(self.lines))


def frames_on_disk(ds: Path) -> int:
    """Frame rows the reader finds (merged table or parts)."""
    from rig.data import open_dataset
    return len(open_dataset(ds).frames)


def manifest_status(ds: Path):
    try:
        return json.loads((ds / "manifest.json").read_text()).get("status")
    except (OSError, ValueError):
        return None


def events_rows(ds: Path) -> int:
    return len(list((ds / "tables" / "events").glob("part-*.parquet"))) if (ds / "tables" / "events").is_dir() else 0


# -- 2. a signal during shutdown ----------------------------------------------------------------------------------
def test_2_a_second_signal_during_shutdown_never_cuts_the_close(tmp_path):
    import signal
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL_TOML)
    ds = tmp_path / "ds"
    p = RigProcess("run", "--sim", "--fast", "--config", cfg, "--out", ds, "--json", "--no-progress")
    # Started and recording: frame rows on disk (a part file), not a fixed sleep.
    p.wait_for(lambda: any((ds / "tables" / "frames").glob("part-*.parquet")), what="a flushed frames part")
    p.proc.send_signal(signal.SIGINT)
    p.wait_line("stopping the actuator and closing the dataset")
    for _ in range(3):   # impatient user: TERM, TERM, INT while the close runs
        p.proc.send_signal(signal.SIGTERM)
    p.proc.send_signal(signal.SIGINT)
    r = p.finish()
    assert r.code == 130, r.err
    assert "Traceback" not in r.err
    m = json.loads((ds / "manifest.json").read_text())
    assert m["status"] == "aborted" and "SIGINT received" in m["reason"], m["reason"]
    assert not (ds / "tables" / "frames").exists(), "tables not merged"
    from rig.data import open_dataset
    d = open_dataset(ds)
    assert d.status == "aborted" and len(d.frames) == m["counts"]["frames_rows"] > 0
    assert json.loads(r.out)["status"] == "aborted"


# -- 3. a nearly full disk ----------------------------------------------------------------------------------------
@contextlib.contextmanager
def tiny_disk(tmp_path: Path, size: str):
    """A real tmpfs of ``size`` (needs root, as on CI), or None when mounting is not allowed here."""
    mnt = tmp_path / f"disk-{size}"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        if os.environ.get("CI") and os.geteuid() == 0:
            pytest.fail(f"CI runs as root: mount -t tmpfs must work ({r.stderr.decode().strip()})")
        yield None
        return
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_3_a_disk_too_small_to_close_a_dataset_is_refused_at_start(tmp_path):
    with tiny_disk(tmp_path, "64k") as mnt:
        if mnt is None:   # no mount here: the same refusal, fallocate told there is no space
            import errno
            from unittest import mock
            mnt = tmp_path / "nomount"
            mnt.mkdir()
            with mock.patch("os.posix_fallocate", side_effect=OSError(errno.ENOSPC, "No space left on device")):
                r = cli("run", "--sim", "--fast", "--duration", "1", "--out", mnt / "ds", "--json", "--no-progress")
        else:
            r = cli("run", "--sim", "--fast", "--duration", "1", "--out", mnt / "ds", "--json", "--no-progress")
        one_error_line(r, "not enough free space", "kB")
        assert not (mnt / "ds").exists(), "a refused dataset leaves nothing behind"


def test_3_a_disk_filling_during_the_run_keeps_rows_and_the_final_manifest_and_says_what_was_lost(tmp_path):
    with tiny_disk(tmp_path, "1m") as mnt:
        if mnt is not None:
            ds = mnt / "ds"
            p = RigProcess("run", "--sim", "--fast", "--duration", "1", "--out", ds, "--json", "--no-progress")
            r = p.finish()
            assert r.code == 1 and "Traceback" not in r.err, r.err     # 1: failed (docs/run.md)
            assert "rig: not written: cannot write frame images: no space left" in r.err
            m = json.loads((ds / "manifest.json").read_text())
            assert m["status"] == "failed" and "no space left" in m["reason"]
            assert m["write_problems"]
            n = frames_on_disk(ds)
            assert n == m["counts"]["frames_rows"] >= 1
            a = cli("analyze", ds, "--json", "--no-fit")
            s = json.loads(a.out)
            assert s["status"] == "failed" and any("missing on disk" in p for p in s["skipped"])
            return
    # No mount: the full disk injected into the writer (images refused after the first, then every write).
    import errno
    from rig.run import run_experiment
    from _run_helpers import small_config
    state = {"full": False}

    def write_bytes(path, data):
        if path.suffix == ".bmp":
            if state["full"]:
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
            state["full"] = True
        from rig.data import atomic_write_bytes
        atomic_write_bytes(path, data)
    notes = []
    res = run_experiment(small_config(), sim=True, fast=True, out_dir=tmp_path / "ds", duration_s=1.0,
                         write_bytes=write_bytes, notify=notes.append)
    assert res.status == "failed" and any("not written" in n for n in notes)
    assert manifest_status(tmp_path / "ds") == "failed" and frames_on_disk(tmp_path / "ds") >= 1


# -- 4. --fast and kill -9 ----------------------------------------------------------------------------------------
def test_4_tables_flush_on_the_runs_clock_even_when_no_wall_time_passes(tmp_path, monkeypatch):
    from rig.data import DatasetWriter
    import rig.data._writer as writer_mod
    monkeypatch.setattr(writer_mod.time, "monotonic", lambda: 1000.0)   # a --fast run: wall time stands still
    run_t = {"t": 0.0}
    w = DatasetWriter(tmp_path / "ds", {}, flush_interval_s=1.0, run_clock=lambda: run_t["t"])
    for i in range(35):   # 3.5 s of run time at 10 frames/s
        run_t["t"] = i * 0.1
        w.add_frame({"frame": i, "t_s": run_t["t"]}, None)
    w.sync()
    parts = sorted((tmp_path / "ds" / "tables" / "frames").glob("part-*.parquet"))
    assert len(parts) == 3, parts   # at 1.0, 2.0 and 3.0 s: a kill now loses at most one run-second
    assert frames_on_disk(tmp_path / "ds") >= 30


def test_4_kill_9_of_a_fast_run_keeps_the_flushed_rows_and_analyze_lists_the_orphaned_images(tmp_path):
    import signal
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL_TOML)
    ds = tmp_path / "ds"
    p = RigProcess("run", "--sim", "--fast", "--config", cfg, "--out", ds, "--json", "--no-progress")
    p.wait_for(lambda: any((ds / "tables" / "frames").glob("part-*.parquet")), what="a flushed frames part")
    from rig.data import open_dataset
    rows = len(open_dataset(ds).frames)
    def images():   # the camera's JPEGs as delivered (the default) or lossless frames
        return [q for q in (ds / "frames").iterdir() if q.suffix in (".jpg", ".bmp", ".png")]
    p.wait_for(lambda: len(images()) > rows + 3, what="images past the flushed rows")
    first = sorted(images())[0]
    (ds / "frames" / f"999999{first.suffix}").write_bytes(first.read_bytes())   # surely orphaned
    p.proc.send_signal(signal.SIGKILL)
    p.finish()
    d = open_dataset(ds)
    assert d.status == "incomplete" and len(d.frames) >= 1
    on_disk = {f"frames/{q.name}" for q in images()}
    orphans = on_disk - set(d.frames["image"].dropna())
    # Rows flush every run-second (30 frames here): whatever the wall clock did, at most ~1 s of rows is lost.
    assert len(orphans) <= 32, len(orphans)
    s = json.loads(cli("analyze", ds, "--json", "--no-fit").out)
    listed = [q for q in s["skipped"] if "on disk without a table row" in q]
    if orphans:
        assert listed and listed[0].startswith(f"{len(orphans)} frame image(s)"), s["skipped"]
    else:
        assert not listed


# -- 5. an unknown device state code ------------------------------------------------------------------------------
@pytest.fixture
def newer_firmware(monkeypatch):
    """The in-process twin as a newer firmware: a state code (9) and a fault bit (0x40) this host does not know."""
    import dataclasses
    from rig.hardware import _messages
    original = _messages.Telemetry.from_payload.__func__

    def from_payload(cls, payload, t_host_s):
        tel = original(cls, payload, t_host_s)
        return dataclasses.replace(tel, state=9, faults=_messages.Fault(int(tel.faults) | 0x40))
    monkeypatch.setattr(_messages.Telemetry, "from_payload", classmethod(from_payload))


@pytest.mark.parametrize("command", ["status", "stop"])
def test_5_an_unknown_state_code_is_shown_as_its_number(newer_firmware, command):
    r = cli("actuator", command, "--port", "sim://", "--json")
    assert r.code == 0, r.err
    out = json.loads(r.out)
    assert out["state"] == "9"
    if command == "status":
        assert "0x40" in out["faults"]
    human = cli("actuator", command, "--port", "sim://")
    assert human.code == 0 and "9 at" in human.out, human


# -- 6. decompression bombs ---------------------------------------------------------------------------------------
def png_bomb(path: Path, side: int = 10000) -> Path:
    """A valid grey PNG of side x side (100 Mpx at 10000) that is ~100 kB on disk."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    z = zlib.compressobj(9)
    row = bytes(side + 1)
    idat = b"".join(z.compress(row) for _ in range(side)) + z.flush()
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0))
                     + chunk(b"IDAT", idat) + chunk(b"IEND", b""))
    return path


def test_6_image_headers_are_checked_before_decoding(tmp_path):
    import cv2
    from rig.errors import VisionError
    from rig._image_file import image_header_size, read_image_file
    bomb = png_bomb(tmp_path / "bomb.png")
    assert bomb.stat().st_size < 2_000_000 and image_header_size(bomb.read_bytes()[:64]) == ("PNG", 10000, 10000)
    img = np.zeros((48, 64, 3), np.uint8)
    for ext in (".png", ".jpg", ".bmp", ".ppm", ".tiff", ".webp"):
        ok, buf = cv2.imencode(ext, img)
        assert ok and image_header_size(buf.tobytes())[1:] == (64, 48), ext
    with pytest.raises(VisionError, match="pixel budget"):
        read_image_file(bomb)
    with pytest.raises(VisionError, match="far from the expected 1280x720"):
        read_image_file(bomb, max_pixels=10**9, expected_size=(1280, 720))


def test_6_a_bomb_is_refused_by_detect_calibrate_and_the_replay_camera(tmp_path, sample):
    bomb = png_bomb(tmp_path / "bomb.png")
    r = cli("detect", bomb, "--json")
    one_error_line(r, "none of the 1 image")
    assert "pixel budget" in json.loads(r.out)["images"][0]["error"]
    one_error_line(cli("detect", bomb, "--tune"), "pixel budget")
    folder = tmp_path / "views"
    folder.mkdir()
    shutil.copy(bomb, folder / "bomb.png")
    r = cli("calibrate", "--images", folder, "--pattern", "chessboard", "--size", "9x6", "--square", "25",
            "--out", tmp_path / "c.json")
    one_error_line(r, "0 usable view")
    assert "pixel budget" in r.err
    cal = ROOT / "calibration" / "sim-camera.json"
    one_error_line(cli("calibrate", "plane", "--image", bomb, "--intrinsics", cal, "--out", tmp_path / "p.json",
                       "--pattern", "chessboard", "--size", "9x6", "--square", "25"), "refused before decoding")
    from rig.hardware import MonotonicClock
    from rig.hardware._camera import ImageFolderCamera
    from rig.errors import VisionError
    with pytest.raises(VisionError, match="pixel budget"):
        ImageFolderCamera(str(folder / "*.png"), MonotonicClock()).read()
    # redetect: a frame swapped for a bomb is flagged and skipped, the rest analysed
    shutil.copy(bomb, sample / "frames" / "000002.png")
    s = json.loads(cli("analyze", sample, "--json", "--no-fit", "--redetect").out)
    assert any("1 frame(s) could not be analysed" in p and "refused before decoding" in p for p in s["skipped"])
    assert s["valid_frames"] == 5


# -- 7. tracebacks instead of one line ----------------------------------------------------------------------------
def test_7_a_deeply_nested_manifest_is_one_line(sample):
    (sample / "manifest.json").write_text("[" * 200_000 + "]" * 200_000)
    one_error_line(cli("analyze", sample, "--json"), "nested too deeply")


@pytest.mark.parametrize("args,words", [
    (["model", "optimize", "--seed", "-1"], ["--seed -1"]),
    (["sim", "render", "--out", "{tmp}/r", "--frames", "1", "--blur", "1e9"], ["blur_px"]),
    (["calibrate", "--images", "{tmp}", "--pattern", "chessboard", "--size", "100000x100000", "--square", "25",
      "--out", "{tmp}/c.json"], ["1 to 200"]),
    (["actuator", "status", "--port", "sim://?start_mm=nan"], ["finite"]),
    (["run", "--sim", "--fast", "--duration", "1", "--connect", "garbage", "--out", "{tmp}/ds"], ["not a Rerun"]),
])
def test_7_bad_values_are_one_line(tmp_path, args, words):
    one_error_line(cli(*[a.replace("{tmp}", str(tmp_path)) for a in args]), *words)
    assert not (tmp_path / "ds").exists()   # --connect garbage: checked before a dataset is started


def test_7_tiny_images_huge_calibrations_and_binary_references(tmp_path, sample):
    import cv2
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((2, 2, 3), np.uint8))
    one_error_line(cli("detect", tiny), "none of the 1")
    one_error_line(cli("detect", tiny, "--tune"), "too small")
    cal = json.loads((ROOT / "calibration" / "sim-camera.json").read_text())
    cal["image_size"] = [10**9, 10**9]
    (tmp_path / "huge.json").write_text(json.dumps(cal))
    one_error_line(cli("sim", "render", "--out", tmp_path / "r", "--frames", "1", "--calibration",
                       tmp_path / "huge.json"), "image_size")
    (tmp_path / "refs.csv").write_bytes(bytes(range(256)) * 8)
    view = sample / "frames" / "000000.png"
    one_error_line(cli("calibrate", "plane", "--image", view, "--intrinsics", ROOT / "calibration" / "sim-camera.json",
                       "--references", tmp_path / "refs.csv", "--out", tmp_path / "p.json"), "references")
    # redetect on a dataset with no calibration and a 2x2 frame: that frame is skipped and noted
    edit_manifest(sample, lambda m: m.update(calibration=None))
    cv2.imwrite(str(sample / "frames" / "000001.png"), np.zeros((2, 2, 3), np.uint8))
    r = cli("analyze", sample, "--json", "--no-fit", "--redetect")
    assert r.code == 0, r.err
    s = json.loads(r.out)
    assert any("could not be analysed" in p and "too small" in p for p in s["skipped"]), s["skipped"]


def test_7_a_viewer_that_cannot_start_is_said_before_the_run(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_SOCKET", raising=False)
    monkeypatch.setenv("PATH", f"{tmp_path}:{os.environ['PATH']}")
    (tmp_path / "rerun").write_text("#!/bin/sh\nexit 1\n")
    (tmp_path / "rerun").chmod(0o755)
    one_error_line(cli("run", "--sim", "--fast", "--duration", "1", "--spawn", "--out", tmp_path / "ds"),
                   "cannot --spawn", "no display")
    assert not (tmp_path / "ds").exists()


# -- 8. image paths outside the dataset ---------------------------------------------------------------------------
def test_8_redetect_never_follows_an_image_path_out_of_the_dataset(tmp_path, sample):
    import pandas as pd
    other = tmp_path / "other"
    shutil.copytree(sample, other)
    df = pd.read_parquet(sample / "tables" / "frames.parquet")
    df["image"] = [str(other / "frames" / Path(p).name) if i % 2 else f"../other/{p}"
                   for i, p in enumerate(df["image"])]
    df.to_parquet(sample / "tables" / "frames.parquet")
    shutil.rmtree(sample / "frames")
    (sample / "frames").mkdir()
    os.symlink(other / "frames" / "000000.png", sample / "frames" / "000000.png")
    df.loc[0, "image"] = "frames/000000.png"     # a symlink out of the dataset
    df.to_parquet(sample / "tables" / "frames.parquet")
    s = json.loads(cli("analyze", sample, "--json", "--no-fit", "--redetect").out)
    assert s["valid_frames"] == 0
    assert any("6 frame row(s) name an image outside the dataset" in p for p in s["skipped"]), s["skipped"]


# -- 9. a config log path over an existing file -------------------------------------------------------------------
def test_9_a_simavr_log_never_replaces_an_existing_file(tmp_path):
    victim = tmp_path / "precious.txt"
    victim.write_text("keep me")
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'schema = "rig.config"\nschema_version = 1\n[sim]\nactuator_url = "simavr://?log={victim}"\n')
    one_error_line(cli("run", "--sim", "--config", cfg, "--duration", "1", "--out", tmp_path / "ds"),
                   "exists", "log=")
    assert victim.read_text() == "keep me"
    one_error_line(cli("actuator", "status", "--port", f"simavr://?log={victim}"), "exists")
    assert victim.read_text() == "keep me"


# -- 10. a camera that gives no frame -----------------------------------------------------------------------------
def test_10_zero_frames_is_a_failed_run_with_the_reason(tmp_path):
    from rig.run import run_experiment
    from _run_helpers import small_config

    class NoFrames:
        live, source, image_size = False, "file:///tmp/notavideo.png", (1280, 720)

        def read(self):
            return None

        def close(self):
            pass

    def prepare(runner):
        runner.camera = NoFrames()
    res = run_experiment(small_config(), sim=True, fast=True, out_dir=tmp_path / "ds", duration_s=1.0,
                         prepare=prepare)
    assert res.status == "failed" and res.frames == 0 and "no frame recorded" in res.reason
    assert manifest_status(tmp_path / "ds") == "failed"
    (tmp_path / "notimage.png").write_text("not an image")
    one_error_line(cli("run", "--port", "sim://", "--camera", tmp_path / "notimage.png", "--calibration",
                       ROOT / "calibration" / "sim-camera.json", "--out", tmp_path / "ds2"), "not a PNG")


# -- 11. FIFOs in a dataset ---------------------------------------------------------------------------------------
def test_11_fifos_never_hang_the_reader(tmp_path, sample):
    fifo_ds = tmp_path / "fifo"
    shutil.copytree(sample, fifo_ds)
    (fifo_ds / "manifest.json").unlink()
    os.mkfifo(fifo_ds / "manifest.json")
    one_error_line(cli("analyze", fifo_ds, "--json"), "not a regular file")
    (sample / "frames" / "000003.png").unlink()
    os.mkfifo(sample / "frames" / "000003.png")
    (sample / "tables" / "events.parquet").unlink()
    os.mkfifo(sample / "tables" / "events.parquet")
    s = json.loads(cli("analyze", sample, "--json", "--no-fit", "--redetect").out)
    assert any("not a regular file" in p and "could not be analysed" in p for p in s["skipped"]), s["skipped"]
    assert any("events.parquet skipped: not a regular file" in p for p in s["skipped"])
    assert s["valid_frames"] == 5


# -- 12. minor ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_12_an_unreadable_or_empty_frames_table_is_an_error_not_complete(sample, damage):
    table = sample / "tables" / "frames.parquet"
    if damage == "truncate":
        table.write_bytes(table.read_bytes()[:100])
    elif damage == "garbage":
        table.write_bytes(os.urandom(5000))
    else:
        import pandas as pd
        pd.read_parquet(table).iloc[:0].to_parquet(table)
    one_error_line(cli("analyze", sample, "--json", "--no-fit"), "no frame rows to analyse")


@pytest.mark.parametrize("args,words", [
    (["actuator", "move", "--port", "sim://", "--to", "2", "--timeout", "nan"], ["--timeout nan"]),
    (["actuator", "move", "--port", "sim://", "--to", "2", "--timeout", "-1"], ["--timeout -1"]),
    (["calibrate", "board", "--pattern", "charuco", "--size", "9x6", "--square", "25", "--margin", "-50",
      "--out", "{tmp}/b.png"], ["--margin"]),
    (["model", "optimize", "--starts", "1000000000"], ["--yes", "min"]),
])
def test_12_bad_values_are_refused_before_anything_runs(tmp_path, args, words):
    one_error_line(cli(*[a.replace("{tmp}", str(tmp_path)) for a in args]), *words)
    assert not (tmp_path / "b.png").exists()


# -- 13. identity without a calibration ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def occluded(tmp_path_factory):
    """Rendered frames (and truth) with one marker hidden, per hidden set."""
    out = {}
    for hide in (("TIP",), ("J1",), ("J3", "TIP")):
        d = tmp_path_factory.mktemp("occ")
        args = ["sim", "render", "--out", d, "--frames", "6", "--distractors", "0"]
        for h in hide:
            args += ["--occlude", h]
        assert cli(*args).code == 0
        out[hide] = d
    return out


@pytest.mark.parametrize("hide", [("TIP",), ("J1",)])
def test_13_three_markers_the_chain_proves_are_named_without_a_calibration(occluded, hide):
    import pandas as pd
    d = occluded[hide]
    truth = pd.read_csv(d / "truth.csv")
    r = cli("detect", *sorted((d / "frames").glob("*.png")), "--json")
    assert r.code == 0, r.err
    images = json.loads(r.out)["images"]
    for e, (_, t) in zip(images, truth.iterrows()):
        named = {m["name"]: (m["x"], m["y"]) for m in e["markers"]}
        assert set(named) == {"J1", "J2", "J3", "TIP"} - set(hide), e
        for n, (x, y) in named.items():
            assert abs(x - t[f"{n}_x"]) < 2 and abs(y - t[f"{n}_y"]) < 2


def test_13_what_the_chain_does_not_prove_stays_unnamed(occluded):
    d = occluded[("J3", "TIP")]
    images = json.loads(cli("detect", *sorted((d / "frames").glob("*.png")), "--json").out)["images"]
    assert all(not e["markers"] and "unanchored_chain" in e["flags"] for e in images)
    # Two triples that both fit: refused (unit level).
    from rig.vision._identify import proven_chain
    a = np.array([[0, 0], [44, 0], [71, 0]], float)
    assert set(proven_chain(a, (44, 27, 20), 0.12 * np.array([44, 27, 20]), None)) == {"J1", "J2", "J3"}
    two = np.vstack([a, a + [0, 100]])
    assert proven_chain(two, (44, 27, 20), 0.12 * np.array([44, 27, 20]), None) == {}


# -- a fresh round: tests/hostile.py ------------------------------------------------------------------------------
def test_a_seeded_hostile_round_finds_no_traceback_hang_or_silently_wrong_result():
    """The generator of issue 14's round, bounded: ~25 s of cases plus one signalled run (seed printed); the
    suite's 5 min budget on two cores leaves it that much (`python tests/hostile.py` runs longer rounds).

    CI runs fixed seeds (each once found a defect, now fixed), so a submission's CI does not depend on a draw;
    `RIG_HOSTILE_SEED=random` (or `python tests/hostile.py`) explores a fresh one."""
    import random
    chosen = os.environ.get("RIG_HOSTILE_SEED", "938381282")
    seed = random.SystemRandom().randrange(2**31) if chosen == "random" else int(chosen)
    r = subprocess.run([sys.executable, str(ROOT / "tests" / "hostile.py"), "--seed", str(seed), "--budget", "25"],
                       capture_output=True, text=True, timeout=400, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    print(r.stdout)
    assert f"seed {seed}" in r.stdout
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
    import re
    m = re.search(r"(\d+) cases in", r.stdout)
    ran = int(m.group(1)) if m else 0
    assert ran >= 3, r.stdout   # the signalled run and at least a couple of in-process cases
