"""Middlebury 2014 / MiddEval3 / ETH3D ``calib.txt``: ``key=value`` lines, matrices ``[a b c; d e f; g h i]``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from stereo_lightning.errors import InputError
from stereo_lightning.io._common import PathLike, existing_file

__all__ = ["read_middlebury_calib"]

_INT_CALIB_KEYS = ("width", "height", "ndisp", "isint")


def _parse_calib_value(path: Path, lineno: int, key: str, text: str) -> Any:
    if text.startswith("["):
        if not text.endswith("]"):
            raise InputError(f"{path}:{lineno}: matrix value for '{key}' is not closed with ']'")
        try:
            rows = [[float(v) for v in row.split()] for row in text[1:-1].split(";")]
        except ValueError:
            raise InputError(f"{path}:{lineno}: matrix '{key}' has non-numeric entries: {text}") from None
        if any(len(r) != len(rows[0]) for r in rows) or not rows[0]:
            raise InputError(f"{path}:{lineno}: matrix '{key}' has rows of different lengths: {text}")
        matrix = np.asarray(rows, dtype=np.float64)
        if key in ("cam0", "cam1") and matrix.shape != (3, 3):
            raise InputError(f"{path}:{lineno}: '{key}' must be a 3x3 matrix, got {matrix.shape}")
        return matrix
    try:
        number = float(text)
    except ValueError:
        if key in _INT_CALIB_KEYS or key in ("doffs", "baseline", "vmin", "vmax", "dyavg", "dymax"):
            raise InputError(f"{path}:{lineno}: '{key}' must be a number, got {text!r}") from None
        return text
    if key in _INT_CALIB_KEYS:
        if not number.is_integer():
            raise InputError(f"{path}:{lineno}: '{key}' must be an integer, got {text!r}")
        return int(number)
    return number


def read_middlebury_calib(path: PathLike, required: tuple[str, ...] = ("ndisp",)) -> dict[str, Any]:
    """Read a Middlebury 2014 / MiddEval3 / ETH3D ``calib.txt``.

    Known keys: ``cam0``/``cam1`` (3x3 float64 arrays), ``doffs``, ``baseline``, ``vmin``, ``vmax``,
    ``dyavg``, ``dymax`` (float), ``width``, ``height``, ``ndisp``, ``isint`` (int). Unknown keys
    are kept, as float when they parse as a number, otherwise as the stripped string.

    Args:
        path: the ``calib.txt`` file.
        required: keys that must be present (``ndisp`` by default; pass ``()`` to accept any file).

    Returns:
        A dict from key to value.
    """
    p = existing_file(path)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise InputError(f"{p}: calib file is not text ({err})") from err
    calib: dict[str, Any] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if "=" not in line:
            raise InputError(f"{p}:{lineno}: expected 'key=value', got {line!r}")
        key, value = (s.strip() for s in line.split("=", 1))
        if not key:
            raise InputError(f"{p}:{lineno}: empty key in {line!r}")
        calib[key] = _parse_calib_value(p, lineno, key, value)
    missing = [k for k in required if k not in calib]
    if missing:
        raise InputError(f"{p}: calib file lacks required key(s) {missing} (has {sorted(calib)})")
    if "ndisp" in calib and calib["ndisp"] <= 0:
        raise InputError(f"{p}: ndisp must be positive, got {calib['ndisp']}")
    return calib
