"""The compiled refinement (rig.vision._refine) against the Python path it stands in for (refine_blobs_py, the
spec, itself pinned to the per-window OpenCV code in test_vision_blobs_batch.py).

The contract, so that the live detector and an offline replay agree: the same requests give None, the same
component is chosen, diameter_px, aspect and highlight_px are equal; x, y, contrast, area_px and cov_px2 are
within 1e-9 (x, y and cov absolute in px, contrast and area relative). The HSV mask and the chroma are exact over
all 2^24 colours."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest
import simplejpeg

import rig.vision._blobs as blobs_module
import rig.vision._detector as detector_module
from rig.hardware._jpeg import JpegPixels, decode_jpeg
from rig.model import forward
from rig.sim._render import Renderer, RenderConditions
from rig.vision import MarkerConfig, MarkerDetector
from rig.vision._blobs import Blob, _hsv_mask, coarse_windows, refine_blobs, refine_blobs_py
from rig.vision._identify import NAMES
from test_vision_blobs_batch import AXIS, CAL, CFG, DESIGN, _discs, _webcam_frames, _window

_refine = blobs_module._refine
needs_c = pytest.mark.skipif(_refine is None, reason="rig.vision._refine is not built (setup.py build_ext)")

BLACK_PASSES = MarkerConfig(hue_lo=0, sat_min=0, val_min=0)
CONFIGS = [CFG, BLACK_PASSES, MarkerConfig(min_diameter_px=2.0, min_fill=0.1),
           MarkerConfig(hue_lo=100, hue_hi=125, sat_min=120, val_min=70, max_aspect=2.5)]


def test_the_compiled_refinement_is_there_in_ci():
    # without it the rig works (the Python path, the same blobs) but each tracked frame costs ~0.5 ms more
    if os.environ.get("CI"):
        assert _refine is not None, "rig.vision._refine was not built (python3-dev missing?)"


def assert_contract(got, want, where=""):
    """The compiled blobs `got` against the Python path's `want`, one request at a time."""
    assert len(got) == len(want), where
    for k, (g, w) in enumerate(zip(got, want)):
        at = f"{where} request {k}: {g} vs {w}"
        assert (g is None) == (w is None), at
        if g is None:
            continue
        assert (g.diameter_px, g.aspect, g.highlight_px) == (w.diameter_px, w.aspect, w.highlight_px), at
        assert abs(g.x - w.x) <= 1e-9 and abs(g.y - w.y) <= 1e-9, at
        assert abs(g.contrast - w.contrast) <= 1e-9 * abs(w.contrast), at
        assert abs(g.area_px - w.area_px) <= 1e-9 * abs(w.area_px), at
        assert np.all(np.abs(np.subtract(g.cov_px2, w.cov_px2)) <= 1e-9), at


def same(image, requests, cfg=CFG, axis=AXIS, where=""):
    got = refine_blobs(image, requests, cfg, axis)
    assert_contract(got, refine_blobs_py(image, requests, cfg, axis), where)
    return got


# -- exact pieces, over every colour --------------------------------------------------------------------------------
def _colour_chunks(n=4):
    """All 2^24 BGR colours, in n chunks (B's high bits), as (pixels, 1, 3) uint8 arrays."""
    g, r = np.meshgrid(np.arange(256, dtype=np.uint8), np.arange(256, dtype=np.uint8), indexing="ij")
    step = 256 // n
    for b0 in range(0, 256, step):
        bgr = np.empty((step, 256, 256, 3), np.uint8)
        bgr[..., 0] = np.arange(b0, b0 + step, dtype=np.uint8)[:, None, None]
        bgr[..., 1] = g
        bgr[..., 2] = r
        yield bgr.reshape(-1, 1, 3)


@needs_c
def test_the_hsv_conversion_is_opencvs_for_every_colour():
    for bgr in _colour_chunks():
        want = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        got = np.empty_like(bgr)
        _refine.hsv(bgr, got)
        bad = np.flatnonzero(np.any(got != want, axis=2))
        assert not len(bad), f"{len(bad)} colours differ, e.g. BGR {bgr[bad[0], 0].tolist()}: " \
                             f"HSV {got[bad[0], 0].tolist()} vs {want[bad[0], 0].tolist()}"


