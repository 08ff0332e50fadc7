"""Build patch files: MC-CNN training positions and normalised images of stereo datasets, in one HDF5 file.

The format and its reader are :mod:`stereo_lightning.data.patches`; this module computes what goes in.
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

The file is written atomically (:mod:`stereo_lightning.data.storage`) and replaces a file of other data only with
``overwrite=True`` (:func:`build_patch_file`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from stereo_lightning.checks import check_channels, check_choice
from stereo_lightning.data.datasets.base import dataset_length
from stereo_lightning.data.patches import (
    FORMAT_VERSION,
    PATCH_FILE_HINT,
    as_dataset_list,
    combine_fingerprints,
    crops_per_dataset,
    patch_file_status,
    patch_file_summary,
)
from stereo_lightning.data.storage import (
    dataset_fingerprint,
    existing_file_error,
    needs_overwrite,
    remove_stale_temporaries,
)
from stereo_lightning.data.transforms import BottomCrop, Normalize, to_channels
from stereo_lightning.errors import InputError
from stereo_lightning.files import FileLock, atomic_path, check_free_space, reported_write_errors
from stereo_lightning.signals import check_stop

__all__ = [
    "DEFAULT_COMPRESSION",
    "build_patch_file",
    "remove_nonvisible",
    "remove_occluded",
    "training_disparity",
    "training_positions",
]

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
        raise InputError(f"{what}: sample has no 'disp' ground truth; patch training needs disparities")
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
    check_channels(channels, "build_patch_file")
    check_choice(compression, (None, "lzf", "gzip"), "compression", "build_patch_file")
    items = as_dataset_list(datasets)
    crops = crops_per_dataset(crop_bottom, len(items))
    out = Path(path)
    if out.suffix == "":
        raise ValueError(f"path: expected a file name with a suffix such as .h5, got {str(out)!r}")
    fingerprints = [dataset_fingerprint(ds) for ds in items]
    fingerprint = combine_fingerprints(fingerprints, int(channels), crops)
    status = patch_file_status(out, fingerprint)
    if not force and status == "current":
        return out
    if not (force or overwrite) and needs_overwrite(out, status):
        total_images = sum(dataset_length(ds) for ds in items)
        asked = {"images": total_images, "datasets": fingerprints, "channels": int(channels), "crop_bottom": crops,
                 "format_version": FORMAT_VERSION, "fingerprint": fingerprint[:12]}
        raise existing_file_error(out, "patch file", status, patch_file_summary(out), asked, PATCH_FILE_HINT)

    with reported_write_errors(out, what="build_patch_file"):
        out.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(out, what="build_patch_file"):
        remove_stale_temporaries(out.parent, out.stem)
        with reported_write_errors(out, what="build_patch_file"):
            _write_patch_file(out, items, crops, fingerprints, fingerprint, channels, compression, progress)
    return out


def _write_patch_file(out: Path, items: Sequence[Dataset[Any]], crops: Sequence[int | None], fingerprints: list[str],
                      fingerprint: str, channels: int, compression: str | None, progress: bool) -> None:
    """Write the patch file of :func:`build_patch_file` through a temporary (removed on failure).

    When the first image of each dataset is read, the free space is checked against that dataset's images taken to
    be the size of the first (float32 views, uncompressed: compression only makes the file smaller).
    """
    total = sum(dataset_length(ds) for ds in items)
    from tqdm import tqdm  # a dependency of lightning

    with atomic_path(out, suffix=".h5") as tmp:  # renamed over out when the block ends; removed on failure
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
                    for i in range(dataset_length(ds)):
                        check_stop(f"after {k} of {total} images of {out}; no patch file was written (the "
                                   "temporary one is removed); rerun the same command to build it")
                        raw = ds[i]
                        scene = f" (scene {raw['id']!r})" if isinstance(raw, dict) and "id" in raw else ""
                        sample = _prepare_sample(raw, channels, crop, f"datasets[{s}][{i}]{scene}")
                        if i == 0:  # the dataset's images taken to be the size of its first, uncompressed
                            size = sum(4 * v.numel() for v in (sample["left"], sample["right"], *(
                                view for exposures in sample["lightings"] for pair in exposures for view in pair)))
                            check_free_space(out, size * dataset_length(ds), what="build_patch_file")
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

