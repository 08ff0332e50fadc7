"""``stereo-lightning build-patches``: preprocess a dataset into the HDF5 patch file used for patch training."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal


def build_patches(
    dataset: str,
    root: str | None = None,
    output: str | None = None,
    channels: int = 1,
    crop_bottom: int | None = None,
    split: Literal["train", "val", "all"] = "train",
    force: bool = False,
    ids: list[str] | None = None,
    val_fraction: float = 0.2,
    split_seed: int = 42,
    extra_manifests: list[str] | None = None,
    extra_exclude: str | None = None,
    compression: Literal["lzf", "gzip"] | None = "lzf",
    progress: bool = True,
    dataset_options: dict[str, Any] | None = None,
    **options: Any,
) -> str:
    """Write the normalised images and MC-CNN training positions of a dataset split to one HDF5 file.

    The dataset name selects its dataset class (:attr:`~stereo_lightning.data.datasets.StereoDataset.name`:
    ``kitti2015`` is :class:`~stereo_lightning.data.datasets.Kitti2015Dataset`, ...), read by
    :class:`~stereo_lightning.data.PatchDataModule` with the dataset's defaults. With the default
    ``split="train"`` the file (name and content) is the one the data module of ``fit`` builds for the same
    arguments (``Kitti2015PatchDataModule``, ...), so training reuses it.

    Args:
        dataset: ``kitti2012``, ``kitti2015``, ``middeval3``, ``middlebury2014``, ``middlebury_legacy``,
            ``eth3d``, ``manifest``, ``synthetic``, the import path of a dataset class, or the import path of a
            :class:`~stereo_lightning.data.PatchDataModule` subclass.
        root: dataset root (for ``manifest``: the JSON file; ``synthetic`` needs none).
        output: the ``.h5`` file (default ``data/patches/<dataset>_<fingerprint8>.h5``). An existing ``output``
            that holds a patch file of other data (or is not a patch file) is kept and the command stops naming
            both, unless ``force`` is given; a stale default-named file is rebuilt.
        channels: 1 (gray) or 3 (RGB).
        crop_bottom: keep the bottom rows (``None``: the dataset default, 350 for KITTI; 0: no crop).
        split: which scenes: ``train``, ``val`` or ``all``.
        force: rebuild even when an up-to-date file exists, replacing whatever is at ``output``.
        ids: scene ids to use instead of the split's (for ``train``: the training ids, the rest validates).
        val_fraction: validation fraction of the dataset's seeded split.
        split_seed: seed of that split.
        extra_manifests: manifest files whose pairs are added (``train`` only).
        extra_exclude: regex of scene ids / families to leave out of the extra manifests.
        compression: image compression in the file.
        progress: show a progress bar.
        dataset_options: the dataset's own options (``--dataset_options '{year: 2005}'`` for
            ``middlebury_legacy``, ``{num_pairs: 8}`` for ``synthetic``, ``{resolution: Q}`` for MiddEval3).
        **options: more of the dataset's options (Python calls).

    Returns:
        The path of the file.
    """
    import h5py

    from stereo_lightning.checks import check_choice
    from stereo_lightning.data.datamodules import PatchDataModule, default_patch_path
    from stereo_lightning.data.datasets import dataset_class
    from stereo_lightning.data.patch_builder import build_patch_file
    from stereo_lightning.data.patches import patch_file_fingerprint
    from stereo_lightning.errors import InputError

    check_choice(split, ("train", "val", "all"), "split", "build-patches")
    if extra_manifests and split != "train":
        raise InputError("build-patches: extra_manifests are only used with split='train'")
    common: dict[str, Any] = {"extra_manifests": extra_manifests, "extra_exclude": extra_exclude,
                              "train_ids": ids if split == "train" else None, "val_fraction": val_fraction,
                              "split_seed": split_seed, "channels": channels, "crop_bottom": crop_bottom,
                              "patch_file": output}
    options = {**(dataset_options or {}), **options}
    module = _module_class(dataset)
    if module is not None:
        dm = module(**({"root": root} if root is not None else {}), **common, **options)
    else:
        dm = PatchDataModule(dataset_class(dataset), root, dataset_options=options, **common)
    if split == "train":
        datasets, crops = dm.train_datasets(), dm.train_crops()
        path = dm.patch_path
    else:
        datasets, crops = [dm.make_dataset("all" if ids is not None else split, ids)], [dm.crop_bottom]
        path = Path(output) if output is not None else default_patch_path(
            f"{dm.dataset_name}_{split}", patch_file_fingerprint(datasets, channels=channels, crop_bottom=crops))
    out = build_patch_file(datasets, path, channels=channels, crop_bottom=crops, compression=compression,
                           force=force, overwrite=output is None, progress=progress)
    with h5py.File(out, "r") as f:
        images, positions = int(f.attrs["num_images"]), int(f.attrs["num_positions"])
    size_mb = os.path.getsize(out) / 2**20
    print(f"{out}: {images} images, {positions} training positions, {size_mb:.1f} MiB")
    return str(out)


def _module_class(name: str) -> type[Any] | None:
    """The :class:`~stereo_lightning.data.PatchDataModule` subclass an import path names (``None``: not one)."""
    import importlib

    from stereo_lightning.data.datamodules import PatchDataModule

    if "." not in name:
        return None
    module_name, _, class_name = name.replace(":", ".").rpartition(".")
    try:
        found = getattr(importlib.import_module(module_name), class_name, None)
    except ImportError:
        return None
    return found if isinstance(found, type) and issubclass(found, PatchDataModule) else None


if __name__ == "__main__":  # pragma: no cover
    from jsonargparse import CLI

    CLI(build_patches, as_positional=False)
