"""Benchmark results as strict JSON, written whole or not at all.

Every bench and ``flora bench`` writes through :func:`write_json`, so a result file is always
valid JSON (numpy values unwrapped, NaN/inf — an undefined metric — as ``null``) and a run killed
mid-write leaves the previous file, not half of a new one.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plain", "write_json"]


def plain(value: Any) -> Any:
    """``value`` as JSON data: numpy scalars and arrays as Python numbers and lists, paths as strings,
    tuples as lists, non-finite floats as None."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: Path | str, payload: Any, indent: int = 1) -> Path:
    """Write ``payload`` (made :func:`plain`) to ``path`` atomically, creating its folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    part = path.with_name(path.name + ".part")
    part.write_text(json.dumps(plain(payload), indent=indent, allow_nan=False) + "\n")
    part.replace(path)
    return path
