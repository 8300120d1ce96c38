"""The executor: runs a plan (rig.run._plan) on an actuator and a camera, records a dataset, logs to Rerun.

One loop, paced by the camera (its ``read`` waits for the next frame on the rig's one clock): each turn it
advances the plan (starts a move, notices a move settled or a hold over), reads a frame, drains the actuator's
telemetry, aligns the stroke to the frame time, detects markers, compares with the model and records.
PyMeasure's rule: shutdown always runs. Whatever ends the run (profile done, duration, SIGINT/SIGTERM, camera or
link lost, actuator fault, full disk, a bug), the actuator is stopped first, then the dataset is closed with the
status (complete | aborted | failed) and the reason.
"""

from __future__ import annotations

import bisect
import gc
import math
import platform
import signal
import subprocess
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, is_dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from rig._jsonable import jsonable
from rig.data import DatasetWriter, RunLog
from rig.data._rerun import LINKAGE_MM, LINKAGE_PX, MEASURED_COLOR
from rig.errors import ActuatorFault, CorruptFrameError, DatasetError, DeviceTimeout, RigError
from rig.hardware._clock import utc_offset
from rig.hardware._grabber import Grabber
from rig.hardware._jpeg import JpegPixels, decode_jpeg, partial_decoder
from rig.hardware._messages import POSITION_AGE_S
from rig.run._compare import model_angles_deg, percent_errors, run_summary
from rig.hardware._protocol_codes import Event
from rig.run._duty import DutyBudget
from rig.run._plan import Capture, Hold, Move
from rig.vision._led import OUT_OF_VIEW as LED_OUT_OF_VIEW

POINTS = ("J1", "J2", "J3", "TIP")
#: How long a lost serial link may take to come back before the run fails. The driver calls it lost after 250 ms
#: without a valid frame (a starved host or harness on a loaded machine does that too); the firmware's own 500 ms
#: watchdog stops the motor meanwhile if the host is really gone, and the telemetry then shows the fault.
LINK_GRACE_S = 1.0
#: Corrupt camera frames (undecodable JPEGs: a USB glitch) in a row before the run fails: 0.5 s at 60 fps. One is
#: flagged ``corrupt_frame`` and recorded as delivered; a camera whose frames stay undecodable is broken.
CORRUPT_IN_A_ROW_MAX = 30
#: The live sync estimate: from this much run time on, every LIVE_SYNC_EVERY_S, over the last LIVE_SYNC_WINDOW_S.
LIVE_SYNC_FROM_S, LIVE_SYNC_EVERY_S, LIVE_SYNC_WINDOW_S = 3.0, 2.0, 30.0
_SUMMARY_COLUMNS = ("phase", "theta1_deg", "theta2_deg", "theta3_deg", "theta2_model_deg", "theta3_model_deg")
_FIT_COLUMNS = ("frame", "t_s", "phase", "cycle", "stroke_mm", "theta1_deg", "theta2_deg", "theta3_deg", "flags")


@dataclass
class RunResult:
    dataset: Path
    status: str
    reason: str
    frames: int
    dropped_frames: int
    summary: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"dataset": str(self.dataset), "status": self.status, "reason": self.reason, "frames": self.frames,
                "dropped_frames": self.dropped_frames,
                "theta2_max_error_percent": self.summary.get("theta2_max_error_percent"),
                "theta3_max_error_percent": self.summary.get("theta3_max_error_percent"),
                **{k: v for k, v in self.summary.items() if k not in ("frames",)}}


