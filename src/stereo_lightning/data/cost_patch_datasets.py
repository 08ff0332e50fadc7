"""The datasets of a complete cost-patch file.

:class:`CostPatchDataset` gives 9×9×D training windows, :class:`CostTileDataset` training tiles and
:class:`CostVolumeDataset` whole validation volumes.
The file format is :mod:`stereo_lightning.data.cost_patch_format`; every name is re-exported by
:mod:`stereo_lightning.data.cost_patches`.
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

from stereo_lightning.data.cost_patch_format import PAD_VALUE, read_cost_patch_info
from stereo_lightning.data.datasets.base import dataset_length
from stereo_lightning.data.transforms import BottomCrop
from stereo_lightning.errors import InputError

__all__ = [
    "NO_SAMPLE",
    "CostPatchDataset",
    "CostTileDataset",
    "CostVolumeDataset",
    "check_num_disp",
    "cut_region",
    "cut_window",
]

# Readers
# --------------------------------------------------------------------------------------------------------------

#: Chunk cache per open file: a few hundred (8, 8, 228) float16 chunks, so neighbouring windows of a batch and
#: the 3x3 chunks of one window stay decompressed.
_CACHE_BYTES = 64 * 2**20
_CACHE_SLOTS = 100_003
# Handles inherited through fork are kept referenced here so that they are never closed in the child, which
# could disturb the parent's HDF5 state; the child opens its own.
_INHERITED: list[h5py.File] = []


def cut_region(volume: Any, row: int, col: int, height: int, width: int, num_disp: int) -> np.ndarray:
    """The ``(num_disp, height, width)`` region of an ``(H, W, D)`` volume whose top-left is ``(row, col)``.

    Positions outside the image are zero and planes ``d >= D`` are :data:`PAD_VALUE`; only the in-image part is
    read (``row`` / ``col`` may be negative).

    Args:
        volume: ``(H, W, D)`` array or h5py dataset.
        row: top row (may be negative).
        col: left column (may be negative).
        height: rows of the region.
        width: columns of the region.
        num_disp: output disparities (``>= D``).

    Returns:
        float32 array.
    """
    full_h, full_w, depth = volume.shape
    if depth > num_disp:
        raise ValueError(f"cut_region: the volume has {depth} disparities, more than num_disp={num_disp}")
    out = np.full((height, width, num_disp), PAD_VALUE, dtype=np.float32)
    r0, r1 = max(row, 0), min(row + height, full_h)
    c0, c1 = max(col, 0), min(col + width, full_w)
    if r0 < r1 and c0 < c1:
        out[r0 - row:r1 - row, c0 - col:c1 - col, :depth] = volume[r0:r1, c0:c1]
    return np.ascontiguousarray(out.transpose(2, 0, 1))


def cut_window(volume: Any, row: int, col: int, patch_size: int, num_disp: int) -> np.ndarray:
    """The ``(num_disp, p, p)`` window of an ``(H, W, D)`` volume centred on ``(row, col)``, zero outside.

    Args:
        volume: ``(H, W, D)`` array or h5py dataset (only the in-image part is read).
        row: centre row.
        col: centre column.
        patch_size: odd window size ``p``.
        num_disp: output disparities; ``D < num_disp`` is padded with
            :data:`~stereo_lightning.data.cost_patches.PAD_VALUE`.

    Returns:
        float32 array.
    """
    half = patch_size // 2
    return cut_region(volume, row - half, col - half, patch_size, patch_size, num_disp)


class _CostFileReader(Dataset[Any]):
    """The training file's metadata, its sample table and per-process HDF5 handles (never pickled)."""

    def __init__(self, path: str | os.PathLike[str], num_disp: int) -> None:
        if isinstance(num_disp, bool) or int(num_disp) != num_disp or num_disp < 1:
            raise InputError(f"num_disp: expected a positive integer, got {num_disp!r}")
        self.path = str(Path(path))
        info = read_cost_patch_info(self.path)
        self.num_disp = int(num_disp)
        self.ids: list[str] = info["ids"]
        self.max_disp: np.ndarray = info["max_disp"]
        self.sizes: np.ndarray = info["sizes"]
        self.fingerprint: str = info["fingerprint"]
        check_num_disp(self.path, self.ids, self.max_disp, self.num_disp)
        self._num_samples: int = info["num_samples"]
        self._samples: np.ndarray | None = None
        self._file: h5py.File | None = None
        self._pid: int | None = None
        self._volumes: dict[int, h5py.Dataset] = {}

    def __getstate__(self) -> dict[str, Any]:
        """Drop handles and the sample table; each receiving process reopens and re-reads them."""
        state = self.__dict__.copy()
        state.update(_samples=None, _file=None, _pid=None, _volumes={})
        return state

    @property
    def samples(self) -> np.ndarray:
        """``(N, 4)`` float32 ``[image, row, col, d]`` rows (read on first use in each process)."""
        if self._samples is None:
            with h5py.File(self.path, "r") as f:
                self._samples = np.asarray(f["samples"][()], dtype=np.float32)
        return self._samples

    def _volume(self, k: int) -> h5py.Dataset:
        pid = os.getpid()
        if self._file is None or self._pid != pid:
            if self._file is not None:
                _INHERITED.append(self._file)
            self._file = h5py.File(self.path, "r", rdcc_nbytes=_CACHE_BYTES, rdcc_nslots=_CACHE_SLOTS)
            self._pid = pid
            self._volumes = {}
        ds = self._volumes.get(k)
        if ds is None:  # resolving a path costs about as much as reading a small window
            ds = self._volumes[k] = self._file[f"volumes/{k}"]
        return ds


