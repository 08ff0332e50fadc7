"""Helpers of the format readers and writers: existing files, atomic writes, OpenCV decoding and encoding."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.files import PathLike, atomic_write_bytes

__all__ = ["WHITESPACE", "PathLike", "decode", "encode", "existing_file", "write_atomic"]

#: The whitespace bytes of the PNM and PFM headers.

WHITESPACE = b" \t\r\n"


def existing_file(path: PathLike) -> Path:
    """``path`` as a :class:`Path`; a missing file raises :class:`MissingFileError`, a folder :class:`InputError`."""
    p = Path(path)
    if not p.is_file():
        if p.exists():
            raise InputError(f"{p}: expected a file, found a directory or special file")
        raise MissingFileError(f"{p}: no such file")
    return p


def write_atomic(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a hidden temporary file in the same folder, fsync and ``os.replace``."""
    return atomic_write_bytes(path, data, hidden=True)


def decode(path: PathLike, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Decode an image file with OpenCV (through memory, so non-ASCII paths work everywhere)."""
    p = existing_file(path)
    buf = np.fromfile(p, dtype=np.uint8)
    if buf.size == 0:
        raise InputError(f"{p}: empty file, expected an image")
    image = cv2.imdecode(buf, flags)
    if image is None:
        raise InputError(f"{p}: not a readable image (unknown format or corrupt data)")
    return image



def encode(path: Path, array: np.ndarray, suffix: str | None = None) -> bytes:
    """Encode ``array`` in the format of ``suffix`` (default: the suffix of ``path``, else PNG)."""
    suffix = suffix or path.suffix.lower() or ".png"
    try:
        ok, buf = cv2.imencode(suffix, array)
    except cv2.error as err:  # unsupported extension or dtype for that format
        raise ValueError(f"{path}: cannot encode a {array.dtype} {array.shape} image as '{suffix}': {err}") from err
    if not ok:
        raise ValueError(f"{path}: OpenCV failed to encode a {array.dtype} {array.shape} image as '{suffix}'")
    return buf.tobytes()

