"""`rig bench run`: the experiment runner's throughput on this machine (figures and ratios, not a test).

1. Real time: the simulated rig at 60 fps, 1280x720, the default configuration (the webcam twin's MJPG frames,
   recorded as delivered, Rerun logging), for ``seconds``: achieved fps, dropped frames, per-frame processing time
   (detect + compare + record + log) vs the 16.7 ms budget. Baseline in the same run: marker detection alone on
   the same kind of frames (the irreducible per-frame work of the loop; rendering is the simulated camera's, in
   its own threads), so ``processing_vs_detect`` says what comparison, recording and logging cost on top.
2. ``rig run --sim --fast``: wall time of a ``fast_seconds`` profile (VirtualClock), and its speed-up.
3. Dataset size per frame; θ2/θ3 max % error of the default sim run (the fast one, default configuration).
4. The webcam twin's MJPG frames (quality ``jpeg_quality``, recorded as delivered), real time, without and with
   one extra CPU-bound process (``python -c 'while 1: pass'``): rig's own CPU a frame (``thread_time`` of the
   loop thread — JPEG decode (of the tracked windows only, ``jpeg_decoder`` rows), align, detect, compare, record,
   log — plus the grabber thread's read of the frame (dequeue), its file write and its share of the Rerun sender's
   batch (images and everything else logged, FLUSH_EVERY frames a batch); the twin's rendering and JPEG encoding
   run in processes of its own and are excluded), median and p95 against the 4 ms target, drops (the twin's simulated USB losses off), split by whose
   they were: rig's reader leaving no free buffer (``dropped_by_rig``) or the twin's own capture thread and
   renderers falling behind (``dropped_by_the_twin``: the simulator starved, which a real camera's exposures do
   not; ``drop_causes`` has the split), and the on-disk size of a 720p frame against 0.35 MB.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def _bare_decode_cpu_ms(frames: int = 30, quality: int = 90) -> tuple[float, float]:
    """(JPEG decode, detect) CPU ms (thread_time) a 720p frame, nothing else: the MJPG run's irreducible work."""
    import cv2

    from rig.hardware._jpeg import decode_jpeg
    from rig.model import load_design
    from rig.sim._render import Renderer, RenderConditions, default_sim_calibration
    from rig.vision._detector import MarkerDetector
    cal, design = default_sim_calibration(), load_design()
    r = Renderer(cal, design, RenderConditions(noise_sigma=1.5), seed=0)
    det = MarkerDetector(cal, design)
    jpegs = [cv2.imencode(".jpg", r.render_theta1(float(a)).image, [cv2.IMWRITE_JPEG_QUALITY, quality])[1].tobytes()
             for a in np.radians(np.linspace(0, 37, frames))]
    det.detect(decode_jpeg(jpegs[0]))
    decode = detect = 0.0
    for j in jpegs:    # one picture at a time, as the loop does (thirty kept at once would time page faults)
        t = time.thread_time()
        img = decode_jpeg(j)
        t1 = time.thread_time()
        det.detect(img)
        decode, detect = decode + t1 - t, detect + time.thread_time() - t1
    return decode / frames * 1000, detect / frames * 1000


def _bare_ms(frames: int = 60) -> tuple[float, float]:
    """(render ms, detect ms) per 720p frame, nothing else (the baseline)."""
    from rig.model import load_design
    from rig.sim._render import Renderer, RenderConditions, default_sim_calibration
    from rig.vision._detector import MarkerDetector
    cal, design = default_sim_calibration(), load_design()
    r = Renderer(cal, design, RenderConditions(noise_sigma=1.5), seed=0)
    det = MarkerDetector(cal, design)
    th = np.radians(np.linspace(0, 37, frames))
    det.detect(r.render_theta1(0.0).image)
    t = time.perf_counter()
    images = [r.render_theta1(float(a)).image for a in th]
    render_ms = (time.perf_counter() - t) / frames * 1000
    t = time.perf_counter()
    for img in images:
        det.detect(img)
    return render_ms, (time.perf_counter() - t) / frames * 1000


