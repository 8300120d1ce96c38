"""Benchmark: marker detection on 1280x720 rendered frames, one core, against OpenCV's SimpleBlobDetector.

Run: `rig bench vision --json` or `python -m benchmarks.vision`. Targets: >= 300 fps full frame, >= 1500 fps
tracked. The baseline (HSV mask + SimpleBlobDetector, no identity, no subpixel weighting) runs on the same frames
in the same process; each figure is the best of several passes, so a busy machine shows in all of them alike.
Also reported: the renderer's frame time (target < 6 ms, room for a 60 fps simulated camera) and the centroid
error of the detector on the benchmark frames.
"""

from __future__ import annotations

import json
import time

import numpy as np


def run_vision_benchmark(frames: int = 120, repeats: int = 5, seed: int = 0) -> dict:
    import cv2

    from rig.model import forward, load_design
    from rig.sim._render import Renderer, RenderConditions, default_sim_calibration
    from rig.vision import MarkerConfig, MarkerDetector
    cv2.setNumThreads(1)
    design = load_design()
    cal = default_sim_calibration()
    renderer = Renderer(cal, design, RenderConditions(noise_sigma=2.0, blur_px=2.0, distractors=4), seed=seed)
    pose = forward(design, np.radians(np.linspace(0.0, 37.0, frames)))
    rendered, render_s = [], []
    c0 = time.process_time()
    for i in range(frames):
        t0 = time.perf_counter()
        rendered.append(renderer.render(pose.theta1[i], pose.theta2[i], pose.theta3[i]))
        render_s.append(time.perf_counter() - t0)
    render_cpu_ms = (time.process_time() - c0) / frames * 1e3
    render_ms = float(np.median(render_s) * 1e3)        # median: robust to load spikes from elsewhere
    images = [f.image for f in rendered]
    h, w = images[0].shape[:2]
    det = MarkerDetector(cal, design, MarkerConfig())

    def full():
        for im in images:
            det.reset()
            det.detect(im)

    tracked_count = [0]

    def tracked():
        det.reset()
        det.detect(images[0])
        n = 0
        for im in images[1:]:
            n += det.detect(im).tracked
        tracked_count[0] = n

    cfg = MarkerConfig()
    params = cv2.SimpleBlobDetector_Params()
    params.filterByColor, params.blobColor = True, 255
    params.filterByArea, params.minArea, params.maxArea = True, 40.0, 8000.0
    params.filterByCircularity, params.minCircularity = True, 0.6
    params.filterByInertia = params.filterByConvexity = False
    blob = cv2.SimpleBlobDetector_create(params)

    def baseline():
        for im in images:
            hsv = cv2.cvtColor(im, cv2.COLOR_BGR2HSV)
            mask = cv2.inRange(hsv, (cfg.hue_lo, cfg.sat_min, cfg.val_min), (cfg.hue_hi, 255, 255))
            blob.detect(mask)

    # Interleaved passes, best of each: a load spike from elsewhere hits all three alike.
    # CPU time of this process too: on a machine shared with other jobs it is the steadier figure.
    best = {"full": np.inf, "tracked": np.inf, "baseline": np.inf}
    cpu = dict(best)
    for _ in range(repeats):
        for key, fn in (("full", full), ("tracked", tracked), ("baseline", baseline)):
            t, c = time.perf_counter(), time.process_time()
            fn()
            best[key] = min(best[key], time.perf_counter() - t)
            cpu[key] = min(cpu[key], time.process_time() - c)
    fps_full = frames / best["full"]
    fps_tracked = (frames - 1) / best["tracked"]       # the first frame of each pass is a full search
    fps_base = frames / best["baseline"]
    # Accuracy on the same frames (tracked pass), so the speed is not bought with precision.
    det.reset()
    errs = []
    for f in rendered:
        d = det.detect(f.image)
        errs += [np.subtract(d.markers[n], f.markers_px[n]) for n in d.markers]
    errs = np.array(errs)
    return {
        "fps_full_frame": fps_full, "fps_tracked": fps_tracked, "baseline_fps": fps_base,
        "width": w, "height": h, "frames": frames,
        "full_over_baseline": fps_full / fps_base, "tracked_over_baseline": fps_tracked / fps_base,
        "tracked_over_full": fps_tracked / fps_full, "tracked_fraction": tracked_count[0] / (frames - 1),
        "cpu_fps_full_frame": frames / cpu["full"], "cpu_fps_tracked": (frames - 1) / cpu["tracked"],
        "cpu_baseline_fps": frames / cpu["baseline"],
        "render_ms": render_ms, "render_cpu_ms": render_cpu_ms, "centroid_rms_px": float(np.sqrt(np.mean(np.sum(errs ** 2, axis=1)))),
        "targets": {"fps_full_frame": 300, "fps_tracked": 1500, "render_ms": 6.0},
        "threads": 1, "conditions": "noise 2 DN, blur 2 px, 4 distractors",
    }


if __name__ == "__main__":
    print(json.dumps(run_vision_benchmark()))
