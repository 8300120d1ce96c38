"""A camera's JPEG (MJPG frames) as BGR pixels: the whole picture, or only where the detector looks.

``decode_jpeg`` decodes the whole picture (libjpeg-turbo through simplejpeg). ``JpegPixels`` holds one frame's
bytes and decodes on demand: ``windows(boxes)`` decodes only the rows the boxes span, across the columns they
span (``rig.hardware._jpegrows``, built from C against the system's libjpeg-turbo), and ``full()`` the rest.
A tracked frame needs four marker windows and the sync LED's: at 720p that decode takes about 40 % of the CPU of a
whole one (docs/camera.md). Inside the boxes the pixels are exactly those of ``decode_jpeg``
(tests/test_jpeg_pixels.py), so the live detector and a replay of the recorded JPEG see the same numbers.
Without the compiled decoder, ``windows`` decodes the whole picture: the same pixels, more CPU.
"""

from __future__ import annotations

import numpy as np

from rig.errors import CorruptFrameError

try:
    from rig.hardware import _jpegrows
except ImportError:      # built without libjpeg's headers (setup.py): whole-picture decoding only
    _jpegrows = None

# Columns decoded beyond each side of what was asked: the chroma upsampler lacks its neighbour at a crop edge
# (the last column differs there), and libjpeg widens a crop to its 16-px block grid anyway.
_COL_MARGIN = 16
# Row ranges closer than this are decoded as one: a skip inside a 16-row block of 4:2:0 decodes it anyway.
_ROW_GAP = 16


def _undecodable(source: str, data, exc) -> CorruptFrameError:
    return CorruptFrameError(f"{source}: a frame is not a decodable JPEG ({len(data)} bytes): {exc}")


def decode_jpeg(data, source: str = "camera") -> np.ndarray:
    """A camera's JPEG as a BGR picture: libjpeg-turbo through simplejpeg (the same pixels as ``cv2.imdecode``,
    whose wrapper costs ~1.7x the time at 720p); a truncated or corrupt frame is a :class:`CorruptFrameError`."""
    import simplejpeg
    try:
        return simplejpeg.decode_jpeg(bytes(data), colorspace="BGR")
    except ValueError as exc:
        raise _undecodable(source, data, exc) from None


_rows_checked: bool | None = None


def partial_decoder() -> str:
    """Which decoder ``JpegPixels.windows`` uses: ``rows`` (compiled, partial) or ``whole`` (not built, or the
    system's libjpeg gives other pixels than simplejpeg's: checked once on a small picture)."""
    global _rows_checked
    if _jpegrows is None:
        return "whole"
    if _rows_checked is None:
        import simplejpeg
        y, x = np.mgrid[0:48, 0:64]
        img = np.stack([x * 4, y * 5, (x * y) % 256], axis=2).astype(np.uint8)
        data = simplejpeg.encode_jpeg(img, quality=80, colorspace="BGR", colorsubsampling="420")
        out = np.zeros_like(img)
        try:
            _jpegrows.decode(data, out, 64, 48, np.asarray([[8, 40]], np.intc).tobytes(), 16, 64)
            _rows_checked = bool(np.array_equal(out[8:40, 32:], decode_jpeg(data)[8:40, 32:]))
        except ValueError:
            _rows_checked = False
    return "rows" if _rows_checked else "whole"


class JpegPixels:
    """One JPEG frame, decoded where asked. ``keep``: boxes (x0, y0, x1, y1) decoded with every request (the sync
    LED's). ``shape``, ``dtype`` and ``ndim`` are those of the decoded picture (from the JPEG's header)."""

    dtype = np.dtype(np.uint8)
    ndim = 3

    def __init__(self, data: bytes, source: str = "camera", keep=()) -> None:
        import simplejpeg
        self.data = data = bytes(data)
        self.source = source
        try:
            height, width = simplejpeg.decode_jpeg_header(data)[:2]
        except ValueError as exc:
            raise _undecodable(source, data, exc) from None
        self.shape = (int(height), int(width), 3)
        self.keep = [tuple(int(v) for v in b) for b in keep]
        self._image: np.ndarray | None = None
        self._whole = False
        self._done: list[tuple[int, int, int, int]] = []    # decoded boxes (x0, y0, x1, y1), exact inside
        self._asked: list[tuple[int, int, int, int]] = []   # the boxes decoded so far
        self.passes = 0                                      # decoding passes made (each reads the whole JPEG)

    @property
    def whole(self) -> bool:
        """Whether the whole picture was decoded (else only boxes of it, or nothing yet)."""
        return self._whole

    def full(self) -> np.ndarray:
        """The whole picture."""
        if not self._whole:
            self._image, self._whole = decode_jpeg(self.data, self.source), True
            self.passes += 1
        return self._image

    def windows(self, boxes) -> np.ndarray:
        """The picture, exact inside ``boxes`` (x0, y0, x1, y1; clipped to the picture) and the ``keep`` boxes;
        elsewhere undefined. One decoding pass at most."""
        h, w = self.shape[:2]
        want = [(max(0, int(x0)), max(0, int(y0)), min(w, int(x1)), min(h, int(y1))) for x0, y0, x1, y1 in boxes]
        want = [b for b in want + self.keep if b[0] < b[2] and b[1] < b[3] and not self._covered(b)]
        if self._whole or (not want and self._image is not None):
            return self._image
        if not want or partial_decoder() != "rows":
            return self.full()
        # A later pass decodes the earlier boxes again: its own crop edge, where the pixels are not exact, may fall
        # inside one of them on shared rows.
        want += self._asked
        self._asked = want
        x0 = max(0, min(b[0] for b in want) - _COL_MARGIN)
        x1 = min(w, max(b[2] for b in want) + _COL_MARGIN)
        rows: list[list[int]] = []
        for _, y0, _, y1 in sorted(want, key=lambda b: b[1]):
            if rows and y0 <= rows[-1][1] + _ROW_GAP:
                rows[-1][1] = max(rows[-1][1], y1)
            else:
                rows.append([y0, y1])
        if self._image is None:
            self._image = np.empty(self.shape, np.uint8)     # untouched pages cost nothing
        try:
            _jpegrows.decode(self.data, self._image, w, h, np.asarray(rows, np.intc).tobytes(), x0, x1)
        except ValueError as exc:
            raise _undecodable(self.source, self.data, exc) from None
        self.passes += 1
        # exact: the rows asked across the columns asked (the margin covers the crop's inexact right edge)
        self._done = [(x0 + (_COL_MARGIN if x0 > 0 else 0), y0, x1 - (_COL_MARGIN if x1 < w else 0), y1)
                      for y0, y1 in rows]
        return self._image

    def _covered(self, box) -> bool:
        if self._whole:
            return True
        x0, y0, x1, y1 = box
        return any(a <= x0 and b <= y0 and x1 <= c and y1 <= d for a, b, c, d in self._done)
