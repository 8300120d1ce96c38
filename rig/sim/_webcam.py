"""The webcam twin: what a UVC webcam does to a frame besides the optics (used by rig.sim._camera.SimCamera).

Per exposure it decides (from one seeded generator, in exposure order, so a ``--fast`` run is deterministic):

- the exposure time and the white-balance/exposure gains: fixed when locked (the docs tell users to lock both),
  drifting when ``auto_exposure`` / ``auto_white_balance`` are on (a slow random walk: a UVC camera's auto loops
  hunt by several % over a second or two as the bright linkage moves through the view);
- whether the frame is lost on the way (``drop_rate``: the driver's sequence number then skips one), or arrives
  truncated (``corrupt_rate``: a JPEG cut short, as a USB glitch delivers it; from a generator of its own, so
  turning it on changes no other decision);
- a glossy highlight on one marker (``highlight_fraction`` of the frames);
- the host time stamp: true mid-exposure + ``latency_ms`` + Gaussian jitter (``latency_jitter_ms``, clipped at
  3σ), stamped ``driver`` as a V4L2 buffer time stamp would be — the rig's estimate is late by the latency,
  which issue 12's sync LED measures.

``deliver`` turns the rendered BGR picture into what the camera sends: one JPEG (``MJPG``, 4:2:0 chroma,
``jpeg_quality``) and the picture decoded from exactly those bytes, which is all the detector ever sees.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from rig.errors import ConfigError
from rig.sim._render import MARKER_NAMES, Exposure, Highlight, Led


@dataclass(frozen=True)
class WebcamSpec:
    """Settings of the webcam twin (config ``[sim.camera]`` plus ``sim.camera_latency_ms``/``_jitter_ms``)."""

    fourcc: str = "MJPG"                # MJPG (JPEG bytes, decoded) | BGR3 (raw, exact frames)
    jpeg_quality: int = 85
    exposure_ms: float = 8.0
    readout_ms: float = 15.0
    drop_rate: float = 0.002
    corrupt_rate: float = 0.0
    auto_exposure: bool = False
    auto_white_balance: bool = False
    wb_gains_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)
    highlight_fraction: float = 0.0
    latency_ms: float = 35.0
    latency_jitter_ms: float = 3.0

    def __post_init__(self) -> None:
        if self.fourcc not in ("MJPG", "BGR3"):
            raise ConfigError(f"sim.camera.fourcc = {self.fourcc!r} must be 'MJPG' or 'BGR3'")
        if not (isinstance(self.jpeg_quality, int) and 1 <= self.jpeg_quality <= 100):
            raise ConfigError(f"sim.camera.jpeg_quality = {self.jpeg_quality!r} must be an integer 1..100")
        for key in ("exposure_ms", "readout_ms", "latency_ms", "latency_jitter_ms"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                where = f"sim.{'camera_' + key if key.startswith('latency') else 'camera.' + key}"
                raise ConfigError(f"{where} = {v!r} must be a finite number >= 0")
        for key in ("drop_rate", "corrupt_rate", "highlight_fraction"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
                raise ConfigError(f"sim.camera.{key} = {v!r} must be a number in [0, 1]")
        for key in ("auto_exposure", "auto_white_balance"):
            if not isinstance(getattr(self, key), bool):
                raise ConfigError(f"sim.camera.{key} = {getattr(self, key)!r} must be true or false")
        g = self.wb_gains_bgr
        if not (len(g) == 3 and all(isinstance(x, (int, float)) and 0.2 <= x <= 5 for x in g)):
            raise ConfigError(f"sim.camera.wb_gains_bgr = {list(g)!r} must be three gains in [0.2, 5] (B, G, R)")

    @classmethod
    def from_config(cls, sim: dict) -> WebcamSpec:
        cam = dict(sim.get("camera", {}))
        if "wb_gains_bgr" in cam:
            cam["wb_gains_bgr"] = tuple(cam["wb_gains_bgr"])
        return cls(**cam, latency_ms=sim.get("camera_latency_ms", 35.0),
                   latency_jitter_ms=sim.get("camera_latency_jitter_ms", 3.0))

    def to_json(self) -> dict:
        d = asdict(self)
        d["wb_gains_bgr"] = list(self.wb_gains_bgr)
        return d


@dataclass
class Shot:
    """What the webcam does to one exposure (decided in exposure order)."""

    exposure: Exposure
    dropped: bool
    latency_s: float
    corrupt: bool = False     # delivered truncated (rig.sim._camera cuts the JPEG short)


class Webcam:
    """Per-exposure decisions and the delivery (JPEG) of the webcam twin; see the module docstring."""

    def __init__(self, spec: WebcamSpec, period_s: float, *, seed: int = 0, led: Led | None = None,
                 led_state=None, device_time=None) -> None:
        self.spec = spec
        self.period_s = float(period_s)
        if spec.exposure_ms / 1000 > self.period_s + 1e-9 or spec.readout_ms / 1000 > self.period_s + 1e-9:
            raise ConfigError(f"sim.camera: exposure_ms ({spec.exposure_ms:g}) and readout_ms ({spec.readout_ms:g}) "
                              f"must fit in the frame period ({self.period_s * 1000:.3g} ms)")
        self.rng = np.random.default_rng([int(seed), 0x57EB])
        self._rng_corrupt = np.random.default_rng([int(seed), 0xC0AA])
        self.led, self.led_state = led, led_state
        self.device_time = device_time or (lambda t: t)
        self._ae = 0.0                       # log exposure offset of the auto-exposure loop
        self._awb = np.zeros(2)              # log B and R gain offsets of the auto-white-balance loop

    def shot(self, t_true_s: float, theta_rate) -> Shot:
        """Decide exposure ``t_true_s`` (true mid-exposure of the centre row, rig clock)."""
        s, rng = self.spec, self.rng
        # Draw every random number every frame, used or not, so one setting never shifts another's sequence.
        walk = rng.normal(0.0, 1.0, 3)
        u_drop, u_hl = rng.random(2)
        hl_pick, hl_off = rng.integers(len(MARKER_NAMES)), rng.uniform(-1.0, 1.0, 3)
        jitter = float(np.clip(rng.normal(0.0, 1.0), -3.0, 3.0)) * s.latency_jitter_ms / 1000
        # Auto loops: an Ornstein-Uhlenbeck walk (time constant ~1.5 s, spread ~6 % exposure, ~4 % B/R gain).
        k = self.period_s / 1.5
        if s.auto_exposure:
            self._ae += -k * self._ae + 0.06 * math.sqrt(2 * k) * walk[0]
        if s.auto_white_balance:
            self._awb += -k * self._awb + 0.04 * math.sqrt(2 * k) * walk[1:]
        exp_gain = math.exp(self._ae)
        exposure_s = min(s.exposure_ms / 1000 * exp_gain, self.period_s)
        b, g, r = s.wb_gains_bgr
        gains = (b * exp_gain * math.exp(self._awb[0]), g * exp_gain, r * exp_gain * math.exp(self._awb[1]))
        highlight = None
        if u_hl < s.highlight_fraction:
            # a specular spot inside the disc (a printed part or a sticker under a lamp): 0.5-1.2 mm from the
            # centre of a 6 mm marker, 1/e² radius 0.7-1.1 mm
            ang, rad = math.pi * hl_off[0], 0.85 + 0.35 * hl_off[1]
            highlight = Highlight(MARKER_NAMES[int(hl_pick)], (rad * math.cos(ang), rad * math.sin(ang)),
                                  radius_mm=0.9 + 0.2 * hl_off[2])
        led_on = None
        if self.led is not None and self.led_state is not None:
            # the device time of this exposure is taken now, at the exposure (rendering comes later: a device
            # clock mapped through recent telemetry, as simavr's, may have moved on by then)
            state, dev0 = self.led_state, float(self.device_time(t_true_s))

            def led_on(t, d0=dev0):
                return np.fromiter((bool(state(d0 + float(x))) for x in np.ravel(t)), bool)
        exposure = Exposure(theta_rate=tuple(float(v) for v in theta_rate), exposure_s=exposure_s,
                            readout_s=s.readout_ms / 1000, gains_bgr=gains, highlight=highlight,
                            led=self.led if led_on is not None else None, led_on=led_on)
        return Shot(exposure, bool(u_drop < s.drop_rate), s.latency_ms / 1000 + jitter,
                    corrupt=bool(self._rng_corrupt.random() < s.corrupt_rate))



def deliver(spec: WebcamSpec, image: np.ndarray) -> bytes | None:
    """The bytes the camera sends of the frame (one JPEG), or None for a raw camera (the picture itself).
    Decoding them is the reader's work, as with a real camera: it counts in rig's own per-frame CPU."""
    if spec.fourcc == "BGR3":
        return None
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(spec.jpeg_quality),
                                           cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420])
    if not ok:   # pragma: no cover - OpenCV encodes any 8-bit BGR image
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()
