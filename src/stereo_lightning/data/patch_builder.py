"""Preprocess stereo datasets into one HDF5 file of normalised images and MC-CNN training positions.

The file is what :class:`~stereo_lightning.data.patches.PatchPairDataset` samples patch pairs from. Layout::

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

Preprocessing follows the MC-CNN / λ-ResMatch scripts:

* gray images are the BT.601 luma of RGB (:func:`~stereo_lightning.data.transforms.to_channels`) when
  ``channels=1``;
* ``crop_bottom=n`` keeps the bottom ``n`` rows (KITTI: 350). The reference code also zero-pads every KITTI
  image to width 1242, only because it stacks all images in one tensor; images are stored one by one here, so
  nothing is padded;
* every image is normalised with its own mean and standard deviation over all channels and pixels
  (:func:`~stereo_lightning.data.transforms.normalize_image`);
* training positions are the pixels of ``disp`` on the ``nonocc`` mask (``valid`` for a sample without one)
  that keep ``d > 0.5`` after :func:`remove_nonvisible` and :func:`remove_occluded`; rows and columns are
  0-indexed in the stored (cropped) image.

Validation does not use this file: it reads full images from the datasets.

Writes are atomic: the file is built as ``<path stem>.tmp-<pid>-<host>.h5`` next to ``path``, the ``complete``
attribute is set last, the file is synced and then moved over ``path`` with :func:`os.replace`. A file that is
missing ``complete`` (an interrupted build) is rebuilt. A complete file whose stored fingerprint (input datasets,
options, format version) differs, or a file at ``path`` that is not a patch file at all, is only replaced with
``overwrite=True`` (the data module's default cache path, ``--force``, ``--data.force_rebuild``); otherwise the
build stops with an :class:`ExistingFileError` that describes what the file holds and what was asked.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import socket
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import ConcatDataset, Dataset, Subset

from stereo_lightning.data.transforms import BottomCrop, Normalize, to_channels
from stereo_lightning.signals import check_stop

#: Bumped whenever the layout or the preprocessing changes, so that old files are rebuilt.
FORMAT_VERSION = 1

#: Compression of the image datasets. Measured on the KITTI 2012 pair 000070 (1242x375, normalised float32,
#: 64x64 chunks): lzf stores gray at 0.82 and RGB at 0.44 of the raw size and reads a whole image in 7 / 17 ms
#: (no compression: 1.06, 2 / 4 ms; gzip: 0.74 / 0.26 at 11 / 21 ms); 20x20 windows read in about 20 us either
#: way. lzf is the default; pass ``compression=None`` for the fastest loading.
DEFAULT_COMPRESSION: str | None = "lzf"

_CHUNK = 64
_POSITIONS_CHUNK = 65536


# --------------------------------------------------------------------------------------------------------------
# Training-pixel filters (functional, vectorised, device-agnostic)
# --------------------------------------------------------------------------------------------------------------


def _check_disp(disp: Tensor, name: str) -> None:
    if not isinstance(disp, Tensor):
        raise TypeError(f"{name}: expected a tensor, got {type(disp).__name__}")
    if disp.dim() < 1:
        raise ValueError(f"{name}: expected (..., H, W) or (..., W), got a scalar")


def remove_nonvisible(disp: Tensor) -> Tensor:
    """Zero the disparities that point outside the right image, as MC-CNN's ``remove_nonvisible``.

    With the 0-indexed column ``x`` of the pixel, ``d`` is dropped when ``d >= x``. (The matching column
    ``x - d`` is then ``<= 0``; the reference code also drops ``x - d == 0``, and so does this function.)

    Args:
        disp: ``(..., W)`` disparities (rows along the last dimension), 0 = no ground truth.

    Returns:
        A new tensor of the same shape and dtype.
    """
    _check_disp(disp, "disp")
    x = torch.arange(disp.shape[-1], device=disp.device, dtype=disp.dtype)
    return torch.where(disp >= x, torch.zeros_like(disp), disp)


def remove_occluded(disp: Tensor) -> Tensor:
    """Zero the disparities of left pixels hidden in the right view, as MC-CNN's ``remove_occluded``.

    ``d(x)`` is dropped if some ``i >= 1`` has ``(x + i) - d(x + i) < x - d(x)``, i.e. a pixel further right
    lands strictly left of it in the right image. Implemented with a reverse cumulative minimum of ``x - d``
    along each row. Pixels without ground truth (``d = 0``) never hide anything, since
    ``x + i > x >= x - d(x)``; the result therefore does not depend on the order the reference GPU kernel
    happens to zero pixels in.

    Args:
        disp: ``(..., W)`` disparities, usually after :func:`remove_nonvisible`.

    Returns:
        A new tensor of the same shape and dtype.
    """
    _check_disp(disp, "disp")
    width = disp.shape[-1]
    # float64: x - d is then exact for float32 disparities, so near-ties are decided as in exact arithmetic.
    x = torch.arange(width, device=disp.device, dtype=torch.float64)
    landing = x - disp.double()
    # suffix_min[..., x] = min over j >= x of landing[..., j]
    suffix_min = torch.flip(torch.cummin(torch.flip(landing, dims=[-1]), dim=-1).values, dims=[-1])
    inf = torch.full_like(landing[..., :1], float("inf"))
    right_min = torch.cat([suffix_min[..., 1:], inf], dim=-1)  # min over j > x
    return torch.where(right_min < landing, torch.zeros_like(disp), disp)


def training_disparity(disp: Tensor, mask: Tensor | None = None) -> Tensor:
    """Disparities usable for patch training: ``disp`` on ``mask``, then the two visibility filters.

    Args:
        disp: ``(1, H, W)`` or ``(H, W)`` left ground truth, 0 = none.
        mask: ``(H, W)`` bool pixels to consider (the ``nonocc`` mask), ``None`` for all.

    Returns:
        ``(H, W)`` float32 disparities, 0 where the pixel is not a training position.
    """
    _check_disp(disp, "disp")
    if disp.dim() == 3 and disp.shape[0] == 1:
        disp = disp[0]
    if disp.dim() != 2:
        raise ValueError(f"disp: expected (1, H, W) or (H, W), got shape {tuple(disp.shape)}")
    d = disp.float()
    if mask is not None:
        if mask.shape != d.shape:
            raise ValueError(f"mask: expected shape {tuple(d.shape)} like disp, got {tuple(mask.shape)}")
        d = torch.where(mask.bool(), d, torch.zeros_like(d))
    d = torch.nan_to_num(d, nan=0.0, posinf=0.0, neginf=0.0).clamp_min(0.0)
    return remove_occluded(remove_nonvisible(d))


def training_positions(disp: Tensor, mask: Tensor | None = None, image_index: int = 0) -> Tensor:
    """Training positions of one image: every pixel with ``d > 0.5`` after :func:`training_disparity`.

    Args:
        disp: ``(1, H, W)`` or ``(H, W)`` left ground truth, 0 = none.
        mask: ``(H, W)`` bool pixels to consider (``nonocc``), ``None`` for all.
        image_index: value of the first column.

    Returns:
        ``(N, 4)`` float32 rows ``[image_index, row, col, d]`` (0-indexed row and column), in row-major order.
    """
    d = training_disparity(disp, mask)
    rows, cols = torch.nonzero(d > 0.5, as_tuple=True)
    out = torch.empty((rows.numel(), 4), dtype=torch.float32, device=d.device)
    out[:, 0] = float(image_index)
    out[:, 1] = rows.float()
    out[:, 2] = cols.float()
    out[:, 3] = d[rows, cols]
    return out


# --------------------------------------------------------------------------------------------------------------
# Fingerprints
# --------------------------------------------------------------------------------------------------------------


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
    n = len(dataset)  # type: ignore[arg-type]
    h.update(f"{type(dataset).__module__}.{type(dataset).__qualname__}:{n}".encode())
    for i in range(n):
        hash_value(h, dataset[i])
    return f"content:{h.hexdigest()}"


def _as_dataset_list(datasets: Dataset[Any] | Sequence[Dataset[Any]]) -> list[Dataset[Any]]:
    if isinstance(datasets, Dataset):
        return [datasets]
    items = list(datasets)
    if not items:
        raise ValueError("datasets: expected at least one dataset, got an empty sequence")
    for i, ds in enumerate(items):
        if not hasattr(ds, "__getitem__") or not hasattr(ds, "__len__"):
            raise TypeError(f"datasets[{i}]: expected a map-style dataset, got {type(ds).__name__}")
    return items


def _crops_per_dataset(crop_bottom: int | Sequence[int | None] | None, n: int) -> list[int | None]:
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
    items = _as_dataset_list(datasets)
    crops = _crops_per_dataset(crop_bottom, len(items))
    return _combine_fingerprints([dataset_fingerprint(ds) for ds in items], int(channels), crops)


def _combine_fingerprints(fingerprints: list[str], channels: int, crops: list[int | None]) -> str:
    payload = {"format_version": FORMAT_VERSION, "channels": channels, "crop_bottom": crops, "datasets": fingerprints}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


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


class ExistingFileError(FileExistsError):
    """A build's target holds a complete file built from other inputs, or a file that this builder did not write."""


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


