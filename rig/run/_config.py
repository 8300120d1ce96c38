"""The rig configuration (TOML): design, actuator geometry and limits, camera, markers, profile, recording, sim.

``load_config(path)`` validates a file against :class:`RigConfig` (one pydantic model per table, defaults inline;
keys not given take their defaults) and hands the rest of the rig a plain nested dict; every error is one line
naming the file, the key, what was wrong and what is allowed. ``check_config`` adds the cross-checks that need the model (the profile's stroke must
be reachable by the slider-crank, within the actuator limits, and inside the design's assembly range) — run before
anything moves.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from rig._files import FileModel, check, load_file, validate
from rig.errors import ConfigError, DesignError, UnreachablePoseError
from rig.vision._config import MarkerSettings

SCHEMA = "rig.config"
# The actuator's physical bounds (firmware rig_config.h: RIG_END_MARGIN_UM, RIG_MAX_SPEED_LIMIT_UM_S).
from rig.hardware._actuator import END_MARGIN_MM, NOLOAD_SPEED_MM_S, STROKE_MM  # noqa: E402
SCHEMA_VERSION = 1


def _f(default, description: str, **limits):
    """A field with its default and the description the JSON Schema (``rig schema config``) shows."""
    if isinstance(default, (list, dict)):
        return Field(default_factory=lambda: type(default)(default), description=description, **limits)
    return Field(default, description=description, **limits)


class Geometry(FileModel):
    """The slider-crank from the actuator nut to link 1 (rig.model.SliderCrank). Lengths in mm, beta in degrees."""

    rb_mm: float = _f(12.0, "crank radius on link 1 (mm)", gt=0)
    beta_deg: float = _f(-90.0, "crank-pin angle relative to link 1 (deg)")
    h_mm: float = _f(12.0, "lead-screw axis offset below joint 1 (mm)")
    lc_mm: float = _f(25.0, "coupler length (mm)", gt=0)
    u0_mm: float = _f(0.0, "actuator position at theta1 = 0 (mm)")


class Actuator(FileModel):
    """The linear actuator: port, the safe envelope sent to the firmware on every connect (rig run and every `rig
    actuator` command), the duty-cycle budget, and its linkage. The firmware refuses anything beyond the L16-50-63's
    physical bounds (status UNSAFE): limits within 0.5 mm of its hard stops at 0 and 50 mm, speeds above ~20 mm/s."""

    url: str = _f("", "serial port or URL (serial://, simavr://, sim://); --port or --sim override it")
    min_mm: float = _f(0.5, "lower soft limit (mm), >= 0.5 mm off the 0 mm hard stop", ge=END_MARGIN_MM,
                       le=STROKE_MM - END_MARGIN_MM)
    max_mm: float = _f(10.0, "upper soft limit (mm), > min_mm, <= 49.5", ge=END_MARGIN_MM, le=STROKE_MM - END_MARGIN_MM)
    max_speed_mm_s: float = _f(8.0, "fastest allowed move (mm/s), at most the L16-50-63's 20 mm/s no-load speed",
                               gt=0, le=NOLOAD_SPEED_MM_S)
    settle_tolerance_mm: float = _f(0.1, "a move is done within this of its target, not MOVING (mm)", gt=0)
    move_timeout_s: float = _f(15.0, "a move not settled after this fails the run (s)", gt=0)
    rated_duty: float = _f(0.20, "motor duty-cycle budget: motor-on time at most this share of any duty_window_s "
                                 "(Actuonix L16 data sheet: 20 %); rig run refuses a plan that would exceed it",
                           gt=0, le=1)
    duty_window_s: float = _f(600.0, "the window of the duty-cycle budget (s)", gt=0)
    geometry: Geometry = _f(Geometry(), "the slider-crank from the nut to link 1")


class Camera(FileModel):
    """The real camera (docs/camera.md); --camera overrides device/spec. What the camera then really does is read
    back when it is opened and refused (or, with allow_mismatch, warned about) before anything moves."""

    spec: str = _f("0", "a video file, printf pattern (%06d) or glob to replay (or a device index)")
    device: str = _f("", "live camera: index, /dev/videoN or /dev/v4l/by-id/...; \"\": use spec")
    backend: Literal["auto", "v4l2", "opencv"] = _f("auto", "auto: V4L2 (linuxpy) on Linux, else OpenCV")
    pixel_format: str = _f("MJPG", "FOURCC asked of the camera: MJPG (its JPEG kept as delivered), YUYV, GREY, ...",
                           min_length=1, max_length=4, pattern=r"^[ -~]{1,4}$")
    fps: float = _f(60.0, "frame rate asked of the camera (frames/s)", gt=0)
    width: int = _f(1280, "image width asked of the camera (px)", gt=0)
    height: int = _f(720, "image height asked of the camera (px)", gt=0)
    exposure_us: float = _f(0, "> 0: manual exposure of this many µs (auto off); 0: leave as is", ge=0)
    gain: float = _f(-1, ">= 0: this gain (camera units); -1: leave as is", ge=-1)
    white_balance_k: float = _f(0, "> 0: white balance at this colour temperature (auto off); 0: leave as is", ge=0)
    focus: float = _f(-1, ">= 0: this focus (camera units, auto off); -1: leave as is", ge=-1)
    buffers: int = _f(2, "driver buffers: few, so a frame is never several periods old", ge=1)
    allow_mismatch: bool = _f(False, "true: a camera not in the asked mode is a warning, not an error")


class Profile(FileModel):
    """The motion profile: extend/retract cycles (the paper's experiment) or steps held at set strokes."""

    kind: Literal["cycles", "step_hold"] = _f("cycles", "cycles: extend/retract; step_hold: hold at positions_mm")
    from_mm: float = _f(0.5, "cycles: retracted stroke (mm); never a hard stop")
    to_mm: float = _f(7.34, "cycles: extended stroke (mm), > from_mm; 7.34 is theta1 37 deg by default")
    speed_mm_s: float = _f(3.5, "move speed (mm/s); 3.5 is about the paper's 0.32 rad/s at joint 1", gt=0)
    speed_ratios: list[float] = _f([1.0, 0.5], "cycles alternate these fractions of speed_mm_s: two speeds "
                                   "separate a camera latency from joint play", min_length=1)
    cycles: int = _f(0, "number of cycles (step_hold: passes); 0 repeats until duration_s", ge=0)
    hold_s: float = _f(0.3, "pause at each end or step (s)", ge=0)
    positions_mm: list[float] = _f([0.5, 2.0, 4.0, 6.0, 7.34], "step_hold: the strokes to hold at (mm)", min_length=1)
    capture_interval_s: float = _f(0.0, "0: every camera frame; > 0: a frame this often, as the paper", ge=0, le=60)
    duration_s: float = _f(15.0, "the run stops (complete) after this (s); --duration overrides; 15 s: one cycle "
                                 "at each speed", gt=0)

    @model_validator(mode="after")
    def _ratios(self) -> Profile:
        for i, r in enumerate(self.speed_ratios):
            if not 0 < r <= 1:
                raise check(f"speed_ratios[{i}]", f"{r} is not a fraction of speed_mm_s", "ratios in (0, 1]")
        return self

    def strokes(self) -> list[float]:
        return [self.from_mm, self.to_mm] if self.kind == "cycles" else list(self.positions_mm)


class Recording(FileModel):
    """How the dataset and the Rerun recording are written."""

    frame_format: Literal["camera", "bmp", "png"] = _f(
        "camera", "camera: what the camera delivered (an MJPG camera's JPEG as is, raw frames as BMP); bmp: ~1.4 ms "
                  "a 720p frame, 2.7 MB; png: CRC-checked, compressible")
    png_compression: int = _f(0, "png only. 0: ~5.7 ms, 2.7 MB; 1-9: 30-130 ms, ~1.2-1.4 MB", ge=0, le=9)
    image_workers: int = _f(2, "threads encoding frames off the acquisition thread", ge=1)
    flush_interval_s: float = _f(1.0, "tables are flushed as closed part files this often (s, crash safety)", ge=0)
    rerun_image_every: int = _f(1, "every Nth frame image into recording.rrd (1: every frame, 0: none)", ge=0)
    rerun_jpeg_quality: int = _f(75, "JPEG quality of the images in recording.rrd", ge=1, le=100)
    percent_error_min_model_deg: float = _f(10.0, "% error only where |model angle| >= this (deg)", ge=0)


class DesignDeviation(FileModel):
    """As-built minus nominal design of the simulated print (d in mm, phi in degrees); a given table replaces
    the default one (keys not given are 0)."""

    d1: float = _f(0.0, "mm")
    d2: float = _f(0.0, "mm")
    d3: float = _f(0.0, "mm")
    d4: float = _f(0.0, "mm")
    phi1: float = _f(0.0, "deg")
    phi2: float = _f(0.0, "deg")
    phi3: float = _f(0.0, "deg")
    phi4: float = _f(0.0, "deg")


class GeometryDeviation(FileModel):
    """As-built minus nominal slider-crank of the simulated rig; a given table replaces the default one."""

    rb_mm: float = _f(0.0, "mm")
    beta_deg: float = _f(0.0, "deg")
    h_mm: float = _f(0.0, "mm")
    lc_mm: float = _f(0.0, "mm")
    u0_mm: float = _f(0.0, "mm")


class Render(FileModel):
    """What the synthetic camera sees besides the linkage (rig.sim RenderConditions). Lengths in plane mm."""

    noise_sigma: float = _f(1.5, "Gaussian sensor noise (DN, 0..255 scale)", ge=0)
    blur_px: float = _f(0.0, "motion-blur length (px; 0: none)", ge=0)
    blur_angle_deg: float = _f(0.0, "motion-blur direction in the image (deg)")
    illumination: float = _f(1.0, "overall gain", ge=0)
    gradient: float = _f(0.25, "illumination falls by this fraction across the image")
    gradient_angle_deg: float = _f(30.0, "direction in which it falls (deg)")
    distractors: int = _f(0, "distractor blobs off the linkage", ge=0)
    occlude: list[Literal["J1", "J2", "J3", "TIP"]] = _f([], "markers hidden behind an occluder")
    marker_diameter_mm: float = _f(6.0, "marker disc diameter (mm)", gt=0)
    link_width_mm: float = _f(9.0, "link width (mm)", ge=0)
    clink_width_mm: float = _f(2.5, "coupler width (mm)", ge=0)
    pivot_diameter_mm: float = _f(3.0, "pivot diameter (mm)", ge=0)


class CalibrationCheck(FileModel):
    """Before anything moves: the stand's reference markers re-solved against the calibration (plane.references);
    a camera that moved more than this since its plane calibration fails the run with the numbers."""

    enabled: bool = _f(True, "check whenever the calibration has stand reference markers")
    max_shift_mm: float = _f(0.4, "joint markers moved relative to the camera by more than this: refused (mm)", gt=0)
    max_theta_deg: float = _f(0.25, "... or the joint angles would read off by more than this (deg)", gt=0)


class CameraBump(FileModel):
    """A simulated camera moved after its calibration (the check must refuse it): in the plane's own axes."""

    shift_mm: list[float] = _f([0.0, 0.0, 0.0], "x, y in the plane, z along its normal (mm)", min_length=3,
                               max_length=3)
    rotate_deg: list[float] = _f([0.0, 0.0, 0.0], "turns about the plane's x, y, z axes (deg)", min_length=3,
                                 max_length=3)


class SimWebcam(FileModel):
    """The webcam twin's picture and timing (rig.sim._webcam; sources in configs/sim.toml and docs/run.md)."""

    fourcc: Literal["MJPG", "BGR3"] = _f("MJPG", "MJPG: JPEG bytes as a UVC webcam sends them; BGR3: raw frames")
    jpeg_quality: int = _f(85, "MJPG quality (4:2:0 chroma)", ge=1, le=100)
    exposure_ms: float = _f(8.0, "locked manual exposure (ms); motion blur = speed x exposure", gt=0)
    readout_ms: float = _f(15.0, "rolling shutter, first to last row (ms)", ge=0)
    drop_rate: float = _f(0.002, "share of frames lost on the USB bus (sequence gap)", ge=0, le=0.5)
    corrupt_rate: float = _f(0.0, "share of frames delivered truncated (a USB glitch): flagged corrupt_frame",
                             ge=0, le=1)
    auto_exposure: bool = _f(False, "true: exposure drifts (the docs tell users to lock it)")
    auto_white_balance: bool = _f(False, "true: B/R gains drift")
    wb_gains_bgr: list[float] = _f([1.0, 1.0, 1.0], "the locked white balance's cast (B, G, R gains)",
                                   min_length=3, max_length=3)
    highlight_fraction: float = _f(0.0, "share of frames with a glossy spot on one marker", ge=0, le=1)


class SimLed(FileModel):
    """The sync LED as the synthetic camera draws it (when the actuator twin exposes its pin)."""

    position_mm: list[float] = _f([-35.0, 5.0], "in the linkage plane (mm): on the stand plate, left of J1",
                                  min_length=2, max_length=2)
    diameter_mm: float = _f(3.0, "LED diameter (mm)", gt=0)
    on_bgr: list[float] = _f([120.0, 140.0, 255.0], "lit colour (B, G, R 0..255)", min_length=3, max_length=3)
    off_bgr: list[float] = _f([40.0, 40.0, 70.0], "unlit colour (B, G, R 0..255)", min_length=3, max_length=3)

    @model_validator(mode="after")
    def _colours(self) -> SimLed:
        for key in ("on_bgr", "off_bgr"):
            if not all(0 <= v <= 255 for v in getattr(self, key)):
                raise check(key, f"{getattr(self, key)}", "three values 0..255 (B, G, R)")
        return self


class Led(FileModel):
    """The sync LED on the stand (firmware D8, docs/wiring.md): where the camera sees it. Each frame's LED region
    is measured (frames table ``led_level``, ``led_row_px``) and the run's camera latency estimated from it."""

    enabled: bool = _f(True, "measure the sync LED in every frame (false: not at all; the latency then comes from the "
                             "two-speed profile)")
    position_mm: list[float] = _f([], "its centre on the linkage plane (mm), projected with the plane calibration; "
                                      "[]: a sim run takes sim.led's, a real run measures no LED", max_length=2)
    height_mm: float = _f(0.0, "its height above the linkage plane (mm, toward the camera)", ge=-100, le=100)
    diameter_mm: float = _f(3.0, "its diameter (mm): the inner 70 % of the disc is measured", gt=0)
    roi_px: list[int] = _f([], "[x0, y0, x1, y1]: a pixel box to measure instead of position_mm", max_length=4)

    @model_validator(mode="after")
    def _shape(self) -> Led:
        if len(self.position_mm) not in (0, 2):
            raise check("position_mm", f"{self.position_mm}", "[] or [x, y] in mm")
        if len(self.roi_px) not in (0, 4):
            raise check("roi_px", f"{self.roi_px}", "[] or [x0, y0, x1, y1] in px")
        if self.roi_px and not (0 <= self.roi_px[0] < self.roi_px[2] and 0 <= self.roi_px[1] < self.roi_px[3]):
            raise check("roi_px", f"{self.roi_px}", "0 <= x0 < x1 and 0 <= y0 < y1 (px)")
        return self


class Sim(FileModel):
    """The simulated rig (--sim): actuator twin, as-built linkage, synthetic camera."""

    actuator_url: str = _f("sim://?lag_ms=30&start_mm=0&calibrated=1",
                           "the actuator --sim opens (sim:// twin, here with its feedback calibrated, or simavr://)")
    fps: float = _f(60.0, "synthetic camera frame rate (frames/s)", gt=0)
    seed: int = _f(0, "random seed of the synthetic camera's noise", ge=0)
    backlash_deg: list[float] = _f([0.4, 0.8, 1.2], "play width per joint (theta1, theta2, theta3), deg",
                                   min_length=3, max_length=3)
    design_deviation: DesignDeviation = _f(
        DesignDeviation(d1=0.15, d2=-0.1, d3=0.1, d4=0.15, phi1=0.5, phi2=-0.6, phi3=0.4, phi4=0.7),
        "as-built minus nominal design")
    geometry_deviation: GeometryDeviation = _f(GeometryDeviation(rb_mm=0.1, u0_mm=0.05),
                                               "as-built minus nominal slider-crank")
    render: Render = _f(Render(), "synthetic camera conditions")
    calibration: str = _f("", "calibration file of the synthetic camera; \"\": the simulated camera's own")
    camera_bump: CameraBump = _f(CameraBump(), "the camera moved after calibrating (tests the calibration check)")
    camera_latency_ms: float = _f(35.0, "webcam twin: host stamp late by this (mid-exposure to stamp, ms); the sync "
                                        "estimate measures it", ge=0)
    camera_latency_jitter_ms: float = _f(3.0, "Gaussian sigma of that latency, frame to frame (ms)", ge=0)
    camera: SimWebcam = _f(SimWebcam(), "the webcam twin's picture and timing")
    led: SimLed = _f(SimLed(), "the sync LED in the synthetic scene")

    @model_validator(mode="after")
    def _within_frame(self) -> Sim:
        period_ms = 1000.0 / self.fps
        for key in ("exposure_ms", "readout_ms"):
            if getattr(self.camera, key) > period_ms + 1e-9:
                raise check(f"camera.{key}", f"{getattr(self.camera, key)} exceeds the frame period "
                            f"{period_ms:.3g} ms at sim.fps = {self.fps:g}", "at most 1000 / sim.fps")
        return self

    @model_validator(mode="after")
    def _backlash(self) -> Sim:
        for j, b in enumerate(self.backlash_deg):
            if b < 0:
                raise check(f"backlash_deg[{j}]", f"{b} is negative", "play widths >= 0")
        return self


class RigConfig(FileModel):
    """A rig configuration (TOML): every key optional, defaults inline; ``rig schema config`` prints this."""

    file_kind: ClassVar[str] = "a rig configuration (rig.config)"

    schema_: Literal["rig.config"] = Field(SCHEMA, alias="schema", description="file kind")
    schema_version: Literal[1] = Field(SCHEMA_VERSION, description="file format version")
    design: str = _f("paper-optimized", "built-in design (paper-optimized, paper-original) or a design file",
                     min_length=1)
    actuator: Actuator = _f(Actuator(), "the linear actuator")
    camera: Camera = _f(Camera(), "the real camera")
    calibration: str = _f("", "calibration file of the real camera; --calibration overrides")
    calibration_check: CalibrationCheck = _f(CalibrationCheck(), "has the camera moved since its calibration?")
    markers: MarkerSettings = _f(MarkerSettings(), "marker detection (rig.vision.MarkerConfig)")
    profile: Profile = _f(Profile(), "the motion profile")
    recording: Recording = _f(Recording(), "dataset and Rerun recording")
    led: Led = _f(Led(), "the sync LED: where to measure it in the frames")
    sim: Sim = _f(Sim(), "the simulated rig")

    @model_validator(mode="after")
    def _cross(self) -> RigConfig:
        a, p = self.actuator, self.profile
        if not a.max_mm > a.min_mm:
            raise check("actuator.max_mm", f"{a.max_mm} is not above actuator.min_mm = {a.min_mm}",
                        "min_mm < max_mm")
        if p.speed_mm_s > a.max_speed_mm_s:
            raise check("profile.speed_mm_s", f"{p.speed_mm_s} exceeds actuator.max_speed_mm_s = {a.max_speed_mm_s}",
                        "at most actuator.max_speed_mm_s")
        if p.kind == "cycles" and not p.to_mm > p.from_mm:
            raise check("profile.to_mm", f"{p.to_mm} is not above profile.from_mm = {p.from_mm}", "from_mm < to_mm")
        names = ["from_mm", "to_mm"] if p.kind == "cycles" else [f"positions_mm[{i}]" for i in range(len(p.positions_mm))]
        for name, u in zip(names, p.strokes()):
            if not a.min_mm <= u <= a.max_mm:
                raise check(f"profile.{name}", f"stroke {u} mm is outside the actuator limits",
                            f"actuator.min_mm..max_mm = {a.min_mm}..{a.max_mm}")
        return self


#: the configuration without a file (``configs/sim.toml`` spells it out)
DEFAULTS: dict = RigConfig().model_dump(by_alias=True)


def _int(cfg: dict, dotted: str, lo: int, hi: int) -> int:
    node = cfg
    for part in dotted.split("."):
        node = node[part]
    if isinstance(node, bool) or not isinstance(node, int) or not lo <= node <= hi:
        raise ConfigError(f"config: {dotted} = {node!r} must be a whole number in {lo}..{hi}")
    return node


def config_from_dict(data: dict, source: str = "<config>") -> dict:
    """Validate ``data`` (keys not given take their defaults) into the plain nested dict the rig uses."""
    cfg = validate(RigConfig, data, source, ConfigError).model_dump(by_alias=True)
    cfg["source"] = source
    return cfg




def load_config(path: str | Path | None = None) -> dict:
    """The defaults, or a TOML configuration file over them."""
    if path is None or str(path) == "":
        return config_from_dict({}, "<defaults>")
    cfg = load_file(path, RigConfig, ConfigError, "toml", "config file").model_dump(by_alias=True)
    cfg["source"] = str(path)
    return cfg


def check_config(cfg: dict):
    """Cross-checks against the model; returns (design, slider_crank). Raises ConfigError naming the fix."""
    from rig.model import SliderCrank, assembly_range, load_design
    try:
        design = load_design(cfg["design"])
    except DesignError as exc:
        raise ConfigError(f"{cfg.get('source', 'config')}: design: {exc}") from None
    geometry = SliderCrank.from_json(cfg["actuator"]["geometry"])
    p = cfg["profile"]
    strokes = [p["from_mm"], p["to_mm"]] if p["kind"] == "cycles" else list(p["positions_mm"])
    lo, hi = assembly_range(design)
    for u in strokes:
        try:
            th1 = math.degrees(float(geometry.theta1_from_stroke(float(u))))
        except UnreachablePoseError:
            raise ConfigError(f"{cfg.get('source', 'config')}: profile stroke {u!r} mm is beyond what the slider-crank "
                              "(actuator.geometry) can reach; lower profile.to_mm") from None
        if not lo <= th1 <= hi:
            raise ConfigError(f"{cfg.get('source', 'config')}: profile stroke {u!r} mm gives theta1 = {th1:.2f} deg, "
                              f"outside design {design.name!r}'s assembly range {lo:.2f}..{hi:.2f} deg")
    return design, geometry


def theta1_range_deg(cfg: dict, geometry) -> tuple[float, float]:
    p = cfg["profile"]
    strokes = [p["from_mm"], p["to_mm"]] if p["kind"] == "cycles" else list(p["positions_mm"])
    th = np.degrees(geometry.theta1_from_stroke(np.asarray(strokes, float)))
    return float(th.min()), float(th.max())
