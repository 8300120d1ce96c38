"""JpegPixels: a frame's JPEG decoded only where the detector looks gives, inside those boxes, exactly the pixels of
a whole-picture decode (rig.hardware._jpeg; the compiled rig.hardware._jpegrows)."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest
import simplejpeg

import rig.hardware._jpeg as J
from rig.errors import VisionError
from rig.hardware._jpeg import JpegPixels, decode_jpeg, partial_decoder

W, H = 1280, 720


def picture(seed: int, w: int = W, h: int = H) -> np.ndarray:
    """Colour gradients, noise and saturated blue discs: chroma edges everywhere, as on the markers."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([(x * 255 // w), (y * 255 // h), ((x + y) * 127 // (w + h))], axis=2).astype(np.int16)
    img += rng.integers(-12, 13, img.shape, dtype=np.int16)
    img = np.clip(img, 0, 255).astype(np.uint8)
    for _ in range(12):
        cx, cy, r = int(rng.integers(0, w)), int(rng.integers(0, h)), int(rng.integers(5, 30))
        cv2.circle(img, (cx, cy), r, (230, 60, 20), -1, lineType=cv2.LINE_AA)
    return img


def jpeg(img, quality=85, sub="420") -> bytes:
    return simplejpeg.encode_jpeg(img, quality=quality, colorspace="BGR", colorsubsampling=sub)


def random_boxes(rng, n, w=W, h=H):
    out = []
    for _ in range(n):
        bw, bh = int(rng.integers(4, 80)), int(rng.integers(4, 80))
        x0, y0 = int(rng.integers(-10, w - 2)), int(rng.integers(-10, h - 2))
        out.append((x0, y0, x0 + bw, y0 + bh))
    return out


def assert_exact(px: JpegPixels, got: np.ndarray, whole: np.ndarray, boxes) -> None:
    h, w = whole.shape[:2]
    for x0, y0, x1, y1 in boxes:
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
        if x0 < x1 and y0 < y1:
            np.testing.assert_array_equal(got[y0:y1, x0:x1], whole[y0:y1, x0:x1], err_msg=str((x0, y0, x1, y1)))


def test_the_compiled_decoder_is_there_in_ci():
    # without it the rig works (whole-picture decoding) but its per-frame CPU doubles: CI must build it
    if os.environ.get("CI"):
        assert partial_decoder() == "rows", "rig.hardware._jpegrows was not built (libjpeg-dev missing?)"


@pytest.mark.parametrize("sub", ["420", "422", "444"])
@pytest.mark.parametrize("quality", [65, 90])
def test_inside_the_boxes_the_pixels_are_those_of_a_whole_decode(sub, quality):
    rng = np.random.default_rng(quality)
    for seed in range(3):
        data = jpeg(picture(seed), quality, sub)
        whole = decode_jpeg(data)
        for n in (1, 2, 5):
            boxes = random_boxes(rng, n)
            px = JpegPixels(data)
            got = px.windows(boxes)
            assert got.shape == whole.shape and got.dtype == np.uint8
            assert_exact(px, got, whole, boxes)
            assert px.passes == 1


def test_boxes_at_the_picture_edges_and_corners():
    data = jpeg(picture(7))
    whole = decode_jpeg(data)
    edges = [(0, 0, 40, 40), (W - 40, 0, W, 40), (0, H - 40, 40, H), (W - 40, H - 40, W, H), (0, 300, W, 310),
             (600, 0, 610, H), (W - 1, H - 1, W, H), (1, 1, 2, 2)]
    for box in edges:
        px = JpegPixels(data)
        assert_exact(px, px.windows([box]), whole, [box])


def test_an_odd_sized_picture():
    img = picture(3, 333, 201)
    data = jpeg(img)
    whole = decode_jpeg(data)
    boxes = [(17, 5, 60, 50), (200, 150, 333, 201), (100, 90, 140, 120)]
    px = JpegPixels(data)
    assert_exact(px, px.windows(boxes), whole, boxes)