def _patch_file_summary(path: Path) -> dict[str, Any] | None:
    """What a complete patch file holds, with the keys of :func:`_asked_summary`; ``None`` if it is none."""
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


# --------------------------------------------------------------------------------------------------------------
# Building
# --------------------------------------------------------------------------------------------------------------


def _check_image(image: Tensor, what: str) -> Tensor:
    if image.dim() != 3 or image.shape[0] not in (1, 3):
        raise ValueError(f"{what}: expected (C, H, W) with C in (1, 3), got shape {tuple(image.shape)}")
    return image.float()


def _prepare_sample(sample: Any, channels: int, crop: int | None, what: str) -> dict[str, Any]:
    """Check one input sample, then :class:`ToChannels`, :class:`BottomCrop` and :class:`Normalize` it."""
    if not isinstance(sample, dict):
        raise TypeError(f"{what}: expected a StereoSample dict, got {type(sample).__name__}")
    for key in ("left", "right"):
        if key not in sample:
            raise KeyError(f"{what}: sample has no {key!r} image")
    if "disp" not in sample:
        raise ValueError(f"{what}: sample has no 'disp' ground truth; patch training needs disparities")
    left = to_channels(_check_image(torch.as_tensor(sample["left"]), f"{what} left"), channels)
    right = to_channels(_check_image(torch.as_tensor(sample["right"]), f"{what} right"), channels)
    if left.shape != right.shape:
        raise ValueError(f"{what}: left {tuple(left.shape)} and right {tuple(right.shape)} differ in shape")
    h, w = left.shape[-2:]
    disp = torch.as_tensor(sample["disp"]).float()
    if disp.dim() == 2:
        disp = disp[None]
    if tuple(disp.shape) != (1, h, w):
        raise ValueError(f"{what}: disp expected shape (1, {h}, {w}), got {tuple(disp.shape)}")
    mask = sample.get("nonocc", sample.get("valid"))
    if mask is not None:
        mask = torch.as_tensor(mask).bool()
        if tuple(mask.shape) != (h, w):
            raise ValueError(f"{what}: nonocc/valid mask expected shape ({h}, {w}), got {tuple(mask.shape)}")
    lightings = []
    for li, exposures in enumerate(sample.get("lightings") or []):
        pairs = []
        for ei, (l_img, r_img) in enumerate(exposures):
            views = []
            for side, image in (("left", l_img), ("right", r_img)):
                where = f"{what} lighting {li} exposure {ei} {side}"
                view = to_channels(_check_image(torch.as_tensor(image), where), channels)
                if tuple(view.shape) != (left.shape[0], h, w):
                    raise ValueError(f"{what}: lighting {li} exposure {ei} {side} image has shape "
                                     f"{tuple(view.shape)}, expected {(left.shape[0], h, w)}")
                views.append(view)
            pairs.append(tuple(views))
        if pairs:
            lightings.append(pairs)
    bottom = BottomCrop(crop)
    prepared: dict[str, Any] = {"left": left, "right": right, "disp": disp, "lightings": lightings}
    if mask is not None:
        prepared["mask"] = mask
    prepared = Normalize()(bottom(prepared))
    return {
        "id": str(sample.get("id", "")),
        "lightings": prepared["lightings"],
        "left": prepared["left"],
        "right": prepared["right"],
        "disp": prepared["disp"],
        "mask": prepared.get("mask"),
        "original_size": (int(h), int(w)),
        "crop_top": bottom.top(int(h)),
        "max_disp": int(sample.get("max_disp", 0)),
    }


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9]+", "", socket.gethostname())[:32]


