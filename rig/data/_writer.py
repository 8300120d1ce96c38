"""Dataset writer: manifest (atomic), lossless frames (encoded off the acquisition thread), crash-safe tables.

Tables are buffered in memory and flushed as *closed* Parquet part files (every ``flush_rows`` rows or
``flush_interval_s`` seconds), so a ``kill -9`` leaves a readable dataset up to the last flush; ``close`` merges the
parts into one file per table. Every file is written to a temporary name and renamed, so no reader ever sees a
half-written file. All writes go through one ``write_bytes(path, data)`` hook (tests inject a full disk there).
"""

from __future__ import annotations

import datetime as _dt
import errno
import io
import json
import logging
import os
import threading
import time
import uuid
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from rig._jsonable import json_text, jsonable
from rig.data._schema import (FRAMES_DIR, MANIFEST, SCHEMA, SCHEMA_VERSION, STATUSES, TABLE_KEYS, TABLES,
                              TABLES_DIR, field_metadata)
from rig.errors import DatasetError

log = logging.getLogger(__name__)


def atomic_write_bytes(path: Path, data) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (readers never see half a file)."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        # A half-written temp file on a full disk would take the space the tables and the manifest still need.
        tmp.unlink(missing_ok=True)
        raise


def utc_now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


_PA_TYPES = {"float64": pa.float64(), "int64": pa.int64(), "string": pa.string(), "bool": pa.bool_(),
             "list<string>": pa.list_(pa.string()), "timestamp": pa.timestamp("us", tz="UTC")}


def arrow_schema(name: str) -> pa.Schema:
    """A table's Arrow schema: every field with its unit and description, the schema with its name and version."""
    fields = [pa.field(c, _PA_TYPES[t], metadata=field_metadata(c, desc)) for c, (t, desc) in TABLES[name].items()]
    return pa.schema(fields, metadata={b"rig.schema": SCHEMA.encode(), b"rig.schema_version": str(SCHEMA_VERSION).encode(),
                                       b"rig.table": name.encode()})


SCHEMAS = {name: arrow_schema(name) for name in TABLES}


def name_list(value) -> list[str]:
    """A ``missing``/``flags`` value as a list of names: lists and arrays as they are, v1's comma-joined text split."""
    if value is None or (isinstance(value, float) and value != value) or value is pd.NA:
        return []
    if isinstance(value, str):
        return [v for v in value.split(",") if v]
    return [str(v) for v in value]


def coerce_table(name: str, df: pd.DataFrame) -> pd.DataFrame:
    """Exactly the schema's columns and dtypes (absent columns become NaN / <NA> / NaT / []; integers absent: -1)."""
    out = pd.DataFrame(index=df.index)
    for col, (dtype, _) in TABLES[name].items():
        values = df[col] if col in df.columns else pd.Series([None] * len(df), index=df.index, dtype=object)
        if dtype == "string":
            out[col] = values.astype("string")
        elif dtype == "list<string>":
            out[col] = pd.Series([name_list(v) for v in values], index=df.index, dtype=object)
        elif dtype == "timestamp":
            out[col] = pd.to_datetime(values, utc=True, errors="coerce").astype("datetime64[us, UTC]")
        elif dtype == "int64":
            out[col] = pd.to_numeric(values, errors="coerce").fillna(-1).astype("int64")
        elif dtype == "bool":
            out[col] = values.astype("boolean")
        else:
            out[col] = pd.to_numeric(values, errors="coerce").astype("float64")
    return out


def table_frame(name: str, rows: list[dict]) -> pd.DataFrame:
    """Rows → DataFrame with exactly the schema's columns and dtypes."""
    return coerce_table(name, pd.DataFrame.from_records(rows) if rows else pd.DataFrame())


def _parquet_bytes(table: pa.Table) -> bytes:
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()


def _float_or_null(v):
    if v is None:
        return None
    v = float(v)
    return None if v != v else v     # NaN (unknown, undefined) is stored as null


