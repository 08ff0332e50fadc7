"""The cost-patch file format: its version, layout constants and padding value; a file's state and metadata.

Reading the metadata opens no volume data. The layout is described in :mod:`stereo_lightning.data.cost_patches`,
which re-exports every name.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py

from stereo_lightning.data.cost_patch_shards import damaged_shards, shard_damage, shard_dir, shard_path
from stereo_lightning.data.storage import hdf5_file_status
from stereo_lightning.errors import InputError

__all__ = [
    "CHUNKS",
    "COMPRESSIONS",
    "COST_PATCH_HINT",
    "FORMAT_VERSION",
    "PAD_VALUE",
    "cost_patch_file_status",
    "cost_patch_file_summary",
    "read_cost_patch_info",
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
