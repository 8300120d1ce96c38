"""Test doubles for the real camera path (no camera on CI): a V4L2-like device behind the interface
rig.hardware._v4l2.V4L2Camera speaks to, and a JPEG-delivering wrapper of the simulated camera (a stand-in for an
MJPG webcam until the webcam twin of rig.sim does it)."""

from __future__ import annotations

import time

import cv2
import numpy as np

from rig.hardware._camera import CameraFrame, CameraSource
from rig.hardware._jpeg import decode_jpeg
from rig.hardware._v4l2 import Buffer


class FakeV4L2Device:
    """A UVC-like camera: snaps an asked mode to the nearest one it offers (as drivers do on S_FMT / S_PARM),
    holds controls with ranges, and streams JPEG (MJPG) or raw (YUYV) buffers with driver time stamps on
    CLOCK_MONOTONIC (``latency_s`` before the host sees them) and sequence numbers (``skip`` drops some)."""

    def __init__(self, modes=None, *, controls=None, latency_s: float = 0.030, soe: bool = False,
                 monotonic: bool = True, image=None, sequences=None, timestamps=None, drop_controls=()):
        self.modes = modes or {"MJPG": [(1280, 720, 60.0), (640, 480, 30.0)], "YUYV": [(1280, 720, 10.0)]}
        self.ctrl = {"exposure_auto": {"value": 3, "min": 0, "max": 3, "step": 1, "default": 3, "type": "menu",
                                       "menu": {1: "Manual Mode", 3: "Aperture Priority Mode"}},
                     "exposure_absolute": {"value": 156, "min": 3, "max": 2047, "step": 1, "default": 156,
                                           "type": "integer", "menu": None},
                     "gain": {"value": 0, "min": 0, "max": 255, "step": 1, "default": 0, "type": "integer",
                              "menu": None},
                     "white_balance_auto": {"value": 1, "min": 0, "max": 1, "step": 1, "default": 1,
                                            "type": "boolean", "menu": None},
                     "white_balance_temperature": {"value": 4600, "min": 2800, "max": 6500, "step": 1,
                                                   "default": 4600, "type": "integer", "menu": None},
                     "focus_auto": {"value": 1, "min": 0, "max": 1, "step": 1, "default": 1, "type": "boolean",
                                    "menu": None},
                     "focus_absolute": {"value": 0, "min": 0, "max": 250, "step": 5, "default": 0,
                                        "type": "integer", "menu": None}}
        for name in drop_controls:
            self.ctrl.pop(name)
        if controls:
            self.ctrl.update(controls)
        self.fmt = ("YUYV", 640, 480)
        self.fps = 30.0
        self.latency_s, self.soe, self.monotonic = latency_s, soe, monotonic
        self.image = image if image is not None else np.full((720, 1280, 3), 90, np.uint8)
        self.sequences = list(sequences) if sequences is not None else None
        self.timestamps = list(timestamps) if timestamps is not None else None
        self.calls: list[tuple] = []
        self.started = self.closed = False
        self.delivered: list[bytes] = []
        self.stamped: list[float] = []      # the driver time stamp of each buffer handed out
        self._n = 0

    # -- the device interface --------------------------------------------------------------------------------
    def describe(self):
        return {"driver": "fake-uvc", "card": "Fake Webcam", "bus_info": "usb-fake-1", "kernel": "6.1.0"}

    def formats(self):
        return [{"fourcc": f, "description": f, "compressed": f == "MJPG",
                 "modes": [{"width": w, "height": h, "fps": fps} for w, h, fps in m]} for f, m in self.modes.items()]

    def set_format(self, width, height, fourcc):
        self.calls.append(("set_format", width, height, fourcc))
        f = fourcc if fourcc in self.modes else next(iter(self.modes))
        w, h, _ = min(self.modes[f], key=lambda m: abs(m[0] - width) + abs(m[1] - height))
        self.fmt = (f, w, h)

    def get_format(self):
        f, w, h = self.fmt
        return w, h, f

    def set_fps(self, fps):
        self.calls.append(("set_fps", fps))
        f, w, h = self.fmt
        best = max(m[2] for m in self.modes[f] if (m[0], m[1]) == (w, h))
        self.fps = min(float(fps), best)

    def get_fps(self):
        return self.fps

    def controls(self):
        return {k: dict(v) for k, v in self.ctrl.items()}

    def set_control(self, name, value):
        self.calls.append(("set_control", name, value))
        c = self.ctrl[name]
        # like UVC: the absolute exposure is refused while auto exposure is on
        if name == "exposure_absolute" and self.ctrl["exposure_auto"]["value"] != 1:
            raise OSError(13, "Permission denied")
        c["value"] = int(min(max(value, c["min"]), c["max"]))

    def start(self, buffers):
        self.calls.append(("start", buffers))
        self.started = True

    def read(self, timeout_s):
        f, w, h = self.fmt
        if f == "MJPG":
            data = cv2.imencode(".jpg", cv2.resize(self.image, (w, h)), [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes()
        else:
            b, g, r = np.moveaxis(cv2.resize(self.image, (w, h)).astype(float), -1, 0)   # BT.601, video range
            y = 0.257 * r + 0.504 * g + 0.098 * b + 16
            u = -0.148 * r - 0.291 * g + 0.439 * b + 128
            v = 0.439 * r - 0.368 * g - 0.071 * b + 128
            uv = np.where(np.arange(w) % 2 == 0, u, v)    # Y0 U Y1 V: chroma shared by a pixel pair
            data = np.dstack([y, uv]).round().clip(0, 255).astype(np.uint8).tobytes()
        self.delivered.append(data)
        n = self._n
        self._n += 1
        seq = self.sequences[n] if self.sequences is not None else n
        ts = self.timestamps[n] if self.timestamps is not None else time.monotonic() - self.latency_s
        self.stamped.append(ts)
        return Buffer(data=data, timestamp_s=ts, sequence=seq, monotonic=self.monotonic, soe=self.soe)

    def stop(self):
        self.started = False

    def close(self):
        self.closed = True


class JpegCamera(CameraSource):
    """Wraps a camera source: each frame is JPEG-encoded as an MJPG camera would send it, and decoded again as
    the real source does (``encoded``, ``fourcc`` MJPG). ``delivered`` keeps every JPEG handed out."""

    def __init__(self, inner, quality: int = 85) -> None:
        self.inner, self.quality = inner, quality
        self.source = f"jpeg+{inner.source}"
        self.live = inner.live
        self.delivered: list[bytes] = []

    @property
    def idle(self):
        return self.inner.idle

    @idle.setter
    def idle(self, fn):
        self.inner.idle = fn

    @property
    def image_size(self):
        return self.inner.image_size

    def read(self):
        frame = self.inner.read()
        if frame is None:
            return None
        data = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, self.quality])[1].tobytes()
        self.delivered.append(data)
        return CameraFrame(image=None if self.lazy_jpeg else decode_jpeg(data), t_s=frame.t_s, index=frame.index, dropped=frame.dropped,
                           truth=frame.truth, encoded=data, fourcc="MJPG", sequence=frame.index, stamp="sim",
                           t_arrival_s=frame.t_s)

    def close(self):
        self.inner.close()


