"""Camera sources: one interface for a live camera (V4L2 through linuxpy on Linux, OpenCV elsewhere), a video
file, an image sequence, and (in rig.sim) the synthetic camera. Every frame is timestamped on the rig's one clock
(rig.hardware._clock).

``open_camera(spec, clock, settings=cfg["camera"])``: ``spec`` is a device index (``0``), a device node
(``/dev/video0``, ``/dev/v4l/by-id/...``: always live, never opened as a file), a video file (``run.mkv``), a
printf pattern (``frames/%06d.png``) or a glob (``frames/*.png``). A live camera is put in the requested mode
(pixel format, size, fps, exposure, gain, white balance, focus, buffers), the mode is read back, and a mismatch is
an error before anything moves (a warning with ``allow_mismatch``); ``report`` holds what was asked and got (it
goes into the manifest). Sources label themselves (``source``: ``v4l2:///dev/video0``, ``opencv://0``,
``file://run.mkv``, ``glob://frames/*.png``), and the label goes into every dataset. See docs/camera.md.
"""

from __future__ import annotations

import glob as _glob
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.errors import DeviceUnavailable, VisionError
from rig.hardware._jpeg import decode_jpeg


@dataclass
class CameraFrame:
    """One captured frame: BGR image, capture time on the rig clock, source frame index, frames lost before it.

    ``t_s`` is the best estimate of mid-exposure on the rig clock; ``stamp`` says where it came from: ``driver``
    (the kernel's buffer time stamp, corrected by half the exposure), ``sim`` (a twin's own model of it) or
    ``arrival`` (host time on arrival: the fallback, late by the camera's latency). ``encoded`` holds the bytes the
    camera delivered (``fourcc`` ``MJPG``: one JPEG) when it sends compressed frames, so a recording keeps exactly
    what the live detector saw; ``image`` is the decoded BGR picture, or None for an MJPG frame of a source with
    ``lazy_jpeg`` set (the experiment loop then decodes only where it looks: rig.hardware._jpeg.JpegPixels).
    """

    image: np.ndarray | None
    t_s: float
    index: int
    dropped: int = 0                            # frames lost just before this one (sequence or time-stamp gap)
    truth: dict | None = field(default=None)   # simulated sources: true angles, stroke, marker pixels
    encoded: bytes | None = None                # the camera's own bytes (e.g. one JPEG for MJPG), None for raw
    fourcc: str = "BGR3"                        # pixel format as delivered: BGR3 (raw, decoded), MJPG, YUYV, GREY
    sequence: int | None = None                 # driver sequence number, when the source numbers its buffers
    stamp: str = "arrival"                      # driver | sim | arrival: where t_s came from
    t_arrival_s: float | None = None            # host clock when the frame reached user space
    exposure_s: float | None = None             # exposure time, when known
    read_cpu_s: float = 0.0                     # CPU the reading took on a grabber thread (dequeue, decode)


class CameraSource:
    """Base of every camera source. ``read()`` returns the next frame, or None at the end of a finite stream;
    it raises :class:`DeviceUnavailable` when a live camera is lost."""

    source = "camera://"
    live = True   # a live camera: frames come at its pace; the end of frames is a failure, not the end of a run
    lazy_jpeg = False   # deliver MJPG frames undecoded (image None, encoded set): the reader decodes what it needs

    def read(self) -> CameraFrame | None:
        raise NotImplementedError

    @property
    def image_size(self) -> tuple[int, int] | None:
        """(width, height) if known."""
        return None

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- the requested mode, its read-back check, time stamps and drops (shared by the V4L2 and OpenCV sources) ------

def _is_linux() -> bool:
    return sys.platform.startswith("linux")


def camera_request(settings: dict | None, *, width: int | None = None, height: int | None = None,
                   fps: float | None = None) -> dict:
    """The mode asked of a live camera, from the config's ``[camera]`` (unset controls → None: left as they are)."""
    s = dict(settings or {})

    def opt(key, unset):
        v = s.get(key, unset)
        return None if v is None or v == unset or (isinstance(v, (int, float)) and unset == -1 and v < 0) else v
    return {"pixel_format": str(s.get("pixel_format", "MJPG")).upper(),
            "width": int(width or s.get("width", 1280)), "height": int(height or s.get("height", 720)),
            "fps": float(fps or s.get("fps", 60.0)), "buffers": int(s.get("buffers", 2)),
            "exposure_us": opt("exposure_us", 0), "gain": opt("gain", -1), "white_balance_k": opt("white_balance_k", 0),
            "focus": opt("focus", -1), "allow_mismatch": bool(s.get("allow_mismatch", False))}


