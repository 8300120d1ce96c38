"""One conversion of rig values to plain JSON: numpy arrays and scalars to lists and numbers, NaN/inf to null,
paths to strings. Used for --json output, manifests and calibration files alike."""

from __future__ import annotations

import math
from pathlib import PurePath

import numpy as np


def jsonable(obj):
    """``obj`` with every numpy value, non-finite float and path replaced by its plain JSON equivalent."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, PurePath):
        return str(obj)
    return obj
