"""Patch files: the HDF5 format of the normalised images and MC-CNN training positions, and its reader.

:func:`~stereo_lightning.data.patch_builder.build_patch_file` writes a file; this module defines the format
(:data:`FORMAT_VERSION`, :func:`patch_file_fingerprint`, :func:`patch_file_status`, :func:`read_patch_file_info`)
and reads it: :class:`PatchPairDataset` yields the positive / negative patch pairs of matching-cost training. Layout::

    /                       attrs: format_version, fingerprint, channels, num_images, num_positions, complete
    /images/<k>/left        float32 (C, H, W), image k normalised on its own, chunked
    /images/<k>/right       float32 (C, H, W)
    /images/<k>/lightings/<l>/<e>/left|right   optional other lightings l and exposures e of image k (Middlebury
                            2014 ambient images, same preprocessing); group attr ``exposures`` = per-lighting counts
    /positions              float32 (N, 4): [image index k, row, col, d], 0-indexed, row/col in the stored image
    /meta/ids               str (K,)   sample id of image k
    /meta/source            int32 (K,) which input dataset image k came from
    /meta/original_size     int32 (K, 2) (H, W) before cropping
    /meta/crop_top          int32 (K,) first original row kept (``H_orig - H`` for a bottom crop)
    /meta/max_disp          int32 (K,) exclusive disparity bound of the pair
    /meta/offsets           int64 (K + 1,) positions of image k are rows ``offsets[k]:offsets[k+1]``
    /meta/dataset_fingerprints  str (number of input datasets,)

Writes are atomic (:mod:`stereo_lightning.data.storage`): a file without ``complete`` (an interrupted build) is
rebuilt; a complete file of other data (another fingerprint: input datasets, options, format version), or a file
that is not a patch file, is only replaced when the build is told to (``overwrite``: the data module's default
cache path, ``--force``, ``--data.force_rebuild``); otherwise the build stops with an
:class:`~stereo_lightning.data.storage.ExistingFileError` that describes what the file holds and what was asked.

**Patch pairs.** Every training position ``(k, row, col, d)`` gives one item (Žbontar & LeCun, JMLR 2016, §3;
Shaked & Wolf, CVPR 2017, §3)::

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

import json
import operator
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from stereo_lightning.data.augmentation import PatchAugmentation, WarpParams, sample_warp_params
from stereo_lightning.data.samplers import EpochShuffleSampler
from stereo_lightning.data.storage import dataset_fingerprint, hdf5_file_status
from stereo_lightning.data.warps import (
    extract_patch,
    patch_inverse_transform,
    patch_source_window,
    patch_transform,
    warp_patch,
)
from stereo_lightning.files import json_sha256

__all__ = [
    "FORMAT_VERSION",
    "PATCH_FILE_HINT",
    "EpochShuffleSampler",
    "PatchAugmentation",
    "PatchPairDataset",
    "WarpParams",
    "extract_patch",
    "patch_file_fingerprint",
    "patch_file_status",
    "patch_file_summary",
    "patch_inverse_transform",
    "patch_source_window",
    "patch_transform",
    "read_patch_file_info",
    "sample_warp_params",
]

#: Bumped whenever the layout or the preprocessing changes, so that old files are rebuilt.
FORMAT_VERSION = 1

_INHERITED_HANDLES: list[h5py.File] = []


# --------------------------------------------------------------------------------------------------------------
# The format
# --------------------------------------------------------------------------------------------------------------


def as_dataset_list(datasets: Dataset[Any] | Sequence[Dataset[Any]]) -> list[Dataset[Any]]:
    if isinstance(datasets, Dataset):
        return [datasets]
    items = list(datasets)
    if not items:
        raise ValueError("datasets: expected at least one dataset, got an empty sequence")
    for i, ds in enumerate(items):
        if not hasattr(ds, "__getitem__") or not hasattr(ds, "__len__"):
            raise TypeError(f"datasets[{i}]: expected a map-style dataset, got {type(ds).__name__}")
    return items


def crops_per_dataset(crop_bottom: int | Sequence[int | None] | None, n: int) -> list[int | None]:
    crops: list[Any] = list(crop_bottom) if isinstance(crop_bottom, (list, tuple)) else [crop_bottom] * n
    if len(crops) != n:
        raise ValueError(f"crop_bottom: expected one value per dataset ({n}), got {len(crops)}")
    out: list[int | None] = []
    for c in crops:
        if c is None or int(c) == 0:
            out.append(None)
        elif int(c) < 0:
            raise ValueError(f"crop_bottom: expected a positive row count or None, got {c}")
        else:
            out.append(int(c))
    return out


def patch_file_fingerprint(
    datasets: Dataset[Any] | Sequence[Dataset[Any]],
    *,
    channels: int = 1,
    crop_bottom: int | Sequence[int | None] | None = None,
) -> str:
    """Fingerprint of a patch file built from ``datasets`` with these options (see :func:`build_patch_file`)."""
    items = as_dataset_list(datasets)
    crops = crops_per_dataset(crop_bottom, len(items))
    return combine_fingerprints([dataset_fingerprint(ds) for ds in items], int(channels), crops)


def combine_fingerprints(fingerprints: list[str], channels: int, crops: list[int | None]) -> str:
    payload = {"format_version": FORMAT_VERSION, "channels": channels, "crop_bottom": crops, "datasets": fingerprints}
    return json_sha256(payload)


def patch_file_summary(path: Path) -> dict[str, Any] | None:
    """What a complete patch file holds, with the keys of the builder's summary of a request; ``None`` if it is none."""
    try:
        with h5py.File(path, "r") as f:
            if "fingerprint" not in f.attrs:
                return None
            options = json.loads(str(f.attrs.get("options", "{}")))
            meta = f.get("meta")
            ids: list[str] = []
            datasets: list[str] = []
            if meta is not None and "ids" in meta:
                ids = [s.decode() if isinstance(s, bytes) else str(s) for s in meta["ids"][()]]
            if meta is not None and "dataset_fingerprints" in meta:
                datasets = [s.decode() if isinstance(s, bytes) else str(s) for s in meta["dataset_fingerprints"][()]]
            return {"images": int(f.attrs.get("num_images", len(ids))), "ids": ids, "datasets": datasets,
                    "channels": options.get("channels"), "crop_bottom": options.get("crop_bottom"),
                    "format_version": int(f.attrs.get("format_version", -1)),
                    "fingerprint": str(f.attrs["fingerprint"])[:12]}
    except (OSError, KeyError, ValueError):
        return None