def _rows_to_arrow(name: str, rows: list[dict], t0_utc_us: int | None) -> pa.Table:
    """Rows → an Arrow table of the schema; ``t_utc`` = the run's UTC origin + ``t_s`` (null without an origin)."""
    schema = SCHEMAS[name]
    cols = {}
    for field in schema:
        if field.name == "t_utc":
            t = [_float_or_null(r.get("t_s")) for r in rows]
            us = [None if t0_utc_us is None or v is None else t0_utc_us + round(v * 1e6) for v in t]
            cols["t_utc"] = pa.array(us, type=pa.int64()).cast(field.type)
            continue
        values = [r.get(field.name) for r in rows]
        if field.type == pa.float64():
            values = [_float_or_null(v) for v in values]
        elif field.type == pa.int64():
            values = [None if v is None else int(v) for v in values]
        elif pa.types.is_list(field.type):
            values = [name_list(v) for v in values]
        elif field.type == pa.bool_():
            values = [None if v is None else bool(v) for v in values]
        else:
            values = [None if v is None else str(v) for v in values]
        cols[field.name] = pa.array(values, type=field.type)
    return pa.table(cols, schema=schema)


def event_detail(detail) -> dict:
    """An event's detail as a JSON object: text becomes {"message": text}; a mapping is kept (made JSON-able)."""
    if isinstance(detail, dict):
        return jsonable(detail)
    return {"message": "" if detail is None else str(detail)}


#: Space kept free (preallocated files) so a full disk still leaves room to close: the buffered table rows at
#: close (~1 s of frames, telemetry, events: ~20 kB), and the final manifest written through a temp file.
RESERVE_TABLES_BYTES = 64 * 1024
_RESERVES = (".reserve-tables", ".reserve-manifest")


