"""The dataset schema: file names, table columns (with units) and the manifest's schema tag, in one place.

A dataset is a directory::

    manifest.json              schema, uid, start/stop, status and reason, versions, configuration, calibration,
                               design, actuator geometry, sources, counts, (sim) truth; replaced atomically
    frames/000000.jpg ...      one file per captured frame: the camera's JPEG as delivered (MJPG cameras,
                               frame_format "camera"), else lossless BMP (or PNG)
    tables/<table>.parquet     merged table, written on close; every field carries its unit and description as
                               Parquet field metadata (b"unit", b"description"), the schema its name and version
    tables/<table>/part-*.parquet  closed part files flushed while running (a killed run keeps them)
    recording.rrd              the Rerun recording of the run

The reader accepts merged tables, part files, or both (rows de-duplicated by key), of schema version 1 or 2.

Version 2 (this writer): missing values are nulls (not NaN) in the Parquet files; ``missing`` and ``flags`` are
``list<string>``; ``events.detail`` is one JSON object per row; every time-stamped table has ``t_utc`` (absolute
UTC, timestamp[us, tz=UTC]) beside ``t_s``, and the manifest has ``time_origin`` (the host clock's offset to UTC at
start). docs/dataset.md is generated from this module (``python -m rig.data._dataset_doc > docs/dataset.md``).
"""

from __future__ import annotations

SCHEMA = "rig.dataset"
SCHEMA_VERSION = 2
#: versions the reader accepts (1: comma-joined missing/flags, free-text event details, no t_utc)
READ_VERSIONS = (1, 2)

MANIFEST = "manifest.json"
FRAMES_DIR = "frames"
TABLES_DIR = "tables"
RECORDING = "recording.rrd"

#: status values stored in the manifest; "running" is read back as "incomplete" (the writer never closed).
STATUSES = ("running", "complete", "aborted", "failed")
READ_STATUSES = ("complete", "aborted", "failed", "incomplete")

POINTS = ("J1", "J2", "J3", "TIP")

#: the dtypes a column may have ("list<string>": a list of names; "timestamp": timestamp[us, tz=UTC])
DTYPES = ("float64", "int64", "bool", "string", "list<string>", "timestamp")

_T_UTC = ("timestamp", "absolute UTC time of t_s: time_origin.t0_utc + t_s (null when the origin is unknown)")

#: column -> (dtype, description). Order is the table's column order. Units: see :func:`unit_of`.
FRAME_COLUMNS: dict[str, tuple[str, str]] = {
    "frame": ("int64", "frame number in this run, from 0"),
    "t_s": ("float64", "s since run start, on the run's one clock (mid-exposure: see the stamp column)"),
    "t_utc": _T_UTC,
    "phase": ("string", "extend | retract | hold | home"),
    "cycle": ("int64", "profile cycle number, from 0"),
    "stroke_cmd_mm": ("float64", "commanded actuator position (mm)"),
    "stroke_mm": ("float64", "actuator telemetry position interpolated at stroke_at_s (mm)"),
    "stroke_at_s": ("float64", "when stroke_mm was taken (s since run start): t_s until the sync LED measured the "
                               "camera latency during the run (event kind sync), then t_s − that latency"),
    "theta1_deg": ("float64", "θ1 measured from the markers; null when unknown"),
    "theta2_deg": ("float64", "θ2 measured from the markers; null when unknown"),
    "theta3_deg": ("float64", "θ3 measured from the markers; null when unknown"),
    "theta1_model_deg": ("float64", "model θ1 from stroke_mm through the slider-crank; null when undefined"),
    "theta2_model_deg": ("float64", "model θ2 at the measured θ1; null when undefined"),
    "theta3_model_deg": ("float64", "model θ3 at the measured θ1; null when undefined"),
    **{f"{p}_{a}": ("float64", f"detected {p} marker {a} (distorted image); null when missing")
       for p in POINTS for a in ("x", "y")},
    "missing": ("list<string>", "names of the markers not found (empty: all found)"),
    "flags": ("list<string>", "per-frame quality flags (empty: none), e.g. missing:NAME, corrupt_frame (the "
                              "camera's JPEG did not decode: no angles; its bytes are in frames/ as they came), "
                              "led_out_of_view"),
    "image": ("string", "frame image path relative to the dataset (.jpg: the camera's own bytes; .bmp/.png)"),
    "sequence": ("int64", "the camera driver's frame sequence number; -1 when the source has none"),
    "dropped": ("int64", "camera frames lost just before this one (sequence or time-stamp gap); -1: unknown"),
    "stamp": ("string", "where t_s came from: driver (buffer time stamp, mid-exposure) | sim | arrival"),
    "truth_theta1_deg": ("float64", "sim truth θ1; null on real rigs"),
    "truth_theta2_deg": ("float64", "sim truth θ2; null on real rigs"),
    "truth_theta3_deg": ("float64", "sim truth θ3; null on real rigs"),
    "truth_stroke_mm": ("float64", "sim truth actuator position; null on real rigs"),
    **{f"{p}_blur_px": ("float64", f"motion-blur length of the {p} marker (px, from its second moments); NaN when "
                                   "missing") for p in POINTS},
    "truth_t_exposure_s": ("float64", "sim truth: true mid-exposure of the frame's centre row (s since run start; "
                                      "t_s is late by the injected latency); NaN on real rigs"),
    "led_level": ("float64", "sync LED brightness: mean of each pixel's brightest channel over the inner 70 % of "
                             "the LED region (0..255); null when no LED region is configured or it is out of view "
                             "(flag led_out_of_view)"),
    "led_row_px": ("float64", "image row of the LED's centre (the rolling shutter exposes it that much after "
                              "mid-frame); null without an LED measurement"),
    "exposure_s": ("float64", "exposure time the camera reported for this frame; null when unknown"),
}

