"""Build cost-patch files (:mod:`stereo_lightning.data.cost_patches`): run a matching network and the pipeline.

Two ways, the same files: :class:`CostVolumeBuilder` (what :class:`~stereo_lightning.data.CostPatchDataModule`
calls in ``prepare_data``) computes the images in a plain inference loop on one device;
:func:`build_cost_patch_file` (the ``build-cost-patches`` command) runs Lightning's predict loop, so that several
devices or nodes split the images. :func:`attach_builder` gives a data module configured with only
``matching`` / ``pipeline`` (``--data.matching``, ``--data.pipeline``) its builder; the command line calls it
after instantiating the classes.

**Atomicity and resumption.** Each image's shard is written to a temporary name, synced and renamed, so a shard
that exists is complete; a killed build resumes from the shards already there (same fingerprint). An HDF5 file
that is open for writing when its process dies is not guaranteed to be readable, which is why the unit of work is
one file per image rather than one growing file per rank. A complete file of another build (other network,
pipeline, images or options) or a file that is not a cost-patch file is only replaced when the build is told to
(``overwrite``: the data module's default cache path, ``--force``, ``--data.force_rebuild``); otherwise the build
stops before any work with an :class:`~stereo_lightning.data.storage.ExistingFileError` that describes both.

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
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, NamedTuple

import h5py
import lightning.pytorch as pl
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm
from typing_extensions import override

from stereo_lightning.callbacks.stop_on_signal import StopOnSignal
from stereo_lightning.checks import check_choice, check_optional_int
from stereo_lightning.data.cost_patches import (
    CHUNKS,
    COMPRESSIONS,
    COST_PATCH_HINT,
    FORMAT_VERSION,
    cost_patch_file_status,
    cost_patch_file_summary,
    cost_patch_fingerprint,
    damaged_shards,
    join_shards,
    pipeline_description,
    shard_dir,
    shard_path,
    shard_status,
    source_summary,
)
from stereo_lightning.data.datamodules.cost_patches import CostPatchDataModule
from stereo_lightning.data.datasets.base import dataset_length
from stereo_lightning.data.mirrored import MIRRORED_KEY
from stereo_lightning.data.patch_builder import training_positions
from stereo_lightning.data.storage import (
    existing_file_error,
    needs_overwrite,
    remove_stale_temporaries,
)
from stereo_lightning.data.transforms import BottomCrop
from stereo_lightning.errors import InputError
from stereo_lightning.files import FileLock, atomic_path, check_free_space, reported_write_errors
from stereo_lightning.models.loading import load_matching_network
from stereo_lightning.models.matching.base import MatchingNetwork
from stereo_lightning.postprocess.pipeline import StereoPipeline
from stereo_lightning.postprocess.runner import network_input
from stereo_lightning.signals import check_stop

__all__ = [
    "CostVolumeBuilder",
    "CostVolumeExportTask",
    "PendingImages",
    "aggregated_cost",
    "aggregated_left_cost",
    "attach_builder",
    "build_cost_patch_file",
    "image_samples",
    "image_shard",
]


def check_image(image: Tensor, what: str) -> Tensor:
    """``image`` as a float ``(C, H, W)`` tensor with one or three channels, or a ``ValueError`` naming it."""
    x = torch.as_tensor(image).float()
    if x.dim() != 3 or x.shape[0] not in (1, 3):
        raise ValueError(f"{what}: expected a (C, H, W) image with C in (1, 3), got shape {tuple(x.shape)}")
    return x


def aggregated_cost(
    network: MatchingNetwork,
    pipeline: StereoPipeline,
    left: Tensor,
    right: Tensor,
    max_disp: int,
    *,
    dtype: torch.dtype | None = None,
    view: Literal["left", "mirrored_right"] = "left",
) -> Tensor:
    """One view's volume after the pipeline's CBCA + SGM + CBCA, in stored form ``1 - tanh(C)``.

    ``view="left"`` (:func:`aggregated_left_cost` is this function with the default) aggregates the left volume;
    ``"mirrored_right"`` the right-referenced volume (``direction = +1``, as the pipeline does for the right view),
    flipped along x: the left-referenced volume of the mirrored pair (:mod:`stereo_lightning.data.mirrored`), what
    ``right_selector: gdn_mirrored`` selects on.

    Args:
        network: matching network (its device is used).
        pipeline: supplies the aggregation steps (:meth:`~stereo_lightning.postprocess.pipeline.StereoPipeline.select`).
        left: ``(C, H, W)`` left image in ``[0, 1]`` (of the original, unflipped pair).
        right: the right image.
        max_disp: ``D``.
        dtype: compute dtype of the network (``None``: its parameters').
        view: ``"left"`` or ``"mirrored_right"``.

    Returns:
        ``(H, W, D)`` float16 tensor on the network's device.
    """
    check_choice(view, ("left", "mirrored_right"), "view", "aggregated_cost")
    with torch.inference_mode():
        lt = network_input(network, check_image(left, "left")[None])
        rt = network_input(network, check_image(right, "right")[None])
        if lt.shape != rt.shape:
            raise ValueError(f"left {tuple(lt.shape)} and right {tuple(rt.shape)} images differ in shape")
        cost_left, cost_right = network.cost_volume(lt, rt, int(max_disp), dtype=dtype)
        volumes = [cost_left, cost_right]
        del cost_left, cost_right
        direction = -1 if view == "left" else 1
        cost = volumes[0 if view == "left" else 1]
        volumes.clear()  # only the chosen volume is kept; the other one is freed before aggregating
        post = pipeline.select(cost, direction, lt, rt)[0]
        del cost
        post = post[0].tanh_().neg_().add_(1.0)  # (D, H, W), in place: no second float32 volume
        if view == "mirrored_right":
            post = post.flip(-1)
        return post.to(torch.float16).permute(1, 2, 0).contiguous()


#: The left view's stored volume: :func:`aggregated_cost` with ``view="left"``.
aggregated_left_cost = aggregated_cost


def image_samples(sample: Mapping[str, Any], num_disp: int, image_index: int, what: str) -> tuple[np.ndarray, int]:
    """Training samples of one image: the matching network's patch-training positions (Shaked & Wolf, §4.1).

    :func:`~stereo_lightning.data.patch_builder.training_positions` on ``nonocc`` (``valid`` if absent), then
    only ``d <= num_disp - 1`` (a GDN class must exist for the target).

    Returns:
        ``((n, 4) float32 [k, row, col, d], number of pixels dropped for d > num_disp - 1)``.
    """
    if "disp" not in sample:
        raise ValueError(f"{what}: sample has no 'disp' ground truth; cost patches need disparities")
    disp = torch.as_tensor(sample["disp"]).float()
    mask = sample.get("nonocc", sample.get("valid"))
    mask_t = None if mask is None else torch.as_tensor(mask).bool()
    pos = training_positions(disp, mask_t, image_index=image_index).numpy()
    keep = pos[:, 3] <= num_disp - 1
    return np.ascontiguousarray(pos[keep]), int((~keep).sum())


def image_shard(
    path: Path,
    volume: np.ndarray,
    samples: np.ndarray,
    *,
    fingerprint: str,
    index: int,
    scene_id: str,
    num_dropped: int = 0,
    compression: str | None = "lzf",
    rank: int = 0,
    remaining: int = 1,
) -> None:
    """Write the shard of one image atomically (temporary file, fsync, rename), if the disk has room.

    The free space is checked first against this shard's size (uncompressed: compression only makes it smaller)
    times ``remaining``: the first shard of a build checks the estimate of the whole build, the images still to
    compute taken to be the size of this one.

    Args:
        path: the shard file.
        volume: ``(H, W, D)`` float16 ``1 - tanh(C)``.
        samples: ``(n, 4)`` float32 rows ``[index, row, col, d]``.
        fingerprint: the build's fingerprint.
        index: image index ``k``.
        scene_id: the sample's id.
        num_dropped: ground-truth pixels left out for ``d > D - 1``.
        compression: ``"lzf"``, ``"gzip"`` or ``None``.
        rank: global rank of the writing process (stored for bookkeeping).
        remaining: the shards this one stands for in the free-space check (itself included).

    Raises:
        WriteError: not enough free space for ``remaining`` such shards (nothing is written), or the write failed
            (the temporary is removed); an :class:`~stereo_lightning.errors.InputError`.
    """
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression: expected 'lzf', 'gzip' or None, got {compression!r}")
    if volume.ndim != 3 or volume.dtype != np.float16:
        raise ValueError(f"volume: expected an (H, W, D) float16 array, got {volume.dtype} {volume.shape}")
    h, w, d = volume.shape
    needed = (volume.nbytes + samples.nbytes) * max(1, int(remaining))
    check_free_space(path.parent, needed, what=f"cost patches ({max(1, int(remaining))} images)")
    with reported_write_errors(path, what="cost patches"), atomic_path(path, suffix=".h5") as tmp:
        with h5py.File(tmp, "w") as f:  # tmp is renamed over path when the block ends; removed on failure
            f.create_dataset("volume", data=volume, chunks=(min(CHUNKS[0], h), min(CHUNKS[1], w), d),
                             compression=compression)
            f.create_dataset("samples", data=np.asarray(samples, np.float32).reshape(-1, 4))
            f.attrs.update({"fingerprint": fingerprint, "index": int(index), "id": str(scene_id),
                            "max_disp": int(d), "num_dropped": int(num_dropped), "format_version": FORMAT_VERSION,
                            "rank": int(rank)})
            f.flush()
            f.attrs["complete"] = True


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


def compute_image_shard(network: MatchingNetwork, pipeline: StereoPipeline, parts: Path, fingerprint: str, k: int,
                        sample: Any, *, max_disp: int | None, crop_bottom: int | None, compression: str | None,
                        dtype: torch.dtype | None, rank: int = 0, remaining: int = 1) -> dict[str, Any]:
    """Compute and write the shard of image ``k``; returns ``{"index", "samples", "seconds"}``.

    ``remaining``: the images of this process still to compute, this one included, for the free-space check of
    :func:`image_shard` (the first image of a build passes them all).
    """
    start = time.perf_counter()
    what = f"image {k} ({sample.get('id', '?')!r})" if isinstance(sample, dict) else f"image {k}"
    if not isinstance(sample, dict) or "left" not in sample or "right" not in sample:
        raise ValueError(f"{what}: expected a StereoSample dict with 'left' and 'right'")
    sample = BottomCrop(crop_bottom)({**sample, "left": torch.as_tensor(sample["left"]),
                                      "right": torch.as_tensor(sample["right"])})
    num_disp = int(max_disp if max_disp is not None else sample.get("max_disp", 0))
    if num_disp < 1:
        raise InputError(f"{what}: no max_disp in the sample and none given")
    samples, dropped = image_samples(sample, num_disp, k, what)
    if sample.get(MIRRORED_KEY, False):  # a mirrored pair: the flipped right volume of the original pair
        volume = aggregated_cost(network, pipeline, sample["right"].flip(-1), sample["left"].flip(-1), num_disp,
                                 dtype=dtype, view="mirrored_right")
    else:
        volume = aggregated_left_cost(network, pipeline, sample["left"], sample["right"], num_disp, dtype=dtype)
    image_shard(shard_path(parts, k), volume.cpu().numpy(), samples, fingerprint=fingerprint, index=k,
                scene_id=str(sample.get("id", k)), num_dropped=dropped, compression=compression, rank=rank,
                remaining=remaining)
    return {"index": k, "samples": int(samples.shape[0]), "seconds": time.perf_counter() - start}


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
        num_pending: the images still to compute over all ranks (the first shard of each rank checks the free
            space for its share of them).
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
        num_pending: int = 1,
    ) -> None:
        super().__init__()
        self.num_pending = int(num_pending)
        self.network = network
        self.pipeline = pipeline
        self.parts = Path(parts)
        self.fingerprint = fingerprint
        self.max_disp = max_disp
        self.crop_bottom = crop_bottom
        self.compression = compression
        self.compute_dtype = dtype

    @override
    def predict_step(self, batch: tuple[int, Any], batch_idx: int, dataloader_idx: int = 0) -> dict[str, Any]:
        """Compute and write the shard of one image; returns ``{"index", "samples", "seconds"}``."""
        k, sample = batch
        per_rank = -(-self.num_pending // max(1, self.trainer.world_size))  # the images of this rank
        return compute_image_shard(self.network, self.pipeline, self.parts, self.fingerprint, k, sample,
                                   max_disp=self.max_disp, crop_bottom=self.crop_bottom,
                                   compression=self.compression, dtype=self.compute_dtype, rank=self.global_rank,
                                   remaining=per_rank if batch_idx == 0 else 1)


class _Plan(NamedTuple):
    """What is left to do for one cost-patch file (:func:`_plan`)."""

    out: Path
    network: MatchingNetwork
    fingerprint: str
    source: dict[str, Any]
    parts: Path
    num_images: int
    done: bool
    #: Images whose shard of the joined file is damaged (their shards are recomputed).
    damaged: tuple[int, ...] = ()


def _plan(matching: str | os.PathLike[str] | MatchingNetwork, pipeline: StereoPipeline, dataset: Dataset[Any],
          path: str | os.PathLike[str], *, max_disp: int | None, crop_bottom: int | None, compression: str | None,
          force: bool, overwrite: bool) -> _Plan:
    """Check the arguments and the file in the way; ``done`` when a current file is there already."""
    out = Path(path)
    if out.suffix == "":
        raise InputError(f"path: expected a file name with a suffix such as .h5, got {str(out)!r}")
    check_choice(compression, COMPRESSIONS, "compression", "build_cost_patch_file")
    check_optional_int(max_disp, "max_disp", "build_cost_patch_file", 1)
    network = load_matching_network(matching, owner="--matching").eval()
    fingerprint, source = cost_patch_fingerprint(network, pipeline, dataset, max_disp=max_disp,
                                                 crop_bottom=crop_bottom)
    status = cost_patch_file_status(out, fingerprint)
    num_images = dataset_length(dataset)
    parts = shard_dir(out, fingerprint)
    if not force and status == "current":
        return _Plan(out, network, fingerprint, source, parts, num_images, True)
    damaged = damaged_shards(out) if status == "damaged" else {}
    if damaged and not (force or overwrite):
        raise InputError(f"cost-patch file {out} is damaged: {next(iter(damaged.values()))}"
                         f"{f' (and {len(damaged) - 1} more)' if len(damaged) > 1 else ''}; rebuild it with "
                         "--data.force_rebuild true or build-cost-patches --force, or delete it")
    if not (force or overwrite) and needs_overwrite(out, status):
        raise existing_file_error(out, "cost-patch file", status, cost_patch_file_summary(out),
                                  source_summary(source, num_images, fingerprint), COST_PATCH_HINT)
    if num_images == 0:
        raise InputError(f"dataset: {type(dataset).__name__} is empty; nothing to build {out} from")
    return _Plan(out, network, fingerprint, source, parts, num_images, False, tuple(damaged))


def _start(plan: _Plan, force: bool, rank_zero: bool) -> list[int]:
    """Create the shard folder, remove killed builds' temporaries (rank 0) and list the images still to compute.

    The damaged shards of the joined file (:attr:`_Plan.damaged`) are deleted first. Every rank decides the same
    pending list (the shards are on a shared file system); with ``force`` every image
    is recomputed and its shard replaced atomically, so no rank can see a half-deleted directory.
    """
    with reported_write_errors(plan.parts, what="cost patches"):
        plan.parts.mkdir(parents=True, exist_ok=True)
    if rank_zero:
        remove_stale_temporaries(plan.parts)
        remove_stale_temporaries(plan.out.parent, plan.out.stem)
        for k in plan.damaged:  # a damaged shard of a default-path file: computed again
            shard_path(plan.parts, k).unlink(missing_ok=True)
    return list(range(plan.num_images)) if force else [
        k for k in range(plan.num_images) if not shard_status(shard_path(plan.parts, k), plan.fingerprint, k)]


def _lock(plan: _Plan) -> FileLock:
    """The lock of the file being built (taken on rank 0; the other ranks work for it)."""
    return FileLock(plan.out, what="cost patches")


def _finish(plan: _Plan, pipeline: StereoPipeline) -> None:
    """Join the shards into the final file and drop the shards of earlier builds of it (rank 0)."""
    join_shards(plan.out, plan.num_images, plan.fingerprint, plan.source, pipeline_description(pipeline))
    for old in plan.out.parent.glob(f"{plan.out.stem}.parts-*"):
        if old.is_dir() and old != plan.parts:
            shutil.rmtree(old, ignore_errors=True)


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
    """Write (or reuse, or finish) the cost-patch file of ``dataset`` through Lightning's predict loop.

    Args:
        matching: checkpoint path, pretrained name or network
            (:func:`~stereo_lightning.models.loading.load_matching_network`).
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
    crop = None if not crop_bottom else int(crop_bottom)
    plan = _plan(matching, pipeline, dataset, path, max_disp=max_disp, crop_bottom=crop, compression=compression,
                 force=force, overwrite=overwrite)
    if plan.done:
        return plan.out
    trainer = pl.Trainer(accelerator=accelerator, devices=devices, num_nodes=num_nodes, strategy=strategy,
                         logger=False, enable_checkpointing=False, enable_progress_bar=progress,
                         enable_model_summary=False, inference_mode=True, callbacks=[StopOnSignal(
                             unit="image", kept=f"the shards of the images done are complete in {plan.parts}",
                             resume="rerun the same command to go on from them")])
    with _lock(plan):
        pending = _start(plan, force, trainer.global_rank == 0)
        if pending:
            task = CostVolumeExportTask(plan.network, pipeline, plan.parts, plan.fingerprint, max_disp=max_disp,
                                        crop_bottom=crop, compression=compression, dtype=dtype,
                                        num_pending=len(pending))
            loader = DataLoader(PendingImages(dataset, pending), batch_size=1, shuffle=False,
                                num_workers=num_workers, collate_fn=_single)
            trainer.predict(task, loader, return_predictions=False)
        # After predict the process group (if any) is up: wait for every rank's shards before joining.
        trainer.strategy.barrier("cost_patches_join")
        if trainer.is_global_zero:
            _finish(plan, pipeline)
        trainer.strategy.barrier("cost_patches_done")
    return plan.out


def _device(accelerator: str) -> torch.device:
    """The one device of a plain build: the first GPU for ``auto`` / ``gpu`` / ``cuda`` when there is one."""
    if accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available():
        return torch.device("cuda", 0)
    if accelerator in ("gpu", "cuda"):
        raise InputError(f"build_accelerator: {accelerator!r} asked for but no CUDA device is available")
    return torch.device("cpu")


class CostVolumeBuilder:
    """The :class:`~stereo_lightning.data.cost_patches.CostPatchBuilder` of a matching network and a pipeline.

    :meth:`build` computes the images one after the other on one device (a plain inference loop, no ``Trainer``:
    the data module calls it from ``prepare_data`` inside a running one); ``build-cost-patches`` uses
    :func:`build_cost_patch_file` for several devices. Both write the same files.

    Args:
        matching: a checkpoint path, a pretrained name (``mccnn_fast_mb``) or a network.
        pipeline: the post-processing whose CBCA + SGM + CBCA produce the volumes.
        matching_network: the architecture for a checkpoint that does not record its own.
        accelerator: ``auto`` (the first GPU when there is one), ``cpu``, ``gpu`` / ``cuda``.
        dtype: compute dtype of the network (``None``: float32).
    """

    def __init__(self, matching: str | os.PathLike[str] | MatchingNetwork, pipeline: StereoPipeline,
                 matching_network: MatchingNetwork | None = None, accelerator: str = "auto",
                 dtype: torch.dtype | None = None) -> None:
        if not isinstance(pipeline, StereoPipeline):
            raise TypeError(f"pipeline: expected a StereoPipeline, got {type(pipeline).__name__}")
        self.matching, self.pipeline, self.matching_network = matching, pipeline, matching_network
        self.accelerator, self.dtype = accelerator, dtype
        self._network: MatchingNetwork | None = None

    @property
    def network(self) -> MatchingNetwork:
        """The matching network (loaded on first use)."""
        if self._network is None:
            self._network = load_matching_network(self.matching, network=self.matching_network,
                                                  owner="--data.matching").eval()
        return self._network

    def fingerprint(self, images: Dataset[Any], *, max_disp: int | None, crop_bottom: int | None) -> str:
        """The fingerprint of the file of ``images``."""
        crop = None if not crop_bottom else int(crop_bottom)
        return cost_patch_fingerprint(self.network, self.pipeline, images, max_disp=max_disp, crop_bottom=crop)[0]

    def build(self, images: Dataset[Any], path: Path, *, max_disp: int | None, crop_bottom: int | None,
              compression: str | None, force: bool, overwrite: bool, progress: bool) -> Path:
        """Write (or reuse, or finish) the file of ``images`` at ``path`` in this process, on one device."""
        crop = None if not crop_bottom else int(crop_bottom)
        plan = _plan(self.network, self.pipeline, images, path, max_disp=max_disp, crop_bottom=crop,
                     compression=compression, force=force, overwrite=overwrite)
        if plan.done:
            return plan.out
        with _lock(plan):
            return self._build(plan, images, max_disp=max_disp, crop=crop, compression=compression, force=force,
                               progress=progress)

    def _build(self, plan: _Plan, images: Dataset[Any], *, max_disp: int | None, crop: int | None,
               compression: str | None, force: bool, progress: bool) -> Path:
        pending = _start(plan, force, rank_zero=True)
        device = _device(self.accelerator)
        network, pipeline = self.network, self.pipeline
        was_training, network_device = network.training, next(network.parameters(), torch.empty(0)).device
        network.eval().to(device)
        pipeline.to(device)
        try:
            for done, k in enumerate(tqdm(pending, desc=f"cost patches {plan.out.name}", unit="image",
                                          disable=not progress)):
                check_stop(f"after {done} of {len(pending)} images; the shards of the images done are complete in "
                           f"{plan.parts}; rerun the same command to go on from them")
                sample = images[k]
                if isinstance(sample, dict):
                    sample = {key: value.to(device) if isinstance(value, Tensor) else value
                              for key, value in sample.items()}
                compute_image_shard(network, pipeline, plan.parts, plan.fingerprint, k, sample, max_disp=max_disp,
                                    crop_bottom=crop, compression=compression, dtype=self.dtype,
                                    remaining=len(pending) if done == 0 else 1)
        finally:
            network.train(was_training).to(network_device)
        _finish(plan, pipeline)
        return plan.out


def attach_builder(datamodule: object) -> None:
    """Give a :class:`~stereo_lightning.data.CostPatchDataModule` without a builder the one of its ``matching``.

    The data layer does not run networks: a data module configured with ``matching`` (a checkpoint or a pretrained
    name) and ``pipeline`` gets its :class:`CostVolumeBuilder` here (the command line calls this after
    instantiating the classes). Other data modules, and cost-patch modules that have a builder, are left alone.
    """
    if isinstance(datamodule, CostPatchDataModule) and datamodule.builder is None:
        if datamodule.matching is None:
            raise InputError(f"{type(datamodule).__name__}: matching is required (a MatchingCostTask checkpoint or "
                             "a pretrained name such as mccnn_fast_mb; --data.matching)")
        pipeline = datamodule.pipeline
        if pipeline is None:
            pipeline = StereoPipeline.preset(datamodule.pipeline_preset)
        datamodule.builder = CostVolumeBuilder(datamodule.matching, pipeline, accelerator=datamodule.build_accelerator)
