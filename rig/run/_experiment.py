"""Assemble a run from a configuration: the simulated rig (``--sim``) or the real one, checked before anything moves.

Simulated rig: the in-process SimActuator (the real protocol driver over a firmware twin), the linkage plant
(as-built design, backlash) and the synthetic camera rendering the plant at the actuator's true position. With
``fast`` every part shares a VirtualClock, so the run goes as fast as the CPU allows and is deterministic.
"""

from __future__ import annotations

import datetime as _dt
import gc
import math
from pathlib import Path

from rig.errors import CalibrationError, ConfigError, DatasetError
from rig.hardware._clock import MonotonicClock, VirtualClock
from rig.run._config import check_config
from rig.run._duty import check_plan_duty
from rig.run._plan import plan_from_config
from rig.run._runner import Runner, RunResult, restore_signals


def default_out_dir(root: str | Path = "datasets") -> Path:
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    path = Path(root) / stamp
    n = 1
    while path.exists():
        n += 1
        path = Path(root) / f"{stamp}-{n}"
    return path


def _marker_config(cfg: dict):
    from rig.vision._config import MarkerConfig, marker_config_from_dict
    return marker_config_from_dict(cfg["markers"], f"{cfg.get('source', 'config')}: [markers]") if cfg["markers"] \
        else MarkerConfig()


def _check_calibration(calibration, image_size, where: str) -> None:
    if calibration.plane is None:
        raise CalibrationError(f"{where}: calibration has no linkage plane; run `rig calibrate plane` before `rig run`")
    if image_size and tuple(int(v) for v in calibration.image_size) != tuple(int(v) for v in image_size):
        raise CalibrationError(f"{where}: calibration is for {tuple(calibration.image_size)} images but the camera "
                               f"delivers {tuple(image_size)}; calibrate this camera or set camera.width/height")


def build_sim_rig(cfg: dict, design, geometry, clock, *, calibration=None, actuator_url: str | None = None):
    """(actuator, camera, calibration, truth, sources) of the simulated rig.

    ``actuator_url`` (``--sim --port URL``) swaps the in-process actuator for another, e.g. the real firmware in
    simavr (``simavr://``); the camera then sees the rod where the actuator's telemetry says it is."""
    from rig.devices import open_actuator
    from rig.sim._camera import SimCamera
    from rig.sim._linkage import LinkagePlant, PlantSpec
    from rig.sim._render import Renderer, RenderConditions, default_sim_calibration
    from rig.vision import load_calibration
    sim = cfg["sim"]
    if calibration is None:
        calibration = load_calibration(sim["calibration"]) if sim["calibration"] else default_sim_calibration()
    _check_calibration(calibration, None, "sim")
    spec = PlantSpec.from_json({"backlash_deg": sim["backlash_deg"], "design_deviation": sim["design_deviation"],
                                "geometry_deviation": sim["geometry_deviation"]})
    plant = LinkagePlant(design, geometry, spec)
    try:
        conditions = RenderConditions(**sim["render"])
    except TypeError as exc:
        raise ConfigError(f"{cfg.get('source', 'config')}: [sim.render]: {exc}") from None
    bump = sim["camera_bump"]
    seen_by = calibration                 # the camera's true pose: the rig's calibration unless it was bumped
    if any(bump["shift_mm"]) or any(bump["rotate_deg"]):
        from rig.sim._references import bumped
        seen_by = bumped(calibration, bump["shift_mm"], bump["rotate_deg"])
    renderer = Renderer(seen_by, plant.design, conditions, seed=int(sim["seed"]))
    actuator = open_actuator(actuator_url or sim["actuator_url"], clock=clock)
    if hasattr(actuator, "plant"):   # in-process twin: the camera sees the rod where it really is, when it is
        def stroke_mm(t_s):          # exposed (between the twin's whole-millisecond steps, or in its history)
            return actuator.plant.rod_um_at(t_s) / 1000.0
    else:                            # firmware in simavr: its plant lives in the harness; use the telemetry
        def stroke_mm(t_s):
            return actuator.status().position_mm
    fps = float(sim["fps"])
    interval = float(cfg["profile"]["capture_interval_s"])
    if interval > 0:   # a camera triggered at the capture interval, as the paper's
        fps = min(fps, 1.0 / interval)
    from rig.sim._render import Led
    from rig.sim._webcam import Webcam, WebcamSpec
    spec = WebcamSpec.from_config(sim)
    led = sim["led"]
    # The sync LED is drawn once the actuator twin exposes its pin (led_state(t_device_s) -> bool, with
    # device_time(t_host_s) mapping the rig clock to the device's); until then it is absent.
    webcam = Webcam(spec, 1.0 / fps, seed=int(sim["seed"]),
                    led=Led(tuple(led["position_mm"]), float(led["diameter_mm"]), tuple(led["on_bgr"]),
                            tuple(led["off_bgr"])),
                    led_state=getattr(actuator, "led_state", None), device_time=getattr(actuator, "device_time", None))
    # in real time the twin draws its pictures in processes of its own, as a real camera is its own hardware
    camera = SimCamera(renderer, plant, stroke_mm, clock, fps=fps, webcam=webcam,
                       processes=not isinstance(clock, VirtualClock))
    truth = plant.truth()
    truth["render"] = dict(sim["render"])
    truth["camera_bump"] = {k: list(v) for k, v in bump.items()}
    # the injected camera timing and picture model (issue 12's sync estimate is checked against these)
    truth["camera_latency_ms"] = spec.latency_ms
    truth["camera_latency_jitter_ms"] = spec.latency_jitter_ms
    truth["camera"] = {**spec.to_json(), "led": dict(led) if webcam.led_state is not None else None}
    sources = {"actuator": actuator.source, "camera": camera.source, "linkage": "sim-linkage://as-built",
               "clock": clock.source}
    return actuator, camera, calibration, truth, sources


