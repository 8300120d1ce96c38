"""Rerun 0.41 logging of a run: camera (Pinhole + pose), images, markers, measured and model linkage in pixels
and in mm, angles, errors, actuator, events. ``recording.rrd`` (this module, live) and ``replay.rrd``
(rig.analysis._report) share one entity tree and one unit convention, :data:`ENTITIES`:

* 3D, the plane (model) frame in mm: the root. ``rig/camera`` carries the camera pose in it (``Transform3D`` from
  the plane calibration) and the intrinsics (``Pinhole``, from the calibration's K and image size), so the 3D
  view shows the camera, its image and the linkage (``rig/linkage/measured``, ``rig/linkage/model``; z = 0) in mm.
* 2D, the camera image in pixels (distorted, as captured): everything under ``rig/camera`` (``image``,
  ``markers``, ``linkage``, ``model_linkage``).
* Time series: ``rig/angles``, ``rig/errors`` (deg), ``rig/actuator`` (mm, PWM duty); text: ``rig/events`` (one JSON
  object a line), ``rig/info`` (JSON).

Timelines: ``frame`` (sequence, the dataset's frame number), ``time`` (s since run start, the run's one clock, the
dataset's ``t_s``), ``device_time`` (telemetry only: the actuator's own clock); Rerun adds ``log_time`` (host wall
clock when the SDK logged the row: not experiment time, meaningless in ``--fast`` runs and replays).
Sinks: a file (the dataset's ``recording.rrd``), optionally a live viewer (``spawn``: started bound to 127.0.0.1,
or ``connect_url``). Images: every ``image_every``-th frame (default every frame); a camera's own JPEG bytes
(``CameraFrame.encoded``, fourcc MJPG) go in as they are, raw frames are JPEG-encoded in a worker thread (~3 ms at
720p), never on the acquisition thread. Everything else (markers, linkages, angles, errors, telemetry) is buffered
and sent as columns (``send_columns``): each entity's buffer every ~``SEND_EVERY`` (30) frames in one call instead
of one call per frame (each call costs ~0.1-0.5 ms on a busy 2-core machine), at most one entity a frame, so no
frame carries them all at once; a live viewer sees those up to about half a second late.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from rig._jsonable import json_text, jsonable
from rig.data._writer import event_detail

MARKER_COLORS = {"J1": (255, 80, 80), "J2": (80, 220, 80), "J3": (80, 160, 255), "TIP": (255, 200, 0)}
MEASURED_COLOR = (0, 255, 255)
MODEL_COLOR = (255, 0, 255)


#: The one entity tree of recording.rrd and replay.rrd: path -> (archetype, unit / frame, what it is).
ENTITIES: dict[str, tuple[str, str, str]] = {
    "rig/info": ("TextDocument", "JSON", "the run (uid, design, sources, calibration source)"),
    "rig/camera": ("Transform3D + Pinhole", "mm, plane frame → camera (OpenCV RDF)",
                   "the camera's pose in the plane frame (plane calibration) and its intrinsics (K, image size)"),
    "rig/camera/image": ("EncodedImage (JPEG)", "px", "the camera frame (the camera's own JPEG, or encoded)"),
    "rig/camera/markers": ("Points2D", "px, distorted image", "detected markers, labelled J1, J2, J3, TIP"),
    "rig/camera/linkage": ("LineStrips2D", "px, distorted image", "measured J1-J2-J3-TIP"),
    "rig/camera/model_linkage": ("LineStrips2D", "px, distorted image",
                                 "the model at the measured θ1 (J1-J2-J3-TIP and both couplers), reprojected"),
    "rig/linkage/measured": ("LineStrips3D", "mm, plane frame (z = 0)", "measured J1-J2-J3-TIP on the plane"),
    "rig/linkage/model": ("LineStrips3D", "mm, plane frame (z = 0)", "the model at the measured θ1, with couplers"),
    "rig/angles/theta{1,2,3}/{measured,model}": ("Scalars", "deg", "joint angles, flexion positive"),
    "rig/errors/theta{1,2,3}": ("Scalars", "deg", "measured − model"),
    "rig/actuator/{position,target}": ("Scalars", "mm", "telemetry (time and device_time timelines)"),
    "rig/actuator/output": ("Scalars", "PWM duty, signed", "telemetry"),
    "rig/actuator/{stroke_at_frame,commanded}": ("Scalars", "mm", "the stroke at each frame time; the command"),
    "rig/events": ("TextLog", "JSON", "one JSON object a line: kind, message and the event's fields (recording)"),
    "rig/analysis/summary": ("TextDocument", "JSON", "the analysis summary (replay only)"),
}

CAMERA = "rig/camera"
IMAGE = "rig/camera/image"
MARKERS = "rig/camera/markers"
LINKAGE_PX = "rig/camera/linkage"
MODEL_PX = "rig/camera/model_linkage"
LINKAGE_MM = "rig/linkage/measured"
MODEL_MM = "rig/linkage/model"


def blueprint() -> rrb.Blueprint:
    """Camera image with overlays and the 3D scene (camera and linkage in mm) on the left; angles, errors,
    actuator and events stacked on the right. Shared by recording.rrd and replay.rrd."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="camera (px)", origin=CAMERA),
                rrb.Spatial3DView(name="plane frame (mm)", origin="/", contents=["rig/camera/**", "rig/linkage/**"]),
                row_shares=[3, 2],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="joint angles (deg)", origin="rig/angles"),
                rrb.TimeSeriesView(name="measured − model (deg)", origin="rig/errors"),
                rrb.TimeSeriesView(name="actuator (mm)", origin="rig/actuator"),
                rrb.TextLogView(name="events", origin="rig/events"),
                row_shares=[3, 2, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def log_camera(rec: rr.RecordingStream, calibration) -> bool:
    """Static: the camera's intrinsics (Pinhole) and, with a plane calibration, its pose in the plane frame
    (Transform3D, mm). Returns False (nothing logged) without a calibration."""
    if calibration is None:
        return False
    K = np.asarray(calibration.camera_matrix, float)
    w, h = (int(v) for v in calibration.image_size)
    plane = getattr(calibration, "plane", None)
    distance = None
    if plane is not None:
        R = plane.R                                   # X_cam = R · X_plane + t (solvePnP)
        t = np.asarray(plane.tvec, float).reshape(3)
        rec.log(CAMERA, rr.Transform3D(translation=-R.T @ t, mat3x3=R.T,
                                       relation=rr.TransformRelation.ParentFromChild), static=True)
        distance = float(np.linalg.norm(t))
    rec.log(CAMERA, rr.Pinhole(image_from_camera=K, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF,
                               image_plane_distance=distance), static=True)
    return True


SEND_EVERY = 30     # rows (frames; telemetry: samples, 50 Hz) an entity buffers before they are sent as columns


def _strips_column(strips: list[np.ndarray], batch) -> pa.Array:
    """Line strips (each (N, 2) or (N, 3) float32) as one Arrow list array of ``batch``'s type: what the SDK builds
    strip by strip (~15 µs each, 120 strips a flush), in one concatenation."""
    dim = 3 if batch is rr.components.LineStrip3DBatch else 2
    lengths = np.fromiter((len(s) for s in strips), np.int32, len(strips))
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    flat = np.concatenate(strips).astype(np.float32).reshape(-1) if strips else np.zeros(0, np.float32)
    points = pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), dim)
    return pa.ListArray.from_arrays(pa.array(offsets), points).cast(batch._ARROW_DATATYPE)


