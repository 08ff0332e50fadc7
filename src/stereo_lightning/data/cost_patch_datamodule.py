"""9×9×D cost patches for Global Disparity Network training, cut on the fly from a cost-patch file.

:class:`CostPatchDataset` yields one training sample of a cost-patch file
(:mod:`stereo_lightning.data.cost_patches`) per item::

    {"cost": (num_disp, p, p) float32, "disp": () float32[, "image": () int64, "pos": (2,) int64]}

``cost[d, i, j]`` is the stored ``1 - tanh(C)`` at disparity ``d`` of pixel ``(row - p//2 + i, col - p//2 + j)``;
pixels outside the image are 0, and so are disparities ``d >= D_k`` of an image with fewer disparities than
``num_disp`` (:data:`~stereo_lightning.data.cost_patches.PAD_VALUE`). The default collate function stacks
items into ``{"cost": (B, D, p, p), "disp": (B,), "image": (B,), "pos": (B, 2)}``.

:class:`CostPatchDataModule` builds the file on first use (``prepare_data``, through Lightning's predict loop),
shuffles every sample once per epoch with
:class:`~stereo_lightning.data.patches.EpochShuffleSampler` (seeded with ``seed + epoch``, split across DDP
ranks; Lightning calls its ``set_epoch``), and yields whole validation pairs for pipeline scoring.

HDF5 handles are opened lazily in the process that reads (one per worker, reopened after a fork) and are never
pickled; the sample table is dropped on pickling and re-read by each worker.
"""

from __future__ import annotations

import operator
import os
from pathlib import Path
from typing import Any

import h5py
import lightning.pytorch as pl
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from stereo_lightning.argtypes import NonNegativeInt, PositiveInt
from stereo_lightning.checks import check_positive_int
from stereo_lightning.data.cost_patches import PAD_VALUE, cost_patch_fingerprint, read_cost_patch_info
from stereo_lightning.data.patches import EpochShuffleSampler
from stereo_lightning.data.transforms import BottomCrop
from stereo_lightning.models.matching.base import MatchingNetwork
from stereo_lightning.postprocess.pipeline import StereoPipeline

__all__ = ["CostPatchDataModule", "CostPatchDataset", "CostVolumeDataset", "check_num_disp", "cut_window",
           "default_cost_patch_path"]

#: Chunk cache per open file: a few hundred (8, 8, 228) float16 chunks, so neighbouring windows of a batch and
#: the 3x3 chunks of one window stay decompressed.
_CACHE_BYTES = 64 * 2**20
_CACHE_SLOTS = 100_003
# Handles inherited through fork are kept referenced here so that they are never closed in the child, which
# could disturb the parent's HDF5 state; the child opens its own.
_INHERITED: list[h5py.File] = []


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
    height, width, depth = volume.shape
    if depth > num_disp:
        raise ValueError(f"cut_window: the volume has {depth} disparities, more than num_disp={num_disp}")
    half = patch_size // 2
    out = np.full((patch_size, patch_size, num_disp), PAD_VALUE, dtype=np.float32)
    r0, r1 = max(row - half, 0), min(row + half + 1, height)
    c0, c1 = max(col - half, 0), min(col + half + 1, width)
    if r0 < r1 and c0 < c1:
        out[r0 - row + half:r1 - row + half, c0 - col + half:c1 - col + half, :depth] = volume[r0:r1, c0:c1]
    return np.ascontiguousarray(out.transpose(2, 0, 1))


