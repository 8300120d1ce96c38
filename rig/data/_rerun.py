"""Rerun 0.41 logging of a run: camera image, markers, measured and model linkage, angles, errors, actuator, events.

Entity paths follow the rig (``rig/camera/image``, ``rig/camera/markers``, ``rig/camera/linkage``,
``model/linkage``, ``rig/angles/...``, ``rig/actuator/...``, ``rig/events``). Two timelines: ``frame`` (sequence) and
``time`` (s since run start, the run's one clock); telemetry also carries ``device_time``. The blueprint is code.
Sinks: a file (the dataset's ``recording.rrd``), optionally a live viewer (``spawn``: started bound to 127.0.0.1,
or ``connect_url``). Images are big (2.7 MB raw at 720p): by default every ``image_every``-th frame goes to Rerun,
JPEG-compressed; the lossless frames are in the dataset.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

MARKER_COLORS = {"J1": (255, 80, 80), "J2": (80, 220, 80), "J3": (80, 160, 255), "TIP": (255, 200, 0)}
MEASURED_COLOR = (0, 255, 255)
MODEL_COLOR = (255, 0, 255)


def blueprint() -> rrb.Blueprint:
    """Camera with overlays on the left; angles, errors, actuator and events stacked on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name="camera", origin="/", contents=["rig/camera/**", "model/**"]),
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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RunLog:
    """One Rerun recording of a run."""

    def __init__(self, *, path: str | Path | None = None, spawn: bool = False, connect_url: str | None = None,
                 recording_id: str | None = None, image_every: int = 1, jpeg_quality: int | None = 80) -> None:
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
            sinks.append(rr.GrpcSink(connect_url))
        if sinks:
            self.rec.set_sinks(*sinks, default_blueprint=blueprint())
        self._images = 0

    def _spawn_viewer(self) -> str:
        exe = shutil.which("rerun")
        if exe is None:
            from rig.errors import DeviceUnavailable
            raise DeviceUnavailable("cannot --spawn: the `rerun` viewer executable is not on PATH (pip install rerun-sdk)")
        port = _free_port()
        self._viewer = subprocess.Popen([exe, "--bind", "127.0.0.1", "--port", str(port)],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        return f"rerun+http://127.0.0.1:{port}/proxy"

    # -- static ----------------------------------------------------------------------------------------------
    def log_static(self, *, run_info: str, image_size: tuple[int, int] | None = None) -> None:
        self.rec.log("rig/info", rr.TextDocument(run_info, media_type="text/markdown"), static=True)
        for j, color in zip((1, 2, 3), ((255, 80, 80), (80, 220, 80), (80, 160, 255))):
            self.rec.log(f"rig/angles/theta{j}/measured", rr.SeriesLines(colors=[color], names=[f"θ{j} measured"]), static=True)
            self.rec.log(f"rig/angles/theta{j}/model", rr.SeriesLines(colors=[[c // 2 for c in color]], names=[f"θ{j} model"]), static=True)
            self.rec.log(f"rig/errors/theta{j}", rr.SeriesLines(colors=[color], names=[f"θ{j} error"]), static=True)

    # -- per frame -------------------------------------------------------------------------------------------
    def set_frame(self, frame_nr: int, t_s: float) -> None:
        self.rec.set_time("frame", sequence=int(frame_nr))
        self.rec.set_time("time", duration=float(t_s))

    def log_image(self, image: np.ndarray) -> None:
        """The camera frame (BGR), every ``image_every``-th call."""
        self._images += 1
        if self.image_every == 0 or (self._images - 1) % self.image_every:
            return
        img = rr.Image(image, color_model="BGR")
        if self.jpeg_quality:
            img = img.compress(jpeg_quality=int(self.jpeg_quality))
        self.rec.log("rig/camera/image", img)

    def log_markers(self, markers_px: dict[str, tuple[float, float]]) -> None:
        names = [n for n in MARKER_COLORS if n in markers_px]
        self.rec.log("rig/camera/markers", rr.Points2D([markers_px[n] for n in names], labels=names, radii=4.0,
                                                       colors=[MARKER_COLORS[n] for n in names]))

    def log_linkage(self, path: str, strips_px: list[np.ndarray], color) -> None:
        strips = [np.asarray(s, dtype=float) for s in strips_px if s is not None and len(s) >= 2
                  and np.all(np.isfinite(s))]
        self.rec.log(path, rr.LineStrips2D(strips, colors=[color], radii=1.5))

    def log_scalar(self, path: str, value: float | None) -> None:
        if value is not None and np.isfinite(value):
            self.rec.log(path, rr.Scalars(float(value)))

    # -- telemetry and events ----------------------------------------------------------------------------------
    def log_telemetry(self, t_s: float, device_t_s: float, position_mm: float, target_mm: float, output: float) -> None:
        self.rec.set_time("time", duration=float(t_s))
        self.rec.set_time("device_time", duration=float(device_t_s))
        self.rec.log("rig/actuator/position", rr.Scalars(float(position_mm)))
        self.rec.log("rig/actuator/target", rr.Scalars(float(target_mm)))
        self.rec.log("rig/actuator/output", rr.Scalars(float(output)))
        self.rec.reset_time()  # telemetry rows are not frames: keep them off the frame timeline

    def log_event(self, t_s: float, kind: str, detail: str, level: str = "INFO") -> None:
        self.rec.set_time("time", duration=float(t_s))
        self.rec.log("rig/events", rr.TextLog(f"{kind}: {detail}" if detail else kind, level=level))

    def close(self) -> None:
        try:
            self.rec.flush(timeout_sec=10.0)
        finally:
            self.rec.disconnect()