def duration_column(timeline: str, seconds) -> rr.TimeColumn:
    """A duration time column from seconds, rounded to the nanosecond as ``set_time(duration=...)`` does: the SDK
    converts a list element by element (~1 µs each) and truncates a float array, so it gets nanoseconds."""
    ns = np.rint(np.asarray(seconds, np.float64) * 1e9).astype(np.int64)
    return rr.TimeColumn(timeline, duration=ns.astype("timedelta64[ns]"))


def strips_3d(strips_mm) -> list[np.ndarray]:
    """Plane-frame (x, y) mm strips → 3D strips at z = 0."""
    out = []
    for s in strips_mm:
        a = np.asarray(s, dtype=np.float32).reshape(-1, 2)
        out.append(np.column_stack([a, np.zeros(len(a), np.float32)]))
    return out


VIEWER_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


def check_viewer_url(url: str) -> str:
    """A --connect URL the Rerun SDK accepts (checked before a dataset is started), or a ConfigError."""
    from rig.errors import ConfigError
    if not str(url).startswith(VIEWER_SCHEMES) or len(str(url)) <= len("rerun://"):
        raise ConfigError(f"--connect {url!r} is not a Rerun viewer URL; expected "
                          f"{' | '.join(s + '...' for s in VIEWER_SCHEMES)} (e.g. rerun+http://127.0.0.1:9876/proxy)")
    return url


