"""Inputs shared by the post-processing kernel tests: shifted textures, AD volumes, shapes and backends."""

from __future__ import annotations

import pytest
import torch

from stereo_lightning.postprocess import native

NATIVE = pytest.mark.skipif(not native.available(),
                            reason=f"native CPU kernels unavailable: {native.unavailable_reason()}")
#: Both implementations are checked against the same plain-loop reference.
BACKENDS = ["torch", pytest.param("native", marks=NATIVE)]

#: Small ``(B, D, H, W)`` volume shapes for the kernel-vs-reference tests.
SHAPES = [(1, 5, 6, 7), (2, 6, 7, 9), (1, 8, 9, 11), (2, 7, 8, 10)]


def shifted_pair(height: int, width: int, d0: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Random texture with ``L(x) = R(x - d0)``; rows are permutations, so no two pixels of a row are equal."""
    g = torch.Generator().manual_seed(seed)
    levels = torch.arange(width + d0, dtype=torch.float32) / (width + d0 - 1)
    texture = torch.stack([levels[torch.randperm(width + d0, generator=g)] for _ in range(height)])
    return texture[:, :width].unsqueeze(0), texture[:, d0 : d0 + width].unsqueeze(0)


def ad_volume(left: torch.Tensor, right: torch.Tensor, num_disp: int, direction: int) -> torch.Tensor:
    """Absolute-difference volume ``(1, D, H, W)``; entries whose match is outside the image cost 1."""
    _, height, width = left.shape
    cost = torch.ones(1, num_disp, height, width)
    for d in range(num_disp):
        if direction < 0:
            cost[0, d, :, d:] = (left[0, :, d:] - right[0, :, : width - d]).abs()
        else:
            cost[0, d, :, : width - d] = (right[0, :, : width - d] - left[0, :, d:]).abs()
    return cost