def test_keep_boxes_come_with_every_request_and_decoded_boxes_are_not_decoded_again():
    data = jpeg(picture(1))
    whole = decode_jpeg(data)
    led = (1100, 650, 1110, 660)
    px = JpegPixels(data, keep=[led])
    got = px.windows([(100, 100, 140, 140)])
    assert_exact(px, got, whole, [(100, 100, 140, 140), led])
    assert px.passes == 1
    assert px.windows([led]) is got and px.windows([(110, 110, 130, 130)]) is got and px.passes == 1
    # a new box is a second pass, into the same buffer: what was decoded stays exact
    got2 = px.windows([(700, 400, 760, 440)])
    assert px.passes == 2 and got2 is got
    assert_exact(px, got2, whole, [(100, 100, 140, 140), led, (700, 400, 760, 440)])
    # the whole picture, after parts of it
    np.testing.assert_array_equal(px.full(), whole)
    assert px.passes == 3 and px.windows([(0, 0, 5, 5)]) is px.full() and px.passes == 3


def test_without_the_compiled_decoder_the_whole_picture_is_decoded(monkeypatch):
    monkeypatch.setattr(J, "_jpegrows", None)
    assert partial_decoder() == "whole"
    data = jpeg(picture(2))
    px = JpegPixels(data)
    np.testing.assert_array_equal(px.windows([(10, 10, 20, 20)]), decode_jpeg(data))
    assert px.passes == 1


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty", "bitflips"])
def test_a_corrupt_frame_is_a_one_line_vision_error_both_ways(damage):
    data = bytearray(jpeg(picture(4)))
    if damage == "truncated":
        data = data[: len(data) // 2]
    elif damage == "garbage":
        data = bytearray(os.urandom(5000))
    elif damage == "empty":
        data = bytearray()
    else:
        rng = np.random.default_rng(0)
        for i in rng.integers(1000, len(data) - 10, 40):
            data[i] ^= 0x5A
    data = bytes(data)
    with pytest.raises(VisionError) as whole_err:
        decode_jpeg(data, "cam")
    with pytest.raises(VisionError) as part_err:
        JpegPixels(data, "cam").windows([(100, 100, 140, 140)])
    for err in (whole_err, part_err):
        assert "\n" not in str(err.value) and str(err.value).startswith("cam: a frame is not a decodable JPEG")


def test_the_size_is_the_jpegs_own():
    data = jpeg(picture(5, 640, 480))
    assert JpegPixels(data).shape == (480, 640, 3)


def test_the_c_function_checks_its_arguments():
    if J._jpegrows is None:
        pytest.skip("no compiled decoder")   # (CI fails above instead)
    data = jpeg(picture(6, 64, 48))
    out = np.empty((48, 64, 3), np.uint8)
    rows = np.asarray([[0, 10]], np.intc).tobytes()
    J._jpegrows.decode(data, out, 64, 48, rows, 0, 64)
    for bad in ((data, np.empty(10, np.uint8), 64, 48, rows, 0, 64),                      # buffer too small
                (data, out, 64, 48, np.asarray([[10, 5]], np.intc).tobytes(), 0, 64),     # y1 < y0
                (data, out, 64, 48, np.asarray([[0, 10], [5, 20]], np.intc).tobytes(), 0, 64),   # overlapping
                (data, out, 64, 48, np.asarray([[0, 49]], np.intc).tobytes(), 0, 64),     # past the height
                (data, out, 64, 48, rows, 30, 20), (data, out, 64, 48, rows, 0, 65),     # columns
                (data, out, 64, 48, b"\0\0\0", 0, 64)):                                    # not int pairs
        with pytest.raises(ValueError):
            J._jpegrows.decode(*bad)


def test_a_system_libjpeg_that_gives_other_pixels_is_not_used(monkeypatch):
    class OffByOne:     # a decoder whose pixels differ from simplejpeg's (another libjpeg build)
        @staticmethod
        def decode(data, out, w, h, rows, x0, x1):
            out[...] = decode_jpeg(data) ^ 1

    monkeypatch.setattr(J, "_jpegrows", OffByOne)
    monkeypatch.setattr(J, "_rows_checked", None)
    assert partial_decoder() == "whole"
    data = jpeg(picture(8))
    px = JpegPixels(data)
    np.testing.assert_array_equal(px.windows([(10, 10, 50, 50)]), decode_jpeg(data))
    assert px.whole


def test_a_second_pass_keeps_the_first_passs_boxes_exact():
    # the second pass's crop edge (where the upsampler lacks its neighbour) may fall inside a box of the first
    # pass on the same rows: that box must stay exact
    data = jpeg(picture(9))
    whole = decode_jpeg(data)
    first, second = (100, 600, 140, 650), (40, 610, 90, 640)
    px = JpegPixels(data)
    px.windows([first])
    got = px.windows([second])
    assert px.passes == 2
    assert_exact(px, got, whole, [first, second])
