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
(``CameraFrame.encoded``, fourcc MJPG) go in as they are, raw frames are JPEG-encoded (~3 ms at 720p), never on
the acquisition thread. The loop only files each frame's image, markers, linkages and values (and the telemetry);
every :data:`FLUSH_EVERY` frames one sender thread sends them as two Arrow record batches (one on the frame
timelines, one for the telemetry), built here column by column with the SDK's component types and metadata
(``send_record_batch``). Each SDK call costs ~0.2-0.6 ms of CPU whatever it carries: one an entity and a frame had
cost ~1 ms a frame, the batches ~0.3 ms. A live viewer sees a frame about half a second late.
"""

from __future__ import annotations

import functools
import json
import math
import shutil
import socket
import subprocess
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from rig._jsonable import json_text, jsonable
from rig.data._writer import event_detail
from rig.model import forward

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


#: Frames a batch holds: every FLUSH_EVERY frames the loop hands their rows (image, markers, linkages, series) and
#: the telemetry since the last batch to the sender thread, which sends them as one record batch each. The live
#: viewer sees a frame about FLUSH_EVERY / fps late (0.5 s at 60 fps).
FLUSH_EVERY = 30


def _strips_column(strips: list[np.ndarray], batch) -> pa.Array:
    """Line strips (each (N, 2) or (N, 3) float32) as one Arrow list array of ``batch``'s type: what the SDK builds
    strip by strip (~15 µs each), in one concatenation, built directly in that type."""
    dim = 3 if batch is rr.components.LineStrip3DBatch else 2
    lengths = np.fromiter((len(s) for s in strips), np.int32, len(strips))
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    flat = np.concatenate(strips).astype(np.float32).reshape(-1) if strips else np.zeros(0, np.float32)
    outer = batch._ARROW_DATATYPE
    points = pa.FixedSizeListArray.from_arrays(pa.array(flat), type=outer.value_type)
    return pa.ListArray.from_arrays(pa.array(offsets), points, type=outer)


def duration_column(timeline: str, seconds) -> rr.TimeColumn:
    """A duration time column from seconds, rounded to the nanosecond as ``set_time(duration=...)`` does: the SDK
    converts a list element by element (~1 µs each) and truncates a float array, so it gets nanoseconds."""
    return rr.TimeColumn(timeline, duration=_nanoseconds(seconds).astype("timedelta64[ns]"))


def _nanoseconds(seconds) -> np.ndarray:
    return np.rint(np.asarray(seconds, np.float64) * 1e9).astype(np.int64)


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


_INDEX = {b"rerun:kind": b"index"}
_SERIES, _POINTS, _STRIPS_2D, _STRIPS_3D, _IMAGE, _MODEL = "series", "points", "strips", "strips3d", "image", "model"
_MODEL_POINTS = ("J1", "J2", "J3", "TIP", "C1A", "C1B", "C2A", "C2B")


def _strip_items(kind: str, strips: list, color) -> list:
    """Finite strips of two points or more, as float32 (x, y) (or at z = 0 for the plane frame), with ``color``."""
    strips = [np.asarray(s, dtype=np.float32) for s in strips if s is not None and len(s) >= 2
              and np.all(np.isfinite(s))]
    return [(st, None, color) for st in (strips_3d(strips) if kind == _STRIPS_3D else strips)]


def _rgba(colors) -> pa.Array:
    """Colors (N, 3) uint8 as Rerun's packed 0xRRGGBBAA (opaque), as the SDK packs them."""
    c = np.asarray(colors, np.uint32).reshape(-1, 3)
    return pa.array((c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | 0xFF, pa.uint32())


_COMPONENTS = {   # kind -> (archetype, its components logged: (field, component type)), as the SDK names them
    _SERIES: ("Scalars", (("scalars", "Scalar"),)),
    _IMAGE: ("EncodedImage", (("blob", "Blob"), ("media_type", "MediaType"))),
    _POINTS: ("Points2D", (("positions", "Position2D"), ("radii", "Radius"), ("colors", "Color"), ("labels", "Text"))),
    _STRIPS_2D: ("LineStrips2D", (("strips", "LineStrip2D"), ("radii", "Radius"), ("colors", "Color"))),
    _STRIPS_3D: ("LineStrips3D", (("strips", "LineStrip3D"), ("colors", "Color"))),
}


def _values(kind: str, items: list) -> tuple[dict[str, pa.Array], list[int]]:
    """The component values of the logged items (one per row with data: a value, a JPEG, or a list of shapes),
    all rows' values in one array per component, and how many each row holds."""
    if kind == _SERIES:
        return {"scalars": pa.array(np.asarray(items, np.float64))}, [1] * len(items)
    if kind == _IMAGE:
        sizes = np.fromiter((len(b) for b in items), np.int64, len(items))
        offsets = pa.array(np.concatenate([[0], np.cumsum(sizes)]).astype(np.int32))
        joined = b"".join(items)
        data = pa.Array.from_buffers(pa.uint8(), len(joined), [None, pa.py_buffer(joined)])   # no copy
        blob = pa.ListArray.from_arrays(offsets, data, type=pa.list_(pa.field("item", pa.uint8(), nullable=False)))
        return {"blob": blob, "media_type": pa.array(["image/jpeg"] * len(items), pa.string())}, [1] * len(items)
    flat = [it for row in items for it in row]
    out = {"colors": _rgba([c for _, _, c in flat])}
    if kind == _POINTS:
        xy = pa.array(np.array([p for p, _, _ in flat], np.float32).reshape(-1))
        out.update(positions=pa.FixedSizeListArray.from_arrays(xy, type=pa.list_(pa.field("item", pa.float32(),
                                                                                          nullable=False), 2)),
                   radii=pa.array(np.full(len(flat), 4.0, np.float32)), labels=pa.array([lab for _, lab, _ in flat],
                                                                                          pa.string()))
    else:
        batch = rr.components.LineStrip3DBatch if kind == _STRIPS_3D else rr.components.LineStrip2DBatch
        out["strips"] = _strips_column([st for st, _, _ in flat], batch)
        if kind == _STRIPS_2D:
            out["radii"] = pa.array(np.full(len(flat), 1.5, np.float32))
    return out, [len(row) for row in items]


def _component_fields(path: str, kind: str, rows: list) -> list[tuple[pa.Field, pa.Array]]:
    """One entity's component columns over a batch's rows (an item or None per row: None is no data in that row):
    the Arrow columns ``send_columns`` makes of the archetype's ``columns()`` (a test compares them), in one list a
    row."""
    have = [k for k, item in enumerate(rows) if item is not None]
    if not have:
        return []
    values, lengths = _values(kind, [rows[k] for k in have])
    mask = None
    if len(have) == len(rows) and kind in (_SERIES, _IMAGE):      # one value a row, in every row
        offsets = _unit_offsets(len(rows))
    else:
        sizes = np.zeros(len(rows), np.int32)
        sizes[have] = lengths
        offsets = pa.array(np.concatenate([[0], np.cumsum(sizes)]).astype(np.int32))
    if len(have) < len(rows):    # an empty list (no shapes in that row) is data; only rows without an item are null
        missing = np.ones(len(rows), bool)
        missing[have] = False
        mask = pa.array(missing)
    out = []
    for field, name in _component_names(kind):
        arr = pa.ListArray.from_arrays(offsets, values[field], mask=mask)
        out.append((_field(path, kind, name, arr.type), arr))
    return out


@functools.lru_cache(maxsize=64)
def _unit_offsets(n: int) -> pa.Array:
    return pa.array(np.arange(n + 1, dtype=np.int32))


@functools.lru_cache(maxsize=None)
def _component_names(kind: str) -> tuple[tuple[str, str], ...]:
    archetype, components = _COMPONENTS[kind]
    return tuple((field, f"{archetype}:{field}") for field, _ in components)


@functools.lru_cache(maxsize=None)
def _field(path: str, kind: str, component: str, type_: pa.DataType) -> pa.Field:
    """The record batch's column of one entity's component, with the Rerun metadata that names them."""
    archetype, components = _COMPONENTS[kind]
    ctype = dict((f"{archetype}:{f}", t) for f, t in components)[component]
    meta = {b"rerun:kind": b"data", b"rerun:entity_path": path.encode(),
            b"rerun:archetype": f"rerun.archetypes.{archetype}".encode(), b"rerun:component": component.encode(),
            b"rerun:component_type": f"rerun.components.{ctype}".encode()}
    return pa.field(f"/{path}:{component}", type_, metadata=meta)


def _record_batch(indexes: list[tuple[str, pa.Array]], components: list[tuple[pa.Field, pa.Array]]) -> pa.RecordBatch:
    fields = [pa.field(name, arr.type, metadata={**_INDEX, b"rerun:index_name": name.encode()})
              for name, arr in indexes] + [f for f, _ in components]
    return pa.RecordBatch.from_arrays([arr for _, arr in indexes] + [a for _, a in components],
                                      schema=pa.schema(fields))


def _duration_ns(seconds) -> pa.Array:
    """A duration(ns) index column from seconds, rounded to the ns as ``set_time(duration=...)`` does."""
    return pa.array(_nanoseconds(seconds), pa.duration("ns"))


class RunLog:
    """One Rerun recording of a run.

    Per frame the loop only files what it logs (``set_frame`` starts a frame's row; ``log_image``, ``log_markers``,
    ``log_linkage``, ``log_scalar`` fill it; ``log_telemetry`` adds a sample). Every :data:`FLUSH_EVERY` frames the
    rows and the telemetry go to one sender thread, which encodes raw images and sends all of them as two record
    batches (frame-indexed, and telemetry on its own timelines): each SDK call costs ~0.2-0.6 ms whatever it
    carries, so one call a batch instead of one an entity and a frame. ``sender_cpu_s``: that thread's CPU, a
    frame (each batch's share, for rig's CPU figure).
    """

    def __init__(self, *, path: str | Path | None = None, spawn: bool = False, connect_url: str | None = None,
                 recording_id: str | None = None, image_every: int = 1, jpeg_quality: int = 80,
                 max_image_backlog: int = 3 * FLUSH_EVERY, skip_when_behind: bool = False) -> None:
        self.rec = rr.RecordingStream("rig", recording_id=recording_id, send_properties=False)
        self.image_every = max(0, int(image_every))
        self.jpeg_quality = int(jpeg_quality)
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
        # Images not sent yet. When the sender falls this far behind: a real-time run leaves the image out (counted
        # in images_skipped: the acquisition loop never waits for Rerun), a --fast run waits.
        self.max_image_backlog = max(1, int(max_image_backlog))
        self.skip_when_behind = bool(skip_when_behind)
        self.images_skipped = 0
        self._pool: ThreadPoolExecutor | None = None
        self._jobs: deque = deque()          # (future, images in it), oldest first
        self._frame_nr, self._t_s = 0, 0.0
        self._rows: list[tuple[int, float, dict]] = []      # this batch: (frame, time, {path: (kind, item)})
        self._row: dict | None = None
        self._row_images = 0
        self._telemetry: tuple[list, list, list, list, list] = ([], [], [], [], [])
        self.sender_cpu_s: dict[int, float] = {}            # frame -> its share of the sender thread's CPU

    def _spawn_viewer(self) -> str:
        exe = check_spawn()
        port = _free_port()
        self._viewer = subprocess.Popen([exe, "--bind", "127.0.0.1", "--port", str(port)],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        return f"rerun+http://127.0.0.1:{port}/proxy"

    # -- static ----------------------------------------------------------------------------------------------
    def log_static(self, *, run_info: dict, calibration=None, design=None) -> None:
        """The run's description (JSON at ``rig/info``), the series styles, and the camera (Pinhole + pose);
        ``design`` and a plane ``calibration``: what :meth:`log_model` draws the model with."""
        self._calibration, self._design = calibration, design
        self.rec.log("rig/info", rr.TextDocument(json.dumps(jsonable(run_info), indent=2, default=str),
                                                 media_type=rr.MediaType.TEXT), static=True)
        log_camera(self.rec, calibration)
        for j, color in zip((1, 2, 3), ((255, 80, 80), (80, 220, 80), (80, 160, 255))):
            self.rec.log(f"rig/angles/theta{j}/measured", rr.SeriesLines(colors=[color], names=[f"θ{j} measured"]), static=True)
            self.rec.log(f"rig/angles/theta{j}/model", rr.SeriesLines(colors=[[c // 2 for c in color]], names=[f"θ{j} model"]), static=True)
            self.rec.log(f"rig/errors/theta{j}", rr.SeriesLines(colors=[color], names=[f"θ{j} error"]), static=True)

    # -- per frame -------------------------------------------------------------------------------------------
    def set_frame(self, frame_nr: int, t_s: float) -> None:
        """Start the row of frame ``frame_nr`` at ``t_s`` (s); every FLUSH_EVERY rows go to the sender first."""
        if len(self._rows) >= FLUSH_EVERY:
            self._flush()
        self._frame_nr, self._t_s = int(frame_nr), float(t_s)
        self._row = {}
        self._rows.append((self._frame_nr, self._t_s, self._row))

    def _current(self) -> dict:
        if self._row is None:      # logged before any set_frame: frame 0 at time 0
            self.set_frame(self._frame_nr, self._t_s)
        return self._row

    def log_image(self, image: np.ndarray | None, encoded: bytes | None = None) -> bool:
        """The camera frame, every ``image_every``-th call; True if this one was logged. ``encoded``: the camera's
        own JPEG bytes (MJPG), logged as they are; else the BGR ``image`` is JPEG-encoded by the sender thread."""
        due = self.image_every > 0 and self._images % self.image_every == 0
        self._images += 1
        if not due:
            return False
        self._reap()
        while self._row_images + sum(n for _, n in self._jobs) >= self.max_image_backlog and self._jobs:
            if self.skip_when_behind:
                self.images_skipped += 1
                return False
            job, _ = self._jobs.popleft()
            job.result()
        row = self._current()
        self._row_images += IMAGE not in row
        row[IMAGE] = (_IMAGE, bytes(encoded) if encoded is not None else image)
        self.images_logged += 1
        return True

    def _add(self, path: str, kind: str, item) -> None:
        self._current()[path] = (kind, item)

    def log_markers(self, markers_px: dict[str, tuple[float, float]]) -> None:
        """Detected markers of the current frame, labelled and coloured by name."""
        self._add(MARKERS, _POINTS, markers_px)

    def log_linkage(self, path: str, strips: list, color) -> None:
        """Line strips of the current frame: pixels (N, 2) under ``rig/camera``, plane-frame mm under
        ``rig/linkage`` (given as (x, y), drawn at z = 0). Non-finite strips are left out."""
        self._add(path, _STRIPS_3D if path.startswith("rig/linkage") else _STRIPS_2D, (strips, color))

    def log_model(self, theta1_deg: float) -> None:
        """The model at joint-1 angle ``theta1_deg``, drawn by the sender (all the batch's frames in one call):
        J1-J2-J3-TIP and both couplers in mm on the plane (``rig/linkage/model``) and reprojected onto the image
        (``rig/camera/model_linkage``). Needs the design and a plane calibration (:meth:`log_static`)."""
        if getattr(self, "_design", None) is not None and getattr(self._calibration, "plane", None) is not None \
                and math.isfinite(theta1_deg):
            self._current()[_MODEL] = (_MODEL, float(theta1_deg))

    def log_scalar(self, path: str, value: float | None) -> None:
        """A value of a time series at the current frame (non-finite values are not logged)."""
        if value is not None and math.isfinite(value):
            self._add(path, _SERIES, float(value))

    # -- the sender ------------------------------------------------------------------------------------------
    def _reap(self) -> None:
        """Drop the sent batches (a sender error surfaces here, in the loop)."""
        while self._jobs and self._jobs[0][0].done():
            self._jobs.popleft()[0].result()

    def _flush(self) -> None:
        """Hand the rows and the telemetry filed so far to the sender thread."""
        rows, tel = self._rows, self._telemetry
        if not rows and not tel[0]:
            return
        self._rows, self._row, self._telemetry = [], None, ([], [], [], [], [])
        n_images, self._row_images = self._row_images, 0
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rig-rerun-sender")
        self._reap()
        self._jobs.append((self._pool.submit(self._send, rows, tel), n_images))

    def _send(self, rows: list, tel: tuple) -> None:
        t_cpu = time.thread_time()
        if rows:
            components = []
            for path, kind, items in self._entities(rows):
                components += _component_fields(path, kind, items)
            if components:
                rr.send_record_batch(_record_batch([("frame", pa.array([f for f, _, _ in rows], pa.int64())),
                                                    ("time", _duration_ns([t for _, t, _ in rows]))], components),
                                     recording=self.rec)
        t, dev, pos, tgt, out = tel
        if t:
            components = []
            for path, values in (("rig/actuator/position", pos), ("rig/actuator/target", tgt),
                                 ("rig/actuator/output", out)):
                components += _component_fields(path, _SERIES, values)
            rr.send_record_batch(_record_batch([("time", _duration_ns(t)), ("device_time", _duration_ns(dev))],
                                               components), recording=self.rec)
        if rows:
            share = (time.thread_time() - t_cpu) / len(rows)
            for frame, _, _ in rows:
                self.sender_cpu_s[frame] = self.sender_cpu_s.get(frame, 0.0) + share

    def _entities(self, rows: list):
        """(entity, kind, items: one a row or None) of a batch, what each row filed turned into what is drawn."""
        paths: dict[str, str] = {}
        for _, _, row in rows:
            for path, (kind, _) in row.items():
                paths.setdefault(path, kind)
        for path, kind in paths.items():
            filed = [row[path][1] if path in row else None for _, _, row in rows]
            if kind == _MODEL:
                yield from self._model(filed)
            elif kind == _IMAGE:
                yield path, kind, [self._jpeg(it) for it in filed]
            elif kind == _POINTS:
                yield path, kind, [None if m is None else [(m[n], n, MARKER_COLORS[n]) for n in MARKER_COLORS
                                                           if n in m] for m in filed]
            elif kind in (_STRIPS_2D, _STRIPS_3D):
                yield path, kind, [None if it is None else _strip_items(kind, *it) for it in filed]
            else:
                yield path, kind, filed

    def _model(self, theta1_deg: list):
        """The model linkage (J1-J2-J3-TIP and both couplers) at each row's θ1, in mm and reprojected: the poses
        of the whole batch in one vectorised call, their points in one projection."""
        have = [k for k, v in enumerate(theta1_deg) if v is not None]
        pose = forward(self._design, np.radians([theta1_deg[k] for k in have]), check=False)
        pts = np.stack([pose.points[n] for n in _MODEL_POINTS], axis=1).reshape(len(have), len(_MODEL_POINTS), 2)
        ok = np.all(np.isfinite(pts), axis=(1, 2))     # a θ1 the design cannot reach: no model that frame
        px = np.full_like(pts, np.nan)
        if ok.any():
            px[ok] = self._calibration.plane_to_pixel(pts[ok].reshape(-1, 2)).reshape(-1, len(_MODEL_POINTS), 2)
        for path, at, kind in ((MODEL_PX, px, _STRIPS_2D), (MODEL_MM, pts, _STRIPS_3D)):
            items = [None] * len(theta1_deg)
            for k, good, p in zip(have, ok, at):
                if good:   # J1-J2-J3-TIP, C1A-C1B, C2A-C2B
                    items[k] = _strip_items(kind, [p[:4], p[4:6], p[6:8]], MODEL_COLOR)
            yield path, kind, items

    def _jpeg(self, image) -> bytes | None:
        """The camera's JPEG as it is, a raw BGR frame JPEG-encoded (``jpeg_quality``), None for none."""
        if image is None or isinstance(image, bytes):
            return image
        import cv2
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        return buf.tobytes() if ok else None

    def flush(self) -> None:
        """Send everything filed so far and wait until it is sent."""
        self._flush()
        while self._jobs:
            self._jobs.popleft()[0].result()

    # -- telemetry and events ----------------------------------------------------------------------------------
    def log_telemetry(self, t_s: float, device_t_s: float, position_mm: float, target_mm: float, output: float) -> None:
        """One telemetry sample on the ``time`` and ``device_time`` timelines (not on ``frame``); sent with the
        next batch."""
        for lst, v in zip(self._telemetry, (t_s, device_t_s, position_mm, target_mm, output)):
            lst.append(float(v))

    def log_event(self, t_s: float, kind: str, detail: str | dict = "", level: str = "INFO") -> None:
        """One event as one JSON object: {"kind", "message", ...the event's fields} (the dataset's detail + kind),
        at once, on the ``time`` timeline and at the current frame."""
        self.rec.set_time("frame", sequence=self._frame_nr)
        self.rec.set_time("time", duration=float(t_s))
        self.rec.log("rig/events", rr.TextLog(json_text({"kind": kind, **event_detail(detail)}), level=level))

    def close(self, hurry: bool = False) -> None:
        """Send what is filed and close the sinks; ``hurry`` (a second signal) drops what is not sent yet."""
        error = None
        try:
            if not hurry:
                self._flush()
            if self._pool is not None:
                self._pool.shutdown(wait=not hurry, cancel_futures=hurry)
            if not hurry:
                while self._jobs:
                    self._jobs.popleft()[0].result()
            dead = self._viewer is not None and self._viewer.poll() is not None
            self.rec.flush(timeout_sec=0.5 if hurry or dead else 60.0)   # a loaded machine writes slowly
            if dead:
                raise RuntimeError(f"the spawned Rerun viewer exited (code {self._viewer.returncode}) and got no "
                                   "data; recording.rrd has everything")
        except BaseException as exc:  # noqa: BLE001 - raised again once the sinks are closed
            error = exc
        if not self._disconnect(5.0 if error is not None or hurry else 30.0):
            stuck = RuntimeError("the Rerun SDK did not close recording.rrd (its file writer is stuck: a full "
                                 f"disk?); it may lack its end{f' ({error})' if error is not None else ''}")
            raise stuck from error
        if error is not None:
            raise error

    def _disconnect(self, timeout_s: float) -> bool:
        """Close the sinks; False if the SDK did not within ``timeout_s``.

        Done here, not at garbage collection: the stream's __del__ flushes, and a signal landing there (after the
        run's own handlers are gone) would print a traceback from inside it. A file writer that died on a full disk
        can leave the SDK's disconnect waiting for ever (seen in about one run in three on a full 1 MB disk): it
        is then left in a daemon thread, and Rerun's at-exit flush, which would wait on the same writer, called off.
        """
        rec, self.rec = self.rec, None
        done = threading.Event()

        def disconnect():
            try:
                rec.disconnect()
            finally:
                done.set()
        threading.Thread(target=disconnect, name="rig-rerun-disconnect", daemon=True).start()
        if done.wait(timeout_s):
            return True
        rr.unregister_shutdown()
        return False