def _reserve(path: Path, nbytes: int) -> None:
    """Preallocate ``nbytes`` at ``path`` (blocks really taken from the disk, not a sparse file)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        try:
            os.posix_fallocate(fd, 0, nbytes)
        except OSError as exc:
            if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                raise
            os.write(fd, bytes(nbytes))   # a file system without fallocate
    finally:
        os.close(fd)


def _write_failure(exc: BaseException, what: str) -> DatasetError:
    if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
        return DatasetError(f"cannot write {what}: no space left on device; free disk space or record with "
                            "--out on another disk")
    return DatasetError(f"cannot write {what}: {exc}")


class DatasetWriter:
    """Write one dataset directory. Call :meth:`add_frame` / :meth:`add_telemetry` / :meth:`add_event` while
    running, :meth:`raise_if_failed` to learn about a failed background write, and :meth:`close` exactly once."""

    def __init__(self, path: str | Path, manifest: dict, *, flush_rows: int = 600, flush_interval_s: float = 1.0,
                 png_compression: int = 0, frame_format: str = "bmp", image_workers: int = 2,
                 max_pending_images: int = 240,
                 write_bytes=atomic_write_bytes, run_clock=None) -> None:
        self.path = Path(path)
        if self.path.exists() and any(self.path.iterdir()):
            raise DatasetError(f"{self.path}: output directory exists and is not empty; choose another --out")
        self._created = not self.path.exists()
        for sub in (FRAMES_DIR, *(f"{TABLES_DIR}/{t}" for t in TABLES)):
            (self.path / sub).mkdir(parents=True, exist_ok=True)
        self._write_bytes = write_bytes
        self._flush_rows = int(flush_rows)
        self._flush_interval_s = float(flush_interval_s)
        # Lossless either way. BMP (the default) is ~1.4 ms a 720p frame; PNG level 0 without filtering ~5.7 ms
        # (same 2.7 MB, plus a CRC); PNG level 1+ halves the size for 30-130 ms, too slow for 60 fps on 2 cores.
        self._png_params = [int(__import__("cv2").IMWRITE_PNG_COMPRESSION), int(png_compression)]
        if png_compression == 0:
            import cv2
            self._png_params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
        if frame_format not in ("camera", "png", "bmp"):
            raise DatasetError(f"frame format {frame_format!r} must be 'camera', 'png' or 'bmp'")
        # "camera": what the camera delivered is what is kept — its JPEG bytes untouched (MJPG), one .jpg a frame;
        # a raw frame (no bytes from the camera) as BMP, the cheapest lossless encoding (docs/camera.md)
        self.frame_format = frame_format
        self._ext = ".bmp" if frame_format == "camera" else f".{frame_format}"
        if frame_format != "png":
            self._png_params = []
        self._pool = ThreadPoolExecutor(max_workers=max(1, image_workers), thread_name_prefix="rig-frames")
        # table parts are encoded and written in order by one more thread, off the acquisition loop
        self._table_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rig-tables")
        self._pending: deque[Future] = deque()
        self._max_pending = int(max_pending_images)
        self._buffers: dict[str, list[dict]] = {t: [] for t in TABLES}
        self._parts: dict[str, int] = {t: 0 for t in TABLES}
        self._rows: dict[str, int] = {t: 0 for t in TABLES}
        # Flushed every flush_interval_s of wall time AND of the run's clock (``run_clock()``, seconds): a --fast run
        # on a virtual clock records many run-seconds a wall second, and a kill -9 must lose at most one of either.
        self._run_clock = run_clock
        self._last_flush = time.monotonic()
        self._t0_utc_us: int | None = None     # UTC of t_s = 0 in µs (set_time_origin); t_utc is null until then
        self._last_flush_run = run_clock() if run_clock is not None else 0.0
        self._failure: DatasetError | None = None
        self._images_stopped = threading.Event()   # set by the first failed image write (e.g. a full disk)
        self._lock = threading.Lock()
        self._closed = False
        self.manifest_written = False
        # table parts a full disk refused (name, part, rows, t0_utc_us): retried at close
        self._unwritten: list[tuple[str, Path, list[dict], int | None]] = []
        self.images_written = 0
        self.image_bytes = 0
        self.image_cpu_s: dict[int, float] = {}     # frame -> CPU seconds its image write took (a worker thread)
        self.manifest = {
            "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "uid": str(uuid.uuid4()),
            "start_time": utc_now_iso(), "end_time": None, "status": "running", "reason": "", **manifest,
        }
        self._reserve_close_space()
        self._write_manifest()

    def _reserve_close_space(self) -> None:
        manifest_bytes = 2 * len(json.dumps(jsonable(self.manifest), indent=2)) + 16 * 1024
        try:
            for name, size in zip(_RESERVES, (RESERVE_TABLES_BYTES, manifest_bytes)):
                _reserve(self.path / name, size)
        except OSError as exc:
            self._release_reserve(*_RESERVES)
            for sub in (*(f"{TABLES_DIR}/{t}" for t in TABLES), TABLES_DIR, FRAMES_DIR, *([""] if self._created else [])):
                try:
                    (self.path / sub).rmdir()   # leave no half-made dataset behind: the same --out works next time
                except OSError:
                    pass
            need = (RESERVE_TABLES_BYTES + manifest_bytes) // 1024 + 1
            raise DatasetError(f"{self.path}: not enough free space to start a dataset (it keeps {need} kB free to "
                               f"close cleanly on a full disk: {exc.strerror}); free disk space or choose another "
                               "--out") from None

    def _release_reserve(self, *names: str) -> None:
        for name in names:
            try:
                (self.path / name).unlink(missing_ok=True)
            except OSError:
                pass

    # -- while running ---------------------------------------------------------------------------------------
    def keeps_delivered(self, encoded: bytes | None, fourcc: str | None, as_delivered: bool = False) -> bool:
        """Whether a frame is written as the camera's own bytes (then ``add_frame`` needs no decoded image)."""
        return (as_delivered or self.frame_format == "camera") and encoded is not None and fourcc == "MJPG"

    def add_frame(self, row: dict, image: np.ndarray | None, encoded: bytes | None = None,
                  fourcc: str | None = None, *, as_delivered: bool = False) -> None:
        """Queue the frame image for writing (off this thread) and buffer its table row. With frame format
        ``camera`` and the camera's own JPEG (``encoded``, ``fourcc`` MJPG) the bytes are written as they came;
        ``as_delivered``: so, whatever the format (a corrupt frame: there is no picture to write)."""
        self._check_open()
        keep = self.keeps_delivered(encoded, fourcc, as_delivered)
        if image is not None or keep:
            rel = f"{FRAMES_DIR}/{int(row['frame']):06d}{'.jpg' if keep else self._ext}"
            row = {**row, "image": rel}
            self._prune(block=len(self._pending) >= self._max_pending)
            if not self._images_stopped.is_set():   # after a failed write, keep what space is left for the tables
                job = (self._write_delivered, self.path / rel, encoded, int(row["frame"])) if keep else \
                    (self._encode_and_write, self.path / rel, image, int(row["frame"]))
                self._pending.append(self._pool.submit(*job))
        self._add("frames", row)

    def add_telemetry(self, rows: list[dict]) -> None:
        self._check_open()
        for row in rows:
            self._add("telemetry", row)

    def add_led_edges(self, rows: list[dict]) -> None:
        """Sync-LED edges: t_s (host receipt, run clock), device_t_s (the edge on the device clock), level."""
        self._check_open()
        for row in rows:
            self._add("led_edges", row)

    def add_event(self, t_s: float, kind: str, detail: str | dict = "") -> None:
        """One event; ``detail`` is a message or a mapping (with a "message"), stored as one JSON object."""
        self._check_open()
        self._add("events", {"t_s": t_s, "kind": kind, "detail": json_text(event_detail(detail))})

    def set_time_origin(self, t0_unix_s: float, **info) -> None:
        """The absolute time of ``t_s = 0`` (UTC, s since the Unix epoch): every row's ``t_utc`` is this + ``t_s``.
        Recorded in the manifest as ``time_origin`` with ``info`` (how it was measured)."""
        self._t0_utc_us = round(float(t0_unix_s) * 1e6)
        t0 = _dt.datetime.fromtimestamp(self._t0_utc_us / 1e6, _dt.timezone.utc)
        self.update_manifest(time_origin={"t0_utc": t0.isoformat(timespec="microseconds"),
                                          "t0_unix_s": self._t0_utc_us / 1e6, **info})

    def update_manifest(self, **fields) -> None:
        """Merge ``fields`` into the manifest and rewrite it atomically."""
        self.manifest.update(fields)
        self._write_manifest()

    def raise_if_failed(self) -> None:
        """Raise the first background write failure (e.g. a full disk) as a :class:`DatasetError`."""
        self._prune(block=False)
        if self._failure is not None:
            raise self._failure

    @property
    def failed(self) -> DatasetError | None:
        return self._failure

    def flush(self) -> None:
        """Write every buffered table as a closed part file."""
        for name in TABLES:
            self._flush_table(name)
        self._last_flush = time.monotonic()
        if self._run_clock is not None:
            self._last_flush_run = self._run_clock()

    def sync(self) -> None:
        """Wait until every queued frame and table part is on disk (then :meth:`raise_if_failed` is final)."""
        from concurrent.futures import wait
        wait(list(self._pending))
        self._prune(block=False)

    @property
    def pending_images(self) -> int:
        return sum(1 for f in self._pending if not f.done())

    # -- closing ---------------------------------------------------------------------------------------------
    def close(self, status: str, reason: str = "", **manifest_fields) -> dict:
        """Finish writing frames, merge the part files, write the final manifest. Returns the manifest.

        Best effort after a failure: whatever can still be written is written; the manifest says what happened.
        """
        if status not in STATUSES[1:]:
            raise ValueError(f"status {status!r} must be one of {STATUSES[1:]}")
        if self._closed:
            return self.manifest
        self._closed = True
        problems = []
        try:
            self._pool.shutdown(wait=True)
            self._release_reserve(_RESERVES[0])   # the space kept for the last rows (after the images stopped)
            self.flush()
            self._table_pool.shutdown(wait=True)
            self._prune(block=False)
            self._retry_unwritten()
            if self._failure is not None:
                raise self._failure
            for name in TABLES:
                self._merge(name)
        except DatasetError as exc:
            problems.append(str(exc))
        except OSError as exc:
            problems.append(str(_write_failure(exc, "the tables")))
        if self._failure is not None and str(self._failure) not in problems:
            problems.insert(0, str(self._failure))
        for name, _part, rows, _t0 in self._unwritten:
            problems.append(f"{len(rows)} {name} row(s) could not be written (disk full) and are lost")
        for problem in problems:
            log.warning("%s: %s", self.path, problem)
        if problems and status == "complete":
            status, reason = "failed", problems[0]
        self.manifest.update(manifest_fields)
        self.manifest.update(status=status, reason=reason, end_time=utc_now_iso(), write_problems=problems,
                             counts={**self.manifest.get("counts", {}), **{f"{t}_rows": n for t, n in self._rows.items()},
                                     "images_written": self.images_written, "image_bytes": self.image_bytes})
        self._release_reserve(_RESERVES[1])
        try:
            self._write_manifest()
            self.manifest_written = True
        except DatasetError as exc:   # disk full: the manifest stays "running", the reader says incomplete
            self.manifest_written = False
            log.error("%s", exc)
        return self.manifest

    # -- internals -------------------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise DatasetError(f"{self.path}: dataset writer already closed")

    def _add(self, name: str, row: dict) -> None:
        self._buffers[name].append(row)
        self._rows[name] += 1
        if (len(self._buffers[name]) >= self._flush_rows
                or time.monotonic() - self._last_flush >= self._flush_interval_s
                or (self._run_clock is not None
                    and self._run_clock() - self._last_flush_run >= self._flush_interval_s)):
            self.flush()

    def _encode_and_write(self, path: Path, image: np.ndarray, frame: int = -1) -> None:
        import cv2
        if self._images_stopped.is_set():
            return
        t_cpu = time.thread_time()
        ok, buf = cv2.imencode(self._ext, image, self._png_params)
        if not ok:
            raise DatasetError(f"cannot encode frame {path.name} (shape {image.shape})")
        self._write_image(path, memoryview(buf), frame, t_cpu)   # bytes-like: no 2.7 MB copy per frame

    def _write_delivered(self, path: Path, data: bytes, frame: int = -1) -> None:
        if not self._images_stopped.is_set():
            self._write_image(path, data, frame, time.thread_time())

    def _write_image(self, path: Path, data, frame: int, t_cpu: float) -> None:
        try:
            self._write_bytes(path, data)
        except OSError:
            self._images_stopped.set()
            raise
        with self._lock:
            self.images_written += 1
            self.image_bytes += len(data)
            self.image_cpu_s[frame] = time.thread_time() - t_cpu   # CPU of this frame's write (rig bench run)

    def _prune(self, block: bool) -> None:
        while self._pending and (self._pending[0].done() or block):
            fut = self._pending.popleft()
            block = False
            exc = fut.exception()
            if exc is not None and self._failure is None:
                self._failure = exc if isinstance(exc, DatasetError) else _write_failure(exc, "frame images")
                log.warning("%s: %s", self.path, self._failure)

    def _flush_table(self, name: str) -> None:
        rows = self._buffers[name]
        if not rows:
            return
        part = self.path / TABLES_DIR / name / f"part-{self._parts[name]:06d}.parquet"
        self._parts[name] += 1
        self._buffers[name] = []
        self._pending.append(self._table_pool.submit(self._write_part, name, part, rows, self._t0_utc_us))

    def _write_part(self, name: str, part: Path, rows: list[dict], t0_utc_us: int | None) -> None:
        data = _parquet_bytes(_rows_to_arrow(name, rows, t0_utc_us))
        try:
            self._write_bytes(part, data)
        except OSError as exc:
            with self._lock:
                self._unwritten.append((name, part, rows, t0_utc_us))   # kept: close retries once the reserve is freed
            raise _write_failure(exc, f"table {name}") from None

    def _retry_unwritten(self) -> None:
        left = []
        for name, part, rows, t0_utc_us in self._unwritten:
            try:
                self._write_bytes(part, _parquet_bytes(_rows_to_arrow(name, rows, t0_utc_us)))
            except OSError:
                left.append((name, part, rows, t0_utc_us))
        self._unwritten = left

    def _merge(self, name: str) -> None:
        parts = sorted((self.path / TABLES_DIR / name).glob("part-*.parquet"))
        tables = [pq.read_table(p) for p in parts]
        table = pa.concat_tables(tables) if tables else SCHEMAS[name].empty_table()
        table = pa.Table.from_arrays(table.columns, schema=SCHEMAS[name])   # the schema's field metadata, as written
        key = TABLE_KEYS[name]
        if key is not None:
            table = table.sort_by(key)
        self._write_bytes(self.path / TABLES_DIR / f"{name}.parquet", _parquet_bytes(table))
        for p in parts:  # the merged file holds them now
            p.unlink()
        (self.path / TABLES_DIR / name).rmdir()

    def _write_manifest(self) -> None:
        data = (json.dumps(jsonable(self.manifest), indent=2, allow_nan=False) + "\n").encode()
        try:
            self._write_bytes(self.path / MANIFEST, data)
        except OSError as exc:
            raise _write_failure(exc, "the manifest") from None