def mode_mismatches(asked: dict, got: dict) -> list[str]:
    """What the camera does differently from what was asked (empty: it does what was asked)."""
    out = []
    if got.get("pixel_format") != asked["pixel_format"]:
        out.append(f"pixel format {got.get('pixel_format')!r} instead of {asked['pixel_format']!r}")
    if (got.get("width"), got.get("height")) != (asked["width"], asked["height"]):
        out.append(f"size {got.get('width')}x{got.get('height')} instead of {asked['width']}x{asked['height']}")
    f = got.get("fps") or 0.0
    if abs(f - asked["fps"]) > 0.01 * asked["fps"]:
        out.append(f"{f:g} fps instead of {asked['fps']:g}" if f else "the camera does not report its frame rate")
    checks = (("exposure_us", "exposure_auto", "exposure", lambda a: max(100.0, 0.02 * a), "µs"),
              ("gain", None, "gain", lambda a: 0.5, ""),
              ("white_balance_k", "white_balance_auto", "white balance", lambda a: 50.0, " K"),
              ("focus", "focus_auto", "focus", lambda a: 0.5, ""))
    for key, auto, name, tol, unit in checks:
        a = asked.get(key)
        if a is None:
            continue
        if auto and got.get(auto):
            out.append(f"auto {name} is still on (asked {a:g}{unit})")
        g = got.get(key)
        if g is None:
            out.append(f"{name} cannot be set or read back on this camera (asked {a:g}{unit})")
        elif abs(float(g) - float(a)) > tol(float(a)):
            out.append(f"{name} {float(g):g}{unit} instead of {a:g}{unit}")
    return out


def check_mode(report: dict, asked: dict, source: str) -> None:
    """Refuse (DeviceUnavailable) a camera not in the asked mode, or warn when ``allow_mismatch``."""
    problems = mode_mismatches(asked, report["got"])
    report["mismatches"] = problems
    if not problems:
        return
    if not asked.get("allow_mismatch"):
        raise DeviceUnavailable(f"{source}: the camera does not do what [camera] asks: {'; '.join(problems)} "
                                "(see `rig camera info`; change [camera], or set camera.allow_mismatch = true)")
    for p in problems:
        print(f"rig: warning: {source}: {p} (camera.allow_mismatch = true)", file=sys.stderr, flush=True)


class FrameTracker:
    """Per-frame time stamp (mid-exposure on the rig clock) and drop count of a live camera.

    ``driver_t`` is the kernel's buffer time stamp on CLOCK_MONOTONIC (the clock of ``time.monotonic``); it is
    moved onto the rig clock (an offset for a clock other than :class:`MonotonicClock`) and corrected by half the
    exposure: + for a start-of-exposure stamp (``soe``), − for an end-of-frame one. A stamp that is not plausibly
    on this clock (after arrival, or more than 1 s before it) falls back to the arrival time. Drops: the driver's
    sequence gap, or a time-stamp gap over 1.5 periods, whichever is larger (arrival stamps carry the reader's
    jitter: without a sequence, drops are then not counted)."""

    def __init__(self, fps: float, clock, exposure_us: float | None) -> None:
        self.period_s = 1.0 / fps if fps and fps > 0 else None
        self.clock = clock
        self.exposure_s = exposure_us / 1e6 if exposure_us else None
        self._last_seq: int | None = None
        self._last_t: float | None = None
        self.stamps = {"driver": 0, "arrival": 0}
        self.dropped_total = 0
        self.note: str | None = None

    def frame(self, image, index: int, *, t_arrival: float, driver_t: float | None, sequence: int | None,
              encoded=None, fourcc: str = "BGR3", soe: bool = False) -> CameraFrame:
        stamp, t = "arrival", t_arrival
        if driver_t is not None:
            offset = 0.0 if getattr(self.clock, "source", "") == "monotonic" else t_arrival - time.monotonic()
            td = driver_t + offset
            if td <= t_arrival + 0.002 and t_arrival - td < 1.0:
                stamp, t = "driver", td
                if self.exposure_s:
                    t += self.exposure_s / 2 if soe else -self.exposure_s / 2
            elif self.note is None:
                self.note = (f"driver time stamps are not on the host's monotonic clock (stamp {driver_t:.3f} s, "
                             f"arrival {t_arrival:.3f} s): arrival times used")
        dropped = 0
        if sequence is not None and self._last_seq is not None:
            dropped = max(0, int(sequence) - self._last_seq - 1)
        if stamp == "driver" and self._last_t is not None and self.period_s:
            dt = t - self._last_t
            if dt > 1.5 * self.period_s:
                dropped = max(dropped, int(round(dt / self.period_s)) - 1)
        self._last_seq = None if sequence is None else int(sequence)
        self._last_t = t if stamp == "driver" else None
        self.stamps[stamp] += 1
        self.dropped_total += dropped
        return CameraFrame(image=image, t_s=t, index=index, dropped=dropped, encoded=encoded, fourcc=fourcc,
                           sequence=sequence, stamp=stamp, t_arrival_s=t_arrival, exposure_s=self.exposure_s)