def _item_index(index: int | tuple[int, int]) -> tuple[int, int]:
    """``(epoch, i)`` of an index from :class:`EpochShuffleSampler` (or a plain ``i``: epoch 0)."""
    if isinstance(index, (tuple, list)):
        return operator.index(index[0]), operator.index(index[1])
    return 0, operator.index(index)


class CostPatchDataset(_CostFileReader):
    """Training samples of a cost-patch file as 9×9×D windows (see the module docstring).

    Args:
        path: a complete cost-patch file.
        num_disp: ``D`` of the network; images with fewer disparities are padded.
        patch_size: odd window size (9 in the paper).
        return_position: add ``"image"`` and ``"pos"`` (row, col) to every item.

    Raises:
        InputError: an image has more disparities than ``num_disp`` (the message names the scene), or bad
            arguments.
    """

    def __init__(self, path: str | os.PathLike[str], num_disp: int, patch_size: int = 9,
                 return_position: bool = False) -> None:
        if int(patch_size) != patch_size or patch_size < 1 or patch_size % 2 == 0:
            raise InputError(f"patch_size: expected a positive odd integer, got {patch_size!r}")
        super().__init__(path, num_disp)
        self.patch_size = int(patch_size)
        self.return_position = bool(return_position)

    def __len__(self) -> int:
        """Number of samples."""
        return self._num_samples

    def __getitem__(self, index: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        """The window of sample ``i``; ``(epoch, i)`` from :class:`EpochShuffleSampler` is accepted too."""
        i = _item_index(index)[1]
        n = self._num_samples
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"CostPatchDataset: index {i} out of range for {n} samples")
        k_f, row_f, col_f, d = (float(v) for v in self.samples[i])
        k, row, col = int(k_f), int(row_f), int(col_f)
        item = {"cost": torch.from_numpy(cut_window(self._volume(k), row, col, self.patch_size, self.num_disp)),
                "disp": torch.tensor(d, dtype=torch.float32)}
        if self.return_position:
            item["image"] = torch.tensor(k, dtype=torch.int64)
            item["pos"] = torch.tensor([row, col], dtype=torch.int64)
        return item


#: Ground-truth value of a tile pixel that is not a training sample (:class:`CostTileDataset`).
NO_SAMPLE = -1.0


