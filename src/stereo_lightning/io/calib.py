"""Calibration files (Middlebury 2014, MiddEval3 and ETH3D ``calib.txt``, KITTI's) and a pair's :class:`Calibration`.

``calib.txt`` holds ``key=value`` lines, matrices ``[a b c; d e f; g h i]``; KITTI's files hold ``key: numbers`` lines
with the 3x4 rectified projection matrices. :class:`Calibration` keeps what depth needs (focal length, baseline,
``doffs``, principal point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from stereo_lightning.errors import InputError
from stereo_lightning.io._common import PathLike, existing_file

__all__ = ["Calibration", "calibration_from_middlebury", "find_calibration", "kitti_cameras", "read_calibration",
           "read_kitti_calibration", "read_middlebury_calib"]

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


# ---------------------------------------------------------------------------------------------------------------------
# Calibration of a rectified pair: what depth and point clouds need
# ---------------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Calibration:
    """The rectified geometry of a pair: ``Z = baseline * focal / (d + doffs)``, points through the principal point.

    Attributes:
        focal: horizontal focal length of the rectified left camera, in pixels (``fx``).
        baseline: distance between the camera centres, in metres.
        doffs: the x-difference of the principal points ``cx1 - cx0`` in pixels (Middlebury; 0 for ETH3D and
            KITTI, whose rectified principal points coincide).
        cx: principal point column of the left camera (``None``: the image centre).
        cy: principal point row (``None``: the image centre).
        fy: vertical focal length (``None``: ``focal``).
        source: where the numbers come from, for messages and the run record.
    """

    focal: float
    baseline: float
    doffs: float = 0.0
    cx: float | None = None
    cy: float | None = None
    fy: float | None = None
    source: str = "given"

    def __post_init__(self) -> None:
        where = f"calibration ({self.source})"
        for name in ("focal", "baseline"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"{where}: {name} must be a positive number, got {value!r}")
        for name in ("doffs", "cx", "cy", "fy"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise InputError(f"{where}: {name} must be a finite number, got {value!r}")
        if self.fy is not None and self.fy <= 0:
            raise InputError(f"{where}: fy must be positive, got {self.fy!r}")

    def principal_point(self, height: int, width: int) -> tuple[float, float]:
        """``(cx, cy)``, the image centre ``((W - 1) / 2, (H - 1) / 2)`` where the calibration has none."""
        return (self.cx if self.cx is not None else (width - 1) / 2.0,
                self.cy if self.cy is not None else (height - 1) / 2.0)

    def with_overrides(self, focal: float | None = None, baseline: float | None = None,
                       doffs: float | None = None) -> Calibration:
        """This calibration with the values given by hand (``None`` keeps the file's)."""
        if focal is None and baseline is None and doffs is None:
            return self
        return replace(self, focal=self.focal if focal is None else float(focal),
                       baseline=self.baseline if baseline is None else float(baseline),
                       doffs=self.doffs if doffs is None else float(doffs), source=f"{self.source} + given")


def calibration_from_middlebury(calib: dict[str, Any], source: str = "calib.txt") -> Calibration:
    """The :class:`Calibration` of a parsed Middlebury 2014 / MiddEval3 / ETH3D ``calib.txt``.

    ``focal = cam0[0, 0]``, ``baseline`` converted from millimetres (the unit of both datasets) to metres,
    ``doffs`` as given (0 when absent, as ETH3D writes it), the principal point from ``cam0``.

    Example:
        >>> cam = np.array([[935.0, 0, 148], [0, 935, 138], [0, 0, 1]])
        >>> calib = calibration_from_middlebury({"cam0": cam, "baseline": 160.0, "doffs": 50.0})
        >>> calib.focal, calib.baseline, calib.doffs, calib.cx
        (935.0, 0.16, 50.0, 148.0)
    """
    missing = [key for key in ("cam0", "baseline") if key not in calib]
    if missing:
        raise InputError(f"{source}: a calibration needs {missing} (has {sorted(calib)})")
    cam0 = np.asarray(calib["cam0"], dtype=np.float64)
    return Calibration(focal=float(cam0[0, 0]), baseline=float(calib["baseline"]) / 1000.0,
                       doffs=float(calib.get("doffs", 0.0)), cx=float(cam0[0, 2]), cy=float(cam0[1, 2]),
                       fy=float(cam0[1, 1]), source=source)


def _kitti_matrices(path: Path) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if ":" not in line:
            continue
        key, _, values = line.partition(":")
        try:
            numbers = [float(v) for v in values.split()]
        except ValueError:
            continue  # calib_time: 09-Jan-2012 13:57:47
        if len(numbers) == 12:
            out[key.strip()] = np.asarray(numbers, dtype=np.float64).reshape(3, 4)
        elif key.strip().startswith("P"):
            raise InputError(f"{path}:{lineno}: projection matrix {key.strip()!r} must have 12 numbers, got "
                             f"{len(numbers)}")
    return out


def read_kitti_calibration(path: PathLike, cameras: tuple[int, int] = (2, 3)) -> Calibration:
    """The :class:`Calibration` of a KITTI calibration file: ``calib_cam_to_cam.txt`` or a ``calib/<frame>.txt``.

    The rectified projection matrices of the two cameras (``P_rect_02`` / ``P_rect_03`` of ``calib_cam_to_cam``,
    ``P2`` / ``P3`` of the per-frame files) give ``focal = P[0, 0]``, the principal point ``(P[0, 2], P[1, 2])``
    and ``baseline = (P_l[0, 3] - P_r[0, 3]) / focal`` in metres; ``doffs = 0``.

    Args:
        path: the file.
        cameras: the left and right camera numbers: ``(2, 3)`` for the colour images (``image_2`` / ``colored_0``),
            ``(0, 1)`` for the gray ones.
    """
    p = existing_file(path)
    matrices = _kitti_matrices(p)
    found = []
    for camera in cameras:
        matrix = next((matrices[k] for k in (f"P_rect_{camera:02d}", f"P{camera}") if k in matrices), None)
        if matrix is None:
            raise InputError(f"{p}: no projection matrix of camera {camera} (P_rect_{camera:02d} or P{camera}); "
                             f"has {sorted(matrices)}")
        found.append(matrix)
    left, right = found
    focal = float(left[0, 0])
    if not focal > 0:
        raise InputError(f"{p}: camera {cameras[0]} has focal length {focal}")
    baseline = (float(left[0, 3]) - float(right[0, 3])) / focal
    return Calibration(focal=focal, baseline=baseline, doffs=0.0, cx=float(left[0, 2]), cy=float(left[1, 2]),
                       fy=float(left[1, 1]), source=str(p))


def read_calibration(path: PathLike, cameras: tuple[int, int] = (2, 3)) -> Calibration:
    """Read a calibration file of any supported dataset, told apart by its content.

    ``key=value`` lines with ``cam0`` (Middlebury 2014 / MiddEval3 / ETH3D ``calib.txt``) or ``key: numbers``
    lines with projection matrices (KITTI, :func:`read_kitti_calibration`).

    Raises:
        MissingFileError: no such file.
        InputError: neither format, or a value is missing or malformed (the message names the file).
    """
    p = existing_file(path)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise InputError(f"{p}: calib file is not text ({err})") from err
    first = next((line.strip() for line in text.splitlines() if line.strip()), "")
    if "=" in first:
        return calibration_from_middlebury(read_middlebury_calib(p, required=("cam0", "baseline")), str(p))
    if ":" in first:
        return read_kitti_calibration(p, cameras)
    raise InputError(f"{p}: not a Middlebury / ETH3D calib.txt (key=value lines) nor a KITTI calibration file "
                     "(key: numbers lines)")


def find_calibration(left: PathLike) -> Path | None:
    """The calibration file a dataset ships for the pair whose left image is ``left``, or ``None``.

    Looked for: ``calib.txt`` next to the image (Middlebury, MiddEval3, ETH3D); for KITTI layouts
    (``.../image_2/<frame>_10.png``, ``colored_0``, ``image_0``), ``.../calib/<frame>.txt`` (KITTI 2012),
    ``.../calib_cam_to_cam/<frame>.txt`` (KITTI 2015) next to the image folder.
    """
    image = Path(left)
    beside = image.parent / "calib.txt"
    if beside.is_file():
        return beside
    frame = image.stem.split("_")[0]
    for folder in ("calib", "calib_cam_to_cam"):
        candidate = image.parent.parent / folder / f"{frame}.txt"
        if candidate.is_file():
            return candidate
    return None


def kitti_cameras(left: PathLike) -> tuple[int, int]:
    """The KITTI camera numbers of a left image: ``(0, 1)`` in a gray folder (``image_0``), else ``(2, 3)``."""
    return (0, 1) if Path(left).parent.name == "image_0" else (2, 3)
