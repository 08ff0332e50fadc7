"""Positive / negative patch pairs for matching-cost training, with the MC-CNN / λ-ResMatch augmentation.

Every training position ``(k, row, col, d)`` of a patch file (:mod:`stereo_lightning.data.patch_builder`) gives
one item (PIPELINE_SPEC §a)::

    left  = L_k patch centred at (row, col)
    pos   = R_k patch centred at (row, col - d + o_pos),  o_pos ~ U(-pos, pos)
    neg   = R_k patch centred at (row, col - d + o_neg),  o_neg ~ ±U(neg_low, neg_high), random sign

Offsets are real-valued; patches are resampled with bicubic interpolation and zero fill. With augmentation on,
each patch is cut out through one affine warp (source -> patch)::

    translate((ws-1)/2) · shear_x(shear) · rotate(phi) · scale(sx, sy) · translate(tx, ty) · translate(-col, -row)

followed by ``patch * contrast + brightness``. The left patch has its own parameters; the two right patches
share parameters derived from the left ones (see :func:`sample_warp_params`).

**Batch size counts positions.** One item holds one positive and one negative pair, so the paper's batch of
128 examples is ``batch_size=64`` items.

**Reproducibility.** The random numbers of item ``i`` in epoch ``e`` come from
``numpy.random.default_rng([seed, e, i])``: they do not depend on the worker count, the worker an item lands
on, or the DDP rank. The epoch reaches the items through the *indices*: :class:`EpochShuffleSampler` (a
:class:`~torch.utils.data.DistributedSampler`, so Lightning keeps it under DDP instead of inserting its own)
yields ``(epoch, i)`` pairs, and Lightning calls its ``set_epoch`` at the start of every epoch. This works with
persistent workers, whose dataset copies never see attribute changes made in the main process. A plain integer
index uses the dataset's own epoch (:meth:`PatchPairDataset.set_epoch`, 0 by default).
"""

from __future__ import annotations

import math
import operator
import os
from collections.abc import Iterator
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np
import torch
from torch.utils.data import Dataset, DistributedSampler

from stereo_lightning.data.patch_builder import read_patch_file_info

# --------------------------------------------------------------------------------------------------------------
# Augmentation parameters
# --------------------------------------------------------------------------------------------------------------

_NUM_DRAWS = 16