class OpenCVCamera(CameraSource):
    """``cv2.VideoCapture`` on a video file or a printf image-sequence pattern, or (the portable fallback) a live
    device: then the requested mode (``settings``, the config's ``[camera]``) is set through OpenCV's properties,
    read back and checked, MJPG frames are taken as delivered (``CAP_PROP_CONVERT_RGB`` 0) and decoded here, and
    the V4L2 backend's buffer time stamp (``CAP_PROP_POS_MSEC``) is used when it is on the host's monotonic clock.
    OpenCV gives no driver sequence number, so drops are counted from time-stamp gaps only."""

    def __init__(self, spec: int | str, clock, *, width: int | None = None, height: int | None = None,
                 fps: float | None = None, settings: dict | None = None, live: bool | None = None,
                 capture=None) -> None:
        import cv2
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)   # our one-line errors say it better
        self.clock = clock
        self.live = isinstance(spec, int) if live is None else live
        self.source = f"opencv://{spec}" if self.live else f"file://{spec}"
        if not self.live and "%" not in str(spec) and not Path(spec).exists():
            raise DeviceUnavailable(f"camera file {spec!r} does not exist; give a device index, a video file, "
                                    "an image pattern (frames/%06d.png) or a glob (frames/*.png)")
        if not self.live and "%" not in str(spec) and Path(spec).suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp"):
            from rig._image_file import read_image_file
            read_image_file(spec)   # a still image: its header checked (pixel budget) before OpenCV decodes it
        if capture is not None:                     # tests: a VideoCapture-like double
            self._cap = capture
        elif self.live and _is_linux():
            self._cap = cv2.VideoCapture(spec, cv2.CAP_V4L2)   # a /dev path opened as a device, never as a file
        else:
            self._cap = cv2.VideoCapture(spec)
        if not self._cap.isOpened():
            what = f"camera device {spec}" if self.live else f"video/image source {spec!r}"
            raise DeviceUnavailable(f"cannot open {what}; check it is connected and not used by another program"
                                    if self.live else f"cannot open {what}; is it a video or image sequence?")
        self._index = 0
        self.report = None
        if self.live:
            asked = camera_request(settings, width=width, height=height, fps=fps)
            try:
                self.report = self._negotiate(asked)
                check_mode(self.report, asked, self.source)
            except BaseException:
                self._cap.release()
                raise
            self._tracker = FrameTracker(self.report["got"]["fps"], clock, self.report["got"].get("exposure_us"))
        else:
            if width:
                self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            if height:
                self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
            if fps:
                self._cap.set(cv2.CAP_PROP_FPS, fps)

    def _negotiate(self, asked: dict) -> dict:
        import cv2
        cap = self._cap
        fourcc = asked["pixel_format"]
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*fourcc))   # first: the sizes offered depend on it
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, asked["width"])
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, asked["height"])
        cap.set(cv2.CAP_PROP_FPS, asked["fps"])
        cap.set(cv2.CAP_PROP_BUFFERSIZE, asked["buffers"])
        self._raw = fourcc == "MJPG"
        if self._raw:   # the JPEG bytes as the camera sent them (a 1xN array); decoded in read()
            cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        # V4L2 menu/units through OpenCV's V4L2 backend: auto exposure 1 = manual, exposure in 100 µs
        if asked.get("exposure_us"):
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)
            cap.set(cv2.CAP_PROP_EXPOSURE, round(asked["exposure_us"] / 100.0))
        if asked.get("gain") is not None:
            cap.set(cv2.CAP_PROP_GAIN, asked["gain"])
        if asked.get("white_balance_k"):
            cap.set(cv2.CAP_PROP_AUTO_WB, 0)
            cap.set(cv2.CAP_PROP_WB_TEMPERATURE, asked["white_balance_k"])
        if asked.get("focus") is not None:
            cap.set(cv2.CAP_PROP_AUTOFOCUS, 0)
            cap.set(cv2.CAP_PROP_FOCUS, asked["focus"])
        code = int(cap.get(cv2.CAP_PROP_FOURCC))
        got = {"pixel_format": "".join(chr((code >> 8 * i) & 0xFF) for i in range(4)).strip("\0") or None,
               "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
               "fps": float(cap.get(cv2.CAP_PROP_FPS)), "buffers": int(cap.get(cv2.CAP_PROP_BUFFERSIZE))}

        def prop(p):   # OpenCV returns -1 (or 0 with some backends) for a property it cannot read
            v = cap.get(p)
            return None if v is None or v == -1 else float(v)
        e = prop(cv2.CAP_PROP_EXPOSURE)
        got.update(exposure_auto=prop(cv2.CAP_PROP_AUTO_EXPOSURE) not in (1.0, None) if asked.get("exposure_us")
                   else None,
                   exposure_us=e * 100.0 if e is not None and asked.get("exposure_us") else None,
                   gain=prop(cv2.CAP_PROP_GAIN), white_balance_k=prop(cv2.CAP_PROP_WB_TEMPERATURE),
                   white_balance_auto=(prop(cv2.CAP_PROP_AUTO_WB) or 0) > 0 if asked.get("white_balance_k") else None,
                   focus=prop(cv2.CAP_PROP_FOCUS),
                   focus_auto=(prop(cv2.CAP_PROP_AUTOFOCUS) or 0) > 0 if asked.get("focus") is not None else None)
        return {"backend": "opencv", "api": getattr(cap, "getBackendName", lambda: "?")(), "device": self.source,
                "asked": asked, "got": got, "stamp": "driver (CAP_PROP_POS_MSEC) or arrival",
                "sequence": False}

    @property
    def image_size(self):
        import cv2
        w, h = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        return (w, h) if w and h else None

    def read(self) -> CameraFrame | None:
        import cv2
        ok, image = self._cap.read()
        t = self.clock.now()
        if not ok or image is None:
            if self.live:
                raise DeviceUnavailable(f"{self.source}: the camera stopped delivering frames (unplugged?)")
            return None
        if not self.live:
            frame = CameraFrame(image=image, t_s=t, index=self._index)
            self._index += 1
            return frame
        encoded = None
        fourcc = "BGR3"
        if self._raw and (image.ndim == 1 or image.shape[0] == 1):   # the camera's JPEG, untouched
            encoded = image.reshape(-1).tobytes()
            image = None if self.lazy_jpeg else decode_jpeg(encoded, self.source)
            fourcc = "MJPG"
        ms = self._cap.get(cv2.CAP_PROP_POS_MSEC)
        driver_t = ms / 1000.0 if ms and ms > 0 else None
        # OpenCV does not pass the stamp-source flag on: assume start of exposure, what uvcvideo (the UVC webcam
        # driver, drivers/media/usb/uvc/uvc_queue.c) declares
        frame = self._tracker.frame(image, self._index, t_arrival=t, driver_t=driver_t, sequence=None,
                                    encoded=encoded, fourcc=fourcc, soe=True)
        self._index += 1
        return frame

    def close(self) -> None:
        self._cap.release()