TELEMETRY_COLUMNS: dict[str, tuple[str, str]] = {
    "t_s": ("float64", "s since run start (host receipt time, the run's clock)"),
    "t_utc": _T_UTC,
    "device_t_s": ("float64", "device timestamp (device clock)"),
    "position_mm": ("float64", "measured actuator position"),
    "target_mm": ("float64", "actuator target"),
    "output": ("float64", "controller output (PWM duty, signed)"),
    "state": ("string", "device state name (IDLE, MOVING, ...)"),
    "faults": ("int64", "device fault bitmask (0 = none)"),
    "adc_raw": ("float64", "feedback pot reading, 1/16 ADC counts (oversampled 10-bit, AVCC = 5 V); NaN if unknown"),
}

EVENT_COLUMNS: dict[str, tuple[str, str]] = {
    "t_s": ("float64", "s since run start"),
    "t_utc": _T_UTC,
    "kind": ("string", "start | step | device | check | sync | fault | stop | warning | ..."),
    "detail": ("string", "one JSON object: \"message\" (what happened, in words) and the event's fields"),
}

LED_EDGE_COLUMNS: dict[str, tuple[str, str]] = {
    "t_s": ("float64", "s since run start (host receipt time of the edge's report, the run's clock)"),
    "t_utc": _T_UTC,
    "device_t_s": ("float64", "when the sync LED changed, device clock (s): the firmware's pseudo-random code"),
    "level": ("int64", "1 = lit after the edge, 0 = dark"),
}

TABLES: dict[str, dict[str, tuple[str, str]]] = {
    "frames": FRAME_COLUMNS,
    "telemetry": TELEMETRY_COLUMNS,
    "events": EVENT_COLUMNS,
    "led_edges": LED_EDGE_COLUMNS,
}

#: tables a dataset may lack (older datasets, actuators without the sync LED): empty, not a problem
OPTIONAL_TABLES = ("led_edges",)

#: the column that orders (and de-duplicates) each table when parts are merged
TABLE_KEYS = {"frames": "frame", "telemetry": None, "events": None, "led_edges": None}

#: version 1's columns (frozen): what a v1 dataset may lack without it being a problem
V1_COLUMNS = {
    "frames": ("frame", "t_s", "phase", "cycle", "stroke_cmd_mm", "stroke_mm", "theta1_deg", "theta2_deg",
               "theta3_deg", "theta1_model_deg", "theta2_model_deg", "theta3_model_deg",
               *(f"{p}_{a}" for p in POINTS for a in ("x", "y")), "missing", "flags", "image", "truth_theta1_deg",
               "truth_theta2_deg", "truth_theta3_deg", "truth_stroke_mm"),
    "telemetry": ("t_s", "device_t_s", "position_mm", "target_mm", "output", "state", "faults"),
    "events": ("t_s", "kind", "detail"),
}

#: unit by column-name suffix (longest first); columns without one are counts, names or text
_UNIT_SUFFIXES = (("_mm_s", "mm/s"), ("_deg", "deg"), ("_mm", "mm"), ("_s", "s"), ("_x", "px"), ("_y", "px"))
_UNITS = {"led_level": "DN (0..255)", "led_row_px": "px", "t_utc": "UTC", "output": "1 (PWM duty, signed, -1..1)", "faults": "bitmask", "frame": "1", "cycle": "1"}


def unit_of(column: str) -> str:
    """The unit of a column ("" when it has none: names, text, lists)."""
    if column in _UNITS:
        return _UNITS[column]
    return next((u for suffix, u in _UNIT_SUFFIXES if column.endswith(suffix)), "")


def field_metadata(column: str, description: str) -> dict[bytes, bytes]:
    """The Parquet field metadata of a column: its description and (when it has one) its unit."""
    meta = {b"description": description.encode()}
    if unit_of(column):
        meta[b"unit"] = unit_of(column).encode()
    return meta