def _mjpg_run(cfg, out: Path, seconds: float, quality: int, busy: bool) -> dict:
    import copy
    import subprocess
    import sys

    from rig.run import run_experiment
    cfg = copy.deepcopy(cfg)
    # the webcam twin's own simulated USB losses off: what is counted is what rig's loop and buffers missed
    cfg["sim"]["camera"].update(fourcc="MJPG", jpeg_quality=quality, drop_rate=0.0)
    hog = subprocess.Popen([sys.executable, "-c", "while 1: pass"]) if busy else None
    try:
        r = run_experiment(cfg, sim=True, fast=False, out_dir=out, duration_s=seconds)
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    images = [p for p in (out / "frames").glob("*") if p.is_file()]
    counts = json.loads((out / "manifest.json").read_text()).get("counts") or {}
    s = r.summary
    causes = s.get("camera_drop_causes") or {}
    res = {"frames": r.frames, "dropped_frames": r.dropped_frames, "status": r.status,
           # whose the drops were: rig's loop left no free buffer ("reader"), or the twin's own capture thread and
           # renderers fell behind (the simulator starved; a real camera's exposures do not wait for the host)
           "dropped_by_rig": causes.get("reader"), "dropped_by_the_twin": causes.get("capture", 0) + causes.get("render", 0)
           if causes else None, "drop_causes": causes or None,
           "cpu_ms_median": s.get("cpu_ms_median"), "cpu_ms_p95": s.get("cpu_ms_p95"), "cpu_target_ms": 4.0,
           "process_cpu_ms_per_frame": s.get("process_cpu_ms_per_frame"),
           # rows: the tracked frames' JPEGs decoded only in their marker windows (rig.hardware._jpegrows built)
           "jpeg_decoder": s.get("jpeg_decoder"), "jpeg_frames_decoded_in_part": s.get("jpeg_frames_decoded_in_part"),
           "wall_ms_p95": s.get("processing_ms_p95"),
           # images left out of recording.rrd because the Rerun sender fell behind (0 when it kept up)
           "rerun_images_skipped": counts.get("rerun_images_skipped"),
           "image_mb_per_frame": sum(p.stat().st_size for p in images) / max(len(images), 1) / 1e6,
           "image_format": sorted({p.suffix for p in images}), "size_target_mb": 0.35,
           "dataset_mb_per_frame": sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) / max(r.frames, 1)
           / 1e6}
    shutil.rmtree(out)
    return res


def run_benchmark(seconds: float = 5.0, fast_seconds: float = 10.0, jpeg_quality: int | None = None) -> dict:
    from rig.run import load_config, run_experiment
    tmp = Path(tempfile.mkdtemp(prefix="rig-bench-run-"))
    try:
        cfg = load_config()
        jpeg_quality = int(jpeg_quality or cfg["sim"]["camera"]["jpeg_quality"])   # default: the twin's
        render_ms, detect_ms = _bare_ms()
        t = time.perf_counter()
        rt = run_experiment(cfg, sim=True, fast=False, out_dir=tmp / "realtime", duration_s=seconds)
        rt_wall = time.perf_counter() - t
        size = sum(p.stat().st_size for p in (tmp / "realtime").rglob("*") if p.is_file())
        shutil.rmtree(tmp / "realtime")
        t = time.perf_counter()
        fast = run_experiment(cfg, sim=True, fast=True, out_dir=tmp / "fast", duration_s=fast_seconds)
        fast_wall = time.perf_counter() - t
        decode_cpu_ms, detect_cpu_ms = _bare_decode_cpu_ms(quality=jpeg_quality)
        mjpg = _mjpg_run(cfg, tmp / "mjpg", seconds, jpeg_quality, busy=False)
        mjpg_busy = _mjpg_run(cfg, tmp / "mjpg-busy", seconds, jpeg_quality, busy=True)
        s = rt.summary
        fps_target = float(cfg["sim"]["fps"])
        expected = math.ceil(seconds * fps_target - 1e-9)   # frames at t in [0, seconds)
        return {
            "width": 1280, "height": 720, "fps_target": fps_target,
            "realtime_seconds": seconds, "realtime_frames": rt.frames, "realtime_expected_frames": expected,
            "achieved_fps": rt.frames / seconds, "dropped_frames": rt.dropped_frames,
            "processing_ms_median": s.get("processing_ms_median"), "processing_ms_p95": s.get("processing_ms_p95"),
            "budget_ms": 1000.0 / fps_target,
            "headroom_p95": (1000.0 / fps_target) / s["processing_ms_p95"] if s.get("processing_ms_p95") else None,
            "baseline_detect_ms": detect_ms, "sim_render_ms": render_ms,
            "processing_vs_detect": s["processing_ms_median"] / detect_ms if s.get("processing_ms_median") else None,
            "realtime_wall_s": rt_wall,
            "fast_simulated_s": fast_seconds, "fast_wall_s": fast_wall, "fast_speedup": fast_seconds / fast_wall,
            "fast_frames": fast.frames,
            "dataset_bytes_per_frame": size / max(rt.frames, 1),
            "theta2_max_error_percent": fast.summary.get("theta2_max_error_percent"),
            "theta3_max_error_percent": fast.summary.get("theta3_max_error_percent"),
            "theta2_max_error_percent_extend": fast.summary.get("theta2_max_error_percent_extend"),
            "theta3_max_error_percent_extend": fast.summary.get("theta3_max_error_percent_extend"),
            "status": [rt.status, fast.status],
            "cpu_ms_p95_default": s.get("cpu_ms_p95"),
            "mjpg_quality": jpeg_quality, "mjpg": mjpg, "mjpg_with_busy_process": mjpg_busy,
            "baseline_decode_cpu_ms": decode_cpu_ms, "baseline_detect_cpu_ms": detect_cpu_ms,
            "mjpg_cpu_p95_vs_decode_detect": (mjpg["cpu_ms_p95"] / (decode_cpu_ms + detect_cpu_ms)
                                              if mjpg.get("cpu_ms_p95") else None),
            "mjpg_cpu_p95_busy_vs_idle": (mjpg_busy["cpu_ms_p95"] / mjpg["cpu_ms_p95"]
                                          if mjpg.get("cpu_ms_p95") and mjpg_busy.get("cpu_ms_p95") else None),
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    import json
    print(json.dumps(run_benchmark(), indent=2))