#: How to go on when a patch file is in the way (the message of :class:`ExistingFileError`).
PATCH_FILE_HINT = ("rebuild it with force (build-patches --force, --data.force_rebuild true) or choose another file "
                   "(build-patches --output, --data.patch_file)")


def patch_file_status(path: str | os.PathLike[str], fingerprint: str | None = None) -> str:
    """State of a patch file on disk (:func:`hdf5_file_status` with this module's format version)."""
    return hdf5_file_status(path, fingerprint, FORMAT_VERSION)


def read_patch_file_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Metadata of a complete patch file (no image data).

    Args:
        path: the file.

    Returns:
        ``{"fingerprint", "channels", "num_images", "num_positions", "ids", "source", "original_size",
        "crop_top", "max_disp", "offsets", "image_sizes", "lightings", "options"}``; arrays are numpy;
        ``lightings[k]`` lists the exposure count of every extra lighting of image ``k`` (empty: none).

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not a complete patch file of this format version.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"patch file {p} does not exist; build it with build_patch_file / build-patches")
    with h5py.File(p, "r") as f:
        if not bool(f.attrs.get("complete", False)):
            raise ValueError(f"patch file {p} is incomplete (interrupted build?); rebuild it")
        version = int(f.attrs.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise ValueError(f"patch file {p} has format version {version}, expected {FORMAT_VERSION}; rebuild it")
        meta = f["meta"]
        num_images = int(f.attrs["num_images"])
        sizes = np.asarray([f[f"images/{k}/left"].shape for k in range(num_images)], dtype=np.int64)
        lightings = []
        for k in range(num_images):
            group = f[f"images/{k}"]
            counts = group["lightings"].attrs["exposures"] if "lightings" in group else []
            lightings.append([int(c) for c in counts])
        return {
            "lightings": lightings,
            "fingerprint": str(f.attrs["fingerprint"]),
            "channels": int(f.attrs["channels"]),
            "num_images": num_images,
            "num_positions": int(f.attrs["num_positions"]),
            "ids": [s.decode() if isinstance(s, bytes) else str(s) for s in meta["ids"][()]],
            "source": meta["source"][()],
            "original_size": meta["original_size"][()],
            "crop_top": meta["crop_top"][()],
            "max_disp": meta["max_disp"][()],
            "offsets": meta["offsets"][()],
            "image_sizes": sizes.reshape(-1, 3),
            "options": json.loads(str(f.attrs.get("options", "{}"))),
        }


# --------------------------------------------------------------------------------------------------------------
# Patch pairs
# --------------------------------------------------------------------------------------------------------------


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