@dataclass
class PatchAugmentation:
    """Sampling offsets and augmentation ranges of MC-CNN / λ-ResMatch (PIPELINE_SPEC §a).

    The defaults are the KITTI values. Angles are in degrees.

    Attributes:
        pos: positive offset range, ``o_pos ~ U(-pos, pos)`` (``dataset_pos`` / ``true1``).
        neg_low: smallest negative offset magnitude (``dataset_neg_low`` / ``false1``).
        neg_high: largest negative offset magnitude (``dataset_neg_high`` / ``false2``).
        rotate: left rotation range, ``phi ~ U(-rotate, rotate)`` degrees.
        scale: left scale, ``s ~ U(scale, 1)``.
        hscale: extra horizontal scale of the left patch, ``sx = s * U(hscale, 1)``, ``sy = s``.
        trans: left translation range, ``tx, ty ~ U(-trans, trans)``.
        hshear: left horizontal shear range, ``U(-hshear, hshear)``.
        brightness: left brightness range, ``U(-brightness, brightness)``.
        contrast: left contrast range, ``U(1/contrast, contrast)`` (>= 1).
        d_vtrans: right vertical translation, ``ty + U(-d_vtrans, d_vtrans)``.
        d_rotate: right rotation, ``phi + U(-d_rotate, d_rotate)`` degrees.
        d_hscale: right horizontal scale, ``sx * U(d_hscale, 1)``.
        d_hshear: right shear, ``shear + U(-d_hshear, d_hshear)``.
        d_brightness: right brightness, ``brightness + U(-d_brightness, d_brightness)``.
        d_contrast: right contrast, ``contrast * U(1/d_contrast, d_contrast)`` (>= 1).
        hflip: mirror the left patch horizontally with probability 0.5 (off in every reference recipe).
        vflip: mirror it vertically with probability 0.5 (off in every reference recipe).
        d_exp: for images stored with other lightings / exposures (Middlebury 2014 ambient images): probability
            that the right patches come from another random exposure of the left patch's lighting.
        d_light: probability that they come from the previous lighting, ``max(first, l - 1)`` (the exposure
            index is clamped to that lighting's count). The left lighting and exposure are drawn uniformly.
        enabled: ``False`` cuts plain (translated) patches: no warp and no photometric change; the ``pos`` /
            ``neg_*`` offsets still apply.
    """

    pos: float = 1.0
    neg_low: float = 4.0
    neg_high: float = 10.0
    rotate: float = 7.0
    scale: float = 1.0
    hscale: float = 0.9
    trans: float = 0.0
    hshear: float = 0.1
    brightness: float = 0.7
    contrast: float = 1.3
    d_vtrans: float = 0.0
    d_rotate: float = 0.0
    d_hscale: float = 1.0
    d_hshear: float = 0.0
    d_brightness: float = 0.3
    d_contrast: float = 1.0
    hflip: bool = False
    vflip: bool = False
    d_exp: float = 0.0
    d_light: float = 0.0
    enabled: bool = True

    def __post_init__(self) -> None:
        """Check the ranges (the reference code asserts the same bounds)."""
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("hflip", "vflip", "enabled"):
                if not isinstance(value, (bool, np.bool_)):
                    raise TypeError(f"PatchAugmentation.{f.name}: expected a bool, got {value!r}")
                continue
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"PatchAugmentation.{f.name}: expected a finite number, got {value!r}")
            if value < 0:
                raise ValueError(f"PatchAugmentation.{f.name}: expected a value >= 0, got {value}")
        if self.neg_low > self.neg_high:
            raise ValueError(f"PatchAugmentation: neg_low ({self.neg_low}) must not exceed neg_high ({self.neg_high})")
        for name in ("scale", "hscale", "d_hscale"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"PatchAugmentation.{name}: expected a value in (0, 1], got {getattr(self, name)}")
        for name in ("contrast", "d_contrast"):
            if getattr(self, name) < 1:
                raise ValueError(f"PatchAugmentation.{name}: expected a value >= 1, got {getattr(self, name)}")
        for name in ("d_exp", "d_light"):
            if getattr(self, name) > 1:
                raise ValueError(f"PatchAugmentation.{name}: expected a probability in [0, 1], got {getattr(self, name)}")

    @classmethod
    def kitti(cls) -> PatchAugmentation:
        """KITTI 2012 / 2015 values (resmatch ``kitti.lua`` = MC-CNN)."""
        return cls()

    @classmethod
    def middlebury(cls, neg_high: float = 6.0) -> PatchAugmentation:
        """Middlebury values (resmatch ``mb.lua``).

        Args:
            neg_high: 6 for λ-ResMatch in every mode and for MC-CNN fast; MC-CNN accurate uses 18.
        """
        return cls(pos=0.5, neg_low=1.5, neg_high=neg_high, rotate=28.0, scale=0.8, hscale=0.8, trans=0.0,
                   hshear=0.1, brightness=1.3, contrast=1.1, d_vtrans=1.0, d_rotate=3.0, d_hscale=0.9,
                   d_hshear=0.3, d_brightness=0.7, d_contrast=1.1, d_exp=0.2, d_light=0.2)

    @classmethod
    def none(cls) -> PatchAugmentation:
        """No geometric or photometric augmentation; the KITTI offsets (for tests and ablations)."""
        return cls(rotate=0.0, scale=1.0, hscale=1.0, trans=0.0, hshear=0.0, brightness=0.0, contrast=1.0,
                   d_vtrans=0.0, d_rotate=0.0, d_hscale=1.0, d_hshear=0.0, d_brightness=0.0, d_contrast=1.0)