def led_probe_of(cfg: dict, calibration, image_size, *, sim: bool, readout_s: float):
    """The sync LED's region in the frames (rig.vision._led.LedProbe): ``[led]``, else (sim) where ``[sim.led]``
    draws it; None when it is disabled or a real rig has none configured."""
    from rig.vision._led import LedProbe
    led = cfg["led"]
    if not led["enabled"] or image_size is None:
        return None
    if led["roi_px"]:
        return LedProbe(image_size, roi_px=led["roi_px"], readout_s=readout_s)
    if led["position_mm"]:
        where = (led["position_mm"], led["diameter_mm"], led["height_mm"])
    elif sim:                            # the twin draws it in the plane
        where = (cfg["sim"]["led"]["position_mm"], cfg["sim"]["led"]["diameter_mm"], 0.0)
    else:
        return None
    return LedProbe(image_size, calibration=calibration, position_mm=where[0], diameter_mm=float(where[1]),
                    height_mm=float(where[2]), readout_s=readout_s)


def camera_spec_of(cfg: dict, override: str | None = None) -> str:
    """The camera a command opens: ``--camera``, else ``camera.device``, else ``camera.spec``."""
    c = cfg["camera"]
    if override is not None and str(override) != "":
        return str(override)
    return str(c["device"]) if str(c["device"]) != "" else str(c["spec"])


def open_configured_camera(cfg: dict, clock, override: str | None = None, **kw):
    """The one camera opener of `rig run`, `rig calibrate --camera` and `rig camera snapshot`: the config's
    ``[camera]`` mode, read back and checked, so a calibration is taken in the run's exact mode."""
    from rig.hardware._camera import open_camera
    return open_camera(camera_spec_of(cfg, override), clock, settings=cfg["camera"], **kw)


def build_real_rig(cfg: dict, clock, *, port: str, camera_spec: str | None, calibration_path: str | None):
    from rig.devices import open_actuator
    from rig.vision import load_calibration
    path = calibration_path or cfg["calibration"]
    if not path:
        raise CalibrationError("a real run needs a calibration: give --calibration FILE (see `rig calibrate`)")
    calibration = load_calibration(path)
    actuator = open_actuator(port, clock=clock)          # opens the port only: nothing moves before the checks
    try:
        camera = open_configured_camera(cfg, clock, camera_spec)   # mode read back and checked
    except Exception:
        actuator.close()
        raise
    try:
        _check_calibration(calibration, camera.image_size, str(path))
    except Exception:
        camera.close()
        actuator.close()
        raise
    sources = {"actuator": actuator.source, "camera": camera.source, "clock": clock.source}
    return actuator, camera, calibration, None, sources


def is_real_port(port: str) -> bool:
    """A serial device (path or serial://), not one of the twins (sim://, simavr://)."""
    scheme = port.split("://", 1)[0] if "://" in port else ""
    return scheme in ("", "serial")


