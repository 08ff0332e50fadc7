"""Build cost-patch files through Lightning's predict loop, so that several devices or nodes split the images.

:class:`CostVolumeExportTask` is a :class:`~lightning.pytorch.LightningModule` whose ``predict_step`` computes
the post-SGM left volume of one image (:func:`~stereo_lightning.data.cost_patches.aggregated_left_cost`) and
writes that image's shard file. Under DDP, Lightning's predict loop gives every rank its own images (an
unrepeated distributed sampler), so each rank writes its own shards; after a barrier rank 0 joins them into the
final file with HDF5 virtual datasets (:func:`~stereo_lightning.data.cost_patches.join_shards`).

:func:`build_cost_patch_file` is the entry point: fingerprint check, resumption (only images without a
complete shard are computed), predict, join. Call it in every process of a DDP run (as a script launched by
Lightning, or by ``torchrun``): all ranks return the path once the final file exists.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from torch.utils.data import DataLoader, Dataset

from stereo_lightning.callbacks.stop_on_signal import StopOnSignal
from stereo_lightning.data.cost_patches import (
    COST_PATCH_HINT,
    aggregated_left_cost,
    cost_patch_file_status,
    cost_patch_file_summary,
    cost_patch_fingerprint,
    image_samples,
    image_shard,
    join_shards,
    pipeline_description,
    shard_dir,
    shard_path,
    shard_status,
    source_summary,
)
from stereo_lightning.data.patch_builder import existing_file_error, needs_overwrite, remove_stale_temporaries
from stereo_lightning.data.transforms import BottomCrop
from stereo_lightning.models.loading import PRETRAINED_NAMES, build_network
from stereo_lightning.models.matching.base import MatchingNetwork
from stereo_lightning.postprocess.pipeline import StereoPipeline

__all__ = ["CostVolumeExportTask", "PendingImages", "build_cost_patch_file", "load_matching_network"]


def load_matching_network(
    source: str | os.PathLike[str] | MatchingNetwork, network: MatchingNetwork | None = None
) -> MatchingNetwork:
    """A matching network from a checkpoint path or a pretrained name (``mccnn_fast_mb``, ``mccnn_acrt_mb``).

    This is the one place that turns a matching-cost source into a network; it defers to
    :class:`~stereo_lightning.tasks.pipeline.PipelineTask`, which knows the checkpoint formats.

    Args:
        source: a :class:`~stereo_lightning.tasks.MatchingCostTask` checkpoint, a pretrained name, or a network
            instance (returned as is).
        network: an architecture to load the weights into, for checkpoints that do not record theirs (``None``:
            built from the checkpoint's own configuration).

    Returns:
        The network in eval mode.

    Raises:
        FileNotFoundError: ``source`` is neither a pretrained name nor an existing file.
    """
    if isinstance(source, MatchingNetwork):
        if network is not None:
            raise ValueError("matching_network: give an architecture only with a checkpoint path or pretrained name")
        return source
    name = str(source)
    if name in PRETRAINED_NAMES:
        return build_network(network, None, name, None, owner="matching").eval()  # type: ignore[arg-type]
    if not Path(name).is_file():
        raise FileNotFoundError(f"matching: {name!r} is neither a pretrained name {PRETRAINED_NAMES} nor a file")
    return build_network(network, name, None, None, owner="matching").eval()


class PendingImages(Dataset[Any]):
    """The images of ``dataset`` still to compute, as ``(index, sample)`` items.

    Args:
        dataset: map-style dataset of :class:`~stereo_lightning.types.StereoSample` dicts.
        indices: image indices to yield.
    """

    def __init__(self, dataset: Dataset[Any], indices: list[int]) -> None:
        self.dataset = dataset
        self.indices = [int(i) for i in indices]

    def __len__(self) -> int:
        """Number of pending images."""
        return len(self.indices)

    def __getitem__(self, i: int) -> tuple[int, Any]:
        """``(image index, sample)``."""
        k = self.indices[i]
        return k, self.dataset[k]


def _single(batch: list[Any]) -> Any:
    """Collate of batch size 1: images differ in size, so nothing is stacked."""
    return batch[0]


class CostVolumeExportTask(pl.LightningModule):
    """Predict-only module: one image per step -> its cost-patch shard file.

    Args:
        network: the matching network.
        pipeline: supplies CBCA + SGM + CBCA.
        parts: directory of the shard files.
        fingerprint: the build's fingerprint (stored in every shard).
        max_disp: disparities per volume (``None``: each sample's ``max_disp``).
        crop_bottom: keep the bottom rows of every image (``None``: whole images).
        compression: ``"lzf"``, ``"gzip"`` or ``None``.
        dtype: compute dtype of the network (``None``: float32).
    """

    def __init__(
        self,
        network: MatchingNetwork,
        pipeline: StereoPipeline,
        parts: str | os.PathLike[str],
        fingerprint: str,
        *,
        max_disp: int | None = None,
        crop_bottom: int | None = None,
        compression: str | None = "lzf",
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        self.network = network
        self.pipeline = pipeline
        self.parts = Path(parts)
        self.fingerprint = fingerprint
        self.max_disp = max_disp
        self.crop_bottom = crop_bottom
        self.compression = compression
        self.compute_dtype = dtype

    def predict_step(self, batch: tuple[int, Any], batch_idx: int, dataloader_idx: int = 0) -> dict[str, Any]:
        """Compute and write the shard of one image; returns ``{"index", "samples", "seconds"}``."""
        k, sample = batch
        start = time.perf_counter()
        what = f"image {k} ({sample.get('id', '?')!r})" if isinstance(sample, dict) else f"image {k}"
        if not isinstance(sample, dict) or "left" not in sample or "right" not in sample:
            raise ValueError(f"{what}: expected a StereoSample dict with 'left' and 'right'")
        sample = BottomCrop(self.crop_bottom)({**sample, "left": torch.as_tensor(sample["left"]),
                                               "right": torch.as_tensor(sample["right"])})
        left, right = sample["left"], sample["right"]
        num_disp = int(self.max_disp if self.max_disp is not None else sample.get("max_disp", 0))
        if num_disp < 1:
            raise ValueError(f"{what}: no max_disp in the sample and none given")
        samples, dropped = image_samples(sample, num_disp, k, what)
        volume = aggregated_left_cost(self.network, self.pipeline, left, right, num_disp, dtype=self.compute_dtype)
        image_shard(shard_path(self.parts, k), volume.cpu().numpy(), samples, fingerprint=self.fingerprint,
                    index=k, scene_id=str(sample.get("id", k)), num_dropped=dropped, compression=self.compression,
                    rank=self.global_rank)
        return {"index": k, "samples": int(samples.shape[0]), "seconds": time.perf_counter() - start}


def build_cost_patch_file(
    matching: str | os.PathLike[str] | MatchingNetwork,
    pipeline: StereoPipeline,
    dataset: Dataset[Any],
    path: str | os.PathLike[str],
    *,
    max_disp: int | None = None,
    crop_bottom: int | None = None,
    compression: str | None = "lzf",
    dtype: torch.dtype | None = None,
    force: bool = False,
    overwrite: bool = False,
    accelerator: str = "auto",
    devices: int | str = 1,
    num_nodes: int = 1,
    strategy: str = "auto",
    num_workers: int = 0,
    progress: bool = True,
) -> Path:
    """Write (or reuse, or finish) the cost-patch file of ``dataset``; see :mod:`stereo_lightning.data.cost_patches`.

    Args:
        matching: checkpoint path, pretrained name or network (:func:`load_matching_network`).
        pipeline: the preset whose CBCA + SGM + CBCA are applied.
        dataset: map-style dataset of :class:`~stereo_lightning.types.StereoSample` dicts with ground truth.
        path: the final ``.h5`` file.
        max_disp: disparities per volume (``None``: each sample's own ``max_disp``).
        crop_bottom: keep the bottom rows of every image (KITTI: 350); ``None`` or 0: whole images.
        compression: ``"lzf"`` (default, measured fastest to read), ``"gzip"`` or ``None``.
        dtype: network compute dtype (e.g. ``torch.bfloat16``); volumes are aggregated in float32.
        force: rebuild even when a current file exists (every shard is recomputed); implies ``overwrite``.
        overwrite: replace a complete file of another build, or a file that is not a cost-patch file (the data
            modules pass it for their default cache paths); without it such a file is an error, raised on every
            rank before any image is computed.
        accelerator: Lightning accelerator of the predict run.
        devices: devices per node; with several, use ``strategy="ddp"``.
        num_nodes: nodes.
        strategy: Lightning strategy.
        num_workers: data-loader workers (reading and decoding images).
        progress: show Lightning's progress bar.

    Returns:
        ``path`` as a :class:`~pathlib.Path`, on every rank, once the final file exists.

    Raises:
        ExistingFileError: ``path`` holds another build's file or not a cost-patch file, and neither ``force``
            nor ``overwrite`` is set.
    """
    out = Path(path)
    if out.suffix == "":
        raise ValueError(f"path: expected a file name with a suffix such as .h5, got {str(out)!r}")
    if compression not in ("lzf", "gzip", None):
        raise ValueError(f"compression: expected 'lzf', 'gzip' or None, got {compression!r}")
    if max_disp is not None and int(max_disp) < 1:
        raise ValueError(f"max_disp: expected a positive integer or None, got {max_disp}")
    crop = None if not crop_bottom else int(crop_bottom)
    network = load_matching_network(matching)
    fingerprint, source = cost_patch_fingerprint(network, pipeline, dataset, max_disp=max_disp, crop_bottom=crop)
    status = cost_patch_file_status(out, fingerprint)
    if not force and status == "current":
        return out
    num_images = len(dataset)  # type: ignore[arg-type]
    if not (force or overwrite) and needs_overwrite(out, status):
        raise existing_file_error(out, "cost-patch file", status, cost_patch_file_summary(out),
                                  source_summary(source, num_images, fingerprint), COST_PATCH_HINT)
    parts = shard_dir(out, fingerprint)
    if num_images == 0:
        raise ValueError(f"dataset: {type(dataset).__name__} is empty; nothing to build {out} from")
    trainer = pl.Trainer(accelerator=accelerator, devices=devices, num_nodes=num_nodes, strategy=strategy,
                         logger=False, enable_checkpointing=False, enable_progress_bar=progress,
                         enable_model_summary=False, inference_mode=True, callbacks=[StopOnSignal(
                             unit="image", kept=f"the shards of the images done are complete in {parts}",
                             resume="rerun the same command to go on from them")])
    parts.mkdir(parents=True, exist_ok=True)
    if trainer.global_rank == 0:  # shards and final files of builds that were killed
        remove_stale_temporaries(parts)
        remove_stale_temporaries(out.parent, out.stem)
    # Every rank decides the same pending list (the shards are on a shared file system); with ``force`` every
    # image is recomputed and its shard replaced atomically, so no rank can see a half-deleted directory.
    pending = list(range(num_images)) if force else [
        k for k in range(num_images) if not shard_status(shard_path(parts, k), fingerprint, k)]
    if pending:
        task = CostVolumeExportTask(network, pipeline, parts, fingerprint, max_disp=max_disp, crop_bottom=crop,
                                    compression=compression, dtype=dtype)
        loader = DataLoader(PendingImages(dataset, pending), batch_size=1, shuffle=False, num_workers=num_workers,
                            collate_fn=_single)
        trainer.predict(task, loader, return_predictions=False)
    # After predict the process group (if any) is up: wait for every rank's shards before joining.
    trainer.strategy.barrier("cost_patches_join")
    if trainer.is_global_zero:
        join_shards(out, num_images, fingerprint, source, pipeline_description(pipeline))
        for old in out.parent.glob(f"{out.stem}.parts-*"):  # shards of earlier builds of this file
            if old.is_dir() and old != parts:
                shutil.rmtree(old, ignore_errors=True)
    trainer.strategy.barrier("cost_patches_done")
    return out
