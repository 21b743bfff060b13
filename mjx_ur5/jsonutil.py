"""Strict JSON shared by the reports of eval.py, the OMPL sweep and the benchmarks."""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def clean_json(value: Any) -> Any:
    """``value`` with numpy types as Python ones, keys as strings, NaN/inf as None."""
    if isinstance(value, dict):
        return {str(k): clean_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return clean_json(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps_report(report: dict, rows: str = "rows") -> str:
    """``report`` as strict JSON text, indented, with ``report[rows]`` last and each of its
    items on one line (a report of a thousand episodes stays readable and diffable)."""
    items = [json.dumps(row, allow_nan=False) for row in report.get(rows, [])]
    head = {k: v for k, v in report.items() if k != rows}
    text = json.dumps({**head, rows: []}, indent=1, allow_nan=False)
    # The text ends with the empty list of rows, '[]', and the closing '\n}'.
    body = "[\n  " + ",\n  ".join(items) + "\n ]" if items else "[]"
    return text[: -len("[]\n}")] + body + "\n}\n"


def check_writable(path: Path, flag: str = "--json",
                   error: type[Exception] = ValueError) -> None:
    """Raise ``error`` unless a file can be written at ``path`` (its folder is created); the
    message names the file by ``flag``, the option that gave it."""
    if path.is_dir():
        raise error(f"{flag} {path} is a directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=".mjx_ur5_"):
            pass
    except OSError as err:
        raise error(f"cannot write {flag} {path}: {err.strerror or err}") from None