class ImageFolderCamera(CameraSource):
    """Frames from files matching a glob, in sorted order (a replay camera)."""

    live = False

    def __init__(self, pattern: str, clock, max_pixels: int | None = None) -> None:
        self.clock = clock
        self.max_pixels = max_pixels
        self.source = f"glob://{pattern}"
        self._files = sorted(_glob.glob(pattern))
        if not self._files:
            raise DeviceUnavailable(f"no image matches {pattern!r}; check the path and the glob")
        self._index = 0
        self._size: tuple[int, int] | None = None

    @property
    def image_size(self):
        """(width, height) of the first image (the sequence is expected not to change size)."""
        from rig._image_file import read_image_file
        if self._size is None:
            first = read_image_file(self._files[0], max_pixels=self.max_pixels)
            self._size = (first.shape[1], first.shape[0])
        return self._size

    def read(self) -> CameraFrame | None:
        from rig._image_file import read_image_file
        if self._index >= len(self._files):
            return None
        path = self._files[self._index]
        # header checked before decoding: pixel budget, nothing far larger than the first image
        image = read_image_file(path, max_pixels=self.max_pixels, expected_size=self.image_size)
        if image.shape[1::-1] != tuple(self.image_size):
            raise VisionError(f"{path}: {image.shape[1]}x{image.shape[0]}, the sequence is "
                              f"{self.image_size[0]}x{self.image_size[1]}")
        frame = CameraFrame(image=image, t_s=self.clock.now(), index=self._index)
        self._index += 1
        return frame


