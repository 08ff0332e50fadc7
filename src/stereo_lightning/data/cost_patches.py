"""Cost-patch files: the post-SGM left cost volumes the Global Disparity Network trains on (Shaked & Wolf, §4.1).

For each training image the matching network's left volume ``C`` goes through the pipeline's CBCA + SGM + CBCA
(not the refinement); the file stores ``1 - tanh(C)`` in float16, so high values are good matches and the
worst possible cost maps to 0. Every training ground-truth pixel is a sample ``(image, row, col, d)``.

This module is the format and its readers: fingerprints, file status, :class:`CostPatchDataset` (9×9×D training
windows) and :class:`CostVolumeDataset` (whole validation volumes). Building a file runs a matching network and
the pipeline, so it lives above the data layer (:mod:`stereo_lightning.tasks.cost_patches`) and reaches the data
module as a :class:`CostPatchBuilder`.

Layout of the final file ``<name>.h5`` (written by rank 0 after every image is done)::

    /                       attrs: format_version, fingerprint, source (JSON: network, pipeline, dataset
                            fingerprints and build options), preset (JSON of the aggregation parameters),
                            num_disp (largest D of the images), layout ("HWD"), num_images, num_samples, complete
    /volumes/<k>            float16 (H_k, W_k, D_k) virtual dataset -> <name>.parts-<fp12>/<k>.h5:/volume
    /samples                float32 (N, 4) virtual dataset: [image k, row, col, d], 0-indexed, d real-valued
    /meta/ids               str (K,)  scene id of image k
    /meta/max_disp          int32 (K,) D_k, the disparities of volume k
    /meta/sizes             int32 (K, 2) (H_k, W_k)
    /meta/offsets           int64 (K + 1,) samples of image k are rows offsets[k]:offsets[k+1]
    /meta/shard_bytes       int64 (K,) size of shard k when joined; /meta/shard_digests str (K,) its sampled SHA-256
                            (files joined before these were added are checked by their shards' headers only)

and one *shard* file per image in ``<name>.parts-<fp12>/`` (the data the virtual datasets point to)::

    /volume   float16 (H, W, D) chunked (CHUNK_ROWS, CHUNK_COLS, D), compressed
    /samples  float32 (n, 4)
    attrs: fingerprint, index, id, max_disp, num_dropped, rank (of the writer), complete

**Layout.** ``(H, W, D)`` with ``(8, 8, D)`` chunks, lzf: a 9×9×D window touches at most 3×3 chunks whose D
values are contiguous. ``benchmarks/bench_cost_patches.py`` measures it against ``(D, H, W)`` / ``(D, 16, 16)``
chunks, other sizes, gzip and no compression (numbers at :data:`CHUNKS`): it reads the most windows per second
of the compressed layouts, and gzip saves 12 % of the size at a tenth of the read rate.

**Atomicity.** Shards and the final file are written atomically (:mod:`stereo_lightning.data.storage`); the final
file gets its ``complete`` attribute last, and :func:`cost_patch_file_status` also checks that every shard is
still present (the build and its resumption: :mod:`stereo_lightning.tasks.cost_patches`).

**Padding.** A volume with ``D_k < num_disp`` is padded with :data:`PAD_VALUE` = 0 for ``d >= D_k``: 0 is
``1 - tanh(+inf)``, the stored value of an infinitely bad cost, and the limit every real entry stays above
(``tanh < 1``). The raw out-of-image cost of :mod:`~stereo_lightning.postprocess.cost_volume` is 1, but SGM adds
its path penalties to it (an invalid entry ends at 1 + a multiple of P1/P2 after SGM, i.e. a stored value near
0, e.g. 1 - tanh(3.3) = 0.003 at pi1 = 2.3), so "1" has no fixed meaning after aggregation; 0 also equals the
zero fill outside the image, so the GDN sees one value for "no match possible".
"""

from __future__ import annotations

import hashlib
import json
import operator
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from stereo_lightning.data.cost_patch_shards import damaged_shards, shard_damage, shard_dir, shard_path, shard_status
from stereo_lightning.data.datasets.base import dataset_length
from stereo_lightning.data.storage import (
    dataset_fingerprint,
    hash_value,
    hdf5_file_status,
)
from stereo_lightning.data.transforms import BottomCrop
from stereo_lightning.errors import InputError
from stereo_lightning.files import atomic_path, json_sha256, reported_write_errors, sampled_sha256

