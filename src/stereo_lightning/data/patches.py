"""Positive / negative patch pairs for matching-cost training, with the MC-CNN / λ-ResMatch augmentation.

Every training position ``(k, row, col, d)`` of a patch file (:mod:`stereo_lightning.data.patch_builder`) gives
one item (Žbontar & LeCun, JMLR 2016, §3; Shaked & Wolf, CVPR 2017, §3)::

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

import operator
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from stereo_lightning.data.augmentation import PatchAugmentation, WarpParams, sample_warp_params
from stereo_lightning.data.patch_builder import read_patch_file_info
from stereo_lightning.data.samplers import EpochShuffleSampler
from stereo_lightning.data.warps import (
    extract_patch,
    patch_inverse_transform,
    patch_source_window,
    patch_transform,
    warp_patch,
)

__all__ = [
    "EpochShuffleSampler",
    "PatchAugmentation",
    "PatchPairDataset",
    "WarpParams",
    "extract_patch",
    "patch_inverse_transform",
    "patch_source_window",
    "patch_transform",
    "sample_warp_params",
]

_INHERITED_HANDLES: list[h5py.File] = []


class PatchPairDataset(Dataset[Any]):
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
                        key = (k, *view)
                        if key not in self._cache:
                            self._cache[key] = self._load_pair(f, k, view)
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
        key = (k, *view)
        pair = self._cache.get(key)
        if pair is None:
            with h5py.File(self.path, "r") as f:
                pair = self._load_pair(f, k, view)
            self._cache[key] = pair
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
            patch = warp_patch(self._pair(k, view)[side], inverse, p)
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
                patch = warp_patch(self._hwc(data), shifted, p)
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
        """``(lighting, exposure)`` of the left and of the right patches (Middlebury lighting sampling)."""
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
