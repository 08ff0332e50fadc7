"""Images in, disparity out: a matching-cost network followed by a :class:`~.pipeline.StereoPipeline`.

:func:`run_network` converts the images to the network's channel count, normalises them image by image (the MC-CNN
preprocessing), checks the memory budget before any volume is allocated, computes both cost volumes and runs the
post-processing chain, timing every stage.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any, Literal

import torch
from torch import Tensor

from stereo_lightning.checks import check_max_disp
from stereo_lightning.data.transforms import normalize_image, to_gray
from stereo_lightning.postprocess.memory import available_memory, check_memory_budget, estimate_pipeline_memory
from stereo_lightning.postprocess.timing import StageCallback, StageClock

if TYPE_CHECKING:
    from stereo_lightning.models.matching.base import MatchingNetwork
    from stereo_lightning.postprocess.pipeline import StereoPipeline

__all__ = ["network_input", "network_memory_estimate", "run_network"]

_FN = "StereoPipeline.run_network"


def network_memory_estimate(network: MatchingNetwork, height: int, width: int, max_disp: int, *, batch: int = 1,
                            dtype: torch.dtype | None = None, left_right_check: bool = True) -> int:
    """:func:`~stereo_lightning.postprocess.memory.estimate_pipeline_memory` for ``network``'s size and dtype.

    Args:
        network: the matching-cost network.
        height: image rows.
        width: image columns.
        max_disp: ``D``.
        batch: pairs per batch.
        dtype: the network's compute dtype (default: that of its parameters).
        left_right_check: whether the right view is processed too.

    Returns:
        The estimate in bytes.
    """
    param = next(network.parameters())
    work_bytes = torch.empty((), dtype=dtype or param.dtype).element_size()
    chunk_bytes = 0
    if network.has_decision:
        chunk_bytes = 24 * 2**20 if param.device.type == "cpu" else 2**30
    return estimate_pipeline_memory(height, width, max_disp, batch=batch, left_right_check=left_right_check,
                                    num_features=network.num_features, work_bytes=work_bytes,
                                    decision_chunk_bytes=chunk_bytes)


def network_input(network: MatchingNetwork, image: Tensor) -> Tensor:
    """A ``(B, C, H, W)`` image in ``[0, 1]`` as the network sees it: its channel count, its device, normalised.

    Raises:
        ValueError: a colour image for a network with another channel count.
    """
    x = image.to(next(network.parameters()).device)
    if network.in_channels == 1:
        x = to_gray(x)
    elif x.shape[1] == 1:
        x = x.expand(-1, network.in_channels, -1, -1)
    elif x.shape[1] != network.in_channels:
        raise ValueError(f"{_FN}: images have {x.shape[1]} channels, the network expects {network.in_channels}")
    return normalize_image(x)


def run_network(
    pipeline: StereoPipeline,
    network: MatchingNetwork,
    left: Tensor,
    right: Tensor,
    max_disp: int,
    *,
    chunk: int | None = None,
    dtype: torch.dtype | None = None,
    memory_budget: int | Literal["auto"] | None = None,
    stage_callback: StageCallback | None = None,
) -> dict[str, Any]:
    """Convert, normalise, compute both volumes and run ``pipeline``'s chain.

    Args:
        pipeline: the post-processing chain.
        network: a matching-cost network (:class:`~stereo_lightning.models.matching.base.MatchingNetwork`).
        left: ``(B, C, H, W)`` (or ``(C, H, W)``) left image in ``[0, 1]``.
        right: the right image, same shape.
        max_disp: ``D``, exclusive disparity bound.
        chunk: disparities per decision-network step (accurate networks); ``None`` lets the network choose.
        dtype: the network's compute dtype (e.g. ``torch.bfloat16``); the volumes are float32.
        memory_budget: bytes the pair may use; ``"auto"`` takes the free memory of the network's device
            (:func:`~stereo_lightning.postprocess.memory.available_memory`); ``None`` skips the check.
        stage_callback: optional progress callback (see :data:`~stereo_lightning.postprocess.timing.StageCallback`).

    Returns:
        The dict of :meth:`StereoPipeline.forward` plus ``timings``: seconds per stage (``cost_volume`` first, see
        :data:`~stereo_lightning.postprocess.timing.STAGES`) and ``total``.

    Raises:
        MemoryBudgetError: before any volume is allocated, when the estimate exceeds the budget.
        ValueError: on mismatched images or a bad ``max_disp``.
    """
    if left.dim() == 3:
        left, right = left.unsqueeze(0), right.unsqueeze(0)
    if left.dim() != 4 or right.shape != left.shape:
        raise ValueError(
            f"{_FN}: left and right must be (B, C, H, W) images of the same shape, got "
            f"{tuple(left.shape)} and {tuple(right.shape)}"
        )
    check_max_disp(max_disp, _FN)
    device = next(network.parameters()).device
    batch, _, height, width = left.shape
    if memory_budget is not None:
        budget = available_memory(device) if memory_budget == "auto" else int(memory_budget)
        need = network_memory_estimate(network, height, width, max_disp, batch=batch, dtype=dtype,
                                       left_right_check=pipeline.needs_right_volume)
        check_memory_budget(need, budget, height=height, width=width, max_disp=max_disp, batch=batch,
                            both_views=pipeline.needs_right_volume, device=device)
    timings: dict[str, float] = {}
    clock = StageClock(device, stage_callback, timings)
    start = time.perf_counter()
    clock.begin("cost_volume")
    images = [network_input(network, image) for image in (left, right)]
    volumes: list[Tensor | None] = list(network.cost_volume(images[0], images[1], max_disp, chunk=chunk,
                                                            dtype=dtype))
    clock.end()
    with torch.inference_mode():
        out = pipeline.chain(volumes, images[0], images[1], max_disp, timings, stage_callback)
    if device.type == "cuda":
        torch.cuda.synchronize()
    timings["total"] = time.perf_counter() - start
    out["timings"] = timings
    return out