@needs_c
@pytest.mark.parametrize("lo, hi", [
    ((CFG.hue_lo, CFG.sat_min, CFG.val_min), (CFG.hue_hi, 255, 255)),     # the default config
    ((0, 0, 0), (130, 255, 255)),                                         # black passes
    ((0, 1, 1), (180, 255, 255)),                                         # every hue: only grey and black fail
    ((170, 30, 200), (180, 200, 250)),                                    # red's wrap, upper bounds on s and v
    ((100, 255, 0), (100, 255, 255)),                                     # one hue, full saturation
])
def test_the_hsv_mask_is_opencvs_for_every_colour(lo, hi):
    for bgr in _colour_chunks():
        want = cv2.inRange(cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV), lo, hi).ravel()
        got = np.empty(len(bgr), np.uint8)
        _refine.hsv_mask(bgr, lo, hi, got)
        bad = np.flatnonzero(got != want)
        assert not len(bad), f"{len(bad)} colours differ, e.g. BGR {bgr[bad[0], 0].tolist()}: {got[bad[0]]}"


@needs_c
@pytest.mark.parametrize("axis", [AXIS, MarkerConfig(hue_lo=0, hue_hi=20).chroma_axis(),
                                  np.array([0.3, -0.9, 0.31], np.float32)])
def test_the_chroma_is_cv2_transform_for_every_colour(axis):
    for bgr in _colour_chunks():
        want = cv2.transform(bgr.astype(np.float32), axis.reshape(1, 3)).ravel()
        got = np.empty(len(bgr), np.float32)
        _refine.chroma(bgr, *axis.tolist(), got)
        bad = np.flatnonzero(got.view(np.uint32) != want.view(np.uint32))       # bit for bit
        assert not len(bad), f"{len(bad)} colours differ (fused: {_refine.fused_chroma}), e.g. " \
                             f"BGR {bgr[bad[0], 0].tolist()}: {got[bad[0]]!r} vs {want[bad[0]]!r}"


# -- frames ----------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def webcam_frames():
    return _webcam_frames(n=16, seed=5)


@pytest.fixture(scope="module")
def hard_frames():     # noise, a 4 px blur, distractors
    r = Renderer(CAL, DESIGN, RenderConditions(noise_sigma=3.0, blur_px=4.0, blur_angle_deg=60, distractors=10), seed=7)
    pose = forward(DESIGN, np.radians(np.linspace(0.0, 37.0, 12)))
    return [r.render(pose.theta1[i], pose.theta2[i], pose.theta3[i]).image for i in range(12)]


def _replay(images, monkeypatch, calibrated=True):
    """The detector over the frames; every refine_blobs call it makes (tracked windows, the full-frame search and
    its retries) is checked against the Python path on the spot. Returns the detections and the calls seen."""
    calls = []
    real = blobs_module.refine_blobs

    def checked(image, requests, cfg, axis):
        got = real(image, requests, cfg, axis)
        assert_contract(got, refine_blobs_py(image, requests, cfg, axis), f"call {len(calls)}")
        calls.append((len(requests), sum(b is not None for b in got)))
        return got
    monkeypatch.setattr(blobs_module, "refine_blobs", checked)          # find_blobs
    monkeypatch.setattr(detector_module, "refine_blobs", checked)       # the tracked path
    det = MarkerDetector(CAL if calibrated else None, DESIGN, readout_s=0.015)
    out = [det.detect(im, t_s=k / 60) for k, im in enumerate(images)]
    monkeypatch.undo()
    return out, calls


@needs_c
@pytest.mark.parametrize("calibrated", [True, False])
def test_the_detectors_windows_on_webcam_frames(webcam_frames, hard_frames, monkeypatch, calibrated):
    images = [im for _, im in webcam_frames] + hard_frames
    dets, calls = _replay(images, monkeypatch, calibrated)
    assert sum(d.tracked for d in dets) >= len(dets) - 4 and len(calls) >= len(dets)
    # the detections themselves, the compiled path against the Python one
    monkeypatch.setattr(blobs_module, "_refine", None)
    det = MarkerDetector(CAL if calibrated else None, DESIGN, readout_s=0.015)
    want = [det.detect(im, t_s=k / 60) for k, im in enumerate(images)]
    monkeypatch.undo()
    for d, w in zip(dets, want):
        assert (d.missing, d.flags, d.tracked, d.candidates, d.shutter_corrected) == \
            (w.missing, w.flags, w.tracked, w.candidates, w.shutter_corrected)
        for field in ("markers", "plane_mm", "contrast", "time_offset_s"):
            a, b = getattr(d, field), getattr(w, field)
            assert a.keys() == b.keys()
            assert all(np.allclose(a[n], b[n], rtol=1e-9, atol=1e-9) for n in a), field
        assert np.allclose([t for t in d.theta_deg if t is not None], [t for t in w.theta_deg if t is not None],
                           rtol=0, atol=1e-9)
        # the blur length is sqrt(24 sqrt(anisotropy of cov)): a cov 1e-13 apart moves a near-zero blur ~1e-6
        assert all(abs(d.blur_px[n] - w.blur_px[n]) <= 1e-6 for n in d.blur_px)


