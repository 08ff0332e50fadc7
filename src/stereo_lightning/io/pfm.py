"""PFM (Portable Float Map): the float format of Middlebury, ETH3D and SceneFlow disparities."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from stereo_lightning.errors import InputError
from stereo_lightning.io._common import WHITESPACE, PathLike, existing_file, write_atomic

__all__ = ["pfm_header", "read_pfm", "write_pfm"]


def pfm_header(p: Path, data: bytes, size: int) -> tuple[int, int, int, float, int]:
    """Parse a PFM header from the first bytes of a file of ``size`` bytes.

    Returns:
        ``(channels, width, height, scale, data offset)``.

    Raises:
        InputError: bad magic, dimensions or scale, or a data size that does not match the header.
    """
    if len(data) < 3 or data[:2] not in (b"PF", b"Pf") or data[2:3] not in (b" ", b"\t", b"\r", b"\n"):
        raise InputError(f"{p}: not a PFM file (header must start with 'PF' or 'Pf', got {data[:8]!r})")
    channels = 3 if data[:2] == b"PF" else 1
    pos = 2
    tokens: list[bytes] = []
    while len(tokens) < 3:
        while pos < len(data) and data[pos] in WHITESPACE:
            pos += 1
        start = pos
        while pos < len(data) and data[pos] not in WHITESPACE and pos - start <= 32:
            pos += 1
        if start == pos or pos >= len(data):
            raise InputError(f"{p}: truncated PFM header (expected 'width height scale' after the magic)")
        if pos - start > 32:
            raise InputError(f"{p}: malformed PFM header (field starting {data[start:start + 16]!r} is too long)")
        tokens.append(data[start:pos])
    try:
        width, height = int(tokens[0]), int(tokens[1])
    except ValueError:
        raise InputError(f"{p}: malformed PFM dimensions {tokens[0]!r} {tokens[1]!r} (expected two integers)") from None
    if width <= 0 or height <= 0:
        raise InputError(f"{p}: bad PFM dimensions {width}x{height} (must be positive)")
    try:
        scale = float(tokens[2])
    except ValueError:
        raise InputError(f"{p}: malformed PFM scale {tokens[2]!r} (expected a number)") from None
    if scale == 0.0 or not math.isfinite(scale):
        raise InputError(f"{p}: bad PFM scale {scale} (must be finite and non-zero; its sign is the byte order)")
    expected = width * height * channels * 4
    # Exactly one whitespace byte ends the header; accept a CRLF written by some Windows tools.
    start = pos + 1
    if size - start != expected and data[pos:pos + 2] == b"\r\n" and size - (pos + 2) == expected:
        start = pos + 2
    available = size - start
    if available < expected:
        raise InputError(
            f"{p}: truncated PFM data: {available} bytes for {width}x{height}x{channels} float32 (need {expected})"
        )
    if available > expected:
        raise InputError(
            f"{p}: PFM data size mismatch: {available} bytes for {width}x{height}x{channels} float32 "
            f"(expected {expected}); the header dimensions are wrong"
        )
    return channels, width, height, scale, start


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file.

    Args:
        path: the ``.pfm`` file. Both byte orders (scale sign) and 1 or 3 channels are accepted;
            header fields may be separated by any whitespace (some writers add trailing spaces).

    Returns:
        ``(H, W)`` (``Pf``) or ``(H, W, 3)`` (``PF``) float32 array in native byte order, rows
        top-down (the file stores them bottom-up). Values are returned as stored (``inf`` stays).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: bad magic, bad dimensions or scale, truncated or oversized data.
    """
    p = existing_file(path)
    data = p.read_bytes()
    channels, width, height, scale, start = pfm_header(p, data, len(data))
    dtype = np.dtype("<f4") if scale < 0 else np.dtype(">f4")
    array = np.frombuffer(data, dtype=dtype, count=width * height * channels, offset=start)
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.ascontiguousarray(np.flipud(array.reshape(shape)), dtype=np.float32)


def write_pfm(path: PathLike, array: np.ndarray, scale: float = 1.0) -> Path:
    """Write a little-endian PFM file (negative scale in the header, rows bottom-up), atomically.

    Args:
        path: destination file.
        array: ``(H, W)``, ``(H, W, 1)`` (written as ``Pf``) or ``(H, W, 3)`` (``PF``); converted to float32.
        scale: positive scale factor stored in the header (written negated for little-endian).

    Returns:
        The path written.
    """
    a = np.asarray(array)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
        raise ValueError(f"write_pfm({path}): array must be (H,W), (H,W,1) or (H,W,3), got shape {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"write_pfm({path}): array must not be empty, got shape {a.shape}")
    if not (scale > 0 and math.isfinite(scale)):
        raise ValueError(f"write_pfm({path}): scale must be positive and finite, got {scale}")
    magic = "PF" if a.ndim == 3 else "Pf"
    header = f"{magic}\n{a.shape[1]} {a.shape[0]}\n{-float(scale)!r}\n".encode("ascii")
    body = np.ascontiguousarray(np.flipud(a), dtype="<f4").tobytes()
    return write_atomic(path, header + body)

