"""Cost-patch files: the post-SGM left cost volumes the Global Disparity Network trains on (Shaked & Wolf, §4.1).

For each training image the matching network's left volume ``C`` goes through the pipeline's CBCA + SGM + CBCA
(not the refinement); the file stores ``1 - tanh(C)`` in float16, so high values are good matches and the
worst possible cost maps to 0. Every training ground-truth pixel is a sample ``(image, row, col, d)``.

This module is the format and its readers: the fingerprints and the joining of shards here, the format constants
and the file status in :mod:`~stereo_lightning.data.cost_patch_format`, and :class:`CostPatchDataset` (9×9×D
training windows), :class:`CostTileDataset` (training tiles) and :class:`CostVolumeDataset` (whole validation
volumes) in :mod:`~stereo_lightning.data.cost_patch_datasets`; every name is importable from here. Building a
file runs a matching network and the pipeline, so it lives above the data layer
(:mod:`stereo_lightning.tasks.cost_patches`) and reaches the data module as a :class:`CostPatchBuilder`.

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
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from stereo_lightning.data.cost_patch_datasets import (
    NO_SAMPLE,
    CostPatchDataset,
    CostTileDataset,
    CostVolumeDataset,
    check_num_disp,
    cut_region,
    cut_window,
)
from stereo_lightning.data.cost_patch_format import (
    CHUNKS,
    COMPRESSIONS,
    COST_PATCH_HINT,
    FORMAT_VERSION,
    PAD_VALUE,
    cost_patch_file_status,
    cost_patch_file_summary,
    read_cost_patch_info,
    source_summary,
)
from stereo_lightning.data.cost_patch_shards import damaged_shards, shard_damage, shard_dir, shard_path, shard_status
from stereo_lightning.data.storage import dataset_fingerprint, hash_value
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