def _check_feedback_calibrated(actuator, port: str, uncalibrated_ok: bool) -> None:
    """A real actuator whose pot is read through the nominal two-point calibration is off by up to ~1 mm (~5° of
    θ1) over the rig's range: refuse it unless the expert says otherwise."""
    if not is_real_port(port) or uncalibrated_ok:
        return
    info = actuator.connect()
    if not getattr(info, "calibrated", False):
        raise ConfigError(f"the actuator on {port} has no feedback calibration (its pot is read through the nominal "
                          f"two-point fit, up to ~1 mm off); run `rig actuator bringup --port {port}` first, or pass "
                          "--uncalibrated-ok to run anyway")


def run_experiment(cfg: dict, *, sim: bool, fast: bool = False, port: str | None = None,
                   camera_spec: str | None = None, calibration_path: str | None = None,
                   out_dir: str | Path | None = None, duration_s: float | None = None, spawn: bool = False,
                   connect_url: str | None = None, on_frame=None, write_bytes=None, prepare=None,
                   notify=None, uncalibrated_ok: bool = False, clear_fault: bool = False) -> RunResult:
    """Check everything, build the rig, run the configured profile, return the result (dataset closed).

    On a real port the actuator's feedback must be calibrated (`rig actuator bringup`) unless ``uncalibrated_ok``.
    A fault latched on the actuator refuses the run before anything moves, unless ``clear_fault``."""
    design, geometry = check_config(cfg)
    if connect_url:
        from rig.data._rerun import check_viewer_url
        check_viewer_url(connect_url)
    if spawn:
        from rig.data._rerun import check_spawn
        check_spawn()
    plan = plan_from_config(cfg["profile"])
    duration = duration_s if duration_s is not None else float(cfg["profile"]["duration_s"])
    if not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"--duration {duration!r} must be > 0 seconds")
    check_plan_duty(cfg, duration)
    out_dir = Path(out_dir) if out_dir else default_out_dir()
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise DatasetError(f"{out_dir}: output directory exists and is not empty; choose another --out")
    if fast and not sim:
        raise ConfigError("--fast runs the simulation faster than real time; it needs --sim")
    clock = VirtualClock() if fast else MonotonicClock()
    if sim:
        from rig.vision import load_calibration
        cal = load_calibration(calibration_path) if calibration_path else None
        actuator, camera, calibration, truth, sources = build_sim_rig(cfg, design, geometry, clock, calibration=cal,
                                                                      actuator_url=port)
    else:
        if not port:
            raise ConfigError("give --port PORT (a serial device or URL) or --sim for the simulated rig")
        actuator, camera, calibration, truth, sources = build_real_rig(
            cfg, clock, port=port, camera_spec=camera_spec, calibration_path=calibration_path)
        try:
            _check_feedback_calibrated(actuator, port, uncalibrated_ok)
        except BaseException:
            camera.close()
            actuator.close()
            raise
    try:
        from rig.vision._detector import MarkerDetector
        # the sim camera's rolling shutter is known; a real camera's readout is not configured yet (global)
        readout_s = float(cfg["sim"]["camera"]["readout_ms"]) / 1000 if sim else 0.0
        detector = MarkerDetector(calibration, design, _marker_config(cfg), readout_s=readout_s)
        led_probe = led_probe_of(cfg, calibration, camera.image_size, sim=sim, readout_s=readout_s)
        duration = duration_s if duration_s is not None else float(cfg["profile"]["duration_s"])
        if not (math.isfinite(duration) and duration > 0):
            raise ConfigError(f"--duration {duration!r} must be > 0 seconds")
        runner = Runner(config=cfg, design=design, geometry=geometry, actuator=actuator, camera=camera,
                        calibration=calibration, detector=detector, out_dir=out_dir, clock=clock,
                        truth=truth, duration_s=duration, rerun_spawn=spawn, rerun_connect=connect_url,
                        on_frame=on_frame, write_bytes=write_bytes, sources=sources, notify=notify,
                        clear_fault=clear_fault, led_probe=led_probe)
        if prepare is not None:   # tests: inject faults into the assembled parts
            prepare(runner)
    except BaseException:
        camera.close()
        actuator.close()
        raise
    runner.keep_signals = True
    try:
        return runner.run(plan)
    finally:
        # The parts are let go here, under the run's signal handlers (harmless once the dataset is closed): a signal
        # after the run must not land in the twin's or the camera's __del__ as a traceback (hostile round).
        old = runner.old_signals
        del runner, actuator, camera
        gc.collect()        # the parts hold each other (the camera's stroke and LED callbacks): free them now
        restore_signals(old)
