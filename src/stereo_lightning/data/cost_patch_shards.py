"""The per-image shard files of a cost-patch file (:mod:`stereo_lightning.data.cost_patches`): names, checks.

A shard is checked twice: when a build resumes (:func:`shard_status`: complete, of this build and image) and when
the joined file is opened (:func:`shard_damage`: also the size, a sampled checksum and the volume's shape recorded
when it was joined), so that a truncated or overwritten shard is found before any training step reads it.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py

from stereo_lightning.data.storage import shard_fault

__all__ = ["damaged_shards", "shard_damage", "shard_dir", "shard_path", "shard_status"]


def shard_dir(path: str | os.PathLike[str], fingerprint: str) -> Path:
    """Directory of the per-image shards of the final file ``path`` (named by the fingerprint)."""
    p = Path(path)
    return p.with_name(f"{p.stem}.parts-{fingerprint[:12]}")


def shard_path(parts: Path, index: int) -> Path:
    """Shard file of image ``index``."""
    return parts / f"{index:06d}.h5"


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


def shard_damage(path: Path, f: h5py.File) -> dict[int, str]:
    """The damaged shards of the open final file ``f`` at ``path``: ``{k: "shard <path> of image k: <fault>"}``.

    A shard must have the size and :func:`~stereo_lightning.files.sampled_sha256` recorded when it was joined
    (files of older builds have none), be complete, carry the build's fingerprint and its index, and hold a volume
    of the recorded ``(H_k, W_k, D_k)`` (:func:`~stereo_lightning.data.storage.shard_fault`).
    """
    fingerprint, meta = str(f.attrs.get("fingerprint", "")), f["meta"]
    parts = shard_dir(path, fingerprint)
    sizes, max_disp = meta["sizes"][()], meta["max_disp"][()]
    nbytes = meta["shard_bytes"][()] if "shard_bytes" in meta else None
    digests = [d.decode() if isinstance(d, bytes) else str(d) for d in meta["shard_digests"][()]] \
        if "shard_digests" in meta else None
    damaged = {}
    for k in range(int(f.attrs["num_images"])):
        sp = shard_path(parts, k)
        fault = shard_fault(sp, attrs={"fingerprint": fingerprint, "index": k},
                            shapes={"volume": (int(sizes[k][0]), int(sizes[k][1]), int(max_disp[k])),
                                    "samples": (-1, 4)},
                            size=None if nbytes is None else int(nbytes[k]),
                            digest=None if digests is None else digests[k])
        if fault is not None:
            damaged[k] = f"shard {sp} of image {k}: {fault}"
    return damaged


def damaged_shards(path: str | os.PathLike[str]) -> dict[int, str]:
    """:func:`shard_damage` of the cost-patch file at ``path`` (``{}`` when it cannot be read as one)."""
    try:
        with h5py.File(path, "r") as f:
            return shard_damage(Path(path), f)
    except (OSError, KeyError, ValueError):
        return {}