def open_camera(spec: str | int, clock, *, settings: dict | None = None, v4l2_device=None, **kw) -> CameraSource:
    """A camera source from a CLI/config spec: device index or node, video file, printf pattern or glob.

    ``settings`` (the config's ``[camera]``) and ``width``/``height``/``fps`` (keywords) apply to live cameras.
    A live camera opens through V4L2 (linuxpy) on Linux when ``settings["backend"]`` is ``auto`` or ``v4l2``,
    else through OpenCV (``opencv``, or no linuxpy). ``v4l2_device``: a V4L2-like device double (tests)."""
    settings = dict(settings or {})
    backend = str(settings.get("backend", "auto"))
    if isinstance(spec, int) or (isinstance(spec, str) and spec.strip().isdigit()):
        index = int(spec)
        node = f"/dev/video{index}"
        if v4l2_device is not None or (backend != "opencv" and _is_linux() and os.path.exists(node)
                                       and _have_linuxpy(backend)):
            from rig.hardware._v4l2 import V4L2Camera
            return V4L2Camera(node, clock, settings, device=v4l2_device, **kw)
        if backend == "v4l2" or (_is_linux() and not os.path.exists(node)):
            raise DeviceUnavailable(f"camera {index}: {node} does not exist (unplugged? `rig camera list` shows the "
                                    "cameras present)")
        return OpenCVCamera(index, clock, settings=settings, live=True, **kw)
    spec = str(spec)
    if spec.startswith("/dev/"):                 # a device node is live, never a file: unplugged is an error
        if v4l2_device is None and not os.path.exists(spec):
            raise DeviceUnavailable(f"camera device {spec} does not exist (unplugged? `rig camera list` shows the "
                                    "cameras present)")
        if v4l2_device is not None or (backend != "opencv" and _is_linux() and _have_linuxpy(backend)):
            from rig.hardware._v4l2 import V4L2Camera
            return V4L2Camera(spec, clock, settings, device=v4l2_device, **kw)
        return OpenCVCamera(os.path.realpath(spec), clock, settings=settings, live=True, **kw)
    if any(ch in spec for ch in "*?["):
        return ImageFolderCamera(spec, clock)
    return OpenCVCamera(spec, clock)


def _have_linuxpy(backend: str) -> bool:
    try:
        import linuxpy.video.device  # noqa: F401
        return True
    except ImportError:
        if backend == "v4l2":
            raise DeviceUnavailable("camera.backend = 'v4l2' needs linuxpy (pip install linuxpy)") from None
        return False


def list_cameras() -> list[dict]:
    """The live cameras present (V4L2 capture devices with formats and controls); empty when there is none.

    Needs linuxpy on Linux; elsewhere OpenCV cannot list devices without opening each, so the list is empty."""
    if not _is_linux():
        return []
    try:
        from rig.hardware._v4l2 import list_cameras as v4l2_list
    except ImportError:
        return []
    return v4l2_list()