class _Finished(Exception):
    """Internal: the run ended normally (profile done, duration reached)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def restore_signals(old: dict) -> None:
    """Give SIGINT/SIGTERM back to the handlers a run replaced (``Runner.old_signals``)."""
    for sig, handler in old.items():
        signal.signal(sig, handler)


class _Stop(Exception):
    """Internal: end the run with a status and a reason."""

    def __init__(self, status: str, reason: str) -> None:
        super().__init__(reason)
        self.status, self.reason = status, reason


def _git_sha() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=2)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def software_versions() -> dict:
    import cv2
    import rerun

    import rig
    return {"rig": getattr(rig, "__version__", "0"), "git_sha": _git_sha(), "python": platform.python_version(),
            "numpy": np.__version__, "opencv": cv2.__version__, "rerun": rerun.__version__,
            "platform": platform.platform()}


class Runner:
    """Everything a run needs, already opened and checked; :meth:`run` executes one plan."""

    def __init__(self, *, config: dict, design, geometry, actuator, camera, calibration, detector, out_dir,
                 clock, truth: dict | None = None, duration_s: float | None = None, rerun_spawn: bool = False,
                 rerun_connect: str | None = None, on_frame=None, write_bytes=None, sources: dict | None = None,
                 notify=None, clear_fault: bool = False, led_probe=None):
        self.config, self.design, self.geometry = config, design, geometry
        self.clear_fault = clear_fault   # a fault latched at connect: show why and clear it (else: refuse)
        # run() leaves its handlers (harmless by then) in place, and the ones from before in old_signals, for the
        # caller to restore_signals() once it has let go of the parts: a late signal then cannot land in a part's
        # __del__ as a traceback
        self.keep_signals = False
        self.old_signals: dict = {}
        self.actuator, self.camera, self.calibration, self.detector = actuator, camera, calibration, detector
        self.out_dir = Path(out_dir)
        self.clock = clock
        self.truth = truth
        self.duration_s = duration_s
        self.rerun_spawn, self.rerun_connect = rerun_spawn, rerun_connect
        self.on_frame = on_frame
        self.write_bytes = write_bytes
        self.sources = sources or {}
        self.notify = notify or (lambda message: None)   # one line for the user (the CLI: stderr)
        self.led_probe = led_probe                         # rig.vision._led.LedProbe: the sync LED's region
        # kept for the run's sync estimate at its end (rig.analysis._sync): what the tables also hold
        self._sync_frames: list[tuple] = []      # (t_s, led level, led row px, exposure s)
        self._led_rows: list[dict] = []
        self._tel_rows: list[tuple] = []         # (t_s, device_t_s, position_mm)
        self._fit_rows: list[tuple] = []         # _FIT_COLUMNS of each frame: the profile fallback's as-built fit
        self._live_sync_job = self._live_sync_pool = None   # real time: the live estimate's worker
        self._live_latency_s = 0.0               # subtracted from a frame's stamp for its stroke, once the LED locked
        self._next_live_sync_s = LIVE_SYNC_FROM_S
        from rig.hardware._messages import wire_s
        from rig.hardware._protocol_codes import BAUD, Message
        self._wire_s = wire_s(Message.TELEMETRY, BAUD)   # a telemetry frame's time on the wire (stamped, then sent)
        rec = config["recording"]
        self.min_model_deg = float(rec["percent_error_min_model_deg"])
        self.tol_mm = float(config["actuator"]["settle_tolerance_mm"])
        self.move_timeout_s = float(config["actuator"]["move_timeout_s"])
        self._stop_request: str | None = None
        self._shutting_down = False
        self._hurry: str | None = None      # a signal during shutdown: finish faster (no .rrd flush), never cut
        self._recording_failed = False      # the dataset's writer failed (a full disk, say)
        # for frame alignment: measurement times on the rig clock and positions (mm), as two deques of floats (a
        # frame's interpolation takes them as arrays at C speed)
        self._tel, self._tel_mm = deque(maxlen=256), deque(maxlen=256)
        self._offsets = deque(maxlen=100)    # recent t_host − t_device (≈ 2 s of telemetry)
        self._latest_tel = None
        self._link_lost_at: float | None = None   # rig clock time the actuator link was first seen lost
        self._last_device_t: float | None = None
        self.frames = 0
        self.dropped = 0
        self.errors_pct = {2: [], 3: []}
        self.live = {}
        self._summary_rows: list[tuple] = []
        self.processing_s: list[float] = []   # wall time to detect, compare, record and log each frame
        self.cpu_s: dict[int, float] = {}      # frame -> loop-thread CPU: read/decode, align, detect, record, log
        self.jpeg_frames = self.jpeg_frames_in_part = 0     # MJPG frames decoded in the loop; of them, only in part
        self.corrupt_frames = self._corrupt_in_a_row = 0    # undecodable camera frames (flagged), and the last run
        self._stamps: dict[str, int] = {}
        a = config["actuator"]
        self.duty = DutyBudget(a["rated_duty"], a["duty_window_s"])

    # -- signals ---------------------------------------------------------------------------------------------
    def request_stop(self, reason: str) -> None:
        """Ask the loop to stop at the next turn (≤ one frame); the actuator is stopped first."""
        self._stop_request = reason

    def _on_signal(self, signum, _frame) -> None:
        name = signal.Signals(signum).name
        if not self._shutting_down:
            self.request_stop(f"{name} received")
        elif self._hurry is None:
            # Shutdown is under way (actuator stop, dataset close): cutting it would leave the manifest 'running'
            # and the tables unmerged. A second signal only skips what is not data (the .rrd flush).
            self._hurry = f"{name} received during shutdown"
            self.notify(f"rig: {name} during shutdown: finishing the dataset without waiting for the Rerun flush")

    def _install_signals(self):
        """SIGINT/SIGTERM stop the run; they stay caught until the dataset is closed (see :meth:`_on_signal`)."""
        if threading.current_thread() is not threading.main_thread():
            return {}
        old = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, self._on_signal)
        return old

    # -- the run ---------------------------------------------------------------------------------------------
    def _manifest(self) -> dict:
        return {
            "software": software_versions(),
            "configuration": {k: v for k, v in self.config.items()},
            "calibration": self.calibration.to_dict() if self.calibration is not None else None,
            "design": self.design.to_file_dict(),
            "actuator_geometry": self.geometry.to_json(),
            "sources": self.sources,
            "clock": getattr(self.clock, "source", type(self.clock).__name__),
            "camera": self._camera_manifest(),
            "truth": self.truth,
            "led": self.led_probe.manifest() if self.led_probe is not None else None,
            "streams": {"frames": "tables/frames.parquet", "telemetry": "tables/telemetry.parquet",
                        "events": "tables/events.parquet", "led_edges": "tables/led_edges.parquet",
                        "images": "frames/*.jpg|bmp" if self.config["recording"]["frame_format"] == "camera"
                        else f"frames/*.{self.config['recording']['frame_format']}",
                        "recording": "recording.rrd"},
        }

    def _camera_manifest(self) -> dict:
        """What was asked of the camera and what it does (``report`` of a live source), and its stamps."""
        cam = self.camera
        report = dict(getattr(cam, "report", None) or {})
        report.setdefault("source", getattr(cam, "source", ""))
        report.setdefault("image_size", list(cam.image_size) if getattr(cam, "image_size", None) else None)
        if self._stamps:     # by the frames seen: driver | sim | arrival (mixed: the counts say how many)
            report["stamp"] = max(self._stamps, key=self._stamps.get)
            report["stamps"] = dict(self._stamps)
        note = getattr(getattr(cam, "_tracker", None), "note", None)
        if note:
            report["stamp_note"] = note
        return report

    def run(self, plan) -> RunResult:
        if hasattr(self.detector, "prepare"):    # before the clock starts and the camera streams
            self.detector.prepare()
        if hasattr(self.camera, "lazy_jpeg"):   # MJPG frames are decoded in the loop, where the detector looks
            self.camera.lazy_jpeg = True
        if getattr(self.camera, "live", False) and getattr(self.clock, "source", "") != "virtual":
            # frames are taken off the camera by a thread of their own as they come: the loop's pauses cost none
            got = (getattr(self.camera, "report", None) or {}).get("got") or {}
            self.camera = Grabber(self.camera, getattr(self.camera, "fps", None) or got.get("fps"))
        try:
            self._open_outputs()
        except BaseException:
            for part in (self.actuator, self.camera):   # nothing moved yet: release the port and the camera
                try:
                    part.close()
                except Exception:  # noqa: BLE001
                    pass
            raise
        self.t0, offset, uncertainty = utc_offset(self.clock)
        virtual = getattr(self.clock, "source", "") == "virtual"
        self.writer.set_time_origin(self.t0 + offset, clock=getattr(self.clock, "source", type(self.clock).__name__),
                                    utc_offset_s=offset, utc_offset_uncertainty_s=uncertainty,
                                    note="virtual clock (--fast): t_utc is the start time plus simulated time"
                                    if virtual else "t_utc = t0_utc + t_s; the host's UTC is as good as its NTP sync")
        status, reason = "complete", "profile finished"
        old_signals = self._install_signals()
        # Everything built so far (the libraries' objects: a few hundred thousand) out of the collector's sight
        # for the run: a full collection of them took 67 ms at 60 fps, longer than a camera's 2-4 buffers last.
        gc.collect()
        gc.freeze()
        try:
            self._event("start", "run started", sources=self.sources)
            self._connect()
            self._check_camera()
            reason = self._loop(plan)
        except _Stop as stop:
            status, reason = stop.status, stop.reason
        except DatasetError as exc:
            status, reason = "failed", f"recording stopped: {exc}"
            self._recording_failed = True
        except (ActuatorFault, DeviceTimeout) as exc:
            status, reason = "failed", f"actuator: {exc}"
        except RigError as exc:
            status, reason = "failed", str(exc)
        except KeyboardInterrupt:
            status, reason = "aborted", "interrupted (KeyboardInterrupt)"
        except Exception as exc:  # a bug must still leave the actuator stopped and the data closed
            status, reason = "failed", f"internal error: {type(exc).__name__}: {exc}"
        finally:
            if status == "complete" and self.frames == 0:   # an empty run is never a success
                status, reason = "failed", (f"no frame recorded ({reason}): camera "
                                            f"{self.sources.get('camera', '')} delivered no image; is it a video "
                                            "or an image sequence?")
            self._shutting_down = True
            if status != "complete":
                self.notify(f"rig: run {status}: {reason}; stopping the actuator and closing the dataset")
            stopped = self._safe_stop()
        try:
            if stopped:
                reason = f"{reason}; {stopped}"
            return self._close(status, reason)
        finally:
            gc.unfreeze()    # collectable again: a process running many runs does not keep each one's garbage
            self.old_signals = old_signals
            if not self.keep_signals:
                restore_signals(old_signals)

    def _open_outputs(self) -> None:
        rec = self.config["recording"]
        kw = {} if self.write_bytes is None else {"write_bytes": self.write_bytes}
        self.writer = DatasetWriter(self.out_dir, self._manifest(), png_compression=int(rec["png_compression"]),
                                    frame_format=str(rec["frame_format"]),
                                    image_workers=int(rec["image_workers"]),
                                    flush_interval_s=float(rec["flush_interval_s"]), run_clock=self.clock.now,
                                    **kw)
        try:
            self.log = RunLog(path=self.out_dir / "recording.rrd", spawn=self.rerun_spawn,
                              connect_url=self.rerun_connect, recording_id=self.writer.manifest["uid"],
                              image_every=int(rec["rerun_image_every"]), jpeg_quality=int(rec["rerun_jpeg_quality"]),
                              skip_when_behind=getattr(self.clock, "source", "") != "virtual")
        except BaseException as exc:   # the dataset is started: it must not stay 'running'
            self.writer.close("failed", f"the Rerun recording could not start: {exc}")
            raise
        self.log.log_static(run_info={"run": self.writer.manifest["uid"], "start_time": self.writer.manifest["start_time"],
                                      "design": self.design.name, "sources": self.sources,
                                      "calibration": getattr(self.calibration, "source", None) or None},
                            calibration=self.calibration, design=self.design)

    def _connect(self) -> None:
        act = self.actuator
        info = act.connect()
        self.writer.update_manifest(firmware={"firmware": getattr(info, "firmware", None),
                                              "protocol": getattr(info, "protocol", None),
                                              "build": getattr(info, "build", None),
                                              "source": getattr(info, "source", getattr(act, "source", None))})
        a = self.config["actuator"]
        act.set_limits(a["min_mm"], a["max_mm"], a["max_speed_mm_s"])
        tel = act.status()   # the handshake's own STATUS reply: no extra wait
        if getattr(tel, "latched", False):
            from rig.hardware._messages import fault_names, fault_reasons
            state = getattr(tel.state, "name", tel.state)
            if not self.clear_fault:
                raise _Stop("failed", f"actuator is {state} ({', '.join(fault_names(tel.faults)) or 'latched'}) at "
                                      f"{tel.position_mm:.3f} mm before the run; see why and clear it with `rig "
                                      "actuator clear`, or run with --clear-fault")
            reasons = fault_reasons(tel.faults) or [f"{state}: latched with no fault bit"]
            act.clear_fault()
            # telemetry sent before the clear (all in by its acknowledgement): kept, not taken for a new fault
            self._record_telemetry(act.poll())
            self._event("warning", f"actuator was {state} at connect ({'; '.join(reasons)}): cleared "
                                   "(--clear-fault)", faults=fault_names(tel.faults))
        self._event("device", f"connected {getattr(act, 'source', '')} firmware {getattr(info, 'firmware', '?')}",
                    source=getattr(act, "source", ""), firmware=getattr(info, "firmware", None),
                    protocol=getattr(info, "protocol", None))

    _checked_frame = None

    def _check_camera(self) -> None:
        """Before anything moves: re-solve the plane from the stand's reference markers in one frame; a camera that
        moved since its calibration fails the run with the numbers (rig.vision check_plane)."""
        from rig.calibration._plane import check_plane, plane_check_message
        chk, cal = self.config.get("calibration_check") or {}, self.calibration
        if not chk.get("enabled", True) or cal is None or cal.plane is None or not cal.plane.references:
            return
        if hasattr(self.camera, "idle"):   # a virtual-clock camera exposes the next frame ahead: keep the link fed
            self.camera.idle = self._drain_actuator
        for attempt in range(5):    # a corrupt frame (a USB glitch) is not the camera's last word
            frame = self.camera.read()
            if frame is None:
                return               # no frame at all: the run fails on that in its loop, with that reason
            if frame.image is not None:
                break
            try:                     # an undecoded MJPG frame (lazy_jpeg): this check needs all of it
                frame.image = decode_jpeg(frame.encoded, getattr(self.camera, "source", "camera"))
                break
            except CorruptFrameError as exc:
                if attempt == 4:
                    raise _Stop("failed", f"camera: its first 5 frames do not decode ({exc})") from None
                self._event("warning", f"camera frame before the check does not decode, not recorded: {exc}")
        report = check_plane(frame.image, cal, self.design, max_shift_mm=float(chk["max_shift_mm"]),
                             max_theta_deg=float(chk["max_theta_deg"]))
        self.writer.update_manifest(camera_check=report)
        if not report["ok"]:
            raise _Stop("failed", plane_check_message(report))
        self._checked_frame = frame          # recorded as the run's first frame: no frame is lost to the check
        self._event("check", f"camera has not moved: markers within {report['shift_mm']:.2f} mm, angles within "
                             f"{report['theta_error_deg']:.2f} deg of the calibration")

    def _loop(self, plan) -> str:
        """Run the plan; returns why it ended normally (raises _Stop otherwise)."""
        self._steps = iter(plan)
        self._step, self._step_t0 = None, 0.0
        self._capture_interval, next_capture = 0.0, -math.inf
        self._phase, self._cycle, self._cmd_mm = "home", 0, math.nan
        # (time, phase, cycle, commanded mm) at every step start: a frame is stamped with the step that was running
        # when it was *captured* (a buffered or look-ahead camera delivers it later)
        self._step_times: list[float] = [-math.inf]
        self._step_states: list[tuple] = [("home", 0, math.nan)]
        if hasattr(self.camera, "idle"):
            self.camera.idle = self._service     # a camera waiting on a virtual clock keeps the rig serviced
        self._cpu0 = time.process_time()
        self._sim_clocks: dict[int, int] = {}
        try:
            while True:
                t_cpu = time.thread_time()
                self._service()
                frame, self._checked_frame = (self._checked_frame or self.camera.read()), None
                self._drain_actuator()
                if frame is None:
                    if getattr(self.camera, "live", True):
                        raise _Stop("failed", f"camera {getattr(self.camera, 'source', '')} delivered no frame")
                    self._event("device", "camera stream ended", source=getattr(self.camera, "source", ""))
                    return "camera stream ended (replayed frames all read)"
                self.dropped += frame.dropped
                if frame.dropped:
                    self._event("warning", f"{frame.dropped} camera frame(s) dropped before frame {frame.index}",
                                dropped=frame.dropped, before_frame=frame.index)
                t_rel = frame.t_s - self.t0
                if self._capture_interval > 0:
                    if t_rel < next_capture - 1e-9:
                        continue
                    next_capture = next_capture + self._capture_interval if math.isfinite(next_capture) \
                        else t_rel + self._capture_interval
                t_proc = time.perf_counter()
                phase, cycle, cmd_mm = self._step_states[bisect.bisect_right(self._step_times, frame.t_s) - 1]
                self._record_frame(frame, t_rel, phase, cycle, cmd_mm)
                if self._corrupt_in_a_row >= CORRUPT_IN_A_ROW_MAX:    # recorded, then the run stops
                    raise _Stop("failed", self._corrupt_reason)
                self.processing_s.append(time.perf_counter() - t_proc)
                # the loop's CPU for this frame, and the grabber's for reading it (dequeue, decode)
                self.cpu_s[self.frames - 1] = time.thread_time() - t_cpu + getattr(frame, "read_cpu_s", 0.0)
                if self.frames <= 2:
                    self._find_sim_threads()
                self.writer.raise_if_failed()
        except _Finished as done:
            return done.reason
        finally:
            self._process_cpu_s = time.process_time() - self._cpu0 - self._sim_cpu_s()
            if hasattr(self.camera, "idle"):
                self.camera.idle = None

    def _find_sim_threads(self) -> None:
        """The simulated camera's threads (rendering, encoding: not the rig's own work), for the CPU figures."""
        for th in threading.enumerate():
            if th.name.startswith("rig-sim") and th.ident not in self._sim_clocks:
                try:
                    self._sim_clocks[th.ident] = time.pthread_getcpuclockid(th.ident)
                except (AttributeError, OSError):   # not on this platform
                    pass

    def _sim_cpu_s(self) -> float:
        total = 0.0
        for cid in getattr(self, "_sim_clocks", {}).values():
            try:
                total += time.clock_gettime(cid)
            except OSError:   # the thread is gone
                pass
        return total

    def _service(self) -> None:
        """Stop request, duration, plan progress, actuator I/O: every loop turn and while a camera waits."""
        if self._stop_request:
            raise _Stop("aborted", self._stop_request)
        now = self.clock.now()
        if self.duration_s is not None and now - self.t0 >= self.duration_s - 1e-9:
            raise _Finished(f"duration {self.duration_s:g} s reached")
        while self._step is None or self._step_done(self._step, now - self._step_t0):
            step = self._step = next(self._steps, None)
            if step is None:
                raise _Finished("profile finished")
            self._step_t0 = now
            self._phase, self._cycle = step.phase, step.cycle
            if isinstance(step, Capture):
                self._capture_interval = step.interval_s
            elif isinstance(step, Move):
                self._cmd_mm = step.target_mm
                self.actuator.start_move(step.target_mm, step.speed_mm_s)
                self._event("step", f"move to {step.target_mm:.3f} mm at {step.speed_mm_s:g} mm/s "
                                    f"({step.phase} {step.cycle})", step="move", target_mm=step.target_mm,
                            speed_mm_s=step.speed_mm_s, phase=step.phase, cycle=step.cycle)
            elif isinstance(step, Hold):
                self._event("step", f"hold {step.duration_s:g} s ({step.phase} {step.cycle})", step="hold",
                            duration_s=step.duration_s, phase=step.phase, cycle=step.cycle)
            if now > self._step_times[-1]:
                self._step_times.append(now)
                self._step_states.append((self._phase, self._cycle, self._cmd_mm))
            else:   # several steps started at the same instant: the last one is what runs
                self._step_states[-1] = (self._phase, self._cycle, self._cmd_mm)
        self._drain_actuator()

    def _step_done(self, step, elapsed_s: float) -> bool:
        if isinstance(step, Capture):
            return True
        if isinstance(step, Hold):
            return elapsed_s >= step.duration_s
        tel = self._latest_tel
        if elapsed_s > self.move_timeout_s:
            raise _Stop("failed", f"move to {step.target_mm:.3f} mm did not settle within {self.move_timeout_s:g} s "
                                  f"(at {getattr(tel, 'position_mm', float('nan')):.3f} mm); check the actuator")
        if tel is None or tel.t_host_s < self.t0 + 1e-9 or elapsed_s <= 0:
            return False
        state = getattr(tel.state, "name", str(tel.state))
        return abs(tel.position_mm - step.target_mm) <= self.tol_mm and state != "MOVING" \
            and abs(tel.target_mm - step.target_mm) <= 1e-3 + self.tol_mm

    def _drain_actuator(self) -> None:
        act = self.actuator
        tels = act.poll()
        self._record_telemetry(tels)
        if tels:
            last = tels[-1]
            if int(last.faults) or getattr(last.state, "name", "") in ("FAULT", "ESTOP"):
                raise _Stop("failed", f"actuator fault: state {getattr(last.state, 'name', last.state)}, "
                                      f"faults {last.faults!r}")
        for ev in act.events():   # a DeviceEvent or a LinkEvent: its type and fields, nested (they have a "kind")
            fields = jsonable(ev) if is_dataclass(ev) else {"text": str(ev)}
            name = fields.get("event") or fields.get("kind") or ""
            self._event("device", f"{type(ev).__name__} {name}".strip(),
                        device_event={"type": type(ev).__name__, **fields})
        if hasattr(act, "led_edges"):
            edges = act.led_edges()
            if edges:
                rows = [{"t_s": e.t_host_s - self.t0, "device_t_s": e.t_device_s, "level": int(e.event == Event.LED_ON)}
                        for e in edges]
                self._led_rows.extend(rows)
                self.writer.add_led_edges(rows)
        if self.duty.exceeded:
            raise _Stop("failed", f"duty-cycle budget: {self.duty.describe()}; let the motor cool (the rest of the "
                                  "window) before the next run")
        problem = getattr(act, "link_problem", None)
        if problem and problem != "closed":
            self._link_trouble(act, problem)
        elif self._link_lost_at is not None:
            self._event("warning", f"actuator link back after {1e3 * (self.clock.now() - self._link_lost_at):.0f} ms",
                        link="restored")
            self._link_lost_at = None

    def _link_trouble(self, act, problem: str) -> None:
        """A lost link: wait up to LINK_GRACE_S for it (re-verifying the device as soon as frames come back)."""
        now = self.clock.now()
        if self._link_lost_at is None:
            self._link_lost_at = now
            self._event("warning", f"actuator link lost ({problem}); waiting up to {LINK_GRACE_S:g} s for it",
                        link="lost")
        try:
            act.status()   # frames back: re-handshakes (settings sent again) before anything else is sent
        except RigError:
            if now - self._link_lost_at > LINK_GRACE_S:
                raise _Stop("failed", f"actuator link lost: {problem}") from None

    def _record_telemetry(self, tels) -> None:
        rows = []
        for tel in tels:
            self._tel.append(self._measured_at(tel))
            self._tel_mm.append(float(tel.position_mm))
            t = tel.t_host_s - self.t0
            state = getattr(tel.state, "name", str(tel.state))
            self._tel_rows.append((t, tel.t_device_s, tel.position_mm))
            rows.append({"t_s": t, "device_t_s": tel.t_device_s, "position_mm": tel.position_mm,
                         "target_mm": tel.target_mm, "output": tel.output, "state": state, "faults": int(tel.faults),
                         "adc_raw": getattr(tel, "adc", None)})
            self.duty.add(tel.t_device_s, state)
            self.log.log_telemetry(t, tel.t_device_s, tel.position_mm, tel.target_mm, tel.output)
        if tels:
            self._latest_tel = tels[-1]
            self.writer.add_telemetry(rows)

    def _measured_at(self, tel) -> float:
        """When a telemetry sample was measured, on the rig clock: the device time its position describes (half a
        control tick before the stamp) + the smallest recent host−device offset, less the frame's time on the wire
        (it was stamped before it was sent). Host receipt times carry the reader's scheduling jitter; the device clock does not, and the minimum
        over ~2 s tracks drift between the clocks. A firmware reset (device time going back) restarts the window."""
        reset = self._tel and self._last_device_t is not None and tel.t_device_s < self._last_device_t
        if reset:
            self._offsets.clear()
        self._last_device_t = tel.t_device_s
        self._offsets.append(tel.t_host_s - tel.t_device_s)
        t = tel.t_device_s - POSITION_AGE_S + min(self._offsets) - self._wire_s
        # A new, smaller offset would move this stamp before the previous one; _stroke_at interpolates over the
        # stamps and needs them in order.
        return t if reset or not self._tel else max(t, self._tel[-1])

    def _stroke_at(self, t: float) -> float:
        """Actuator position at time t: linear interpolation of telemetry by measurement time (≤ 50 ms
        extrapolation past the last sample)."""
        if not self._tel:
            return math.nan
        ts = np.fromiter(self._tel, float, len(self._tel))
        ps = np.fromiter(self._tel_mm, float, len(self._tel_mm))
        if t <= ts[-1] or len(ts) < 2:
            return float(np.interp(t, ts, ps))
        dt = ts[-1] - ts[-2]
        slope = (ps[-1] - ps[-2]) / dt if dt > 0 else 0.0
        return float(ps[-1] + slope * min(t - ts[-1], 0.05))

    def _pixels(self, frame):
        """The frame's picture, or for an undecoded MJPG frame its JPEG, decoded only where the detector and the
        sync-LED probe look (rig.hardware._jpeg.JpegPixels)."""
        if frame.image is not None:
            return frame.image
        probe = self.led_probe
        return JpegPixels(frame.encoded, getattr(self.camera, "source", "camera"),
                          keep=[probe.mask[0]] if probe is not None and probe.in_view else ())

    def _corrupt(self, frame, exc: CorruptFrameError):
        """An undecodable frame (a USB glitch): flagged, no markers, the track restarts; many in a row stop the
        run. Returns the frame's Detection."""
        from rig.vision import Detection
        self.corrupt_frames += 1
        self._corrupt_in_a_row += 1
        if self._corrupt_in_a_row == 1:
            self._event("warning", f"camera frame {frame.index} does not decode: flagged corrupt_frame, recorded "
                                   f"as delivered ({exc})", frame=self.frames)
        self._corrupt_reason = f"camera: {self._corrupt_in_a_row} frames in a row do not decode ({exc})"
        self.detector.reset()
        return Detection(missing=list(POINTS), flags=[f"missing:{n}" for n in POINTS] + ["corrupt_frame"])

    def _record_frame(self, frame, t_rel: float, phase: str, cycle: int, cmd_mm: float) -> None:
        corrupt = False
        try:
            pixels = self._pixels(frame)
            det = self.detector.detect(pixels, t_s=frame.t_s)
            seen = pixels.windows(()) if isinstance(pixels, JpegPixels) else pixels    # (the LED's box is exact)
            self._corrupt_in_a_row = 0
        except CorruptFrameError as exc:
            det, seen, pixels, corrupt = self._corrupt(frame, exc), None, None, True
        th = [math.nan if v is None else float(v) for v in det.theta_deg]
        if self.led_probe is not None:
            self._live_sync(t_rel)
        t_stroke = frame.t_s - self._live_latency_s     # the exposure, once the sync LED has measured the latency
        stroke = self._stroke_at(t_stroke)
        m1, m2, m3, mflags = model_angles_deg(self.design, self.geometry, stroke, th[0])
        flags = list(det.flags) + mflags
        led_level, led_row = self.led_probe.measure(seen) if self.led_probe is not None and not corrupt \
            else (math.nan,) * 2
        if self.led_probe is not None and not corrupt and not math.isfinite(led_level):
            flags.append(LED_OUT_OF_VIEW)
        exposure_s = frame.exposure_s if getattr(frame, "exposure_s", None) else math.nan
        row = {"frame": self.frames, "t_s": t_rel, "phase": phase, "cycle": cycle, "stroke_cmd_mm": cmd_mm,
               "stroke_mm": stroke, "stroke_at_s": t_stroke - self.t0, "theta1_deg": th[0], "theta2_deg": th[1], "theta3_deg": th[2],
               "theta1_model_deg": m1, "theta2_model_deg": m2, "theta3_model_deg": m3,
               "missing": list(det.missing), "flags": flags,
               "sequence": frame.sequence, "dropped": frame.dropped, "stamp": frame.stamp,
               "led_level": led_level, "led_row_px": led_row, "exposure_s": exposure_s}
        for name in POINTS:
            x, y = det.markers.get(name, (math.nan, math.nan))
            row[f"{name}_x"], row[f"{name}_y"] = x, y
            row[f"{name}_blur_px"] = det.blur_px.get(name, math.nan)
        truth = frame.truth or {}
        tt = truth.get("theta_deg", (math.nan,) * 3)
        row.update(truth_theta1_deg=tt[0], truth_theta2_deg=tt[1], truth_theta3_deg=tt[2],
                   truth_stroke_mm=truth.get("stroke_mm", math.nan),
                   truth_t_exposure_s=truth.get("t_mid_exposure_s", math.nan + self.t0) - self.t0)
        if isinstance(pixels, JpegPixels):
            self.jpeg_frames += 1
            self.jpeg_frames_in_part += not pixels.whole
        self._stamps[frame.stamp] = self._stamps.get(frame.stamp, 0) + 1
        self._summary_rows.append(tuple(row[c] for c in _SUMMARY_COLUMNS))
        self._sync_frames.append((t_rel, led_level, led_row, exposure_s))
        self._fit_rows.append(tuple(row[c] for c in _FIT_COLUMNS))
        pe2, pe3 = percent_errors([th[1], th[2]], [m2, m3], self.min_model_deg)
        self._log_frame(frame, t_rel, det, th, (m1, m2, m3), stroke, cmd_mm, image=not corrupt)
        self.frames += 1
        self.live = {"frame": self.frames, "t_s": t_rel, "phase": phase, "cycle": cycle, "stroke_mm": stroke,
                     "theta_deg": th, "model_deg": (m1, m2, m3), "pe2": pe2, "pe3": pe3, "dropped": self.dropped,
                     "missing": det.missing}
        for j, pe in ((2, pe2), (3, pe3)):
            if math.isfinite(pe):
                self.errors_pct[j].append(pe)
        if self.on_frame is not None:
            self.on_frame(self)
        # Last: the writer thread's file write then runs while this loop waits for the next frame. Started while
        # the loop still ran, its four syscalls each waited for the GIL: 0.25 ms of CPU a frame against 0.04.
        if corrupt:    # its bytes as they came, whatever the frame format: nothing else of it exists
            self.writer.add_frame(row, None, frame.encoded, frame.fourcc, as_delivered=True)
            return
        image = pixels.full() if isinstance(pixels, JpegPixels) and not self.writer.keeps_delivered(
            frame.encoded, frame.fourcc) else frame.image
        self.writer.add_frame(row, image, frame.encoded, frame.fourcc)

    def _log_frame(self, frame, t_rel, det, th, model, stroke, cmd_mm, image: bool = True) -> None:
        log = self.log
        log.set_frame(self.frames, t_rel)
        jpeg = frame.encoded if getattr(frame, "fourcc", "") == "MJPG" else None   # the camera's own JPEG, as is
        image_logged = image and log.log_image(frame.image, encoded=jpeg)
        log.log_markers(det.markers)
        chain = [det.markers[n] for n in POINTS if n in det.markers]
        log.log_linkage(LINKAGE_PX, [chain] if len(chain) >= 2 else [], MEASURED_COLOR)
        chain_mm = [det.plane_mm[n] for n in POINTS if n in det.plane_mm]
        log.log_linkage(LINKAGE_MM, [chain_mm] if len(chain_mm) >= 2 else [], MEASURED_COLOR)
        # the model at the measured θ1, in mm on the plane and reprojected onto the image: an overlay, so at the
        # image rate (drawn by Rerun's sender thread, a batch of frames at a time)
        if image_logged:
            log.log_model(th[0] if math.isfinite(th[0]) else model[0])
        for j in (1, 2, 3):
            log.log_scalar(f"rig/angles/theta{j}/measured", th[j - 1])
            log.log_scalar(f"rig/angles/theta{j}/model", model[j - 1])
            log.log_scalar(f"rig/errors/theta{j}", th[j - 1] - model[j - 1])
        log.log_scalar("rig/actuator/stroke_at_frame", stroke)
        log.log_scalar("rig/actuator/commanded", cmd_mm)

    def _event(self, kind: str, message: str = "", **fields) -> None:
        """An event in the dataset and the recording: one JSON object, the message and the event's fields."""
        t = self.clock.now() - self.t0
        detail = {"message": message, **fields}
        self.writer.add_event(t, kind, detail)
        self.log.log_event(t, kind, detail, level="WARN" if kind in ("warning", "fault") else "INFO")

    # -- shutdown --------------------------------------------------------------------------------------------
    def _safe_stop(self) -> str:
        """Stop the actuator first (best effort), then close it. Returns a note if stopping failed."""
        note = ""
        try:
            self.actuator.stop()
        except Exception as exc:  # noqa: BLE001 - the link may be gone; close() tries again
            note = f"stop command failed ({exc}); the firmware watchdog stops the motor"
        if not note:
            try:
                state, tel = self._wait_stopped(timeout_s=1.5)
                if state in ("MOVING", "HOMING"):   # a controlled stop that does not come to rest: cut the drive
                    self.actuator.estop()
                    state, tel = self._wait_stopped(timeout_s=0.2)
                    note = f"the actuator did not come to rest after stop; e-stopped ({state})"
                self._event("device", f"actuator stopped: state {state} at {tel.position_mm:.3f} mm", state=state,
                            position_mm=tel.position_mm)
            except Exception:  # noqa: BLE001 - recording the stop is best effort (the disk may be full)
                pass
        try:
            self.actuator.close()
        except Exception as exc:  # noqa: BLE001
            note = note or f"closing the actuator failed ({exc})"
        try:
            self.camera.close()
        except Exception:  # noqa: BLE001
            pass
        return note

    def _wait_stopped(self, timeout_s: float):
        """Poll (and record) telemetry until the actuator is no longer moving; returns (state name, telemetry)."""
        t_end = self.clock.now() + timeout_s
        tel = self._latest_tel
        while True:
            self.clock.sleep(0.02)
            tels = self.actuator.poll()
            self._record_telemetry(tels)
            tel = tels[-1] if tels else (tel or self.actuator.status())
            state = getattr(tel.state, "name", str(tel.state))
            if state not in ("MOVING", "HOMING") or self.clock.now() >= t_end:
                return state, tel

    def _live_sync(self, t_rel: float) -> None:
        """The sync LED's latency over the last LIVE_SYNC_WINDOW_S, for the strokes of the frames from now on;
        an event when it locks or moves by more than 0.5 ms. Never fails the run. In real time the estimate
        (~15-25 ms of CPU) runs in a worker thread, so the loop never stalls on it; on a virtual clock (--fast)
        inline, so a run stays deterministic."""
        job = self._live_sync_job
        if job is not None and job.done():
            self._live_sync_job = None
            self._live_sync_apply(job.result())
        if t_rel < self._next_live_sync_s or self._live_sync_job is not None:
            return
        self._next_live_sync_s = t_rel + LIVE_SYNC_EVERY_S
        start = t_rel - LIVE_SYNC_WINDOW_S
        inputs = ([f for f in self._sync_frames if f[0] >= start], [e for e in self._led_rows if e["t_s"] >= start - 1.0],
                  [r for r in self._tel_rows if r[0] >= start - 1.0])
        if getattr(self.clock, "source", "") == "virtual":
            self._live_sync_apply(self._live_sync_estimate(*inputs))
            return
        if self._live_sync_pool is None:
            self._live_sync_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rig-live-sync")
        self._live_sync_job = self._live_sync_pool.submit(self._live_sync_estimate, *inputs)

    def _live_sync_estimate(self, frames, edges, tel) -> dict | None:
        from rig.analysis._sync import ClockMap, led_run_sync
        try:
            frames = pd.DataFrame(frames, columns=["t_s", "led_level", "led_row_px", "exposure_s"])
            edges = pd.DataFrame(edges, columns=["t_s", "device_t_s", "level"])
            tel = pd.DataFrame(tel, columns=["t_s", "device_t_s", "position_mm"])
            probe = self.led_probe
            return led_run_sync(frames, edges, tel, exposure_s=None, readout_s=probe.readout_s,
                                height=probe.image_size[1], wire_s=0.0, clock=ClockMap(tel, self._wire_s))
        except Exception:  # noqa: BLE001 - a live estimate is a bonus; the one at the end says what went wrong
            return None

    def _live_sync_apply(self, sync: dict | None) -> None:
        if sync is None or sync["source"] != "led":
            return
        latency = sync["latency_ms"] / 1e3
        if abs(latency - self._live_latency_s) > 5e-4:
            self._event("sync", f"camera latency {sync['latency_ms']:.1f} ms from the sync LED (95 % CI "
                                f"{sync['latency_ci_ms'][0]:.1f} … {sync['latency_ci_ms'][1]:.1f}); strokes taken at "
                                "t_s − latency from here on", latency_ms=sync["latency_ms"],
                        latency_ci_ms=sync["latency_ci_ms"], frames=sync["frames"])
            self._live_latency_s = latency

    def _sync_summary(self) -> dict:
        """The run's camera latency (the manifest summary's ``sync``): from the sync LED when it was in view,
        else from the two-speed profile (the as-built fit of the recorded frames), else none with the reason."""
        from rig.analysis._sync import ClockMap, led_run_sync
        from rig.hardware._messages import wire_s
        from rig.hardware._protocol_codes import BAUD, Message
        try:
            frames = pd.DataFrame(self._sync_frames, columns=["t_s", "led_level", "led_row_px", "exposure_s"])
            tel = pd.DataFrame(self._tel_rows, columns=["t_s", "device_t_s", "position_mm"])
            probe = self.led_probe
            clock = ClockMap(tel, wire_s(Message.TELEMETRY, BAUD))
            led = led_run_sync(frames, pd.DataFrame(self._led_rows, columns=["t_s", "device_t_s", "level"]), tel,
                               exposure_s=None, readout_s=probe.readout_s if probe else 0.0,
                               height=probe.image_size[1] if probe else None, wire_s=0.0, clock=clock)
            if led["source"] == "led":
                return led
            from rig.analysis import analyze_frames
            from rig.analysis._analyze import place_frames
            fit = pd.DataFrame(self._fit_rows, columns=_FIT_COLUMNS)
            if clock:    # on the run's clock map, as rig analyze does (the live stroke used a running minimum)
                fit = place_frames(fit, clock, 0.0)
            a = analyze_frames(fit, self.design, self.geometry)
            sync = dict(a.sync)
            sync["led_note"] = led.get("note")
            return sync
        except Exception as exc:  # noqa: BLE001 - the estimate must never cost the dataset
            return {"source": "none", "latency_ms": None, "latency_ci_ms": None, "offset_ms": None,
                    "note": f"sync estimate failed: {type(exc).__name__}: {exc}"}

    def _close(self, status: str, reason: str) -> RunResult:
        if self._live_sync_pool is not None:   # a live estimate still running is not needed any more
            self._live_sync_pool.shutdown(wait=True, cancel_futures=True)
        try:
            self._event("stop", f"{status}: {reason}", status=status, reason=reason)
        except Exception:  # noqa: BLE001 - a closed/full writer must not hide the real reason
            pass
        try:
            # after a failed write (a full disk) the .rrd's sink may be stuck as well: no waiting for its flush
            self.log.close(hurry=self._hurry is not None or self._recording_failed)
        except Exception as exc:  # noqa: BLE001
            reason = f"{reason}; rerun recording not closed cleanly ({exc})"
        if self._hurry:
            reason = f"{reason}; {self._hurry}: recording.rrd may lack its last frames"
        summary = run_summary(pd.DataFrame(self._summary_rows, columns=_SUMMARY_COLUMNS), self.min_model_deg)
        if self.frames and self._hurry is None:
            summary["sync"] = self._sync_summary()
        if self.processing_s:
            ms = np.asarray(self.processing_s) * 1000
            summary.update(processing_ms_median=float(np.median(ms)), processing_ms_p95=float(np.percentile(ms, 95)))
        try:
            self.writer.sync()
        except Exception:  # noqa: BLE001 - close() reports a failed write
            pass
        if self.cpu_s:   # rig's own CPU a frame: the loop thread's, its read (grabber), its image write (a worker)
            # and its share of the Rerun sender's batch (rig.data._rerun: FLUSH_EVERY frames a batch)
            sender = self.log.sender_cpu_s
            cpu = np.array([c + self.writer.image_cpu_s.get(f, 0.0) + sender.get(f, 0.0)
                            for f, c in self.cpu_s.items()]) * 1000
            summary.update(cpu_ms_median=float(np.median(cpu)), cpu_ms_p95=float(np.percentile(cpu, 95)))
            if getattr(self, "_process_cpu_s", None) is not None and self.frames:
                # everything the process spent (Rerun's encoder and its own threads, table writes, ...) but the
                # simulated camera's threads, a frame on average
                summary["process_cpu_ms_per_frame"] = 1000 * self._process_cpu_s / self.frames
        if self.corrupt_frames:
            summary["corrupt_frames"] = self.corrupt_frames     # flagged corrupt_frame in the frames table
        if self.jpeg_frames:   # how the camera's JPEGs were decoded: in part (tracked windows only) or whole
            summary.update(jpeg_decoder=partial_decoder(), jpeg_frames_decoded_in_part=self.jpeg_frames_in_part,
                           jpeg_frames=self.jpeg_frames)
        causes = getattr(self.camera, "drop_causes", None)
        if causes:   # the simulated camera says whose the lost exposures were (rig's reader, or the twin itself)
            summary["camera_drop_causes"] = dict(causes)
        manifest = self.writer.close(status, reason, summary=summary, camera=self._camera_manifest(),
                                     counts={"frames": self.frames, "dropped_frames": self.dropped,
                                             "rerun_images": self.log.images_logged,
                                             "rerun_images_skipped": self.log.images_skipped})
        status, reason = manifest["status"], manifest["reason"]
        for problem in manifest.get("write_problems") or []:
            self.notify(f"rig: not written: {problem}")
        if not getattr(self.writer, "manifest_written", True):
            self.notify(f"rig: not written: the final manifest of {self.out_dir}; it still says 'running' "
                        "(the reader treats the dataset as incomplete)")
        return RunResult(self.out_dir, status, reason, self.frames, self.dropped, summary)
