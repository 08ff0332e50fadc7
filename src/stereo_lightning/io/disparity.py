"""Ground-truth disparity files: KITTI 16-bit PNG, legacy Middlebury 8-bit PNG / PGM, PFM and NPZ."""

from __future__ import annotations

import math
import zipfile
from pathlib import Path
from typing import Literal

import numpy as np

from stereo_lightning.errors import InputError
from stereo_lightning.io._common import PathLike, decode, encode, existing_file, write_atomic
from stereo_lightning.io.pfm import read_pfm

__all__ = [
    "DisparityEncoding",
    "InvalidRule",
    "read_disparity",
    "read_gray8",
    "read_kitti_disparity",
    "read_npz_disparity",
    "read_png8_disparity",
    "write_kitti_disparity",
]

DisparityEncoding = Literal["png16", "png8", "pfm", "npz"]
InvalidRule = Literal["zero", "inf", "none"]


def _read_png16(path: PathLike) -> np.ndarray:
    raw = decode(path)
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
    raw = decode(path)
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
    p = existing_file(path)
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
    return write_atomic(p, encode(p, value, suffix=".png"))


def read_png8_disparity(path: PathLike, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Read legacy Middlebury 8-bit ground truth (PNG/PGM): ``value / scale``, 0 = no ground truth.

    Args:
        path: the disparity image.
        scale: divisor (8 for 2001, 16 for tsukuba, 4 for 2003 quarter size, 2 for half size).

    Returns:
        ``(disp, valid)``: ``(H, W)`` float32 and ``(H, W)`` bool.
    """
    return read_disparity(path, "png8", scale=scale, invalid="zero")

