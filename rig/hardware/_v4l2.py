"""The live camera on Linux: V4L2 through linuxpy (chosen over OpenCV's V4L2 backend: docs/camera.md says why).

:class:`V4L2Camera` speaks to a small device interface, implemented over linuxpy by :class:`LinuxpyDevice` (the one
place that imports it) and, in tests, by a V4L2-like double:

    describe() -> dict                      driver, card, bus_info
    formats() -> list[dict]                 {"fourcc", "description", "compressed", "modes": [{width, height, fps}]}
    set_format(width, height, fourcc); get_format() -> (width, height, fourcc)
    set_fps(fps); get_fps() -> float
    controls() -> {name: {"value", "min", "max", "step", "default", "type", "menu"}}
    set_control(name, value)                names below; others by their V4L2 name (e.g. "brightness")
    start(buffers); read(timeout_s) -> Buffer | None (None: nothing within timeout); stop(); close()

Control names used for the mode: ``exposure_auto`` (menu, 1 = manual), ``exposure_absolute`` (100 µs units),
``gain``, ``white_balance_auto``, ``white_balance_temperature`` (K), ``focus_auto``, ``focus_absolute``: the
standard V4L2 control ids, so they do not depend on the names a kernel version prints.
"""

from __future__ import annotations

import errno
import os
import select
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.errors import DeviceUnavailable, VisionError
from rig.hardware._camera import CameraFrame, CameraSource, FrameTracker, camera_request, check_mode
from rig.hardware._jpeg import decode_jpeg

EXPOSURE_MANUAL = 1     # V4L2_EXPOSURE_MANUAL in the exposure_auto menu


@dataclass
class Buffer:
    """One dequeued V4L2 buffer: the bytes as delivered and what the driver says about them."""

    data: bytes
    timestamp_s: float           # the buffer time stamp (s)
    sequence: int                # the driver's frame counter
    monotonic: bool = True       # V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC: the stamp is on CLOCK_MONOTONIC
    soe: bool = False            # V4L2_BUF_FLAG_TSTAMP_SRC_SOE: start of exposure (else end of frame)