__all__ = [
    "CHUNKS",
    "COMPRESSIONS",
    "COST_PATCH_HINT",
    "FORMAT_VERSION",
    "NO_SAMPLE",
    "PAD_VALUE",
    "CostPatchBuilder",
    "CostPatchDataset",
    "CostTileDataset",
    "CostVolumeDataset",
    "check_num_disp",
    "cost_patch_file_status",
    "cost_patch_file_summary",
    "cost_patch_fingerprint",
    "cut_region",
    "cut_window",
    "damaged_shards",
    "default_cost_patch_path",
    "join_shards",
    "network_fingerprint",
    "pipeline_description",
    "read_cost_patch_info",
    "shard_damage",
    "shard_dir",
    "shard_path",
    "shard_status",
    "source_summary",
]

#: Bumped whenever the layout or the content changes, so that old files are rebuilt.
FORMAT_VERSION = 1
#: Stored value of disparities beyond an image's D: ``1 - tanh(+inf)`` (see the module docstring), the input the
#: GDN selector gives the planes a volume lacks at test time (``models.gdn.OUT_OF_RANGE_COST`` is ``+inf``).
PAD_VALUE = 0.0
#: Chunk rows and columns of the ``(H, W, D)`` volumes. bench_cost_patches.py on a KITTI-size volume (375 x 1242,
#: D = 228, float16, 2 shared cores), 3000 random 9x9xD windows per second and size relative to the raw data:
#: (H, W, D) in (8, 8, D) chunks, lzf: 10.6k/s, 0.92; (D, 8, 8): 8.3k/s; (D, 16, 16): 3.2k/s; (16, 16, D):
#: 3.7k/s; (4, 4, D): 8.4k/s; gzip: 0.81 of the size at 0.3-0.5k/s; uncompressed: 19k/s at 1.01. A real
#: KITTI 2012 volume (000070, MC-CNN fast) stores at 0.78 of raw with lzf.
CHUNKS = (8, 8)
#: Compressions accepted by the builder.
COMPRESSIONS = ("lzf", "gzip", None)


# --------------------------------------------------------------------------------------------------------------
# Fingerprints
# --------------------------------------------------------------------------------------------------------------


def network_fingerprint(network: torch.nn.Module) -> str:
    """SHA-256 of a network's class and every tensor of its ``state_dict`` (weights and buffers)."""
    h = hashlib.sha256(f"{type(network).__module__}.{type(network).__qualname__}".encode())
    hash_value(h, dict(network.state_dict()))
    return h.hexdigest()


def pipeline_description(pipeline: Any) -> dict[str, Any]:
    """The parameters of the pipeline steps a cost-patch file depends on (CBCA and SGM, not the refinement)."""
    return {
        "cbca_arm_length": int(pipeline.cbca_arm_length),
        "cbca_tau": float(pipeline.cbca_tau),
        "cbca_iterations_pre": int(pipeline.cbca_iterations_pre),
        "cbca_iterations_post": int(pipeline.cbca_iterations_post),
        "swap_right_roles": bool(pipeline.swap_right_roles),
        "sgm": None if pipeline.sgm is None else pipeline.sgm.extra_repr(),
    }


def cost_patch_fingerprint(
    network: torch.nn.Module,
    pipeline: Any,
    dataset: Dataset[Any],
    *,
    max_disp: int | None = None,
    crop_bottom: int | None = None,
) -> tuple[str, dict[str, Any]]:
    """Fingerprint of the cost-patch file of ``dataset`` under ``network`` and ``pipeline``.

    Args:
        network: the matching network.
        pipeline: the pipeline whose CBCA/SGM parameters are applied.
        dataset: the training images.
        max_disp: disparities per volume (``None``: each sample's ``max_disp``).
        crop_bottom: rows kept at the bottom of every image (``None``: whole images).

    Returns:
        ``(fingerprint, source)``: the hex digest and the JSON-able dict it hashes.
    """
    source = {
        "format_version": FORMAT_VERSION,
        "network": network_fingerprint(network),
        "pipeline": pipeline_description(pipeline),
        "dataset": dataset_fingerprint(dataset),
        "max_disp": max_disp,
        "crop_bottom": crop_bottom,
    }
    return json_sha256(source), source


# --------------------------------------------------------------------------------------------------------------
# Shards
# --------------------------------------------------------------------------------------------------------------