@dataclass(frozen=True)
class WarpParams:
    """Parameters of one patch warp.

    Attributes:
        sx: horizontal scale (negative: mirrored).
        sy: vertical scale (negative: mirrored).
        shear: horizontal shear, ``x' = x + shear * y``.
        phi: rotation in radians.
        tx: horizontal translation in source pixels (applied before scaling).
        ty: vertical translation.
        brightness: added after the warp.
        contrast: multiplied after the warp.
    """

    sx: float = 1.0
    sy: float = 1.0
    shear: float = 0.0
    phi: float = 0.0
    tx: float = 0.0
    ty: float = 0.0
    brightness: float = 0.0
    contrast: float = 1.0

    def as_dict(self, prefix: str = "") -> dict[str, float]:
        """The fields as ``{prefix + name: value}``."""
        return {prefix + key: float(value) for key, value in asdict(self).items()}


def sample_warp_params(aug: PatchAugmentation, rng: np.random.Generator) -> tuple[WarpParams, WarpParams]:
    """Draw the left and the (shared) right warp parameters, as the reference ``obfuscationParams``.

    Left: ``s ~ U(scale, 1)``, ``sx = s * U(hscale, 1)``, ``sy = s``, ``phi ~ U(±rotate°)``,
    ``shear ~ U(±hshear)``, ``tx, ty ~ U(±trans)``, ``brightness ~ U(±brightness)``,
    ``contrast ~ U(1/contrast, contrast)``. Right: ``sx * U(d_hscale, 1)``, ``shear + U(±d_hshear)``,
    ``ty + U(±d_vtrans)``, ``phi + U(±d_rotate°)``, ``brightness + U(±d_brightness)``,
    ``contrast * U(1/d_contrast, d_contrast)``; ``sy`` and ``tx`` are the left values.

    Args:
        aug: the ranges.
        rng: the generator (always advanced by the same 16 uniform draws, whatever the ranges).

    Returns:
        ``(left, right)`` parameters.
    """
    r = rng.random(_NUM_DRAWS)  # one call: the per-call overhead of Generator.uniform dominates otherwise

    def u(k: int, lo: float, hi: float) -> float:
        return lo + (hi - lo) * float(r[k])

    s = u(0, aug.scale, 1.0)
    sx = s * u(1, aug.hscale, 1.0)
    sy = s
    if aug.hflip and r[2] < 0.5:
        sx = -sx
    if aug.vflip and r[3] < 0.5:
        sy = -sy
    shear = u(4, -aug.hshear, aug.hshear)
    tx = u(5, -aug.trans, aug.trans)
    ty = u(6, -aug.trans, aug.trans)
    rot = math.radians(aug.rotate)
    phi = u(7, -rot, rot)
    brightness = u(8, -aug.brightness, aug.brightness)
    contrast = u(9, 1.0 / aug.contrast, aug.contrast)
    left = WarpParams(sx=sx, sy=sy, shear=shear, phi=phi, tx=tx, ty=ty, brightness=brightness, contrast=contrast)
    d_rot = math.radians(aug.d_rotate)
    right = WarpParams(
        sx=sx * u(10, aug.d_hscale, 1.0),
        sy=sy,
        shear=shear + u(11, -aug.d_hshear, aug.d_hshear),
        phi=phi + u(12, -d_rot, d_rot),
        tx=tx,
        ty=ty + u(13, -aug.d_vtrans, aug.d_vtrans),
        brightness=brightness + u(14, -aug.d_brightness, aug.d_brightness),
        contrast=contrast * u(15, 1.0 / aug.d_contrast, aug.d_contrast),
    )
    return left, right