class V4L2Camera(CameraSource):
    """A V4L2 capture device in the mode of ``settings`` (the config's ``[camera]``), read back and checked."""

    live = True

    def __init__(self, path: str, clock, settings: dict | None = None, *, device=None, width=None, height=None,
                 fps=None) -> None:
        self.path = str(path)
        self.clock = clock
        self.source = f"v4l2://{self.path}"
        self.asked = camera_request(settings, width=width, height=height, fps=fps)
        self.dev = device if device is not None else LinuxpyDevice(self.path)
        try:
            self.report = self._negotiate(self.asked)
            check_mode(self.report, self.asked, self.source)
        except BaseException:
            self.dev.close()
            raise
        got = self.report["got"]
        self._fourcc = got["pixel_format"]
        self._size = (int(got["width"]), int(got["height"]))
        self._tracker = FrameTracker(got["fps"], clock, got.get("exposure_us"))
        self.timeout_s = max(1.0, 10.0 / got["fps"]) if got.get("fps") else 2.0
        self._started = False
        self._index = 0

    def _negotiate(self, asked: dict) -> dict:
        d = self.dev
        notes = []
        d.set_format(asked["width"], asked["height"], asked["pixel_format"])
        d.set_fps(asked["fps"])
        # auto off first, then the value: a value written while auto is on is ignored (or refused) by UVC cameras
        wanted = []
        if asked["exposure_us"] is not None:
            wanted += [("exposure_auto", EXPOSURE_MANUAL), ("exposure_absolute", round(asked["exposure_us"] / 100))]
        if asked["gain"] is not None:
            wanted.append(("gain", asked["gain"]))
        if asked["white_balance_k"] is not None:
            wanted += [("white_balance_auto", 0), ("white_balance_temperature", asked["white_balance_k"])]
        if asked["focus"] is not None:
            wanted += [("focus_auto", 0), ("focus_absolute", asked["focus"])]
        have = d.controls()
        for name, value in wanted:
            if name not in have:
                notes.append(f"no {name} control")
                continue
            try:
                d.set_control(name, int(round(value)))
            except (OSError, ValueError, AttributeError) as exc:
                notes.append(f"{name} = {value} refused ({exc})")
        w, h, fourcc = d.get_format()
        ctrls = d.controls()

        def cur(name):
            c = ctrls.get(name)
            return None if c is None else c.get("value")
        exp = cur("exposure_absolute")
        got = {"pixel_format": fourcc, "width": int(w), "height": int(h), "fps": float(d.get_fps()),
               "buffers": asked["buffers"],
               "exposure_auto": None if cur("exposure_auto") is None else cur("exposure_auto") != EXPOSURE_MANUAL,
               "exposure_us": None if exp is None else float(exp) * 100.0,
               "gain": cur("gain"),
               "white_balance_auto": None if cur("white_balance_auto") is None else bool(cur("white_balance_auto")),
               "white_balance_k": cur("white_balance_temperature"),
               "focus_auto": None if cur("focus_auto") is None else bool(cur("focus_auto")),
               "focus": cur("focus_absolute")}
        if got["exposure_auto"]:     # auto exposure: the exposure varies, mid-exposure cannot be corrected
            got["exposure_us"] = None if asked["exposure_us"] is None else got["exposure_us"]
        return {"backend": "v4l2", "library": "linuxpy", "device": self.path,
                "real_path": os.path.realpath(self.path), **d.describe(), "asked": asked, "got": got,
                "controls": {k: v.get("value") for k, v in ctrls.items()}, "sequence": True, "notes": notes}

    @property
    def image_size(self):
        return self._size

    def read(self) -> CameraFrame | None:
        if not self._started:
            self.dev.start(self.asked["buffers"])
            self._started = True
        try:
            buf = self.dev.read(self.timeout_s)
        except OSError as exc:
            if exc.errno in (errno.ENODEV, errno.EIO, errno.EBADF):
                raise DeviceUnavailable(f"{self.source}: the camera went away ({exc.strerror or exc}); "
                                        "unplugged?") from None
            raise DeviceUnavailable(f"{self.source}: reading a frame failed ({exc})") from None
        t_arrival = self.clock.now()
        if buf is None:
            raise DeviceUnavailable(f"{self.source}: no frame for {self.timeout_s:g} s (unplugged, or the camera "
                                    "stalled?)")
        image, encoded = self._decode(buf.data)
        frame = self._tracker.frame(image, self._index, t_arrival=t_arrival,
                                    driver_t=buf.timestamp_s if buf.monotonic else None, sequence=buf.sequence,
                                    encoded=encoded, fourcc=self._fourcc, soe=buf.soe)
        self._index += 1
        return frame

    def _decode(self, data) -> tuple[np.ndarray | None, bytes | None]:
        import cv2
        w, h = self._size
        if self._fourcc == "MJPG":
            data = bytes(data)
            return (None if self.lazy_jpeg else decode_jpeg(data, self.source)), data
        arr = np.frombuffer(data, np.uint8)
        if self._fourcc == "YUYV" and arr.size >= w * h * 2:
            return cv2.cvtColor(arr[:w * h * 2].reshape(h, w, 2), cv2.COLOR_YUV2BGR_YUYV), None
        if self._fourcc == "GREY" and arr.size >= w * h:
            return cv2.cvtColor(arr[:w * h].reshape(h, w), cv2.COLOR_GRAY2BGR), None
        raise VisionError(f"{self.source}: cannot decode a {self._fourcc} frame of {arr.size} bytes at {w}x{h}; "
                          "use pixel_format MJPG, YUYV or GREY")

    @property
    def stamps(self) -> dict:
        return dict(self._tracker.stamps)

    def close(self) -> None:
        try:
            if self._started:
                self.dev.stop()
        finally:
            self._started = False
            self.dev.close()


# -- linuxpy ---------------------------------------------------------------------------------------------------

def _fourcc(code: int) -> str:
    return "".join(chr((int(code) >> 8 * i) & 0xFF) for i in range(4)).rstrip("\0 ")