@needs_c
def test_windows_decoded_alone_read_no_pixel_outside_them(webcam_frames):
    # JpegPixels.windows: a full-size array valid only in the boxes. Whatever lies outside them changes nothing.
    f, image = webcam_frames[2]
    requests = [(_window(f.markers_px[n], 20), tuple(f.markers_px[n])) for n in NAMES]
    want = refine_blobs_py(image, requests, CFG, AXIS)
    data = simplejpeg.encode_jpeg(image, quality=85, colorspace="BGR", colorsubsampling="420")
    pixels = JpegPixels(data).windows([w for w, _ in requests])
    same(pixels, requests, where="jpeg windows")
    whole = decode_jpeg(data)
    assert_contract(refine_blobs(pixels, requests, CFG, AXIS), refine_blobs_py(whole, requests, CFG, AXIS))
    for fill in (0, 255, (215, 95, 25)):        # black, white, and marker blue all around the windows
        junk = np.empty_like(image)
        junk[:] = fill
        for (x0, y0, x1, y1), _ in requests:
            junk[y0:y1, x0:x1] = image[y0:y1, x0:x1]
        assert_contract(refine_blobs(junk, requests, CFG, AXIS), want, f"fill {fill}")


# -- hard cases ------------------------------------------------------------------------------------------------------
@needs_c
def test_overlapping_windows_edges_and_tiny_windows(webcam_frames):
    f, image = webcam_frames[1]
    h, w = image.shape[:2]
    j2, j3, tip = (f.markers_px[n] for n in ("J2", "J3", "TIP"))
    x, y = (int(v) for v in j2)
    requests = [
        (_window(j2, 16), j2), (_window((x + 5, y - 4), 18), j2), (_window((x + 2, y + 3), 17), None),
        ((20, 20, 70, 60), None),                        # nothing marker-coloured
        ((x - 20, y - 20, x, y + 20), j2),               # cuts the marker
        ((x - 1, y - 1, x + 2, y + 20), j2),             # 3 px wide
        ((x, y, x + 4, y + 4), None), ((x, y, x + 3, y + 9), None), ((x, y, x, y), None), ((x, y, x - 5, y + 9), j2),
        (_window(tip, 20), tip), (_window(j3, 15), j3),
        ((0, 0, 40, 40), None), ((w - 40, h - 40, w, h), None), ((w - 30, 0, w + 30, 50), None),   # the edges
        ((-30, 100, 20, 140), None), ((x - 20, y - 20 - h, x + 20, y + 20 - h), j2),  # numpy's negative slices
        ((np.int64(x - 18), np.int32(y - 18), np.int64(x + 18), y + 18), (np.float32(x), np.float64(y))),
        ((x - 18, y - 18, x + 18, y + 18), np.array([x, y], float)),
    ]
    got = same(image, requests)
    assert [b is None for b in got[:10]] == [False, False, False, True, True, True, True, True, True, True]
    assert got[16] is not None and abs(got[16].y + h - got[0].y) < 1e-6        # the window counted from the bottom
    assert same(image, []) == [] and same(image, [((5, 5, 6, 6), None)]) == [None]


@needs_c
def test_two_components_in_a_window_and_the_labelling_order():
    image = _discs((120, 125, 118), [(40, 40, 8), (72, 46, 11)])
    yy, xx = np.mgrid[:image.shape[0], :image.shape[1]]
    for cx in (150, 186):        # two equal sharp discs: ties
        image[(xx - cx) ** 2 + (yy - 60) ** 2 <= 81] = (215, 95, 25)
    # Two equal discs whose order differs by raster order of first pixel (the right one: its top row is even) and by
    # OpenCV's order, by the first 2x2 block (the left one: same row pair, further left): near=None takes the left.
    for cx, top in ((25, 93), (55, 92)):
        image[(xx - cx) ** 2 + (yy - (top + 9)) ** 2 <= 81] = (215, 95, 25)
    pair, twins, offset = (24, 22, 92, 66), (132, 42, 206, 80), (8, 86, 74, 116)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(_hsv_mask(image[86:116, 8:74], CFG), connectivity=8)
    assert n == 3 and stats[1, cv2.CC_STAT_LEFT] < stats[2, cv2.CC_STAT_LEFT] and stats[1, 1] > stats[2, 1]
    got = same(image, [((4, 80, 60, 118), None), (pair, (38.0, 41.0)), (pair, (70.0, 50.0)), (pair, None),
                       (twins, None), (twins, (168.0, 60.0)), (twins, (160.0, 55.0)), (twins, (190.0, 70.0)),
                       (offset, None), (offset, (40.0, 101.5)), (offset, (50.0, 99.0))])
    assert abs(got[4].x - 150) < 0.05 and got[4] == got[5] and abs(got[7].x - 186) < 0.05
    assert abs(got[8].x - 25) < 0.05 and got[8] == got[9] and abs(got[10].x - 55) < 0.05


