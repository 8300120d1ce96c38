"""Benchmark: refine_blobs on the four tracked windows of each frame, compiled (rig.vision._refine) against the Python
path (refine_blobs_py): back to back ("warm"), after a 13 ms sleep as the live loop's between frames ("cold"), and
after that sleep and the windows' decode, as in the loop ("live").

Run: `python -m benchmarks.refine` (300 webcam-twin frames, rendered and MJPEG-encoded as tests/test_vision_blobs_batch
does) or `python -m benchmarks.refine RUN_DIR` (a recorded run: RUN_DIR/frames/*.jpg and the manifest's calibration
and design). A MarkerDetector tracks the frames; each of its tracked refine_blobs calls is timed again, one call at a
time, with time.thread_time() (this thread's CPU: another process's load does not count, its cache pressure does).
Prints medians and p95 in ms, and the largest differences between the two paths' blobs.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def _twin_jpegs(n: int, seed: int = 3) -> tuple[list[bytes], object, object]:
    from rig.model import forward, load_design
    from rig.sim._render import Exposure, Highlight, Renderer, RenderConditions, default_sim_calibration
    from rig.sim._webcam import WebcamSpec, deliver
    from rig.vision._identify import NAMES
    design, cal = load_design("paper-optimized"), default_sim_calibration()
    r = Renderer(cal, design, RenderConditions(noise_sigma=1.5, distractors=6), seed=seed)
    sweep = np.concatenate([np.linspace(3.0, 34.0, n // 2), np.linspace(34.0, 3.0, n - n // 2)])
    pose = forward(design, np.radians(sweep))
    out = []
    for i in range(n):
        ang = 2.0 * i
        hl = Highlight(NAMES[i // 2 % 4], (0.9 * np.cos(ang), 0.9 * np.sin(ang))) if i % 2 == 0 else None
        exposure = Exposure(theta_rate=(0.6, 1.0, 1.6), exposure_s=0.0166, readout_s=0.015, highlight=hl)
        f = r.render(pose.theta1[i], pose.theta2[i], pose.theta3[i], exposure=exposure)
        out.append(deliver(WebcamSpec(jpeg_quality=(65, 80, 90)[i % 3]), f.image))
    return out, cal, design


def _run_jpegs(run_dir: Path) -> tuple[list[bytes], object, object]:
    from rig.model import design_from_dict
    from rig.vision import calibration_from_dict
    manifest = json.loads((run_dir / "manifest.json").read_text())
    frames = sorted((run_dir / "frames").glob("*.jpg"))
    return [p.read_bytes() for p in frames], calibration_from_dict(manifest["calibration"]), \
        design_from_dict(manifest["design"])


def _ms(values) -> dict:
    a = np.asarray(values) * 1e3
    return {"median_ms": round(float(np.median(a)), 4), "p95_ms": round(float(np.percentile(a, 95)), 4)}


def run_refine_benchmark(run_dir: str | None = None, frames: int = 300, cold_s: float = 0.013) -> dict:
    import rig.vision._detector as detector_module
    from rig.hardware._jpeg import JpegPixels
    from rig.vision import MarkerDetector
    from rig.vision._blobs import _refine, refine_blobs, refine_blobs_py
    if _refine is None:
        raise SystemExit("rig.vision._refine is not built: python3 setup.py build_ext --inplace")
    jpegs, cal, design = _run_jpegs(Path(run_dir)) if run_dir else _twin_jpegs(frames)
    det = MarkerDetector(cal, design, readout_s=0.015)
    seen = []
    real = detector_module.refine_blobs

    def spy(image, requests, cfg, axis):
        seen.append((image, requests, cfg, axis))
        return real(image, requests, cfg, axis)
    detector_module.refine_blobs = spy
    times = {k: [] for k in ("c_warm", "py_warm", "c_cold", "py_cold", "c_live", "py_live")}
    worst = {"x_y": 0.0, "contrast_rel": 0.0, "area_rel": 0.0, "cov": 0.0}
    identical = blobs = 0
    try:
        for k, data in enumerate(jpegs):
            seen.clear()
            det.detect(JpegPixels(data), t_s=k / 60)         # as the live loop: only the windows are decoded
            if not seen:
                continue
            args = seen[0]
            boxes = [w for w, _ in args[1]]
            for name, fn in (("c", refine_blobs), ("py", refine_blobs_py)):
                for mode in ("cold", "warm", "live"):
                    if mode != "warm":
                        time.sleep(cold_s)
                    if mode == "live":       # as in the loop: the windows decoded just before
                        args = (JpegPixels(data).windows(boxes),) + args[1:]
                    t0 = time.thread_time()
                    fn(*args)
                    times[f"{name}_{mode}"].append(time.thread_time() - t0)
            for g, w in zip(refine_blobs(*args), refine_blobs_py(*args)):
                if g is None or w is None:
                    assert g is None and w is None
                    continue
                blobs += 1
                identical += g == w
                worst["x_y"] = max(worst["x_y"], abs(g.x - w.x), abs(g.y - w.y))
                worst["contrast_rel"] = max(worst["contrast_rel"], abs(g.contrast / w.contrast - 1))
                worst["area_rel"] = max(worst["area_rel"], abs(g.area_px / w.area_px - 1))
                worst["cov"] = max(worst["cov"], float(np.max(np.abs(np.subtract(g.cov_px2, w.cov_px2)))))
    finally:
        detector_module.refine_blobs = real
    return {"frames": len(jpegs), "tracked_calls": len(times["c_warm"]), "source": run_dir or "webcam twin",
            **{k: _ms(v) for k, v in times.items()},
            "blobs": blobs, "bit_identical_blobs": identical, "max_difference": worst,
            "fused_chroma": bool(_refine.fused_chroma)}


if __name__ == "__main__":
    print(json.dumps(run_refine_benchmark(sys.argv[1] if len(sys.argv) > 1 else None), indent=1))
