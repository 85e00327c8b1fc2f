"""JSON for the files and the printouts the package writes: strict JSON (RFC 8259), no NaN or Infinity.

Python's `json` writes ``NaN`` and ``-Infinity``, which `JSON.parse`, jq and most readers refuse or mangle;
a non-finite float is written as ``null`` here (each key's docstring says what null means), NumPy scalars
and arrays as numbers and lists, anything else unknown as its `str`.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np


def jsonable(obj: Any) -> Any:
    """`obj` with NumPy values as Python ones and non-finite floats as None (dicts, lists, tuples recursed)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps(obj: Any, **kwargs: Any) -> str:
    """`json.dumps` of `jsonable(obj)`, strict (allow_nan=False), unknown objects as their `str`."""
    kwargs.setdefault("default", str)
    return json.dumps(jsonable(obj), allow_nan=False, **kwargs)
