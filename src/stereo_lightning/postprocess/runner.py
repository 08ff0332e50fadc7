"""The network side of :meth:`~stereo_lightning.postprocess.pipeline.StereoPipeline.run_network`.

:func:`network_input` converts an image to the network's channel count, device and normalisation (the MC-CNN
preprocessing); :func:`network_memory_estimate` sizes a pair for the memory budget checked before any volume is
allocated.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from stereo_lightning.data.transforms import normalize_image, to_channels
from stereo_lightning.errors import InputError
from stereo_lightning.postprocess.cost_volume import CPU_STEP_BYTES, DEVICE_STEP_BYTES
from stereo_lightning.postprocess.memory import estimate_pipeline_memory

if TYPE_CHECKING:
    from stereo_lightning.models.matching.base import MatchingNetwork

__all__ = ["network_input", "network_memory_estimate"]

_FN = "StereoPipeline.run_network"


def network_memory_estimate(network: MatchingNetwork, height: int, width: int, max_disp: int, *, batch: int = 1,
                            dtype: torch.dtype | None = None, left_right_check: bool = True,
                            one_volume: str | None = None) -> int:
    """:func:`~stereo_lightning.postprocess.memory.estimate_pipeline_memory` for ``network``'s size and dtype.

    Args:
        network: the matching-cost network.
        height: image rows.
        width: image columns.
        max_disp: ``D``.
        batch: pairs per batch.
        dtype: the network's compute dtype (default: that of its parameters).
        left_right_check: whether the right view is processed too.
        one_volume: the storage dtype name of the one-volume chain, or ``None`` for the two-volume chain.

    Returns:
        The estimate in bytes.
    """
    param = next(network.parameters())
    work_bytes = torch.empty((), dtype=dtype or param.dtype).element_size()
    chunk_bytes = 0
    if network.has_decision:
        chunk_bytes = CPU_STEP_BYTES if param.device.type == "cpu" else DEVICE_STEP_BYTES
    return estimate_pipeline_memory(height, width, max_disp, batch=batch, left_right_check=left_right_check,
                                    num_features=network.num_features, work_bytes=work_bytes,
                                    decision_chunk_bytes=chunk_bytes, one_volume=one_volume)


def network_input(network: MatchingNetwork, image: Tensor) -> Tensor:
    """A ``(B, C, H, W)`` image in ``[0, 1]`` as the network sees it: its channel count, its device, normalised.

    Colour becomes BT.601 gray for a one-channel network and gray is repeated for a colour one
    (:func:`~stereo_lightning.data.transforms.to_channels`).

    Raises:
        ValueError: an image with neither 1 nor 3 channels.
    """
    x = image.to(next(network.parameters()).device)
    if x.shape[1] not in (1, 3):
        raise InputError(f"{_FN}: images have {x.shape[1]} channels, the network expects {network.in_channels}")
    return normalize_image(to_channels(x, network.in_channels))
