"""Reading and writing the file formats of the stereo benchmarks.

Every reader raises :class:`~stereo_lightning.errors.MissingFileError` (a :class:`FileNotFoundError`) for a
missing file and :class:`~stereo_lightning.errors.InputError` (a :class:`ValueError`) for a malformed one, and both
messages contain the path; :func:`image_size` reads the size of a file from its header. Every writer is atomic:
the bytes go to a temporary file in the destination folder that is then renamed over the target with
:func:`os.replace`, so an interrupted write never leaves a partial file over a good one.

Formats:

* **PFM** (Portable Float Map, used by Middlebury, ETH3D and SceneFlow): a text header
  ``Pf`` (1 channel) or ``PF`` (3 channels), ``width height``, then a scale whose sign gives the
  byte order (negative = little-endian), then float32 rows stored **bottom-up**. The magnitude
  of the scale is not applied to the values (no benchmark uses it that way).
* **KITTI disparity PNG**: uint16 single channel, ``disparity = value / 256``, 0 = no ground truth.
* **Legacy Middlebury 8-bit disparity** (2001-2006, PNG or PGM): ``disparity = value / scale``,
  0 = no ground truth. Palette PNGs and 3-channel files that repeat one value are reduced to one
  gray channel.
* **NPZ**: a NumPy archive holding one 2-D float array (``arr_0`` by default).
* **calib.txt** (Middlebury 2014 / MiddEval3 / ETH3D): ``key=value`` lines, matrices written
  ``[a b c; d e f; g h i]``.
"""

from __future__ import annotations

import math
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from stereo_lightning.errors import InputError, MissingFileError

__all__ = [
    "DisparityEncoding",
    "InvalidRule",
    "image_size",
    "read_disparity",
    "read_gray8",
    "read_image",
    "read_kitti_disparity",
    "read_middlebury_calib",
    "read_npz_disparity",
    "read_pfm",
    "read_png8_disparity",
    "write_image",
    "write_kitti_disparity",
    "write_pfm",
]

PathLike = str | os.PathLike[str]
DisparityEncoding = Literal["png16", "png8", "pfm", "npz"]
InvalidRule = Literal["zero", "inf", "none"]

_WHITESPACE = b" \t\r\n"
_INT_CALIB_KEYS = ("width", "height", "ndisp", "isint")


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
def _existing_file(path: PathLike) -> Path:
    p = Path(path)
    if not p.is_file():
        if p.exists():
            raise InputError(f"{p}: expected a file, found a directory or special file")
        raise MissingFileError(f"{p}: no such file")
    return p


