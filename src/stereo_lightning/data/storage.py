"""File plumbing of the data package's HDF5 files: temporary names, stale temporaries, fingerprints, file status.

Used by the patch files (:mod:`stereo_lightning.data.patches`) and the cost-patch files
(:mod:`stereo_lightning.data.cost_patches`): a file is written under :func:`temporary_path` through
:func:`stereo_lightning.files.atomic_path` (synced, renamed over its final name), its ``complete`` attribute set
last; :func:`hdf5_file_status`
tells a current file from a missing, unreadable, interrupted or stale one; :func:`existing_file_error` describes a
file of other data that a build will not replace on its own. :func:`hash_value` and :func:`dataset_fingerprint`
give the SHA-256 fingerprints the files are named and checked by.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import ConcatDataset, Dataset, Subset

from stereo_lightning import files
from stereo_lightning.data.datasets.base import dataset_length
from stereo_lightning.errors import InputError

__all__ = [
    "ExistingFileError",
    "dataset_fingerprint",
    "existing_file_error",
    "hash_value",
    "hdf5_file_status",
    "needs_overwrite",
    "remove_stale_temporaries",
    "shard_fault",
    "temporary_path",
]


def hash_value(h: Any, value: Any) -> None:
    """Feed ``value`` into the hash ``h``: tensors and arrays by content, lists and dicts by item, others by repr."""
    if isinstance(value, Tensor):
        t = value.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    elif isinstance(value, np.ndarray):
        h.update(f"A{value.dtype}{value.shape}".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, dict):
        for key in sorted(value, key=str):
            h.update(f"K{key}".encode())
            hash_value(h, value[key])
    elif isinstance(value, (list, tuple)):
        h.update(f"L{len(value)}".encode())
        for item in value:
            hash_value(h, item)
    else:
        h.update(f"V{type(value).__name__}:{value!r}".encode())


def dataset_fingerprint(dataset: Dataset[Any]) -> str:
    """A string that changes whenever the dataset's content may have changed.

    Uses ``dataset.fingerprint()`` (or a ``fingerprint`` string attribute) when there is one, combines the parts
    of :class:`~torch.utils.data.Subset` / :class:`~torch.utils.data.ConcatDataset`, and otherwise hashes every
    sample (slow for large datasets, exact for small in-memory ones).

    Args:
        dataset: a map-style dataset of :class:`~stereo_lightning.types.StereoSample` dicts.

    Returns:
        A hex digest or the dataset's own fingerprint string.
    """
    fp = getattr(dataset, "fingerprint", None)
    if callable(fp):
        return f"{type(dataset).__name__}:{fp()}"
    if isinstance(fp, str):
        return f"{type(dataset).__name__}:{fp}"
    h = hashlib.sha256()
    if isinstance(dataset, Subset):
        h.update(dataset_fingerprint(dataset.dataset).encode())
        h.update(np.asarray(list(dataset.indices), dtype=np.int64).tobytes())
        return f"Subset:{h.hexdigest()}"
    if isinstance(dataset, ConcatDataset):
        for part in dataset.datasets:
            h.update(dataset_fingerprint(part).encode())
        return f"ConcatDataset:{h.hexdigest()}"
    n = dataset_length(dataset)
    h.update(f"{type(dataset).__module__}.{type(dataset).__qualname__}:{n}".encode())
    for i in range(n):
        hash_value(h, dataset[i])
    return f"content:{h.hexdigest()}"


def hdf5_file_status(path: str | os.PathLike[str], fingerprint: str | None, format_version: int,
                     check: Callable[[h5py.File], str | None] | None = None) -> str:
    """State of a fingerprinted HDF5 file written atomically with a ``complete`` attribute set last.

    Args:
        path: the file.
        fingerprint: expected fingerprint (``None``: accept any).
        format_version: the current format version (another one is ``"stale"``).
        check: more checks on the open file, returning a state to report or ``None`` when they pass.

    Returns:
        ``"missing"``, ``"unreadable"``, ``"incomplete"`` (no ``complete`` attribute: an interrupted or foreign
        build), ``"stale"`` (other fingerprint or format version), the state ``check`` returns, or ``"current"``.
    """
    p = Path(path)
    if not p.is_file():
        return "missing"
    try:
        with h5py.File(p, "r") as f:
            if not bool(f.attrs.get("complete", False)):
                return "incomplete"
            if int(f.attrs.get("format_version", -1)) != format_version:
                return "stale"
            if fingerprint is not None and str(f.attrs.get("fingerprint", "")) != fingerprint:
                return "stale"
            state = check(f) if check is not None else None
            if state is not None:
                return state
    except (OSError, KeyError, ValueError):
        return "unreadable"
    return "current"


def shard_fault(path: Path, *, attrs: Mapping[str, Any], shapes: Mapping[str, tuple[int, ...]],
                size: int | None = None, digest: str | None = None) -> str | None:
    """What is wrong with one shard file of a joined HDF5 file (``None``: it is as it was written).

    Args:
        path: the shard.
        attrs: attributes it must carry (``complete`` is always checked).
        shapes: datasets it must hold, with their shapes (``-1``: any length on that axis).
        size: its size in bytes when it was joined (``None``: not recorded, files of older builds).
        digest: its :func:`~stereo_lightning.files.sampled_sha256` when it was joined (``None``: not recorded).
    """
    if not path.is_file():
        return "missing"
    actual = path.stat().st_size
    if size is not None and actual != size:
        return f"{actual} bytes where {size} were written (truncated or overwritten)"
    if digest is not None and files.sampled_sha256(path) != digest:
        return "its content changed since it was written (checksum)"
    try:
        with h5py.File(path, "r") as f:
            if not bool(f.attrs.get("complete", False)):
                return "not complete"
            for key, value in attrs.items():
                if f.attrs.get(key) != value:
                    return f"attribute {key} is {f.attrs.get(key)!r}, not {value!r}"
            for name, shape in shapes.items():
                got = tuple(f[name].shape) if name in f else ()
                if len(got) != len(shape) or any(e not in (-1, g) for e, g in zip(shape, got, strict=True)):
                    return f"dataset {name} has shape {got}, not {shape}"
    except (OSError, KeyError, ValueError) as err:
        return f"unreadable ({str(err).splitlines()[0] if str(err) else type(err).__name__})"
    return None


class ExistingFileError(InputError, FileExistsError):
    """A build's target holds a complete file built from other inputs, or a file that this builder did not write.

    An input error (exit 2 on the command line): the file is kept, and the message says how to replace it.
    """


def needs_overwrite(path: str | os.PathLike[str], status: str) -> bool:
    """Whether replacing the file at ``path`` in this :func:`hdf5_file_status` state needs an explicit overwrite.

    ``"missing"`` and ``"current"`` files are never replaced by accident; an ``"incomplete"`` file that carries a
    fingerprint is an interrupted build of this project and may be rebuilt. A ``"stale"`` file (complete, other
    inputs or format), an ``"unreadable"`` one (not HDF5) and an incomplete HDF5 file without a fingerprint (not
    written by these builders) hold something else: only an explicit overwrite replaces them.
    """
    if status in ("stale", "unreadable"):
        return True
    if status != "incomplete":
        return False
    try:
        with h5py.File(path, "r") as f:
            return "fingerprint" not in f.attrs
    except (OSError, KeyError, ValueError):
        return True


def _short(value: Any, limit: int = 40) -> str:
    if isinstance(value, (list, tuple)):
        items = [_short(item, limit) for item in value[:4]]
        return "[" + ", ".join(items + (["..."] if len(value) > 4 else [])) + "]"
    text = "none" if value is None else value if isinstance(value, str) else json.dumps(value, default=str,
                                                                                         sort_keys=True)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _summary(values: Mapping[str, Any]) -> str:
    parts = []
    for key, value in values.items():
        if key == "images":
            parts.append(f"{value} images")
        elif key == "ids":
            parts.append(f"ids {_short(value, 24)}")
        else:
            parts.append(f"{key} {_short(value)}")
    return ", ".join(parts)


def existing_file_error(
    path: Path, kind: str, status: str, stored: Mapping[str, Any] | None, asked: Mapping[str, Any], hint: str
) -> ExistingFileError:
    """The error of a build that would replace ``path`` (see :func:`needs_overwrite`) without being told to.

    Args:
        path: the target file.
        kind: what the file should be (``"patch file"``).
        status: its :func:`hdf5_file_status`.
        stored: what the file holds (its metadata; ``None`` when it cannot be read).
        asked: the same keys for the requested build.
        hint: how to proceed (the options that allow the rebuild, another path).
    """
    if status == "unreadable":
        holds = "is not an HDF5 file"
    elif stored is None:
        holds = f"is an HDF5 file but not a {kind}"
    else:
        holds = f"holds other data: {_summary(stored)}"
    message = f"{kind} {path} {holds}. Asked for: {_summary(asked)}"
    differ = [key for key in asked if stored is not None and key in stored and stored[key] != asked[key]]
    if differ:
        message += f" (differs in {', '.join(differ)})"
    return ExistingFileError(f"{message}. The file is kept; {hint}.")


def temporary_path(path: Path) -> Path:
    """``<stem>.tmp-<pid>-<host>.h5`` next to ``path``: where an atomic build writes before its rename.

    pid plus host: two processes, or two nodes on a shared file system, never write the same temporary file
    (:func:`stereo_lightning.files.temporary_path`).
    """
    return files.temporary_path(path, suffix=".h5")


def remove_stale_temporaries(folder: Path, stem: str | None = None) -> list[Path]:
    """Delete the temporaries of killed builds in ``folder`` (:func:`temporary_path` names, this host's only).

    A build killed with SIGKILL (or by the machine going down) cannot remove its temporary file, which can be
    hundreds of MB. A temporary whose process no longer runs on this host is removed; those of live processes and of
    other hosts (whose processes cannot be checked from here) are kept.

    Args:
        folder: where the builds write.
        stem: only the temporaries of ``<stem>.h5`` (``None``: every build's in the folder).

    Returns:
        The removed files.
    """
    return files.remove_stale_temporaries(folder, stem, suffix=".h5")