@needs_c
def test_black_passing_the_thresholds_and_a_disc_cut_between_windows():
    image = _discs((190, 40, 200), [(30, 30, 6), (80, 50, 10), (140, 40, 7), (200, 120, 12)], shape=(200, 260))
    requests = [((16, 16, 44, 44), None), ((60, 30, 102, 74), None), ((126, 26, 154, 54), None),
                ((184, 20, 216, 190), None), ((60, 30, 102, 74), (80.0, 50.0)), ((16, 16, 44, 44), (30.0, 30.0)),
                ((0, 0, 260, 200), None)]
    assert all(b is not None for b in same(image, requests, BLACK_PASSES)[:6])
    image = _discs((120, 125, 118), [(40, 50, 10), (80, 50, 11)])
    got = same(image, [((20, 25, 80, 75), None), ((80, 25, 130, 75), None), ((80, 25, 130, 75), (80.0, 50.0))])
    assert got[0] is not None and got[1] is None and got[2] is None


@needs_c
def test_highlights_and_holes(webcam_frames):
    # the highlighted markers, and rings and crescents of marker colour whose holes are large or touch the edge
    highlighted = 0
    for f, image in webcam_frames:
        got = same(image, [(_window(f.markers_px[n], 19), tuple(f.markers_px[n])) for n in NAMES])
        highlighted += sum(b.highlight_px > 0 for b in got if b is not None)
    assert highlighted >= 4
    image = _discs((120, 125, 118), [(40, 40, 12), (100, 40, 12), (160, 40, 12), (220, 60, 14)], noise=1.5)
    cv2.circle(image, (40, 40), 6, (120, 125, 118), -1)                    # a ring
    cv2.circle(image, (100, 40), 3, (250, 250, 250), -1)                   # a highlight
    cv2.circle(image, (164, 40), 6, (120, 125, 118), -1)                   # a hole near the rim
    cv2.rectangle(image, (216, 56), (221, 61), (240, 240, 240), -1)        # a square spot
    cv2.line(image, (214, 60), (232, 60), (200, 200, 200), 1)              # and a thin groove
    # a sharp disc with a hole that a diagonal 1-px channel joins to the outside: the fill is 8-connected, so it
    # is no hole; and the same disc whose channel stops 2 px short of the rim: a hole
    yy, xx = np.mgrid[:image.shape[0], :image.shape[1]]
    for cx in (40, 100):
        image[(xx - cx) ** 2 + (yy - 90) ** 2 <= 144] = (215, 95, 25)
        image[(xx - cx) ** 2 + (yy - 90) ** 2 <= 9] = (120, 125, 118)
    for d in range(15):
        image[90 + d, 40 + d] = (120, 125, 118)
        if d < 7:
            image[90 + d, 100 + d] = (120, 125, 118)
    got = same(image, [((20, 20, 60, 60), None), ((80, 20, 120, 60), None), ((140, 20, 180, 60), None),
                       ((196, 38, 244, 82), None), ((196, 38, 244, 82), (220.0, 60.0)), ((22, 72, 58, 108), None),
                       ((82, 72, 118, 108), None)], MarkerConfig(min_fill=0.3))
    assert sum(b is not None and b.highlight_px > 0 for b in got[:5]) >= 3
    assert got[5].highlight_px == 0 and got[6].highlight_px > 0


