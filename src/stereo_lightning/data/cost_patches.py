"""Cost-patch files: the post-SGM left cost volumes the Global Disparity Network trains on (Shaked & Wolf, §4.1).

For each training image the matching network's left volume ``C`` goes through the pipeline's CBCA + SGM + CBCA
(not the refinement); the file stores ``1 - tanh(C)`` in float16, so high values are good matches and the
worst possible cost maps to 0. Every training ground-truth pixel is a sample ``(image, row, col, d)``.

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

and one *shard* file per image in ``<name>.parts-<fp12>/`` (the data the virtual datasets point to)::

    /volume   float16 (H, W, D) chunked (CHUNK_ROWS, CHUNK_COLS, D), compressed
    /samples  float32 (n, 4)
    attrs: fingerprint, index, id, max_disp, num_dropped, rank (of the writer), complete

**Layout.** ``(H, W, D)`` with ``(8, 8, D)`` chunks, lzf: a 9×9×D window touches at most 3×3 chunks whose D
values are contiguous. ``benchmarks/bench_cost_patches.py`` measures it against ``(D, H, W)`` / ``(D, 16, 16)``
chunks, other sizes, gzip and no compression (numbers at :data:`CHUNKS`): it reads the most windows per second
of the compressed layouts, and gzip saves 12 % of the size at a tenth of the read rate.

**Atomicity and resumption.** Each shard is written to a temporary name, synced and renamed, so a shard that
exists is complete; a killed build resumes from the shards already there (same fingerprint). An HDF5 file that
is open for writing when its process dies is not guaranteed to be readable, which is why the unit of work is one
file per image rather than one growing file per rank. The final file is written the same way and gets its
``complete`` attribute last; :func:`cost_patch_file_status` also checks that every shard is still present.
A complete file of another build (other network, pipeline, images or options) or a file that is not a cost-patch
file is only replaced when the build is told to (``overwrite``: the data module's default cache path, ``--force``,
``--data.force_rebuild``); otherwise the build stops before any work with an
:class:`~stereo_lightning.data.patch_builder.ExistingFileError` that describes both.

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
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import h5py
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from stereo_lightning.data.patch_builder import (
    dataset_fingerprint,
    fsync_dir,
    fsync_file,
    hash_value,
    hdf5_file_status,
    temporary_path,
    training_positions,
)
from stereo_lightning.models.gdn import OUT_OF_RANGE_COST
from stereo_lightning.postprocess.runner import network_input

if TYPE_CHECKING:
    from stereo_lightning.models.matching.base import MatchingNetwork
    from stereo_lightning.postprocess.pipeline import StereoPipeline

__all__ = [
    "CHUNKS",
    "COST_PATCH_HINT",
    "FORMAT_VERSION",
    "PAD_VALUE",
    "aggregated_left_cost",
    "cost_patch_file_status",
    "cost_patch_file_summary",
    "cost_patch_fingerprint",
    "image_samples",
    "image_shard",
    "join_shards",
    "network_fingerprint",
    "pipeline_description",
    "read_cost_patch_info",
    "shard_dir",
    "shard_path",
    "shard_status",
    "source_summary",
]

#: Bumped whenever the layout or the content changes, so that old files are rebuilt.
FORMAT_VERSION = 1
#: Stored value of disparities beyond an image's D (``1 - tanh(+inf)``; see the module docstring), the input
#: the GDN selector gives the planes a volume lacks at test time.
PAD_VALUE = 1.0 - math.tanh(OUT_OF_RANGE_COST)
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


def pipeline_description(pipeline: StereoPipeline) -> dict[str, Any]:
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
    pipeline: StereoPipeline,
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
    return hashlib.sha256(json.dumps(source, sort_keys=True).encode()).hexdigest(), source


# --------------------------------------------------------------------------------------------------------------
# One image
# --------------------------------------------------------------------------------------------------------------


def check_image(image: Tensor, what: str) -> Tensor:
    """``image`` as a float ``(C, H, W)`` tensor with one or three channels, or a ``ValueError`` naming it."""
    x = torch.as_tensor(image).float()
    if x.dim() != 3 or x.shape[0] not in (1, 3):
        raise ValueError(f"{what}: expected a (C, H, W) image with C in (1, 3), got shape {tuple(x.shape)}")
    return x


def aggregated_left_cost(
    network: MatchingNetwork,
    pipeline: StereoPipeline,
    left: Tensor,
    right: Tensor,
    max_disp: int,
    *,
    dtype: torch.dtype | None = None,
) -> Tensor:
    """The left cost volume after the pipeline's CBCA + SGM + CBCA, in stored form ``1 - tanh(C)``.

    Args:
        network: matching network (its device is used).
        pipeline: supplies the aggregation steps (:meth:`~stereo_lightning.postprocess.pipeline.StereoPipeline.select`).
        left: ``(C, H, W)`` left image in ``[0, 1]``.
        right: the right image.
        max_disp: ``D``.
        dtype: compute dtype of the network (``None``: its parameters').

    Returns:
        ``(H, W, D)`` float16 tensor on the network's device.
    """
    with torch.inference_mode():
        lt = network_input(network, check_image(left, "left")[None])
        rt = network_input(network, check_image(right, "right")[None])
        if lt.shape != rt.shape:
            raise ValueError(f"left {tuple(lt.shape)} and right {tuple(rt.shape)} images differ in shape")
        cost_left, cost_right = network.cost_volume(lt, rt, int(max_disp), dtype=dtype)
        del cost_right  # only the left volume is stored; free the right one before aggregating
        post = pipeline.select(cost_left, -1, lt, rt)[0]
        del cost_left
        post = post[0].tanh_().neg_().add_(1.0)  # (D, H, W), in place: no second float32 volume
        return post.to(torch.float16).permute(1, 2, 0).contiguous()


def image_samples(sample: Mapping[str, Any], num_disp: int, image_index: int, what: str) -> tuple[np.ndarray, int]:
    """Training samples of one image: the matching network's patch-training positions (Shaked & Wolf, §4.1).

    :func:`~stereo_lightning.data.patch_builder.training_positions` on ``nonocc`` (``valid`` if absent), then
    only ``d <= num_disp - 1`` (a GDN class must exist for the target).

    Returns:
        ``((n, 4) float32 [k, row, col, d], number of pixels dropped for d > num_disp - 1)``.
    """
    if "disp" not in sample:
        raise ValueError(f"{what}: sample has no 'disp' ground truth; cost patches need disparities")
    disp = torch.as_tensor(sample["disp"]).float()
    mask = sample.get("nonocc", sample.get("valid"))
    mask_t = None if mask is None else torch.as_tensor(mask).bool()
    pos = training_positions(disp, mask_t, image_index=image_index).numpy()
    keep = pos[:, 3] <= num_disp - 1
    return np.ascontiguousarray(pos[keep]), int((~keep).sum())


# --------------------------------------------------------------------------------------------------------------
# Shards
# --------------------------------------------------------------------------------------------------------------


def shard_dir(path: str | os.PathLike[str], fingerprint: str) -> Path:
    """Directory of the per-image shards of the final file ``path`` (named by the fingerprint)."""
    p = Path(path)
    return p.with_name(f"{p.stem}.parts-{fingerprint[:12]}")


def shard_path(parts: Path, index: int) -> Path:
    """Shard file of image ``index``."""
    return parts / f"{index:06d}.h5"


def _commit(tmp: Path, out: Path) -> None:
    fsync_file(tmp)
    os.replace(tmp, out)
    fsync_dir(out.parent)


def image_shard(
    path: Path,
    volume: np.ndarray,
    samples: np.ndarray,
    *,
    fingerprint: str,
    index: int,
    scene_id: str,
    num_dropped: int = 0,
    compression: str | None = "lzf",
    rank: int = 0,
) -> None:
    """Write the shard of one image atomically (temporary file, fsync, rename).

    Args:
        path: the shard file.
        volume: ``(H, W, D)`` float16 ``1 - tanh(C)``.
        samples: ``(n, 4)`` float32 rows ``[index, row, col, d]``.
        fingerprint: the build's fingerprint.
        index: image index ``k``.
        scene_id: the sample's id.
        num_dropped: ground-truth pixels left out for ``d > D - 1``.
        compression: ``"lzf"``, ``"gzip"`` or ``None``.
        rank: global rank of the writing process (stored for bookkeeping).
    """
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression: expected 'lzf', 'gzip' or None, got {compression!r}")
    if volume.ndim != 3 or volume.dtype != np.float16:
        raise ValueError(f"volume: expected an (H, W, D) float16 array, got {volume.dtype} {volume.shape}")
    h, w, d = volume.shape
    tmp = temporary_path(path)
    try:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("volume", data=volume, chunks=(min(CHUNKS[0], h), min(CHUNKS[1], w), d),
                             compression=compression)
            f.create_dataset("samples", data=np.asarray(samples, np.float32).reshape(-1, 4))
            f.attrs.update({"fingerprint": fingerprint, "index": int(index), "id": str(scene_id),
                            "max_disp": int(d), "num_dropped": int(num_dropped), "format_version": FORMAT_VERSION,
                            "rank": int(rank)})
            f.flush()
            f.attrs["complete"] = True
        _commit(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def shard_status(path: Path, fingerprint: str, index: int) -> bool:
    """Whether ``path`` is a complete shard of image ``index`` of the build ``fingerprint``."""
    if not path.is_file():
        return False
    try:
        with h5py.File(path, "r") as f:
            return (bool(f.attrs.get("complete", False)) and str(f.attrs.get("fingerprint", "")) == fingerprint
                    and int(f.attrs.get("index", -1)) == index and "volume" in f and "samples" in f)
    except (OSError, KeyError, ValueError):
        return False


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
    tmp = temporary_path(out)
    try:
        with h5py.File(tmp, "w") as f:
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
            f.flush()
            f.attrs["complete"] = True  # last: a file without it is never taken as finished
        _commit(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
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
        return None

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
        ValueError: the file is not a complete cost-patch file of this format version.
    """
    p = Path(path)
    status = cost_patch_file_status(p)
    if status == "missing":
        raise FileNotFoundError(f"cost-patch file {p} does not exist; build it with build-cost-patches")
    if status != "current":
        raise ValueError(f"cost-patch file {p} is {status} (interrupted build, missing shards or an old format); "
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
