"""Images: reading them as float ``[0, 1]``, writing them, and their size from the file header."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from stereo_lightning.errors import InputError
from stereo_lightning.io._common import WHITESPACE, PathLike, decode, encode, existing_file, write_atomic
from stereo_lightning.io.disparity import read_npz_disparity
from stereo_lightning.io.pfm import pfm_header

__all__ = ["image_size", "read_image", "unit_image", "write_image"]


def _png_size(p: Path, head: bytes, size: int) -> tuple[int, int]:
    if len(head) < 33 or head[12:16] != b"IHDR":
        raise InputError(f"{p}: truncated or malformed PNG header (no IHDR chunk)")
    width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if width <= 0 or height <= 0:
        raise InputError(f"{p}: bad PNG dimensions {width}x{height}")
    with p.open("rb") as fh:  # a complete file ends with the IEND chunk
        fh.seek(max(0, size - 12))
        if b"IEND" not in fh.read(12):
            raise InputError(f"{p}: truncated PNG file ({size} bytes, no IEND chunk at the end)")
    return height, width


def _pnm_size(p: Path, head: bytes, size: int) -> tuple[int, int]:
    tokens: list[bytes] = []
    pos = 2
    while len(tokens) < (2 if head[:2] in (b"P1", b"P4") else 3):
        while pos < len(head) and (head[pos] in WHITESPACE or head[pos:pos + 1] == b"#"):
            if head[pos:pos + 1] == b"#":
                end = head.find(b"\n", pos)
                pos = len(head) if end < 0 else end
            pos += 1
        start = pos
        while pos < len(head) and head[pos] not in WHITESPACE:
            pos += 1
        if start == pos or not head[start:pos].isdigit():
            raise InputError(f"{p}: truncated or malformed {head[:2].decode()} header (expected width height maxval)")
        tokens.append(head[start:pos])
    width, height = int(tokens[0]), int(tokens[1])
    if width <= 0 or height <= 0:
        raise InputError(f"{p}: bad {head[:2].decode()} dimensions {width}x{height}")
    if head[:2] in (b"P5", b"P6"):
        sample_bytes = 2 if int(tokens[2]) > 255 else 1
        expected = width * height * (3 if head[:2] == b"P6" else 1) * sample_bytes
        if size - (pos + 1) < expected:
            raise InputError(f"{p}: truncated {head[:2].decode()} data: {size - pos - 1} bytes for {width}x{height} "
                             f"(need {expected})")
    return height, width


def _jpeg_size(p: Path) -> tuple[int, int]:
    data = p.read_bytes()
    pos = 2
    while pos + 9 < len(data):
        if data[pos] != 0xFF:
            break
        marker = data[pos + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            pos += 2
            continue
        length = int.from_bytes(data[pos + 2:pos + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            height, width = int.from_bytes(data[pos + 5:pos + 7], "big"), int.from_bytes(data[pos + 7:pos + 9], "big")
            if width <= 0 or height <= 0:
                break
            return height, width
        pos += 2 + length
    raise InputError(f"{p}: truncated or malformed JPEG (no frame header with the image size)")


def image_size(path: PathLike) -> tuple[int, int]:
    """The ``(H, W)`` of an image or disparity file, from its header where the format allows.

    PNG (IHDR chunk, and an IEND chunk at the end of the file), PFM, PGM / PPM / PBM (and their data size) and
    JPEG are read without decoding the pixels; other formats (``.npz`` arrays, BMP, TIFF, ...) are decoded.

    Args:
        path: the file.

    Returns:
        ``(height, width)``.

    Raises:
        MissingFileError: the file does not exist.
        InputError: the file is empty, not of a known format, or its header is malformed or truncated.
    """
    p = existing_file(path)
    size = p.stat().st_size
    if size == 0:
        raise InputError(f"{p}: empty file")
    with p.open("rb") as fh:
        head = fh.read(256)
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return _png_size(p, head, size)
    if head[:2] in (b"PF", b"Pf"):
        _, width, height, _, _ = pfm_header(p, head, size)
        return height, width
    if len(head) > 2 and head[:1] == b"P" and head[1:2] in b"123456" and head[2] in WHITESPACE:
        return _pnm_size(p, head, size)
    if head.startswith(b"\xff\xd8"):
        return _jpeg_size(p)
    if zipfile.is_zipfile(p):
        shape = read_npz_disparity(p).shape
    else:
        shape = decode(p).shape
    return int(shape[0]), int(shape[1])


def read_image(path: PathLike) -> np.ndarray:
    """Read an image as float32 in ``[0, 1]``.

    Args:
        path: PNG, PPM, PGM, JPEG or any format OpenCV decodes; 8- or 16-bit.

    Returns:
        ``(H, W, C)`` float32 with ``C = 3`` (RGB order) for colour files (alpha dropped, palettes
        expanded) and ``C = 1`` for gray files.
    """
    raw = decode(path)
    if raw.ndim == 3 and raw.shape[2] in (3, 4):
        raw = raw[:, :, 2::-1]  # BGR(A) -> RGB, alpha dropped
    return unit_image(raw, str(path))


def unit_image(pixels: np.ndarray, what: str = "image") -> np.ndarray:
    """Pixels as float32 ``(H, W, C)`` in ``[0, 1]``: uint8 / 255, uint16 / 65535, floats as they are.

    The conversion of :func:`read_image` (which applies it to the decoded file), for arrays from elsewhere.

    Example:
        >>> unit_image(np.array([[0, 255]], np.uint8))[..., 0].tolist()
        [[0.0, 1.0]]

    Args:
        pixels: ``(H, W)`` or ``(H, W, C)``; uint8, uint16 or float (then in ``[0, 1]``, finite).
        what: the name of the image in messages.

    Raises:
        InputError: another sample type, non-finite or out-of-range floats, or not an image shape.
    """
    raw = np.asarray(pixels)
    if raw.dtype == np.uint8:
        scale = 255.0
    elif raw.dtype == np.uint16:
        scale = 65535.0
    elif np.issubdtype(raw.dtype, np.floating):
        scale = 1.0
        if not np.isfinite(raw).all():
            raise InputError(f"{what}: float image contains NaN or inf")
        if raw.size and (float(raw.min()) < 0.0 or float(raw.max()) > 1.0):
            raise InputError(f"{what}: float pixels must be in [0, 1], got {float(raw.min()):.4g} .. "
                             f"{float(raw.max()):.4g} (divide 8-bit values by 255)")
    else:
        raise InputError(f"{what}: unsupported image sample type {raw.dtype} (expected 8- or 16-bit, or float)")
    if raw.ndim == 2:
        raw = raw[:, :, None]
    if raw.ndim != 3 or raw.shape[2] not in (1, 3):
        raise InputError(f"{what}: unsupported image shape {raw.shape} (expected (H, W), (H, W, 1) or (H, W, 3))")
    if scale == 1.0:
        return np.ascontiguousarray(raw, dtype=np.float32)
    return np.ascontiguousarray(raw, dtype=np.float32) / np.float32(scale)


def write_image(path: PathLike, array: np.ndarray) -> Path:
    """Write an image atomically (format from the suffix, PNG when there is none).

    Args:
        path: destination file.
        array: ``(H, W)``, ``(H, W, 1)``, ``(H, W, 3)`` RGB or ``(H, W, 4)`` RGBA. uint8 and uint16
            are written as they are; bool becomes 0/255; floats are taken as ``[0, 1]``, clipped
            and rounded to uint8.

    Returns:
        The path written.
    """
    a = np.asarray(array)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] in (3, 4))):
        raise ValueError(f"write_image({path}): array must be (H,W), (H,W,1), (H,W,3) or (H,W,4), got {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"write_image({path}): array must not be empty, got shape {a.shape}")
    if a.dtype == np.bool_:
        a = a.astype(np.uint8) * 255
    elif np.issubdtype(a.dtype, np.floating):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"write_image({path}): float image contains NaN or inf")
        a = np.rint(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8)
    elif a.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"write_image({path}): unsupported dtype {a.dtype} (uint8, uint16, bool or float)")
    if a.ndim == 3:
        a = a[:, :, [2, 1, 0, 3][: a.shape[2]]]  # RGB(A) -> BGR(A) for OpenCV
    p = Path(path)
    return write_atomic(p, encode(p, np.ascontiguousarray(a)))