def _atomic_write_bytes(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return target


def _decode(path: PathLike, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Decode an image file with OpenCV (through memory, so non-ASCII paths work everywhere)."""
    p = _existing_file(path)
    buf = np.fromfile(p, dtype=np.uint8)
    if buf.size == 0:
        raise InputError(f"{p}: empty file, expected an image")
    image = cv2.imdecode(buf, flags)
    if image is None:
        raise InputError(f"{p}: not a readable image (unknown format or corrupt data)")
    return image


def _encode(path: Path, array: np.ndarray, suffix: str | None = None) -> bytes:
    suffix = suffix or path.suffix.lower() or ".png"
    try:
        ok, buf = cv2.imencode(suffix, array)
    except cv2.error as err:  # unsupported extension or dtype for that format
        raise ValueError(f"{path}: cannot encode a {array.dtype} {array.shape} image as '{suffix}': {err}") from err
    if not ok:
        raise ValueError(f"{path}: OpenCV failed to encode a {array.dtype} {array.shape} image as '{suffix}'")
    return buf.tobytes()


# --------------------------------------------------------------------------------------------
# PFM
# --------------------------------------------------------------------------------------------
def _pfm_header(p: Path, data: bytes, size: int) -> tuple[int, int, int, float, int]:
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
        while pos < len(data) and data[pos] in _WHITESPACE:
            pos += 1
        start = pos
        while pos < len(data) and data[pos] not in _WHITESPACE and pos - start <= 32:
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
    p = _existing_file(path)
    data = p.read_bytes()
    channels, width, height, scale, start = _pfm_header(p, data, len(data))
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
    return _atomic_write_bytes(path, header + body)


# --------------------------------------------------------------------------------------------
# PNG disparities
# --------------------------------------------------------------------------------------------
def _read_png16(path: PathLike) -> np.ndarray:
    raw = _decode(path)
    if raw.ndim == 3:
        raise InputError(f"{path}: expected a single-channel 16-bit PNG, got {raw.shape[2]} channels")
    if raw.dtype != np.uint16:
        bits = raw.dtype.itemsize * 8
        raise InputError(f"{path}: expected a 16-bit disparity PNG (KITTI value/256), got a {bits}-bit image")
    return raw


def read_gray8(path: PathLike) -> np.ndarray:
    """Read an 8-bit single-valued image (GT disparity or mask) as ``(H, W)`` uint8.

    Palette PNGs are decoded through their palette; 3- or 4-channel files are accepted when every
    colour channel holds the same value (alpha is ignored), otherwise a :class:`ValueError` is raised.

    Args:
        path: a PNG, PGM or PPM file.

    Returns:
        ``(H, W)`` uint8 array.
    """
    raw = _decode(path)
    if raw.dtype != np.uint8:
        raise InputError(f"{path}: expected an 8-bit image, got {raw.dtype} ({raw.dtype.itemsize * 8}-bit)")
    if raw.ndim == 2:
        return raw
    colour = raw[:, :, :3]
    if not (np.array_equal(colour[:, :, 0], colour[:, :, 1]) and np.array_equal(colour[:, :, 0], colour[:, :, 2])):
        raise InputError(
            f"{path}: expected a gray (single-valued) image, but its {raw.shape[2]} channels differ "
            "(a colour-coded map is not a disparity or mask file)"
        )
    return np.ascontiguousarray(colour[:, :, 0])


def read_npz_disparity(path: PathLike, key: str = "arr_0") -> np.ndarray:
    """Read a 2-D disparity array stored in a NumPy ``.npz`` archive.

    Args:
        path: the ``.npz`` file.
        key: name of the array inside the archive.

    Returns:
        ``(H, W)`` float32 array, values as stored (``inf``/``nan`` kept).
    """
    p = _existing_file(path)
    if not zipfile.is_zipfile(p):
        raise InputError(f"{p}: not a .npz archive (expected a zip file of .npy arrays)")
    try:
        with np.load(p, allow_pickle=False) as archive:
            files = list(archive.files)
            array = archive[key] if key in files else None
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
        raise InputError(f"{p}: not a readable .npz archive ({err})") from err
    if array is None:
        raise InputError(f"{p}: no array '{key}' in the archive (has {sorted(files)})")
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[:, :, 0]
    if array.ndim != 2 or not np.issubdtype(array.dtype, np.number):
        raise InputError(f"{p}: array '{key}' must be a numeric (H,W) map, got {array.dtype} {array.shape}")
    return np.ascontiguousarray(array, dtype=np.float32)


def read_disparity(
    path: PathLike,
    encoding: DisparityEncoding,
    scale: float = 1.0,
    invalid: InvalidRule = "zero",
    key: str = "arr_0",
) -> tuple[np.ndarray, np.ndarray]:
    """Read a ground-truth disparity map with the ``scenes.json`` semantics.

    ``disp = raw / scale``. Pixels without ground truth are set to 0 in ``disp``:

    * ``invalid="zero"``: raw value 0 has no ground truth;
    * ``invalid="inf"``: non-finite raw values have no ground truth;
    * ``invalid="none"``: dense ground truth.

    Non-finite values are never valid, whatever the rule.

    Args:
        path: the disparity file.
        encoding: ``png16`` (16-bit PNG), ``png8`` (8-bit PNG/PGM, palettes converted to gray),
            ``pfm`` (single channel) or ``npz``.
        scale: divisor applied to the raw values (256 for KITTI, 8 for Middlebury 2001, ...).
        invalid: which raw values mean "no ground truth".
        key: array name for ``npz``.

    Returns:
        ``(disp, valid)``: ``(H, W)`` float32 with 0 where invalid, and ``(H, W)`` bool.
    """
    if not (scale > 0 and math.isfinite(scale)):
        raise InputError(f"read_disparity({path}): scale must be positive and finite, got {scale}")
    if invalid not in ("zero", "inf", "none"):
        raise InputError(f"read_disparity({path}): invalid must be 'zero', 'inf' or 'none', got {invalid!r}")
    raw: np.ndarray
    if encoding == "png16":
        raw = _read_png16(path)
    elif encoding == "png8":
        raw = read_gray8(path)
    elif encoding == "pfm":
        raw = read_pfm(path)
        if raw.ndim != 2:
            raise InputError(f"{path}: expected a single-channel ('Pf') disparity PFM, got 3 channels ('PF')")
    elif encoding == "npz":
        raw = read_npz_disparity(path, key=key)
    else:
        raise InputError(f"read_disparity({path}): unknown encoding {encoding!r} (png16, png8, pfm or npz)")
    values = raw.astype(np.float32)
    valid = np.isfinite(values)
    if invalid == "zero":
        valid &= values != 0
    disp = np.where(valid, values / np.float32(scale), np.float32(0.0)).astype(np.float32)
    return disp, valid


def read_kitti_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI uint16 disparity PNG (``value / 256``, 0 = no ground truth).

    Returns:
        ``(disp, valid)``: ``(H, W)`` float32 and ``(H, W)`` bool.

    Raises:
        ValueError: the file is 8-bit or has several channels.
    """
    return read_disparity(path, "png16", scale=256.0, invalid="zero")


def write_kitti_disparity(path: PathLike, disp: np.ndarray, valid: np.ndarray | None = None) -> Path:
    """Write a KITTI disparity PNG, atomically: ``floor(d * 256)`` as uint16, 0 = invalid.

    Args:
        path: destination ``.png``.
        disp: ``(H, W)`` disparity; values are clipped to the uint16 range after scaling.
        valid: optional ``(H, W)`` bool; pixels where it is False (or where ``disp`` is not
            finite) are written as 0. Note that a valid disparity below 1/256 also becomes 0.

    Returns:
        The path written.
    """
    d = np.asarray(disp, dtype=np.float64)
    if d.ndim == 3 and d.shape[0] == 1:
        d = d[0]
    if d.ndim != 2:
        raise ValueError(f"write_kitti_disparity({path}): disp must be (H,W), got shape {d.shape}")
    keep = np.isfinite(d)
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        if v.shape != d.shape:
            raise ValueError(f"write_kitti_disparity({path}): valid shape {v.shape} != disp shape {d.shape}")
        keep &= v
    value = np.floor(np.where(keep, d, 0.0) * 256.0)
    value = np.clip(value, 0, 65535).astype(np.uint16)
    p = Path(path)
    return _atomic_write_bytes(p, _encode(p, value, suffix=".png"))


def read_png8_disparity(path: PathLike, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Read legacy Middlebury 8-bit ground truth (PNG/PGM): ``value / scale``, 0 = no ground truth.

    Args:
        path: the disparity image.
        scale: divisor (8 for 2001, 16 for tsukuba, 4 for 2003 quarter size, 2 for half size).

    Returns:
        ``(disp, valid)``: ``(H, W)`` float32 and ``(H, W)`` bool.
    """
    return read_disparity(path, "png8", scale=scale, invalid="zero")


# --------------------------------------------------------------------------------------------
# images
# --------------------------------------------------------------------------------------------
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
        while pos < len(head) and (head[pos] in _WHITESPACE or head[pos:pos + 1] == b"#"):
            if head[pos:pos + 1] == b"#":
                end = head.find(b"\n", pos)
                pos = len(head) if end < 0 else end
            pos += 1
        start = pos
        while pos < len(head) and head[pos] not in _WHITESPACE:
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
    p = _existing_file(path)
    size = p.stat().st_size
    if size == 0:
        raise InputError(f"{p}: empty file")
    with p.open("rb") as fh:
        head = fh.read(256)
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return _png_size(p, head, size)
    if head[:2] in (b"PF", b"Pf"):
        _, width, height, _, _ = _pfm_header(p, head, size)
        return height, width
    if len(head) > 2 and head[:1] == b"P" and head[1:2] in b"123456" and head[2] in _WHITESPACE:
        return _pnm_size(p, head, size)
    if head.startswith(b"\xff\xd8"):
        return _jpeg_size(p)
    if zipfile.is_zipfile(p):
        shape = read_npz_disparity(p).shape
    else:
        shape = _decode(p).shape
    return int(shape[0]), int(shape[1])


def read_image(path: PathLike) -> np.ndarray:
    """Read an image as float32 in ``[0, 1]``.

    Args:
        path: PNG, PPM, PGM, JPEG or any format OpenCV decodes; 8- or 16-bit.

    Returns:
        ``(H, W, C)`` float32 with ``C = 3`` (RGB order) for colour files (alpha dropped, palettes
        expanded) and ``C = 1`` for gray files.
    """
    raw = _decode(path)
    if raw.dtype == np.uint8:
        scale = 255.0
    elif raw.dtype == np.uint16:
        scale = 65535.0
    else:
        raise InputError(f"{path}: unsupported image sample type {raw.dtype} (expected 8- or 16-bit)")
    if raw.ndim == 2:
        rgb = raw[:, :, None]
    elif raw.shape[2] == 1:
        rgb = raw
    elif raw.shape[2] in (3, 4):
        rgb = raw[:, :, 2::-1]  # BGR(A) -> RGB, alpha dropped
    else:
        raise InputError(f"{path}: unsupported number of channels {raw.shape[2]}")
    return np.ascontiguousarray(rgb, dtype=np.float32) / np.float32(scale)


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
    return _atomic_write_bytes(p, _encode(p, np.ascontiguousarray(a)))


# --------------------------------------------------------------------------------------------
# calibration
# --------------------------------------------------------------------------------------------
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
    p = _existing_file(path)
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