# --------------------------------------------------------------------------------------------------------------
# Patch warping (functional core)
# --------------------------------------------------------------------------------------------------------------


def patch_transform(row: float, col: float, patch_size: int, params: WarpParams | None = None) -> np.ndarray:
    """The affine map from source-image coordinates ``(x, y)`` to patch coordinates, as a ``(2, 3)`` matrix.

    ``translate((ws-1)/2) · shear · rotate · scale · translate(tx, ty) · translate(-col, -row)``, where the
    rotation is ``[[cos, sin], [-sin, cos]]`` and the shear ``[[1, shear], [0, 1]]``; without ``params`` only
    the two translations (the patch centre is source point ``(col, row)``).

    Args:
        row: source row of the patch centre (real-valued).
        col: source column of the patch centre (real-valued).
        patch_size: ``ws``, the side of the square patch.
        params: warp parameters, ``None`` for a plain cut-out.

    Returns:
        float64 ``(2, 3)`` matrix ``M`` with ``[u, v] = M @ [x, y, 1]``.
    """
    m = np.array([[1.0, 0.0, -float(col)], [0.0, 1.0, -float(row)], [0.0, 0.0, 1.0]])
    if params is not None:
        c, s = math.cos(params.phi), math.sin(params.phi)
        m = np.array([[1.0, 0.0, params.tx], [0.0, 1.0, params.ty], [0.0, 0.0, 1.0]]) @ m
        m = np.array([[params.sx, 0.0, 0.0], [0.0, params.sy, 0.0], [0.0, 0.0, 1.0]]) @ m
        m = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) @ m
        m = np.array([[1.0, params.shear, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ m
    half = (patch_size - 1) / 2.0
    m = np.array([[1.0, 0.0, half], [0.0, 1.0, half], [0.0, 0.0, 1.0]]) @ m
    return m[:2]


def patch_inverse_transform(
    row: float, col: float, patch_size: int, params: WarpParams | None = None
) -> np.ndarray:
    """The inverse of :func:`patch_transform` (patch -> source), in closed form.

    With ``A = shear · rotate · scale``: ``source = A⁻¹ (patch - (ws-1)/2) + (col - tx, row - ty)``.

    Args:
        row: source row of the patch centre.
        col: source column of the patch centre.
        patch_size: side of the square patch.
        params: warp parameters, ``None`` for a plain cut-out.

    Returns:
        float64 ``(2, 3)`` matrix, as ``cv2.warpAffine`` takes it with ``WARP_INVERSE_MAP``.
    """
    half = (patch_size - 1) / 2.0
    if params is None:
        return np.array([[1.0, 0.0, float(col) - half], [0.0, 1.0, float(row) - half]])
    c, s = math.cos(params.phi), math.sin(params.phi)
    k, sx, sy = params.shear, params.sx, params.sy
    # A = [[1, k], [0, 1]] @ [[c, s], [-s, c]] @ diag(sx, sy)
    a, b = (c - k * s) * sx, (s + k * c) * sy
    cc, d = -s * sx, c * sy
    det = a * d - b * cc
    ia, ib, ic, id_ = d / det, -b / det, -cc / det, a / det
    ox, oy = float(col) - params.tx, float(row) - params.ty
    return np.array([[ia, ib, ox - half * (ia + ib)], [ic, id_, oy - half * (ic + id_)]])


def _warp(image: np.ndarray, inverse: np.ndarray, patch_size: int) -> np.ndarray:
    out = cv2.warpAffine(image, inverse, (patch_size, patch_size), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out[None] if out.ndim == 2 else np.ascontiguousarray(np.moveaxis(out, -1, 0))


def _check_hwc(image: np.ndarray, name: str) -> None:
    if not isinstance(image, np.ndarray) or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] > 4):
        shape = getattr(image, "shape", None)
        raise ValueError(f"{name}: expected an (H, W) or (H, W, C) numpy array with C <= 4, got shape {shape}")


def extract_patch(
    image: np.ndarray, row: float, col: float, patch_size: int, params: WarpParams | None = None
) -> np.ndarray:
    """Cut one patch out of an image through :func:`patch_transform`, bicubic with zero fill.

    Args:
        image: ``(H, W)`` or ``(H, W, C)`` float32 array (OpenCV layout).
        row: source row of the patch centre.
        col: source column of the patch centre.
        patch_size: side of the square patch.
        params: warp and photometric parameters; ``None`` for a plain cut-out.

    Returns:
        ``(C, patch_size, patch_size)`` float32.
    """
    _check_hwc(image, "image")
    if patch_size < 1:
        raise ValueError(f"patch_size: expected >= 1, got {patch_size}")
    inverse = patch_inverse_transform(row, col, patch_size, params)
    patch = _warp(np.asarray(image, dtype=np.float32), inverse, patch_size)
    if params is not None:
        patch = patch * np.float32(params.contrast) + np.float32(params.brightness)
    return patch.astype(np.float32, copy=False)


def patch_source_window(
    inverse: np.ndarray, patch_size: int, height: int, width: int, margin: int = 3
) -> tuple[int, int, int, int]:
    """Source rows/columns a patch reads: the bounding box of its corners, widened for the bicubic taps.

    Args:
        inverse: ``(2, 3)`` patch -> source matrix (the inverse of :func:`patch_transform`).
        patch_size: side of the patch.
        height: source image height.
        width: source image width.
        margin: extra pixels on each side (bicubic reads ``floor(x) - 1 .. floor(x) + 2``).

    Returns:
        ``(r0, r1, c0, c1)``, half-open and clipped to the image; empty when the patch lies outside it.
    """
    e = float(patch_size - 1)
    corners = np.array([[0.0, 0.0, 1.0], [e, 0.0, 1.0], [0.0, e, 1.0], [e, e, 1.0]]) @ inverse.T
    x0, y0 = np.floor(corners.min(axis=0)) - margin
    x1, y1 = np.ceil(corners.max(axis=0)) + margin + 1
    r0, r1 = int(min(max(y0, 0), height)), int(min(max(y1, 0), height))
    c0, c1 = int(min(max(x0, 0), width)), int(min(max(x1, 0), width))
    return r0, r1, c0, c1


# --------------------------------------------------------------------------------------------------------------
# Dataset and sampler
# --------------------------------------------------------------------------------------------------------------

_INHERITED_HANDLES: list[h5py.File] = []


class PatchPairDataset(Dataset):
    """Map-style dataset of ``{"left", "pos", "neg"}`` patch triplets read from a patch file.

    Items are dicts of float32 tensors ``(C, p, p)`` (``p = patch_size``), plus ``"params"`` (a dict of floats:
    ``image``, ``row``, ``col``, ``disp``, ``o_pos``, ``o_neg`` and the ``left_*`` / ``right_*`` warp
    parameters) when ``return_params``. Targets are implicit: ``pos`` is the matching pair (cost 0), ``neg`` the
    non-matching one (cost 1). One item = one position = two training examples.

    The HDF5 file is opened per process on first use and never shared across ``fork``: with ``in_memory`` each
    image is read whole, once per process, into a cache (call :meth:`preload` before the DataLoader starts its
    workers to share one copy between them); otherwise every patch reads a small window with a file handle that
    belongs to the current process. Positions are loaded at construction. Pickling (spawned workers, DDP) drops
    the cache and the handle.

    Args:
        path: patch file written by :func:`~stereo_lightning.data.patch_builder.build_patch_file`.
        patch_size: side of the square patches (9 for MC-CNN KITTI, 11 for MC-CNN Middlebury and λ-ResMatch).
        augmentation: offsets and augmentation; ``None`` for :meth:`PatchAugmentation.kitti`.
        seed: base seed of the per-item random numbers.
        epoch: epoch used for plain integer indices.
        in_memory: cache whole images (fast) instead of reading windows from the file.
        return_params: add the sampled parameters to every item.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        patch_size: int = 11,
        augmentation: PatchAugmentation | None = None,
        seed: int = 0,
        epoch: int = 0,
        in_memory: bool = True,
        return_params: bool = False,
    ) -> None:
        """Read the file's metadata and positions (see the class docstring)."""
        if int(patch_size) != patch_size or patch_size < 1:
            raise ValueError(f"patch_size: expected a positive integer, got {patch_size}")
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed: expected a non-negative integer, got {seed}")
        if augmentation is not None and not isinstance(augmentation, PatchAugmentation):
            raise TypeError(f"augmentation: expected a PatchAugmentation, got {type(augmentation).__name__}")
        self.path = str(Path(path))
        info = read_patch_file_info(self.path)
        self.patch_size = int(patch_size)
        self.augmentation = augmentation if augmentation is not None else PatchAugmentation.kitti()
        self.seed = int(seed)
        self._epoch = int(epoch)
        self.in_memory = bool(in_memory)
        self.return_params = bool(return_params)
        self.channels: int = info["channels"]
        self.fingerprint: str = info["fingerprint"]
        self.ids: list[str] = info["ids"]
        self.image_sizes: np.ndarray = info["image_sizes"]  # (K, 3): C, H, W
        self.num_images: int = info["num_images"]
        self._num_positions: int = info["num_positions"]
        self.lightings: list[list[int]] = info["lightings"]  # exposure counts of the extra lightings per image
        self._positions: np.ndarray | None = self._read_positions()
        # Keyed by (image, lighting, exposure); (k, -1, -1) is the image's main pair.
        self._cache: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._file: h5py.File | None = None
        self._file_pid: int | None = None
        self._datasets: dict[tuple[int, int, int, int], h5py.Dataset] = {}

    # -- state -------------------------------------------------------------------------------------------------

    def __getstate__(self) -> dict[str, Any]:
        """Drop open handles and cached arrays; they are re-read in the receiving process."""
        state = self.__dict__.copy()
        state["_positions"] = None
        state["_cache"] = {}
        state["_file"] = None
        state["_file_pid"] = None
        state["_datasets"] = {}
        return state

    @property
    def epoch(self) -> int:
        """Epoch used for plain integer indices."""
        return self._epoch

    def set_epoch(self, epoch: int) -> None:
        """Set the epoch for plain integer indices (``(epoch, i)`` indices carry their own)."""
        self._epoch = int(epoch)

    def __len__(self) -> int:
        """Number of training positions."""
        return self._num_positions

    @property
    def positions(self) -> np.ndarray:
        """``(N, 4)`` float32 ``[image, row, col, d]`` rows."""
        if self._positions is None:
            self._positions = self._read_positions()
        return self._positions

    def _read_positions(self) -> np.ndarray:
        with h5py.File(self.path, "r") as f:
            return np.asarray(f["positions"][()], dtype=np.float32)

    def preload(self) -> PatchPairDataset:
        """Read every image into the in-memory cache now (shared copy-on-write by forked workers)."""
        if self.in_memory:
            with h5py.File(self.path, "r") as f:
                for k in range(self.num_images):
                    views = [(-1, -1)] + [(li, ei) for li, n in enumerate(self.lightings[k]) for ei in range(n)]
                    for view in views:
                        if (k, *view) not in self._cache:
                            self._cache[(k, *view)] = self._load_pair(f, k, view)
        return self

    # -- image access ------------------------------------------------------------------------------------------

    @staticmethod
    def _hwc(array: np.ndarray) -> np.ndarray:
        # (C, H, W) file layout -> OpenCV (H, W[, C]) layout.
        if array.shape[0] == 1:
            return np.ascontiguousarray(array[0], dtype=np.float32)
        return np.ascontiguousarray(np.moveaxis(array, 0, -1), dtype=np.float32)

    @staticmethod
    def _group_path(k: int, view: tuple[int, int]) -> str:
        return f"images/{k}" if view[0] < 0 else f"images/{k}/lightings/{view[0]}/{view[1]}"

    def _load_pair(self, f: h5py.File, k: int, view: tuple[int, int] = (-1, -1)) -> tuple[np.ndarray, np.ndarray]:
        group = f[self._group_path(k, view)]
        return self._hwc(group["left"][()]), self._hwc(group["right"][()])

    def _pair(self, k: int, view: tuple[int, int] = (-1, -1)) -> tuple[np.ndarray, np.ndarray]:
        pair = self._cache.get((k, *view))
        if pair is None:
            with h5py.File(self.path, "r") as f:
                pair = self._load_pair(f, k, view)
            self._cache[(k, *view)] = pair
        return pair

    def _handle(self) -> h5py.File:
        pid = os.getpid()
        if self._file is None or self._file_pid != pid:
            if self._file is not None:
                # Inherited through fork: keep a reference so that it is never closed (or used) here, which
                # could disturb the parent's HDF5 state; this process opens its own handle.
                _INHERITED_HANDLES.append(self._file)
            self._file = h5py.File(self.path, "r")
            self._file_pid = pid
            self._datasets = {}
        return self._file

    def _image_dataset(self, k: int, side: int, view: tuple[int, int] = (-1, -1)) -> h5py.Dataset:
        handle = self._handle()
        key = (k, side, *view)
        ds = self._datasets.get(key)
        if ds is None:  # resolving the path costs more than reading a small window
            ds = handle[f"{self._group_path(k, view)}/{'left' if side == 0 else 'right'}"]
            self._datasets[key] = ds
        return ds

    def _cut(self, k: int, side: int, row: float, col: float, params: WarpParams | None,
             view: tuple[int, int] = (-1, -1)) -> np.ndarray:
        p = self.patch_size
        inverse = patch_inverse_transform(row, col, p, params)
        if self.in_memory:
            patch = _warp(self._pair(k, view)[side], inverse, p)
        else:
            _, height, width = (int(v) for v in self.image_sizes[k])
            r0, r1, c0, c1 = patch_source_window(inverse, p, height, width)
            if r0 >= r1 or c0 >= c1:
                patch = np.zeros((self.channels, p, p), dtype=np.float32)
            else:
                data = self._image_dataset(k, side, view)[:, r0:r1, c0:c1]
                shifted = inverse.copy()
                shifted[0, 2] -= c0
                shifted[1, 2] -= r0
                patch = _warp(self._hwc(data), shifted, p)
        if params is not None:
            patch = patch * np.float32(params.contrast) + np.float32(params.brightness)
        return patch.astype(np.float32, copy=False)

    # -- items -------------------------------------------------------------------------------------------------

    def _resolve(self, index: Any) -> tuple[int, int]:
        if isinstance(index, (tuple, list)):
            if len(index) != 2:
                raise IndexError(f"PatchPairDataset: expected an index i or a pair (epoch, i), got {index!r}")
            epoch, i = operator.index(index[0]), operator.index(index[1])
        else:
            epoch, i = self._epoch, operator.index(index)
        n = self._num_positions
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"PatchPairDataset: index {i} out of range for {n} positions")
        if epoch < 0:
            raise IndexError(f"PatchPairDataset: epoch must be >= 0, got {epoch}")
        return epoch, i

    def _draw_views(self, exposures: list[int], rng: np.random.Generator) -> tuple[tuple[int, int], tuple[int, int]]:
        """``(lighting, exposure)`` of the left and of the right patches (PIPELINE_SPEC §a, MB lighting sampling)."""
        aug = self.augmentation
        light = int(rng.integers(len(exposures)))
        exposure = int(rng.integers(exposures[light]))
        r_light, r_exposure = light, exposure
        if rng.uniform() < aug.d_exp:
            r_exposure = int(rng.integers(exposures[light]))
        if rng.uniform() < aug.d_light:
            r_light = max(0, light - 1)
            r_exposure = min(r_exposure, exposures[r_light] - 1)
        return (light, exposure), (r_light, r_exposure)

    def __getitem__(self, index: int | tuple[int, int]) -> dict[str, Any]:
        """Patch triplet of position ``i`` (or of ``(epoch, i)``); see the class docstring."""
        epoch, i = self._resolve(index)
        k_f, row, col, d = (float(v) for v in self.positions[i])
        k = int(k_f)
        aug = self.augmentation
        rng = np.random.default_rng([self.seed, epoch, i])
        o_pos = rng.uniform(-aug.pos, aug.pos)
        o_neg = rng.uniform(aug.neg_low, aug.neg_high)
        if rng.uniform() < 0.5:
            o_neg = -o_neg
        left_p: WarpParams | None = None
        right_p: WarpParams | None = None
        if aug.enabled:
            left_p, right_p = sample_warp_params(aug, rng)
        left_view = right_view = (-1, -1)
        if self.lightings[k]:  # drawn last, so images without lightings keep the same random stream
            left_view, right_view = self._draw_views(self.lightings[k], rng)
        item: dict[str, Any] = {
            "left": torch.from_numpy(self._cut(k, 0, row, col, left_p, left_view)),
            "pos": torch.from_numpy(self._cut(k, 1, row, col - d + o_pos, right_p, right_view)),
            "neg": torch.from_numpy(self._cut(k, 1, row, col - d + o_neg, right_p, right_view)),
        }
        if self.return_params:
            params = {"image": float(k), "row": row, "col": col, "disp": d, "o_pos": float(o_pos),
                      "o_neg": float(o_neg), "left_lighting": float(left_view[0]),
                      "left_exposure": float(left_view[1]), "right_lighting": float(right_view[0]),
                      "right_exposure": float(right_view[1])}
            params.update((left_p or WarpParams()).as_dict("left_"))
            params.update((right_p or WarpParams()).as_dict("right_"))
            item["params"] = params
        return item


class EpochShuffleSampler(DistributedSampler):
    """A :class:`~torch.utils.data.DistributedSampler` that yields ``(epoch, index)`` pairs.

    The pairs let :class:`PatchPairDataset` key its random numbers on the epoch in any worker process. Being a
    ``DistributedSampler``, Lightning keeps it under DDP (it would replace a plain sampler) and calls
    :meth:`set_epoch` every epoch; the shuffled order is ``torch.randperm`` seeded with ``seed + epoch``, split
    across ranks.

    Args:
        dataset: the dataset (only its length is used).
        num_replicas: number of processes; ``None``: the initialised process group's world size, else 1.
        rank: this process's rank; ``None``: from the process group, else 0.
        shuffle: shuffle every epoch.
        seed: shuffle seed.
        drop_last: drop the tail instead of padding every rank to the same length.
    """

    def __init__(
        self,
        dataset: Dataset,
        num_replicas: int | None = None,
        rank: int | None = None,
        shuffle: bool = True,
        seed: int = 0,
        drop_last: bool = False,
    ) -> None:
        """See the class docstring."""
        distributed = torch.distributed.is_available() and torch.distributed.is_initialized()
        if num_replicas is None:
            num_replicas = torch.distributed.get_world_size() if distributed else 1
        if rank is None:
            rank = torch.distributed.get_rank() if distributed else 0
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed,
                         drop_last=drop_last)

    def __iter__(self) -> Iterator[tuple[int, int]]:  # type: ignore[override]
        """Yield ``(epoch, index)`` for this rank's share of the (shuffled) indices."""
        epoch = int(self.epoch)
        for index in super().__iter__():
            yield (epoch, int(index))