class FakeVideoCapture:
    """A ``cv2.VideoCapture`` on a UVC camera through OpenCV's V4L2 backend: ``set`` snaps to what the camera
    offers (and, like OpenCV, does not say so), ``get`` reads back; with ``CAP_PROP_CONVERT_RGB`` 0 an MJPG frame
    is the JPEG as a 1xN array; ``CAP_PROP_POS_MSEC`` is the last buffer's monotonic time stamp in ms."""

    def __init__(self, *, max_fps: float = 60.0, fourccs=("MJPG", "YUYV"), latency_s: float = 0.030):
        self.p = {cv2.CAP_PROP_FOURCC: float(cv2.VideoWriter_fourcc(*"YUYV")), cv2.CAP_PROP_FRAME_WIDTH: 640.0,
                  cv2.CAP_PROP_FRAME_HEIGHT: 480.0, cv2.CAP_PROP_FPS: 30.0, cv2.CAP_PROP_BUFFERSIZE: 4.0,
                  cv2.CAP_PROP_CONVERT_RGB: 1.0, cv2.CAP_PROP_AUTO_EXPOSURE: 3.0, cv2.CAP_PROP_EXPOSURE: 156.0,
                  cv2.CAP_PROP_GAIN: 0.0, cv2.CAP_PROP_AUTO_WB: 1.0, cv2.CAP_PROP_WB_TEMPERATURE: 4600.0,
                  cv2.CAP_PROP_AUTOFOCUS: 1.0, cv2.CAP_PROP_FOCUS: 0.0}
        self.max_fps, self.fourccs, self.latency_s = max_fps, fourccs, latency_s
        self.stamp_ms = 0.0
        self.stamped: list[float] = []
        self.released = False

    def isOpened(self):
        return True

    def getBackendName(self):
        return "V4L2"

    def set(self, prop, value):
        if prop == cv2.CAP_PROP_FOURCC:
            code = int(value)
            name = "".join(chr((code >> 8 * i) & 0xFF) for i in range(4))
            value = value if name in self.fourccs else cv2.VideoWriter_fourcc(*self.fourccs[-1])
        if prop == cv2.CAP_PROP_FPS:
            value = min(value, self.max_fps)
        if prop == cv2.CAP_PROP_EXPOSURE and self.p[cv2.CAP_PROP_AUTO_EXPOSURE] != 1:
            return True            # ignored while auto exposure is on, and OpenCV still says True
        self.p[prop] = float(value)
        return True

    def get(self, prop):
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.stamp_ms
        return self.p.get(prop, -1.0)

    def read(self):
        w, h = int(self.p[cv2.CAP_PROP_FRAME_WIDTH]), int(self.p[cv2.CAP_PROP_FRAME_HEIGHT])
        img = np.full((h, w, 3), 120, np.uint8)
        t = time.monotonic() - self.latency_s
        self.stamped.append(t)
        self.stamp_ms = t * 1000.0
        code = int(self.p[cv2.CAP_PROP_FOURCC])
        mjpg = "".join(chr((code >> 8 * i) & 0xFF) for i in range(4)) == "MJPG"
        if mjpg and self.p[cv2.CAP_PROP_CONVERT_RGB] == 0:
            return True, cv2.imencode(".jpg", img)[1].reshape(1, -1)
        return True, img

    def release(self):
        self.released = True