def temporary_path(path: Path) -> Path:
    """``<stem>.tmp-<pid>-<host>.h5`` next to ``path``: where an atomic build writes before its rename.

    pid plus host: two processes, or two nodes on a shared file system, never write the same temporary file.
    """
    host = _host()
    return path.with_name(f"{path.stem}.tmp-{os.getpid()}{'-' + host if host else ''}.h5")


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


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
    if not folder.is_dir():
        return []
    pattern = re.compile(r"(?P<stem>.+)\.tmp-(?P<pid>\d+)(?:-(?P<host>[A-Za-z0-9]*))?\.h5")
    host, removed = _host(), []
    for path in folder.glob("*.tmp-*.h5"):
        match = pattern.fullmatch(path.name)
        if match is None or (stem is not None and match["stem"] != stem) or (match["host"] or "") != host:
            continue
        pid = int(match["pid"])
        if pid != os.getpid() and not _process_alive(pid):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def fsync_file(path: Path) -> None:
    """Flush a written file to disk (before the rename that publishes it)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(path: Path) -> None:
    """Flush a directory entry (after a rename), where the platform allows it."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory descriptors
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def build_patch_file(
    datasets: Dataset[Any] | Sequence[Dataset[Any]],
    path: str | os.PathLike[str],
    *,
    channels: int = 1,
    crop_bottom: int | Sequence[int | None] | None = None,
    compression: str | None = DEFAULT_COMPRESSION,
    force: bool = False,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Write (or reuse) the HDF5 patch file of ``datasets``; see the module docstring for the layout.

    Args:
        datasets: one map-style dataset of :class:`~stereo_lightning.types.StereoSample` dicts with ground truth,
            or several (their images are numbered one after the other).
        path: output file (``.h5``).
        channels: 1 (gray, BT.601 luma of RGB input) or 3 (RGB; gray input is repeated).
        crop_bottom: keep only the bottom rows of every image (KITTI: 350); one value for all datasets or one per
            dataset; ``None`` or 0 keeps whole images. Images shorter than the crop are kept whole.
        compression: h5py compression of the images (``"lzf"``, ``"gzip"`` or ``None``).
        force: rebuild even when a current file exists, replacing whatever is at ``path`` (implies
            ``overwrite``).
        overwrite: replace a complete file built from other inputs, or a file that is not a patch file (the
            data module passes it for its own default cache path); without it such a file is an error.
        progress: show a progress bar over images (on stderr).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ExistingFileError: ``path`` holds a file built from other inputs or not a patch file, and neither
            ``force`` nor ``overwrite`` is set (checked before any image is read).
        ValueError: bad options, a sample without ground truth or with inconsistent shapes, or no training
            position at all.
    """
    if channels not in (1, 3):
        raise ValueError(f"channels: expected 1 or 3, got {channels}")
    if compression not in (None, "lzf", "gzip"):
        raise ValueError(f"compression: expected 'lzf', 'gzip' or None, got {compression!r}")
    items = _as_dataset_list(datasets)
    crops = _crops_per_dataset(crop_bottom, len(items))
    out = Path(path)
    if out.suffix == "":
        raise ValueError(f"path: expected a file name with a suffix such as .h5, got {str(out)!r}")
    fingerprints = [dataset_fingerprint(ds) for ds in items]
    fingerprint = _combine_fingerprints(fingerprints, int(channels), crops)
    status = patch_file_status(out, fingerprint)
    if not force and status == "current":
        return out
    if not (force or overwrite) and needs_overwrite(out, status):
        total_images = sum(len(ds) for ds in items)  # type: ignore[arg-type,misc]
        asked = {"images": total_images, "datasets": fingerprints, "channels": int(channels), "crop_bottom": crops,
                 "format_version": FORMAT_VERSION, "fingerprint": fingerprint[:12]}
        raise existing_file_error(out, "patch file", status, _patch_file_summary(out), asked, PATCH_FILE_HINT)

    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out.parent, out.stem)
    tmp = temporary_path(out)
    total = sum(len(ds) for ds in items)  # type: ignore[arg-type,misc]
    from tqdm import tqdm  # a dependency of lightning

    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["fingerprint"] = fingerprint
            f.attrs["channels"] = int(channels)
            f.attrs["options"] = json.dumps({"channels": int(channels), "crop_bottom": crops,
                                             "compression": compression})
            images = f.create_group("images")
            positions = f.create_dataset("positions", shape=(0, 4), maxshape=(None, 4), dtype="float32",
                                         chunks=(_POSITIONS_CHUNK, 4))
            ids: list[str] = []
            source: list[int] = []
            original_size: list[tuple[int, int]] = []
            crop_top: list[int] = []
            max_disp: list[int] = []
            offsets = [0]
            k = 0
            with tqdm(total=total, disable=not progress, desc=f"patches {out.name}", unit="img",
                      dynamic_ncols=True) as bar:
                for s, (ds, crop) in enumerate(zip(items, crops, strict=True)):
                    for i in range(len(ds)):  # type: ignore[arg-type]
                        check_stop(f"after {k} of {total} images of {out}; no patch file was written (the "
                                   "temporary one is removed); rerun the same command to build it")
                        what = f"datasets[{s}][{i}]"
                        sample = _prepare_sample(ds[i], channels, crop, what)
                        group = images.create_group(str(k))
                        views = [(group, key, sample[key]) for key in ("left", "right")]
                        if sample["lightings"]:
                            lights = group.create_group("lightings")
                            lights.attrs["exposures"] = np.asarray([len(e) for e in sample["lightings"]], np.int32)
                            for li, exposures in enumerate(sample["lightings"]):
                                for ei, pair in enumerate(exposures):
                                    sub = lights.create_group(f"{li}/{ei}")
                                    views += [(sub, "left", pair[0]), (sub, "right", pair[1])]
                        for where, key, image in views:
                            arr = image.numpy().astype(np.float32, copy=False)
                            c, h, w = arr.shape
                            where.create_dataset(key, data=arr, chunks=(c, min(_CHUNK, h), min(_CHUNK, w)),
                                                 compression=compression)
                        pos = training_positions(sample["disp"], sample["mask"], image_index=k).numpy()
                        n0 = positions.shape[0]
                        positions.resize(n0 + pos.shape[0], axis=0)
                        positions[n0:] = pos
                        offsets.append(n0 + pos.shape[0])
                        ids.append(sample["id"])
                        source.append(s)
                        original_size.append(sample["original_size"])
                        crop_top.append(sample["crop_top"])
                        max_disp.append(sample["max_disp"])
                        k += 1
                        bar.update(1)
            if positions.shape[0] == 0:
                raise ValueError(f"{out}: the datasets ({', '.join(fingerprints)}) give no training position "
                                 "(no ground-truth pixel with d > 0.5 survives the visibility filters)")
            meta = f.create_group("meta")
            meta.create_dataset("ids", data=np.array(ids, dtype=object), dtype=h5py.string_dtype())
            meta.create_dataset("source", data=np.asarray(source, dtype=np.int32))
            meta.create_dataset("original_size", data=np.asarray(original_size, dtype=np.int32).reshape(-1, 2))
            meta.create_dataset("crop_top", data=np.asarray(crop_top, dtype=np.int32))
            meta.create_dataset("max_disp", data=np.asarray(max_disp, dtype=np.int32))
            meta.create_dataset("offsets", data=np.asarray(offsets, dtype=np.int64))
            meta.create_dataset("dataset_fingerprints", data=np.array(fingerprints, dtype=object),
                                dtype=h5py.string_dtype())
            f.attrs["num_images"] = k
            f.attrs["num_positions"] = int(positions.shape[0])
            f.flush()
            f.attrs["complete"] = True  # last: a file without it is never taken as finished
        fsync_file(tmp)
        os.replace(tmp, out)
        fsync_dir(out.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return out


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
