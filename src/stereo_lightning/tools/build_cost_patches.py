"""``stereo-lightning build-cost-patches``: the post-SGM cost volumes of a dataset for GDN training."""

from __future__ import annotations

import os
from typing import Any, Literal

from stereo_lightning.argtypes import NonNegativeInt, PositiveInt


def build_cost_patches(
    matching: str,
    dataset: str,
    root: str | None = None,
    num_disp: PositiveInt = 228,
    output: str | None = None,
    cache_dir: str = "data/cost_patches",
    validation: bool = True,
    max_disp: PositiveInt | None = None,
    compression: Literal["lzf", "gzip"] | None = "lzf",
    dtype: Literal["float32", "bfloat16", "float16"] = "float32",
    force: bool = False,
    accelerator: str = "auto",
    devices: int | str = 1,
    num_nodes: PositiveInt = 1,
    strategy: str = "auto",
    num_workers: NonNegativeInt = 0,
    progress: bool = True,
    dataset_options: dict[str, Any] | None = None,
    **options: Any,
) -> str:
    """Compute the left volumes after CBCA + SGM + CBCA of a dataset's images and write the cost-patch files.

    The dataset (its class's :attr:`~stereo_lightning.data.datasets.StereoDataset.name`) is split and preprocessed
    by :class:`~stereo_lightning.data.CostPatchDataModule` with the dataset's defaults (the seeded split, the KITTI
    bottom crop, the benchmark's fast post-processing preset), and the files are those the data module of ``fit``
    reads, so ``stereo-lightning fit --config configs/gdn*.yaml`` with the same data arguments reuses them. With several
    ``devices`` (``strategy=ddp``) or nodes the images are split across ranks: each rank writes the shards of its
    images and rank 0 joins them. An interrupted run resumes from the images already written.

    Args:
        matching: a matching-cost checkpoint or a pretrained name (``mccnn_fast_mb``, ``mccnn_acrt_mb``).
        dataset: ``kitti2012``, ``kitti2015``, ``middeval3``, ``middlebury2014``, ``middlebury_legacy``,
            ``eth3d``, ``manifest``, ``synthetic`` or the import path of a dataset class.
        root: the dataset root (for ``manifest`` the ``scenes.json`` file).
        num_disp: ``D`` of the GDN that will train on the file.
        output: the training file (default: the data module's cache path). An existing ``output`` that holds
            another build (other network, pipeline, images or options) or is not a cost-patch file is kept and the
            command stops naming both, unless ``force`` is given; stale default-named files are rebuilt.
        cache_dir: folder of default-named files.
        validation: also write the validation images' volumes.
        max_disp: disparities per volume (``None``: each scene's ``max_disp``).
        compression: compression of the volumes.
        dtype: compute dtype of the matching network.
        force: recompute every image even when an up-to-date file exists, replacing whatever is at ``output``.
        accelerator: Lightning accelerator.
        devices: devices per node.
        num_nodes: number of nodes.
        strategy: Lightning strategy (``ddp`` for several devices).
        num_workers: data-loader workers reading the images.
        progress: show a progress bar.
        dataset_options: the dataset's own options from the command line (``--dataset_options '{year: 2005}'``
            for ``middlebury_legacy``, ``{num_pairs: 8}`` for ``synthetic``).
        **options: the data module's options (``val_ids=[...]``, ``pipeline=...``) and the dataset's own, from
            Python (e.g. ``num_pairs=8`` for ``synthetic``, ``include="Middlebury"`` for ``manifest``).

    Returns:
        The path of the training file.

    Raises:
        InputError: an unknown dataset name.
    """
    import inspect

    import torch
    from lightning.fabric.utilities.rank_zero import rank_zero_only

    from stereo_lightning.data.cost_patches import read_cost_patch_info
    from stereo_lightning.data.datamodules import CostPatchDataModule
    from stereo_lightning.data.datasets import dataset_class
    from stereo_lightning.postprocess.pipeline import StereoPipeline
    from stereo_lightning.tasks.cost_patches import CostVolumeBuilder, build_cost_patch_file

    known = set(inspect.signature(CostPatchDataModule).parameters)
    module_options = {key: value for key, value in options.items() if key in known}
    dataset_options = {**(dataset_options or {}), **{key: value for key, value in options.items() if key not in known}}
    module = CostPatchDataModule(dataset_class(dataset), root, matching, num_disp=num_disp, cost_patches=output,
                                 cache_dir=cache_dir, max_disp=max_disp, compression=compression,
                                 dataset_options=dataset_options, **module_options)
    pipeline = module.pipeline if module.pipeline is not None else StereoPipeline.preset(module.pipeline_preset)
    module.builder = builder = CostVolumeBuilder(matching, pipeline)
    compute = None if dtype == "float32" else getattr(torch, dtype)
    written = []
    for images, path, default_named in module.build_jobs(validation):
        written.append(build_cost_patch_file(
            builder.network, pipeline, images, path, max_disp=max_disp, crop_bottom=module.crop_bottom,
            compression=compression, dtype=compute, force=force, overwrite=default_named, accelerator=accelerator,
            devices=devices, num_nodes=num_nodes, strategy=strategy, num_workers=num_workers, progress=progress))
    if getattr(rank_zero_only, "rank", 0) == 0:
        for out in written:
            info = read_cost_patch_info(out)
            parts = out.parent.glob(f"{out.stem}.parts-{info['fingerprint'][:12]}/*.h5")
            size_mb = (os.path.getsize(out) + sum(p.stat().st_size for p in parts)) / 2**20
            print(f"{out}: {info['num_images']} images, {info['num_samples']} samples, D <= {info['num_disp']}, "
                  f"{size_mb:.1f} MiB")
    return str(written[0])


if __name__ == "__main__":  # pragma: no cover
    from jsonargparse import CLI

    CLI(build_cost_patches, as_positional=False)