def check_spawn() -> str:
    """The `rerun` executable, if a viewer can start here (checked before a dataset is started); else why not.

    Without a display the viewer listens for a moment, then exits: the run would wait on a dead viewer and report
    only a flush timeout."""
    import os

    from rig.errors import DeviceUnavailable
    exe = shutil.which("rerun")
    if exe is None:
        raise DeviceUnavailable("cannot --spawn: the `rerun` viewer executable is not on PATH (pip install rerun-sdk)")
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or os.environ.get("WAYLAND_SOCKET")):
        raise DeviceUnavailable("cannot --spawn a Rerun viewer: no display here (DISPLAY and WAYLAND_DISPLAY are "
                                "unset); run a viewer elsewhere and --connect to it, or open recording.rrd later")
    return exe


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RunLog:
    """One Rerun recording of a run."""

    def __init__(self, *, path: str | Path | None = None, spawn: bool = False, connect_url: str | None = None,
                 recording_id: str | None = None, image_every: int = 1, jpeg_quality: int | None = 80,
                 max_image_backlog: int = 30, skip_when_behind: bool = False) -> None:
        self.rec = rr.RecordingStream("rig", recording_id=recording_id, send_properties=False)
        self.image_every = max(0, int(image_every))
        self.jpeg_quality = jpeg_quality
        self._viewer: subprocess.Popen | None = None
        sinks = []
        if path is not None:
            sinks.append(rr.FileSink(str(path)))
        if spawn:
            connect_url = self._spawn_viewer()
        if connect_url:
            try:
                sinks.append(rr.GrpcSink(check_viewer_url(connect_url)))
            except RuntimeError as exc:   # the SDK's own check, in its words
                from rig.errors import ConfigError
                raise ConfigError(f"--connect {connect_url!r}: {exc}") from None
        if sinks:
            self.rec.set_sinks(*sinks, default_blueprint=blueprint())
        self._images = 0
        self.images_logged = 0
        # Images waiting for the encoder thread. When it falls this far behind: a real-time run skips the image
        # (counted in images_skipped: the acquisition loop never waits for Rerun), a --fast run waits.
        self.max_image_backlog = max(1, int(max_image_backlog))
        self.skip_when_behind = bool(skip_when_behind)
        self.images_skipped = 0
        self._image_pool: ThreadPoolExecutor | None = None
        self._image_jobs: deque = deque()
        self._frame_nr, self._t_s = 0, 0.0
        self._series: dict[str, tuple[list, list, list]] = {}       # path -> frame numbers, times, values
        self._telemetry: tuple[list, list, list, list, list] = ([], [], [], [], [])
        # path -> {"frames", "times", "items" (per frame: list of (position|strip, label, color))}
        self._shapes: dict[str, dict] = {}

    def _spawn_viewer(self) -> str:
        exe = check_spawn()
        port = _free_port()
        self._viewer = subprocess.Popen([exe, "--bind", "127.0.0.1", "--port", str(port)],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        return f"rerun+http://127.0.0.1:{port}/proxy"

    # -- static ----------------------------------------------------------------------------------------------
    def log_static(self, *, run_info: dict, calibration=None) -> None:
        """The run's description (JSON at ``rig/info``), the series styles, and the camera (Pinhole + pose)."""
        self.rec.log("rig/info", rr.TextDocument(json.dumps(jsonable(run_info), indent=2, default=str),
                                                 media_type=rr.MediaType.TEXT), static=True)
        log_camera(self.rec, calibration)
        for j, color in zip((1, 2, 3), ((255, 80, 80), (80, 220, 80), (80, 160, 255))):
            self.rec.log(f"rig/angles/theta{j}/measured", rr.SeriesLines(colors=[color], names=[f"θ{j} measured"]), static=True)
            self.rec.log(f"rig/angles/theta{j}/model", rr.SeriesLines(colors=[[c // 2 for c in color]], names=[f"θ{j} model"]), static=True)
            self.rec.log(f"rig/errors/theta{j}", rr.SeriesLines(colors=[color], names=[f"θ{j} error"]), static=True)

    # -- per frame -------------------------------------------------------------------------------------------
    def set_frame(self, frame_nr: int, t_s: float) -> None:
        self._frame_nr, self._t_s = int(frame_nr), float(t_s)
        self.rec.set_time("frame", sequence=self._frame_nr)
        self.rec.set_time("time", duration=self._t_s)
        self._send_next()

    def log_image(self, image: np.ndarray, encoded: bytes | None = None) -> bool:
        """The camera frame, every ``image_every``-th call; True if this one was logged. ``encoded``: the camera's
        own JPEG bytes (MJPG), logged as they are; else the BGR ``image`` is JPEG-encoded in a worker thread."""
        due = self.image_every > 0 and self._images % self.image_every == 0
        self._images += 1
        if not due:
            return False
        if encoded is None and not self.jpeg_quality:
            self.rec.log(IMAGE, rr.Image(image, color_model="BGR"))
            self.images_logged += 1
            return True
        # sent by a worker thread, with explicit times (timelines are per thread), in frame order
        if self._image_pool is None:
            self._image_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rig-rerun-images")
        while self._image_jobs and self._image_jobs[0].done():
            self._image_jobs.popleft().result()
        if len(self._image_jobs) >= self.max_image_backlog:
            if self.skip_when_behind:
                self.images_skipped += 1
                return False
            self._image_jobs.popleft().result()
        self._image_jobs.append(self._image_pool.submit(self._send_jpeg, None if encoded is not None else image,
                                                        encoded, self._frame_nr, self._t_s))
        self.images_logged += 1
        return True

    def _send_jpeg(self, image: np.ndarray | None, jpeg: bytes | None, frame_nr: int, t_s: float) -> None:
        if jpeg is None:
            import cv2
            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(self.jpeg_quality)])
            if not ok:
                return
            jpeg = buf.tobytes()
        self.rec.send_columns(IMAGE, indexes=[rr.TimeColumn("frame", sequence=[frame_nr]),
                                              rr.TimeColumn("time", duration=[t_s])],
                              columns=rr.EncodedImage.columns(blob=[bytes(jpeg)], media_type=["image/jpeg"]))

    def _add_shapes(self, path: str, kind: str, items: list) -> None:
        buf = self._shapes.setdefault(path, {"kind": kind, "frames": [], "times": [], "items": []})
        buf["frames"].append(self._frame_nr)
        buf["times"].append(self._t_s)
        buf["items"].append(items)

    def log_markers(self, markers_px: dict[str, tuple[float, float]]) -> None:
        """Detected markers of the current frame (buffered), labelled and coloured by name."""
        self._add_shapes("rig/camera/markers", "points",
                         [(markers_px[n], n, MARKER_COLORS[n]) for n in MARKER_COLORS if n in markers_px])

    def log_linkage(self, path: str, strips: list[np.ndarray], color) -> None:
        """Line strips of the current frame (buffered): pixels (N, 2) under ``rig/camera``, plane-frame mm under
        ``rig/linkage`` (given as (x, y), drawn at z = 0). Non-finite strips are left out."""
        strips = [np.asarray(s, dtype=np.float32) for s in strips if s is not None and len(s) >= 2
                  and np.all(np.isfinite(s))]
        if path.startswith("rig/linkage"):
            self._add_shapes(path, "strips3d", [(st, None, color) for st in strips_3d(strips)])
        else:
            self._add_shapes(path, "strips", [(st, None, color) for st in strips])

    def log_scalar(self, path: str, value: float | None) -> None:
        """A value of a time series at the current frame (buffered; see the module docstring)."""
        if value is not None and np.isfinite(value):
            frames, times, values = self._series.setdefault(path, ([], [], []))
            frames.append(self._frame_nr)
            times.append(self._t_s)
            values.append(float(value))

    def flush_series(self) -> None:
        """Send everything buffered (markers, linkages, series, telemetry) as columns."""
        for _, key in self._buffered():
            self._send(key)

    def _buffered(self) -> list[tuple[int, tuple[str, str]]]:
        """(rows buffered, entity) of every entity with rows to send."""
        return ([(len(values), ("series", p)) for p, (_, _, values) in self._series.items() if values]
                + [(len(buf["frames"]), ("shapes", p)) for p, buf in self._shapes.items() if buf["frames"]]
                + ([(len(self._telemetry[0]), ("telemetry", ""))] if self._telemetry[0] else []))

    def _send_next(self) -> None:
        """At most one entity's columns a frame: the fullest, once it holds ``SEND_EVERY`` frames. Each entity goes
        out every ~30 frames in one call, the entities at different frames (they fall out of step by themselves),
        so no frame carries the whole flush (8-15 ms of CPU at once when all were sent every 30th frame)."""
        n, key = max(self._buffered(), default=(0, None))
        if n >= SEND_EVERY:
            self._send(key)

    def _send(self, key: tuple[str, str]) -> None:
        kind, path = key
        if kind == "series":
            frames, times, values = self._series[path]
            if values:
                self.rec.send_columns(path, indexes=[rr.TimeColumn("frame", sequence=frames),
                                                     duration_column("time", times)],
                                      columns=rr.Scalars.columns(scalars=values))
                frames.clear(), times.clear(), values.clear()
        elif kind == "shapes":
            buf = self._shapes[path]
            if not buf["frames"]:
                return
            lengths = [len(items) for items in buf["items"]]
            flat = [it for items in buf["items"] for it in items]
            colors = np.array([c for _, _, c in flat], np.uint8).reshape(-1, 3)
            if buf["kind"] == "points":
                cols = rr.Points2D.columns(positions=np.array([p for p, _, _ in flat], np.float32).reshape(-1, 2),
                                           labels=[lab for _, lab, _ in flat], colors=colors,
                                           radii=np.full(len(flat), 4.0, np.float32))
            elif buf["kind"] == "strips3d":
                cols = rr.LineStrips3D.columns(strips=_strips_column([st for st, _, _ in flat],
                                                                     rr.components.LineStrip3DBatch), colors=colors)
            else:
                cols = rr.LineStrips2D.columns(strips=_strips_column([st for st, _, _ in flat],
                                                                     rr.components.LineStrip2DBatch), colors=colors,
                                               radii=np.full(len(flat), 1.5, np.float32))
            self.rec.send_columns(path, indexes=[rr.TimeColumn("frame", sequence=buf["frames"]),
                                                 duration_column("time", buf["times"])],
                                  columns=cols.partition(lengths))
            buf["frames"], buf["times"], buf["items"] = [], [], []
        else:
            t, dev, pos, tgt, out = self._telemetry
            if t:
                idx = [duration_column("time", t), duration_column("device_time", dev)]
                for name, values in (("rig/actuator/position", pos), ("rig/actuator/target", tgt),
                                     ("rig/actuator/output", out)):
                    self.rec.send_columns(name, indexes=idx, columns=rr.Scalars.columns(scalars=values))
                for lst in self._telemetry:
                    lst.clear()

    # -- telemetry and events ----------------------------------------------------------------------------------
    def log_telemetry(self, t_s: float, device_t_s: float, position_mm: float, target_mm: float, output: float) -> None:
        """One telemetry sample on the ``time`` and ``device_time`` timelines (not on ``frame``); buffered."""
        for lst, v in zip(self._telemetry, (t_s, device_t_s, position_mm, target_mm, output)):
            lst.append(float(v))

    def log_event(self, t_s: float, kind: str, detail: str | dict = "", level: str = "INFO") -> None:
        """One event as one JSON object: {"kind", "message", ...the event's fields} (the dataset's detail + kind)."""
        self.rec.set_time("time", duration=float(t_s))
        self.rec.log("rig/events", rr.TextLog(json_text({"kind": kind, **event_detail(detail)}), level=level))

    def close(self, hurry: bool = False) -> None:
        """Send what is buffered and close the sinks; ``hurry`` (a second signal) drops what is still queued."""
        try:
            if self._image_pool is not None:
                self._image_pool.shutdown(wait=not hurry, cancel_futures=hurry)
            if not hurry:
                self.flush_series()
            dead = self._viewer is not None and self._viewer.poll() is not None
            self.rec.flush(timeout_sec=0.5 if hurry or dead else 60.0)   # a loaded machine writes slowly
            if dead:
                raise RuntimeError(f"the spawned Rerun viewer exited (code {self._viewer.returncode}) and got no "
                                   "data; recording.rrd has everything")
        finally:
            # dropped here, not at garbage collection: its __del__ flushes, and a signal landing there (after the
            # run's own handlers are gone) would print a traceback from inside it
            rec, self.rec = self.rec, None
            rec.disconnect()
            del rec