class LinuxpyDevice:
    """The device interface over linuxpy (``linuxpy.video.device``): MMAP streaming, kernel time stamps and
    sequence numbers, controls by standard id."""

    def __init__(self, path: str) -> None:
        from linuxpy.video import device as lv
        self._lv = lv
        if not os.path.exists(path):
            raise DeviceUnavailable(f"camera device {path} does not exist (unplugged?)")
        try:
            self._d = lv.Device(path)
            self._d.open()
        except OSError as exc:
            raise DeviceUnavailable(f"cannot open camera {path}: {exc.strerror or exc} (used by another program? "
                                    "permission: add yourself to the 'video' group)") from None
        caps = self._d.info.device_capabilities
        if lv.Capability.VIDEO_CAPTURE not in caps:
            self._d.close()
            raise DeviceUnavailable(f"{path} is not a video capture device (a metadata node? try the other "
                                    "/dev/videoN of this camera)")
        self._cap = None
        ids = lv.ControlID
        self._std = {int(ids.EXPOSURE_AUTO): "exposure_auto", int(ids.EXPOSURE_ABSOLUTE): "exposure_absolute",
                     int(ids.GAIN): "gain", int(ids.AUTO_WHITE_BALANCE): "white_balance_auto",
                     int(ids.WHITE_BALANCE_TEMPERATURE): "white_balance_temperature",
                     int(ids.FOCUS_AUTO): "focus_auto", int(ids.FOCUS_ABSOLUTE): "focus_absolute"}

    def describe(self) -> dict:
        i = self._d.info
        return {"driver": i.driver, "card": i.card, "bus_info": i.bus_info, "kernel": i.version}

    def formats(self) -> list[dict]:
        lv = self._lv
        out = {}
        for f in self._d.info.formats:
            if f.type != lv.BufferType.VIDEO_CAPTURE:
                continue
            out[_fourcc(f.pixel_format)] = {"fourcc": _fourcc(f.pixel_format), "description": f.description,
                                            "compressed": bool(lv.ImageFormatFlag.COMPRESSED & f.flags), "modes": []}
        for t in self._d.info.frame_types:
            entry = out.get(_fourcc(t.pixel_format))
            if entry is not None:
                entry["modes"].append({"width": t.width, "height": t.height, "fps": float(t.max_fps)})
        return list(out.values())

    def set_format(self, width: int, height: int, fourcc: str) -> None:
        self._d.set_format(self._lv.BufferType.VIDEO_CAPTURE, width, height, fourcc)

    def get_format(self) -> tuple[int, int, str]:
        f = self._d.get_format(self._lv.BufferType.VIDEO_CAPTURE)
        return f.width, f.height, _fourcc(f.pixel_format)

    def set_fps(self, fps: float) -> None:
        self._d.set_fps(self._lv.BufferType.VIDEO_CAPTURE, fps)

    def get_fps(self) -> float:
        return float(self._d.get_fps(self._lv.BufferType.VIDEO_CAPTURE))

    def _controls(self):
        self._d.controls.refresh()
        out = {}
        for c in self._d.controls.values():
            if not hasattr(c, "value"):      # buttons, compound controls: not part of a mode
                continue
            out[self._std.get(int(c.id), c.config_name)] = c
        return out

    def controls(self) -> dict:
        out = {}
        for name, c in self._controls().items():
            try:
                value = c.value
            except OSError:                  # write-only or inactive
                value = None
            out[name] = {"value": value if not isinstance(value, bool) else int(value),
                         "min": getattr(c, "minimum", None), "max": getattr(c, "maximum", None),
                         "step": getattr(c, "step", None), "default": getattr(c, "default", None),
                         "type": c.type.name.lower(), "menu": dict(c.data) if hasattr(c, "data") else None,
                         "v4l2_name": c.name}
        return out

    def set_control(self, name: str, value) -> None:
        c = self._controls().get(name)
        if c is None:
            raise ValueError(f"no control {name!r}")
        c.value = value

    def start(self, buffers: int) -> None:
        self._cap = self._lv.VideoCapture(self._d, size=max(1, int(buffers)))
        self._cap.open()

    def read(self, timeout_s: float) -> Buffer | None:
        ready, _, _ = select.select((self._d,), (), (), timeout_s)
        if not ready:
            return None
        data, b = self._cap.buffer.raw_grab()      # dequeue, copy the bytes out, re-queue
        flags = int(b.flags)
        lv = self._lv.BufferFlag
        return Buffer(data=bytes(data), timestamp_s=b.timestamp.secs + b.timestamp.usecs * 1e-6,
                      sequence=int(b.sequence),
                      monotonic=(flags & lv.TIMESTAMP_MASK) == lv.TIMESTAMP_MONOTONIC,
                      soe=(flags & lv.TSTAMP_SRC_MASK) == lv.TSTAMP_SRC_SOE)

    def stop(self) -> None:
        if self._cap is not None:
            self._cap.close()
            self._cap = None

    def close(self) -> None:
        try:
            self.stop()
        finally:
            self._d.close()


def list_cameras() -> list[dict]:
    """The V4L2 capture devices present, with their by-id names, formats and controls (empty: none or not Linux)."""
    if not Path("/dev").exists():
        return []
    by_id = {}
    for link in sorted(Path("/dev/v4l/by-id").glob("*")) if Path("/dev/v4l/by-id").exists() else []:
        by_id.setdefault(os.path.realpath(link), []).append(str(link))
    out = []
    for node in sorted(Path("/dev").glob("video*"), key=lambda p: (len(p.name), p.name)):
        try:
            dev = LinuxpyDevice(str(node))
        except (DeviceUnavailable, OSError, ImportError):
            continue
        try:
            out.append({"device": str(node), "by_id": by_id.get(str(node), []), **dev.describe(),
                        "formats": dev.formats(), "controls": dev.controls()})
        finally:
            dev.close()
    return out