class CostPatchDataset(Dataset[Any]):
    """Training samples of a cost-patch file as 9×9×D windows (see the module docstring).

    Args:
        path: a complete cost-patch file.
        num_disp: ``D`` of the network; images with fewer disparities are padded.
        patch_size: odd window size (9 in the paper).
        return_position: add ``"image"`` and ``"pos"`` (row, col) to every item.

    Raises:
        ValueError: an image has more disparities than ``num_disp`` (the message names the scene), or bad
            arguments.
    """

    def __init__(self, path: str | os.PathLike[str], num_disp: int, patch_size: int = 9,
                 return_position: bool = False) -> None:
        if isinstance(num_disp, bool) or int(num_disp) != num_disp or num_disp < 1:
            raise ValueError(f"num_disp: expected a positive integer, got {num_disp!r}")
        if int(patch_size) != patch_size or patch_size < 1 or patch_size % 2 == 0:
            raise ValueError(f"patch_size: expected a positive odd integer, got {patch_size!r}")
        self.path = str(Path(path))
        info = read_cost_patch_info(self.path)
        self.num_disp = int(num_disp)
        self.patch_size = int(patch_size)
        self.return_position = bool(return_position)
        self.ids: list[str] = info["ids"]
        self.max_disp: np.ndarray = info["max_disp"]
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

    def __len__(self) -> int:
        """Number of samples."""
        return self._num_samples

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

    def __getitem__(self, index: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        """The window of sample ``i``; ``(epoch, i)`` from :class:`EpochShuffleSampler` is accepted too."""
        i = operator.index(index[1] if isinstance(index, (tuple, list)) else index)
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


def check_num_disp(path: str, ids: list[str], max_disp: np.ndarray, num_disp: int) -> None:
    """Raise a ``ValueError`` naming the first scene of ``path`` whose volume has more than ``num_disp`` planes."""
    too_many = [k for k, d in enumerate(max_disp) if int(d) > num_disp]
    if too_many:
        k = too_many[0]
        raise ValueError(f"{path}: scene {ids[k]!r} (image {k}) has a volume of {int(max_disp[k])} "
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
        if len(images) != len(self.ids):  # type: ignore[arg-type]
            raise ValueError(f"{self.path}: holds {len(self.ids)} volumes but the validation dataset has "
                             f"{len(images)} pairs")  # type: ignore[arg-type]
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
            raise ValueError(f"{self.path}: volume {k} is scene {self.ids[k]!r} but the dataset gives "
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


def default_cost_patch_path(name: str, fingerprint: str, cache_dir: str | os.PathLike[str] = "data/cost_patches"
                            ) -> Path:
    """``<cache_dir>/<name>_<fingerprint[:8]>.h5``."""
    return Path(cache_dir) / f"{name}_{fingerprint[:8]}.h5"


class CostPatchDataModule(pl.LightningDataModule):
    """GDN training data: cost patches of ``train_dataset``, whole pairs of ``val_dataset``.

    Args:
        matching: the matching-cost source: a checkpoint path, a pretrained name such as ``mccnn_fast_mb``, or a
            network.
        train_dataset: map-style dataset of :class:`~stereo_lightning.types.StereoSample` dicts with ground truth.
        pipeline: the preset whose CBCA + SGM + CBCA produce the volumes (its refinement is not used here).
        val_dataset: whole validation pairs (scored through the pipeline), or ``None``.
        num_disp: ``D`` of the GDN; volumes with fewer disparities are padded, more is an error.
        batch_size: samples per batch (128 in the paper).
        num_workers: data-loader workers (each opens its own HDF5 handle).
        cost_patches: the cost-patch file; default ``<cache_dir>/<train dataset name>_<fingerprint8>.h5``. A
            default-named file is rebuilt whenever it is stale; a file given here that holds another build (or is
            not a cost-patch file) is an error unless ``force_rebuild`` is set.
        force_rebuild: recompute the cost-patch files even when they are current, replacing whatever is at
            ``cost_patches``.
        cache_dir: directory of default-named files.
        crop_bottom: keep the bottom rows of every training image (KITTI: 350); ``None``: whole images.
        max_disp: disparities computed per volume (``None``: every sample's own ``max_disp``).
        patch_size: window size (9).
        seed: shuffle seed (epoch ``e`` uses ``seed + e``).
        return_position: add ``"image"`` and ``"pos"`` to the batches.
        compression: compression of a file built here.
        build_accelerator: accelerator of the one-device build in ``prepare_data`` (use the
            ``build-cost-patches`` command to build on several devices).
        pin_memory: pin the training batches.
        progress: show a progress bar while building.
        matching_network: the architecture for a checkpoint that does not record its own (its weights are
            replaced by the checkpoint's).
    """

    def __init__(
        self,
        matching: str | MatchingNetwork,
        train_dataset: Dataset[Any],
        pipeline: StereoPipeline,
        val_dataset: Dataset[Any] | None = None,
        num_disp: PositiveInt = 228,
        batch_size: PositiveInt = 128,
        num_workers: NonNegativeInt = 0,
        cost_patches: str | None = None,
        cache_dir: str = "data/cost_patches",
        force_rebuild: bool = False,
        crop_bottom: int | None = None,
        max_disp: PositiveInt | None = None,
        patch_size: PositiveInt = 9,
        seed: int = 0,
        return_position: bool = False,
        compression: str | None = "lzf",
        build_accelerator: str = "auto",
        pin_memory: bool = False,
        progress: bool = True,
        matching_network: MatchingNetwork | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(pipeline, StereoPipeline):
            raise TypeError(f"pipeline: expected a StereoPipeline, got {type(pipeline).__name__}")
        fn = type(self).__name__
        self.num_disp = check_positive_int(num_disp, "num_disp", fn, 1)
        self.batch_size = check_positive_int(batch_size, "batch_size", fn, 1)
        self.num_workers = check_positive_int(num_workers, "num_workers", fn)
        self.patch_size = check_positive_int(patch_size, "patch_size", fn, 1)
        self.seed = int(seed)
        for name, ds in (("train_dataset", train_dataset), ("val_dataset", val_dataset)):
            if ds is not None and not (hasattr(ds, "__getitem__") and hasattr(ds, "__len__")):
                raise TypeError(f"{name}: expected a map-style dataset of StereoSample dicts, got {type(ds).__name__}")
        self.matching, self.matching_network, self.pipeline = matching, matching_network, pipeline
        self.train_images, self.val_images = train_dataset, val_dataset
        self.cost_patches, self.cache_dir = cost_patches, cache_dir
        self.force_rebuild = bool(force_rebuild)
        self.crop_bottom = None if not crop_bottom else int(crop_bottom)
        self.max_disp = max_disp
        self.return_position = bool(return_position)
        self.compression = compression
        self.build_accelerator = build_accelerator
        self.pin_memory = bool(pin_memory)
        self.progress = bool(progress)
        self._network: MatchingNetwork | None = None
        self._fingerprint: str | None = None
        self.train_set: CostPatchDataset | None = None
        self.val_set: CostVolumeDataset | None = None

    @property
    def network(self) -> MatchingNetwork:
        """The matching network (loaded from ``matching`` on first use)."""
        if self._network is None:
            from stereo_lightning.tasks.cost_volume_export import load_matching_network

            self._network = load_matching_network(self.matching, self.matching_network)
        return self._network

    @property
    def fingerprint(self) -> str:
        """Fingerprint of the training file for the current network, pipeline and data."""
        if self._fingerprint is None:
            self._fingerprint = cost_patch_fingerprint(self.network, self.pipeline, self.train_images,
                                                       max_disp=self.max_disp, crop_bottom=self.crop_bottom)[0]
        return self._fingerprint

    @property
    def cost_patch_path(self) -> Path:
        """The cost-patch file used for training."""
        if self.cost_patches is not None:
            return Path(self.cost_patches)
        name = type(self.train_images).__name__.removesuffix("Dataset").removesuffix("Stereo").lower() or "dataset"
        return default_cost_patch_path(name, self.fingerprint, self.cache_dir)

    @property
    def val_volume_path(self) -> Path | None:
        """The file of the validation volumes (next to the training file, named by its own fingerprint)."""
        if self.val_images is None:
            return None
        fingerprint = cost_patch_fingerprint(self.network, self.pipeline, self.val_images, max_disp=self.max_disp,
                                             crop_bottom=self.crop_bottom)[0]
        train = self.cost_patch_path
        return default_cost_patch_path(f"{train.stem.rsplit('_', 1)[0]}_val", fingerprint, train.parent)

    def prepare_data(self) -> None:
        """Build (or finish, or reuse) the cost-patch file on one device through the predict loop."""
        from stereo_lightning.tasks.cost_volume_export import build_cost_patch_file

        jobs = ((self.train_images, self.cost_patch_path, self.cost_patches is None),
                (self.val_images, self.val_volume_path, True))  # the validation file is always default-named
        for images, path, default_named in jobs:
            if images is not None and path is not None:
                build_cost_patch_file(self.network, self.pipeline, images, path, max_disp=self.max_disp,
                                      crop_bottom=self.crop_bottom, compression=self.compression,
                                      force=self.force_rebuild, overwrite=default_named,
                                      accelerator=self.build_accelerator, devices=1, progress=self.progress)

    def setup(self, stage: str | None = None) -> None:
        """Open the training file (``fit``) and the validation volumes (``fit`` and ``validate``)."""
        if stage in (None, "fit") and self.train_set is None:
            self.train_set = CostPatchDataset(self.cost_patch_path, self.num_disp, self.patch_size,
                                              self.return_position)
        path = self.val_volume_path
        if stage in (None, "fit", "validate") and self.val_set is None and path is not None:
            assert self.val_images is not None
            self.val_set = CostVolumeDataset(path, self.val_images, self.num_disp, self.crop_bottom)

    def train_dataloader(self) -> DataLoader[Any]:
        """Seeded shuffle of every sample once per epoch (per rank: its share)."""
        if self.train_set is None:
            self.setup("fit")
        assert self.train_set is not None
        sampler = EpochShuffleSampler(self.train_set, shuffle=True, seed=self.seed)
        return DataLoader(self.train_set, batch_size=self.batch_size, sampler=sampler, num_workers=self.num_workers,
                          persistent_workers=self.num_workers > 0, pin_memory=self.pin_memory)

    def val_dataloader(self) -> DataLoader[Any]:
        """Whole validation volumes with their ground truth, one pair per batch (:class:`CostVolumeDataset`)."""
        if self.val_set is None and self.val_images is not None:
            self.setup("validate")
        volumes: Dataset[Any] = self.val_set if self.val_set is not None else _Empty()
        return DataLoader(volumes, batch_size=1, shuffle=False, num_workers=0)


class _Empty(Dataset[Any]):
    """No validation pairs."""

    def __len__(self) -> int:
        return 0

    def __getitem__(self, index: int) -> Any:
        raise IndexError(index)