class CostTileDataset(_CostFileReader):
    """Dense training data: random ``tile × tile`` output tiles of the stored volumes with their sample pixels.

    Item ``i`` of epoch ``e`` (the ``(epoch, i)`` indices of :class:`EpochShuffleSampler`) draws, from a generator
    seeded by ``(seed, e, i)``, one stored sample and a tile of ``tile_size × tile_size`` output pixels that holds
    it at a random offset (moved inside the image where the image is large enough), so every tile has at least one
    sample and images are drawn in proportion to their samples. The item is ``{"cost": (num_disp, tile + 8,
    tile + 8)`` float32 (the tile with the 4-pixel margin the four 3×3 convolutions consume, zero outside the image,
    padded planes :data:`PAD_VALUE`), ``"disp": (tile, tile)`` float32}``: the real-valued disparity of every
    stored sample in the tile and :data:`NO_SAMPLE` elsewhere. The loss is taken over exactly the pixels of the
    stored samples (the sample set of the patch mode). An epoch is ``ceil(N / tile²)`` tiles for ``N`` samples.

    Args:
        path: a complete cost-patch file.
        num_disp: ``D`` of the network.
        tile_size: output pixels per tile side (64: a 72 × 72 × D read, 3 × 3 of the file's (8, 8, D) chunks
            per 24 pixels).
        margin: input pixels read around the tile on every side (4 for the GDN's four 3×3 convolutions).
        seed: the tile generator's seed.
    """

    def __init__(self, path: str | os.PathLike[str], num_disp: int, tile_size: int = 64, margin: int = 4,
                 seed: int = 0) -> None:
        if isinstance(tile_size, bool) or int(tile_size) != tile_size or tile_size < 1:
            raise InputError(f"tile_size: expected a positive integer, got {tile_size!r}")
        if isinstance(margin, bool) or int(margin) != margin or margin < 0:
            raise InputError(f"margin: expected a non-negative integer, got {margin!r}")
        super().__init__(path, num_disp)
        self.tile_size, self.margin, self.seed = int(tile_size), int(margin), int(seed)
        self._targets: list[np.ndarray] | None = None

    def __getstate__(self) -> dict[str, Any]:
        """Drop handles, samples and target maps; each receiving process rebuilds them."""
        state = super().__getstate__()
        state["_targets"] = None
        return state

    def __len__(self) -> int:
        """Tiles per epoch: ``ceil(N / tile²)``."""
        return -(-self._num_samples // (self.tile_size * self.tile_size))

    @property
    def targets(self) -> list[np.ndarray]:
        """Per image, the ``(H, W)`` float32 map of its samples' disparities (:data:`NO_SAMPLE` elsewhere)."""
        if self._targets is None:
            samples = self.samples
            maps = [np.full((int(h), int(w)), NO_SAMPLE, dtype=np.float32) for h, w in self.sizes]
            image = samples[:, 0].astype(np.int64)
            for k, target in enumerate(maps):
                rows = samples[image == k]
                target[rows[:, 1].astype(np.int64), rows[:, 2].astype(np.int64)] = rows[:, 3]
            self._targets = maps
        return self._targets

    def tile_origin(self, epoch: int, i: int) -> tuple[int, int, int]:
        """``(image, top, left)`` of the output tile of item ``i`` in ``epoch``."""
        rng = np.random.default_rng([self.seed, epoch, i])
        k_f, row_f, col_f, _ = self.samples[int(rng.integers(self._num_samples))]
        k, t = int(k_f), self.tile_size
        height, width = (int(v) for v in self.sizes[k])
        top = min(max(int(row_f) - int(rng.integers(t)), 0), max(height - t, 0))
        left = min(max(int(col_f) - int(rng.integers(t)), 0), max(width - t, 0))
        return k, top, left

    def __getitem__(self, index: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        """The tile of item ``i`` (``(epoch, i)`` from :class:`EpochShuffleSampler`; a plain ``i``: epoch 0)."""
        epoch, i = _item_index(index)
        if not 0 <= i < len(self):
            raise IndexError(f"CostTileDataset: index {i} out of range for {len(self)} tiles")
        k, top, left = self.tile_origin(epoch, i)
        t, m = self.tile_size, self.margin
        cost = cut_region(self._volume(k), top - m, left - m, t + 2 * m, t + 2 * m, self.num_disp)
        target = self.targets[k]
        disp = np.full((t, t), NO_SAMPLE, dtype=np.float32)
        rows, cols = min(t, target.shape[0] - top), min(t, target.shape[1] - left)
        disp[:rows, :cols] = target[top:top + rows, left:left + cols]
        return {"cost": torch.from_numpy(cost), "disp": torch.from_numpy(disp)}


def check_num_disp(path: str, ids: list[str], max_disp: np.ndarray, num_disp: int) -> None:
    """Raise an ``InputError`` naming the first scene of ``path`` whose volume has more than ``num_disp`` planes."""
    too_many = [k for k, d in enumerate(max_disp) if int(d) > num_disp]
    if too_many:
        k = too_many[0]
        raise InputError(f"{path}: scene {ids[k]!r} (image {k}) has a volume of {int(max_disp[k])} "
                         f"disparities, more than num_disp={num_disp}"
                         + (f" ({len(too_many) - 1} more such scenes)" if len(too_many) > 1 else "")
                         + "; raise num_disp or build the file with max_disp <= num_disp")


class CostVolumeDataset(Dataset[Any]):
    """Whole volumes of a cost-patch file with the ground truth of their pairs: GDN validation on full images.

    Item ``k`` is ``{"id", "max_disp", "cost": (num_disp, H, W) float32 (1 - tanh(C), padded with
    PAD_VALUE beyond the volume's planes), "disp": (1, H, W), "valid", "nonocc": (H, W), "left": (C, H, W)}``,
    the pair's fields cropped as the volume was (``crop_bottom``).

    Args:
        path: a complete cost-patch file built from ``images``.
        images: the :class:`~stereo_lightning.types.StereoSample` dataset the file was built from.
        num_disp: ``D`` of the GDN.
        crop_bottom: the bottom rows the volumes were computed on (``None``: whole images).

    Raises:
        ValueError: the file and ``images`` disagree (count or ids), or a volume has more than ``num_disp`` planes.
    """

    def __init__(self, path: str | os.PathLike[str], images: Dataset[Any], num_disp: int,
                 crop_bottom: int | None = None) -> None:
        self.path = str(Path(path))
        info = read_cost_patch_info(self.path)
        self.ids: list[str] = info["ids"]
        self.max_disp: np.ndarray = info["max_disp"]
        self.num_disp = int(num_disp)
        if dataset_length(images) != len(self.ids):
            raise InputError(f"{self.path}: holds {len(self.ids)} volumes but the validation dataset has "
                             f"{dataset_length(images)} pairs; rebuild the file")
        check_num_disp(self.path, self.ids, self.max_disp, self.num_disp)
        self.images = images
        self.crop = BottomCrop(crop_bottom or None)

    def __len__(self) -> int:
        """Number of validation pairs."""
        return len(self.ids)

    def __getitem__(self, k: int) -> dict[str, Any]:
        """The padded volume and the cropped ground truth of pair ``k``."""
        sample = self.crop(self.images[k])
        if str(sample["id"]) != self.ids[k]:
            raise InputError(f"{self.path}: volume {k} is scene {self.ids[k]!r} but the dataset gives "
                             f"{sample['id']!r}; rebuild the file")
        with h5py.File(self.path, "r") as f:
            volume = np.asarray(f[f"volumes/{k}"][()], dtype=np.float32)  # (H, W, D_k)
        height, width, planes = volume.shape
        cost = np.full((self.num_disp, height, width), PAD_VALUE, dtype=np.float32)
        cost[:planes] = volume.transpose(2, 0, 1)
        item: dict[str, Any] = {"id": self.ids[k], "max_disp": int(self.max_disp[k]), "cost": torch.from_numpy(cost),
                                "left": sample["left"]}
        for key in ("disp", "valid", "nonocc"):
            if key in sample:
                item[key] = sample[key]
        return item
