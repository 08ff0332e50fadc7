"""Depth maps and point clouds from a disparity map and the pair's :class:`~stereo_lightning.io.calib.Calibration`.

``Z = baseline * focal / (d + doffs)`` (the Middlebury formula; ``doffs = 0`` for ETH3D and KITTI), in metres;
``X = (x - cx) Z / fx``, ``Y = (y - cy) Z / fy`` (x right, y down, z forward: the camera frame of the left view).
Pixels without a disparity (NaN, inf, negative) or with ``d + doffs <= 0`` have no depth (inf in a PFM, 0 in the
16-bit PNG, no point in the PLY).

Writers (atomic, as every writer of :mod:`stereo_lightning.io`):

* :func:`write_depth_png16`: uint16 PNG in millimetres (0 = none; depths above 65.535 m are clipped to 65535);
* :func:`write_ply`: binary little-endian PLY of ``x y z`` float32 and ``red green blue`` uint8 vertices, written
  with ``plyfile`` (the optional dependency of ``pip install "stereo-lightning[depth]"``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from stereo_lightning.errors import InputError
from stereo_lightning.files import atomic_path
from stereo_lightning.io._common import PathLike, encode, write_atomic
from stereo_lightning.io.calib import Calibration

__all__ = ["PLYFILE_HINT", "depth_from_disparity", "points_from_disparity", "write_depth_png16", "write_ply"]

#: How to install the PLY writer.
PLYFILE_HINT = 'pip install plyfile (or pip install "stereo-lightning[depth]")'


def _disparity(disp: Any, fn: str) -> np.ndarray:
    array = np.asarray(disp, dtype=np.float32)
    array = np.squeeze(array) if array.ndim > 2 else array
    if array.ndim != 2:
        raise InputError(f"{fn}: disparity must be (H, W), got shape {np.shape(disp)}")
    return array


def depth_from_disparity(disp: Any, calib: Calibration) -> np.ndarray:
    """Depth in metres of every pixel: ``baseline * focal / (d + doffs)``; inf where there is none.

    Example:
        >>> calib = Calibration(focal=935.0, baseline=0.16, doffs=50.0)
        >>> depth_from_disparity(np.array([[30.0, np.inf, -1.0]]), calib)
        array([[1.87,  inf,  inf]], dtype=float32)

    Args:
        disp: ``(H, W)`` disparity in pixels (NaN / inf / negative: none).
        calib: the pair's calibration.

    Returns:
        ``(H, W)`` float32.
    """
    d = _disparity(disp, "depth_from_disparity").astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        shifted = d + calib.doffs
        ok = np.isfinite(d) & (d >= 0) & (shifted > 0)
        depth = np.where(ok, calib.baseline * calib.focal / np.where(ok, shifted, 1.0), np.inf)
    return depth.astype(np.float32)


def points_from_disparity(disp: Any, calib: Calibration, colors: Any | None = None,
                          max_depth: float | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """The 3-D points of the pixels with a depth, in metres in the left camera's frame, and their colours.

    Args:
        disp: ``(H, W)`` disparity.
        calib: the pair's calibration.
        colors: optional ``(H, W, 3)`` RGB (uint8, or float in ``[0, 1]``) or ``(H, W)`` gray image of the left
            view.
        max_depth: leave out the points farther than this (metres); ``None`` keeps every point.

    Returns:
        ``(points, rgb)``: ``(N, 3)`` float32 in row-major pixel order and ``(N, 3)`` uint8 (``None`` without
        ``colors``).
    """
    fn = "points_from_disparity"
    d = _disparity(disp, fn)
    height, width = d.shape
    depth = depth_from_disparity(d, calib).astype(np.float64)
    keep = np.isfinite(depth)
    if max_depth is not None:
        keep &= depth <= float(max_depth)
    cx, cy = calib.principal_point(height, width)
    rows, cols = np.nonzero(keep)
    z = depth[rows, cols]
    points = np.stack([(cols - cx) * z / calib.focal, (rows - cy) * z / (calib.fy or calib.focal), z], axis=1)
    rgb = None
    if colors is not None:
        image = np.asarray(colors)
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        if image.shape[:2] != (height, width) or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
            raise InputError(f"{fn}: colors must be (H, W, 3) or (H, W) with (H, W) = {(height, width)}, got "
                             f"{image.shape}")
        if np.issubdtype(image.dtype, np.floating):
            image = np.rint(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)
        elif image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        image = image.astype(np.uint8)
        picked = image[rows, cols]
        rgb = np.repeat(picked[:, None], 3, axis=1) if picked.ndim == 1 else picked
    return points.astype(np.float32), rgb


def write_depth_png16(path: PathLike, depth: Any) -> Path:
    """Write a depth map in metres as a uint16 PNG in millimetres (0 = none, clipped at 65535 mm)."""
    z = np.asarray(depth, dtype=np.float64)
    if z.ndim != 2:
        raise InputError(f"write_depth_png16({path}): depth must be (H, W), got shape {z.shape}")
    ok = np.isfinite(z) & (z > 0)
    millimetres = np.where(ok, np.clip(np.rint(np.where(ok, z, 0.0) * 1000.0), 1, 65535), 0).astype(np.uint16)
    p = Path(path)
    return write_atomic(p, encode(p, millimetres, ".png"))


def write_ply(path: PathLike, points: Any, colors: Any | None = None) -> Path:
    """Write a binary little-endian PLY point cloud (``x y z`` float32, ``red green blue`` uint8 when given).

    Raises:
        ModuleNotFoundError: ``plyfile`` is not installed (the message gives the pip command).
    """
    try:
        from plyfile import PlyData, PlyElement
    except ModuleNotFoundError:
        raise ModuleNotFoundError(f"write_ply: writing PLY point clouds needs plyfile: {PLYFILE_HINT}",
                                  name="plyfile") from None
    xyz = np.asarray(points, dtype=np.float32)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError(f"write_ply({path}): points must be (N, 3), got shape {xyz.shape}")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        rgb = np.asarray(colors, dtype=np.uint8)
        if rgb.shape != xyz.shape:
            raise InputError(f"write_ply({path}): colors must be (N, 3) uint8 like the points, got {rgb.shape}")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertices = np.empty(len(xyz), dtype=fields)
    vertices["x"], vertices["y"], vertices["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    if colors is not None:
        vertices["red"], vertices["green"], vertices["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    element = PlyElement.describe(vertices, "vertex")
    with atomic_path(path, hidden=True) as tmp:
        PlyData([element], text=False, byte_order="<").write(str(tmp))
    return Path(path)
