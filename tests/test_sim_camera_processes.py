"""The sim camera's render processes (rig run --sim in real time): what they draw is what the in-process renderer
draws, the sync LED included; they ignore Ctrl-C (rig's to handle), end with the camera, and end if rig is killed."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from rig.hardware._clock import MonotonicClock
from rig.model import SliderCrank, load_design
from rig.run._config import DEFAULTS
from rig.sim._camera import SimCamera, _start_processes, _worker_render, render_shot
from rig.sim._linkage import LinkagePlant, PlantSpec
from rig.sim._render import Exposure, Led, LedSamples, Renderer, RenderConditions, default_sim_calibration
from rig.sim._webcam import Webcam, WebcamSpec

DESIGN = load_design("paper-optimized")
CAL = default_sim_calibration()
SPEC = WebcamSpec(jpeg_quality=80)


def _renderer():
    return Renderer(CAL, DESIGN, RenderConditions(noise_sigma=0.0), seed=3)   # noise-free: pictures comparable


@pytest.fixture(scope="module")
def pool():
    pool = _start_processes(_renderer(), SPEC, 1, "test-camera")
    yield pool
    pool.shutdown(wait=True)


def _exposure(led_times=None):
    e = Exposure(theta_rate=(0.3, 0.5, 0.9), exposure_s=0.008, readout_s=0.015, gains_bgr=(1.05, 1.0, 0.95),
                 led=Led())
    times = _renderer().led_times(e)
    states = (np.floor(times / 0.004) % 2).astype(bool)    # blinking at 125 Hz: rows differ
    return Exposure(**{**e.__dict__, "led_on": LedSamples(times, states)}), times, states


def test_a_render_process_sends_the_same_jpeg_bytes_as_rendering_in_process(pool):
    e, _, _ = _exposure()
    th = (0.4, 0.7, 1.1)
    here = render_shot(_renderer(), SPEC, th, e)
    there = pool.submit(_worker_render, th, e).result(timeout=60)
    assert here[1] is None and there[1] is None                       # MJPG: bytes, not the picture
    assert here[2] == there[2] and len(there[2]) > 10_000
    assert there[0].image is None and there[0].markers_px == here[0].markers_px
    assert there[0].extra["led_fraction"] == pytest.approx(here[0].extra["led_fraction"])
    assert 0.0 < there[0].extra["led_fraction"] < 1.0                 # the blinking LED, row by row


def test_led_samples_answer_the_times_they_were_taken_at():
    _, times, states = _exposure()
    samples = LedSamples(times, states)
    rng = np.random.default_rng(0)
    pick = rng.permutation(len(times))[:50]
    assert np.array_equal(samples(times[pick]), states[pick])
    assert not LedSamples([], [])(np.array([0.1, 0.2])).any()


def test_render_processes_ignore_ctrl_c(pool):
    pid = next(iter(pool._processes))
    os.kill(pid, signal.SIGINT)
    time.sleep(0.2)
    e, _, _ = _exposure()
    assert pool.submit(_worker_render, (0.2, 0.3, 0.4), e).result(timeout=60)[2]


def _camera():
    plant = LinkagePlant(DESIGN, SliderCrank.from_json(DEFAULTS["actuator"]["geometry"]), PlantSpec())
    clock = MonotonicClock()
    webcam = Webcam(SPEC, 1 / 30, seed=1)
    return SimCamera(_renderer(), plant, lambda t: 3.0 + 2.0 * np.sin(t), clock, fps=30.0, webcam=webcam,
                     processes=True)


def test_a_camera_drawn_in_processes_delivers_decoded_frames_and_counts_every_gap():
    cam = _camera()
    try:
        procs = list(cam._render_pool._processes.values())
        assert len(procs) == 2 and all(p.is_alive() for p in procs)
        frames = [cam.read() for _ in range(12)]
    finally:
        cam.close()
    assert all(f.image.shape == (CAL.image_size[1], CAL.image_size[0], 3) and f.encoded for f in frames)
    for a, b in zip(frames, frames[1:]):
        assert b.sequence - a.sequence - 1 == b.dropped
    assert sum(cam.drop_causes.values()) == cam.dropped_total == sum(f.dropped for f in frames)
    for p in procs:                              # closed with the camera
        p.join(timeout=10)
        assert not p.is_alive()


_KILLED_PARENT = """
import os, sys
from rig.sim._camera import _start_processes
from rig.sim._render import Renderer, RenderConditions, default_sim_calibration
from rig.model import load_design
if __name__ == "__main__":
    pool = _start_processes(Renderer(default_sim_calibration(), load_design(), RenderConditions()), None, 2, "t")
    print(" ".join(str(p) for p in pool._processes), flush=True)
    os._exit(0)            # as after kill -9: no shutdown, no atexit
"""


def test_render_processes_end_when_rig_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(_KILLED_PARENT)
    with open(tmp_path / "out", "w") as out, open(tmp_path / "err", "w") as err:   # files: orphans would hold pipes
        subprocess.run([sys.executable, str(script)], stdout=out, stderr=err, timeout=120)
    pids = [int(p) for p in (tmp_path / "out").read_text().split()]
    assert len(pids) == 2, (tmp_path / "err").read_text()[-2000:]
    deadline = time.monotonic() + 20
    alive = pids
    while alive and time.monotonic() < deadline:
        time.sleep(0.2)
        alive = [p for p in pids if os.path.exists(f"/proc/{p}") and "Z" not in open(f"/proc/{p}/stat").read().split()[2]]
    assert not alive, f"orphaned render processes still running: {alive}"