def join_shards(
    path: str | os.PathLike[str],
    num_images: int,
    fingerprint: str,
    source: Mapping[str, Any],
    preset: Mapping[str, Any],
) -> Path:
    """Write the final file: virtual datasets over the shards of every image, then ``complete`` (atomic).

    Shards are referenced by a path relative to the final file's directory, which HDF5 resolves from there,
    so the file and its ``.parts-*`` directory can be moved together.

    Args:
        path: the final ``.h5`` file.
        num_images: ``K``; shards ``0 .. K-1`` must all exist.
        fingerprint: the build's fingerprint (every shard must carry it).
        source: the dict :func:`cost_patch_fingerprint` hashed (stored as JSON).
        preset: :func:`pipeline_description` of the pipeline (stored as JSON).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        FileNotFoundError: a shard is missing or belongs to another build.
        ValueError: no image has a training sample.
    """
    out = Path(path)
    parts = shard_dir(out, fingerprint)
    infos = []
    for k in range(num_images):
        sp = shard_path(parts, k)
        if not shard_status(sp, fingerprint, k):
            raise FileNotFoundError(f"{out}: shard {sp} of image {k} is missing or from another build")
        with h5py.File(sp, "r") as f:
            infos.append((f["volume"].shape, int(f["samples"].shape[0]), str(f.attrs["id"]),
                          int(f.attrs["num_dropped"])))
    offsets = np.concatenate([[0], np.cumsum([n for _, n, _, _ in infos])]).astype(np.int64)
    if offsets[-1] == 0:
        raise ValueError(f"{out}: the {num_images} images give no training sample (no non-occluded ground-truth "
                         "pixel survives the visibility filters and d <= D - 1)")
    written = [shard_path(parts, k) for k in range(num_images)]
    with reported_write_errors(out, what="cost patches"), atomic_path(out, suffix=".h5") as tmp:
        with h5py.File(tmp, "w") as f:  # tmp is renamed over out when the block ends; removed on failure
            f.attrs.update({"format_version": FORMAT_VERSION, "fingerprint": fingerprint,
                            "source": json.dumps(dict(source), sort_keys=True),
                            "preset": json.dumps(dict(preset), sort_keys=True),
                            "num_disp": max((s[2] for s, _, _, _ in infos), default=0), "layout": "HWD",
                            "num_images": num_images, "num_samples": int(offsets[-1]),
                            "num_dropped": sum(d for _, _, _, d in infos)})
            volumes = f.create_group("volumes")
            samples = h5py.VirtualLayout(shape=(int(offsets[-1]), 4), dtype="float32")
            for k, (shape, n, _, _) in enumerate(infos):
                rel = os.path.relpath(shard_path(parts, k), out.parent)
                layout = h5py.VirtualLayout(shape=shape, dtype="float16")
                layout[...] = h5py.VirtualSource(rel, "volume", shape=shape)
                volumes.create_virtual_dataset(str(k), layout, fillvalue=PAD_VALUE)
                if n:
                    samples[offsets[k]:offsets[k + 1]] = h5py.VirtualSource(rel, "samples", shape=(n, 4))
            f.create_virtual_dataset("samples", samples, fillvalue=-1.0)
            meta = f.create_group("meta")
            meta.create_dataset("ids", data=np.array([i for _, _, i, _ in infos], dtype=object),
                                dtype=h5py.string_dtype())
            meta.create_dataset("max_disp", data=np.asarray([s[2] for s, _, _, _ in infos], np.int32))
            meta.create_dataset("sizes", data=np.asarray([s[:2] for s, _, _, _ in infos], np.int32).reshape(-1, 2))
            meta.create_dataset("offsets", data=offsets)
            meta.create_dataset("shard_bytes", data=np.asarray([p.stat().st_size for p in written], np.int64))
            meta.create_dataset("shard_digests", data=np.array([sampled_sha256(p) for p in written], dtype=object),
                                dtype=h5py.string_dtype())
            f.flush()
            f.attrs["complete"] = True  # last: a file without it is never taken as finished
    return out


# --------------------------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------------------------


def cost_patch_file_status(path: str | os.PathLike[str], fingerprint: str | None = None) -> str:
    """State of a cost-patch file on disk.

    Args:
        path: the final file.
        fingerprint: expected fingerprint (``None``: accept any).

    Returns:
        ``"missing"``, ``"unreadable"``, ``"incomplete"`` (no ``complete`` attribute, or a shard it points to is
        gone), ``"stale"`` (other fingerprint or format version) or ``"current"``.
    """
    p = Path(path)

    def shards_present(f: h5py.File) -> str | None:
        parts = shard_dir(p, str(f.attrs.get("fingerprint", "")))
        if not all(shard_path(parts, k).is_file() for k in range(int(f.attrs["num_images"]))):
            return "incomplete"
        return "damaged" if shard_damage(p, f) else None

    return hdf5_file_status(p, fingerprint, FORMAT_VERSION, shards_present)


