"""Datasets: the crash-safe writer, the reader (``open_dataset``), the schema, and Rerun logging of a run."""

from rig.data._reader import Dataset, open_dataset
from rig.data._rerun import RunLog, blueprint
from rig.data._schema import (EVENT_COLUMNS, FRAME_COLUMNS, SCHEMA, SCHEMA_VERSION, TELEMETRY_COLUMNS)
from rig.data._writer import DatasetWriter, atomic_write_bytes

__all__ = [
    "Dataset", "open_dataset", "DatasetWriter", "atomic_write_bytes", "RunLog", "blueprint",
    "SCHEMA", "SCHEMA_VERSION", "FRAME_COLUMNS", "TELEMETRY_COLUMNS", "EVENT_COLUMNS",
]