@needs_c
def test_random_windows_and_configs_on_real_frames(webcam_frames, hard_frames):
    rng = np.random.default_rng(11)
    images = [im for _, im in webcam_frames] + hard_frames
    found = tried = 0
    for it in range(1000):
        image, cfg = images[it % len(images)], CONFIGS[it % len(CONFIGS)]
        axis = cfg.chroma_axis() if it % 3 else AXIS
        h, w = image.shape[:2]
        requests = []
        for (x0, y0, x1, y1), centre in coarse_windows(image, cfg):
            j = rng.integers(-8, 9, 4)
            near = centre if rng.random() < 0.6 else (None if rng.random() < 0.5 else tuple(rng.normal(centre, 5)))
            requests.append(((max(0, x0 + j[0]), max(0, y0 + j[1]), min(w, x1 + j[2]), min(h, y1 + j[3])), near))
        for _ in range(int(rng.integers(1, 5))):      # anywhere, of any size, some across the edges
            bw, bh = rng.integers(0, 90, 2)
            x0, y0 = int(rng.integers(-20, w - 2)), int(rng.integers(-20, h - 2))
            near = None if rng.random() < 0.5 else (float(x0 + rng.uniform(0, bw)), float(y0 + rng.uniform(0, bh)))
            requests.append(((x0, y0, int(x0 + bw), int(y0 + bh)), near))
        requests = [requests[k] for k in rng.permutation(len(requests))[:rng.integers(1, len(requests) + 1)]]
        got = same(image, requests, cfg, axis, where=f"iteration {it}")
        found += sum(b is not None for b in got)
        tried += len(got)
    assert tried > 4000 and found > 800


@needs_c
def test_random_synthetic_frames():
    # plain backgrounds with discs of random sizes, contrast, blur and holes: many near-threshold and odd shapes
    rng = np.random.default_rng(12)
    tried = found = 0
    for it in range(150):
        bg = tuple(int(v) for v in rng.integers(0, 256, 3))
        discs = [(rng.uniform(15, 245), rng.uniform(15, 105), rng.uniform(2, 16)) for _ in range(rng.integers(1, 6))]
        image = _discs(bg, discs, noise=float(rng.uniform(0, 6)), seed=it)
        if it % 3 == 0:
            image = cv2.GaussianBlur(image, (0, 0), float(rng.uniform(0.5, 2.5)))
        for _ in range(int(rng.integers(0, 4))):
            cv2.circle(image, (int(rng.integers(0, 260)), int(rng.integers(0, 120))), int(rng.integers(1, 6)),
                       tuple(int(v) for v in rng.integers(0, 256, 3)), -1)
        cfg = CONFIGS[it % len(CONFIGS)]
        requests = [((int(x - r - m), int(y - r - m), int(x + r + m) + 2, int(y + r + m) + 2),
                     None if k % 2 else (x + rng.normal(0, 2), y + rng.normal(0, 2)))
                    for k, (x, y, r) in enumerate(discs) for m in (rng.integers(0, 12),)]
        got = same(image, requests, cfg, cfg.chroma_axis(), where=f"frame {it}")
        tried += len(got)
        found += sum(b is not None for b in got)
    assert tried > 300 and found > 100


@needs_c
def test_the_axis_and_config_are_read_each_call(webcam_frames):
    # the compiled path keeps the last axis's buffer and the last (frozen) config's fields: a change is still seen
    f, image = webcam_frames[3]
    requests = [(_window(f.markers_px[n], 20), tuple(f.markers_px[n])) for n in NAMES]
    axis = AXIS.copy()
    first = same(image, requests, CFG, axis)
    axis[:] = MarkerConfig(hue_lo=100, hue_hi=110).chroma_axis()         # in place
    moved = same(image, requests, CFG, axis)
    assert all(a.contrast != b.contrast for a, b in zip(first, moved))
    same(image, requests, CFG, axis.astype(np.float64))                  # cv2.transform rounds it to float32
    assert same(image, requests, CFG.replace(max_diameter_px=15.0), axis) == [None] * 4
    assert same(image, requests, CFG.replace(hue_lo=0, hue_hi=40), axis) == [None] * 4
    assert same(image, requests, CFG, axis) == moved
    # the Blobs are made as Blob(...) makes them
    b = moved[0]
    assert type(b) is Blob and vars(b) == vars(Blob(**vars(b))) and list(vars(b)) == list(vars(Blob(**vars(b))))
    # what the compiled path does not take goes to the Python path
    assert _refine.refine(image, requests, CFG, list(AXIS), Blob) is NotImplemented
    assert _refine.refine(image[:, ::2], requests, CFG, AXIS, Blob) is NotImplemented
    assert _refine.refine(image.astype(np.float32), requests, CFG, AXIS, Blob) is NotImplemented
    crop = image[:, :700]                 # not C-contiguous: refine_blobs runs the Python path, float for float
    assert refine_blobs(crop, requests, CFG, AXIS) == refine_blobs_py(crop, requests, CFG, AXIS)