#: How to go on when a cost-patch file is in the way (the message of ``ExistingFileError``).
COST_PATCH_HINT = ("rebuild it with force (build-cost-patches --force, --data.force_rebuild true) or choose another "
                   "file (build-cost-patches --output, --data.cost_patches)")


def source_summary(source: Mapping[str, Any], num_images: int, fingerprint: str) -> dict[str, Any]:
    """The creation parameters of a cost-patch build, short enough for a message."""
    network = str(source.get("network", ""))
    return {"images": int(num_images), "dataset": source.get("dataset"), "network": network[:12],
            "pipeline": source.get("pipeline"), "max_disp": source.get("max_disp"),
            "crop_bottom": source.get("crop_bottom"), "format_version": source.get("format_version"),
            "fingerprint": fingerprint[:12]}


def cost_patch_file_summary(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """What an existing cost-patch file holds (:func:`source_summary` keys plus ``ids``); ``None`` if it is none."""
    try:
        with h5py.File(path, "r") as f:
            if "fingerprint" not in f.attrs or "source" not in f.attrs:
                return None
            source = json.loads(str(f.attrs["source"]))
            summary = source_summary(source, int(f.attrs.get("num_images", 0)), str(f.attrs["fingerprint"]))
            if "meta" in f and "ids" in f["meta"]:
                ids = [s.decode() if isinstance(s, bytes) else str(s) for s in f["meta"]["ids"][()]]
                summary["ids"] = ids
            return summary
    except (OSError, KeyError, ValueError):
        return None


def read_cost_patch_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Metadata of a complete cost-patch file (no volume data).

    Returns:
        ``{"fingerprint", "source", "preset", "num_disp", "num_images", "num_samples", "ids", "max_disp",
        "sizes", "offsets"}``; arrays are numpy, ``source`` / ``preset`` dicts.

    Raises:
        FileNotFoundError: no such file.
        InputError: the file is not a complete cost-patch file of this format version.
    """
    p = Path(path)
    status = cost_patch_file_status(p)
    if status == "missing":
        raise FileNotFoundError(f"cost-patch file {p} does not exist; build it with build-cost-patches")
    if status == "damaged":
        raise InputError(f"cost-patch file {p} is damaged: {next(iter(damaged_shards(p).values()))}; rebuild it "
                         "(--data.force_rebuild true, build-cost-patches --force)")
    if status != "current":
        raise InputError(f"cost-patch file {p} is {status} (interrupted build, missing shards or an old format); "
                         "rebuild it")
    with h5py.File(p, "r") as f:
        meta = f["meta"]
        return {
            "fingerprint": str(f.attrs["fingerprint"]),
            "source": json.loads(str(f.attrs["source"])),
            "preset": json.loads(str(f.attrs["preset"])),
            "num_disp": int(f.attrs["num_disp"]),
            "num_images": int(f.attrs["num_images"]),
            "num_samples": int(f.attrs["num_samples"]),
            "ids": [s.decode() if isinstance(s, bytes) else str(s) for s in meta["ids"][()]],
            "max_disp": meta["max_disp"][()],
            "sizes": meta["sizes"][()],
            "offsets": meta["offsets"][()],
        }


# --------------------------------------------------------------------------------------------------------------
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


def default_cost_patch_path(name: str, fingerprint: str, cache_dir: str | os.PathLike[str] = "data/cost_patches"
                            ) -> Path:
    """``<cache_dir>/<name>_<fingerprint[:8]>.h5``."""
    return Path(cache_dir) / f"{name}_{fingerprint[:8]}.h5"


class CostPatchBuilder(Protocol):
    """What a cost-patch data module needs to name and build its files: a matching network and a pipeline.

    :class:`~stereo_lightning.tasks.cost_patches.CostVolumeBuilder` is the implementation (it runs the network and
    the pipeline's CBCA + SGM + CBCA); the command line builds one from ``--data.matching`` and ``--data.pipeline``.
    """

    @property
    def network(self) -> torch.nn.Module:
        """The matching network (its weights are part of the fingerprint)."""
        ...

    def fingerprint(self, images: Dataset[Any], *, max_disp: int | None, crop_bottom: int | None) -> str:
        """The fingerprint of the file of ``images`` (:func:`cost_patch_fingerprint`)."""
        ...

    def build(self, images: Dataset[Any], path: Path, *, max_disp: int | None, crop_bottom: int | None,
              compression: str | None, force: bool, overwrite: bool, progress: bool) -> Path:
        """Write (or reuse, or finish) the file of ``images`` at ``path``; returns ``path``."""
        ...
