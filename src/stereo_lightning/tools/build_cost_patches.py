"""``stereo-lightning build-cost-patches``: the post-SGM cost volumes of a dataset split for GDN training."""

from __future__ import annotations

import os
from typing import Any, Literal

_DTYPES = ("float32", "bfloat16", "float16")


def build_cost_patches(
    matching: str,
    dataset: str,
    root: str | None = None,
    preset: str = "kitti2015_fast",
    variant: Literal["ours", "parity"] = "ours",
    pipeline_options: dict[str, Any] | None = None,
    output: str | None = None,
    cache_dir: str = "data/cost_patches",
    split: Literal["train", "val", "all"] = "train",
    ids: list[str] | None = None,
    val_fraction: float = 0.2,
    split_seed: int = 42,
    dataset_options: dict[str, Any] | None = None,
    crop_bottom: int | None = None,
    max_disp: int | None = None,
    compression: Literal["lzf", "gzip"] | None = "lzf",
    dtype: Literal["float32", "bfloat16", "float16"] = "float32",
    force: bool = False,
    accelerator: str = "auto",
    devices: int | str = 1,
    num_nodes: int = 1,
    strategy: str = "auto",
    num_workers: int = 0,
    progress: bool = True,
) -> str:
    """Compute the left volumes after CBCA + SGM + CBCA of a dataset split and write the cost-patch file.

    With the default ``output`` the file is the one
    :class:`~stereo_lightning.data.cost_patch_datamodule.CostPatchDataModule` uses for the same matching source,
    preset and training images, so training reuses it. With several ``devices`` (``strategy=ddp``) or nodes, the
    images are split across ranks; each rank writes its own shards and rank 0 joins them. An interrupted run
    resumes from the images already written.

    Args:
        matching: a matching-cost checkpoint or a pretrained name (``mccnn_fast_mb``, ``mccnn_acrt_mb``).
        dataset: ``kitti2012``, ``kitti2015``, ``middeval3``, ``middlebury2014``, ``middlebury_legacy``,
            ``eth3d``, ``manifest``, ``synthetic``, or ``package.module.ClassName``.
        root: dataset root (for ``manifest``: the JSON file; ``synthetic`` needs none).
        preset: pipeline preset whose CBCA/SGM parameters are applied (``{kitti2012,kitti2015,middlebury}_{fast,
            accurate}``).
        variant: preset variant (``ours`` or ``parity``; the aggregation parameters are the same).
        pipeline_options: overrides of the preset's constructor arguments.
        output: the ``.h5`` file (default ``<cache_dir>/<dataset class>_<fingerprint8>.h5``).
        cache_dir: directory of default-named files.
        split: which scenes: ``train``, ``val`` or ``all``.
        ids: scene ids to use instead of the split's.
        val_fraction: validation fraction of the dataset's seeded split.
        split_seed: seed of that split.
        dataset_options: extra dataset constructor arguments.
        crop_bottom: keep the bottom rows (``None``: the dataset default, 350 for KITTI; 0: whole images).
        max_disp: disparities per volume (``None``: each scene's ``max_disp``).
        compression: compression of the volumes.
        dtype: compute dtype of the matching network.
        force: recompute every image even when an up-to-date file exists.
        accelerator: Lightning accelerator.
        devices: devices per node.
        num_nodes: number of nodes.
        strategy: Lightning strategy (``ddp`` for several devices).
        num_workers: data-loader workers reading the images.
        progress: show a progress bar.

    Returns:
        The path of the file.
    """
    import torch

    from stereo_lightning.data.cost_patch_datamodule import CostPatchDataModule
    from stereo_lightning.data.cost_patches import read_cost_patch_info
    from stereo_lightning.data.registry import default_crop_bottom, make_dataset
    from stereo_lightning.postprocess.pipeline import StereoPipeline
    from stereo_lightning.tasks.cost_volume_export import build_cost_patch_file

    if split not in ("train", "val", "all"):
        raise ValueError(f"split: expected 'train', 'val' or 'all', got {split!r}")
    if dtype not in _DTYPES:
        raise ValueError(f"dtype: expected one of {sorted(_DTYPES)}, got {dtype!r}")
    images = make_dataset(dataset, root, split="all" if ids is not None else split, ids=ids,
                          val_fraction=val_fraction, split_seed=split_seed, **(dataset_options or {}))
    pipeline = StereoPipeline.preset(preset, variant, **(pipeline_options or {}))
    crop = default_crop_bottom(dataset) if crop_bottom is None else crop_bottom
    dm = CostPatchDataModule(matching, images, pipeline, cost_patches=output, cache_dir=cache_dir,
                             crop_bottom=crop or None, max_disp=max_disp, compression=compression)
    compute = None if dtype == "float32" else getattr(torch, dtype)
    out = build_cost_patch_file(dm.network, pipeline, images, dm.cost_patch_path, max_disp=max_disp,
                                crop_bottom=crop or None, compression=compression, dtype=compute, force=force,
                                accelerator=accelerator, devices=devices, num_nodes=num_nodes, strategy=strategy,
                                num_workers=num_workers, progress=progress)
    from lightning.fabric.utilities.rank_zero import rank_zero_only

    info = read_cost_patch_info(out)
    if getattr(rank_zero_only, "rank", 0) != 0:
        return str(out)
    size_mb = (os.path.getsize(out) + sum(p.stat().st_size for p in out.parent.glob(
        f"{out.stem}.parts-{info['fingerprint'][:12]}/*.h5"))) / 2**20
    print(f"{out}: {info['num_images']} images, {info['num_samples']} samples, D <= {info['num_disp']}, "
          f"{size_mb:.1f} MiB")
    return str(out)


if __name__ == "__main__":  # pragma: no cover
    from jsonargparse import CLI

    CLI(build_cost_patches, as_positional=False)
