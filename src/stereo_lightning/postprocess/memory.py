"""Memory estimate of the post-processing chain and the budget check made before any volume is allocated."""

from __future__ import annotations

import torch

from stereo_lightning.errors import InputError

__all__ = ["MemoryBudgetError", "available_memory", "check_memory_budget", "estimate_pipeline_memory"]

_OVERHEAD = 128 * 2**20
"""Allocator and library workspaces, which dominate the peak of small pairs."""


_STORAGE_BYTES = {"float32": 4, "float16": 2}
_REFINE_PIXEL_BYTES = 1024
"""Worst case of the refinement steps per pixel: the mismatch interpolation walks 16 directions per mismatch."""


class MemoryBudgetError(InputError, MemoryError):
    """A stereo pair needs more memory than the configured budget (raised before anything large is allocated).

    An error of the input (the image size, ``max_disp``, the budget option): the message names the remedies.
    """


def estimate_pipeline_memory(
    height: int,
    width: int,
    max_disp: int,
    *,
    batch: int = 1,
    left_right_check: bool = True,
    num_features: int = 112,
    work_bytes: int = 4,
    decision_chunk_bytes: int = 0,
    one_volume: str | None = None,
    threads: int | None = None,
) -> int:
    """Peak memory estimate, in bytes, of :meth:`.StereoPipeline.run_network` on one batch.

    The chain holds the two float32 volumes of the network, the volume of the stage being computed and the two
    working volumes of SGM (its transposed copy and its output), so the peak is about ``5 V`` with
    ``V = B·D·H·W·4`` (``4 V`` when only the left view is processed, since the right raw volume is released
    first), plus the two descriptor maps, one step of the decision network and a fixed 128 MiB for allocator and
    library workspaces. Measured peaks stay below this estimate (``docs/pipeline.md``).

    The one-volume chain (``one_volume`` = the storage dtype, see
    :mod:`~stereo_lightning.postprocess.one_volume`) peaks either while the volume is computed (the descriptor
    maps, one more map of the tower or the normalisation, and the raw volume ``V_s = B·D·H·W·s`` with ``s`` the
    storage bytes), during SGM (the raw and the work volume, ``2 V_s``, plus the kernel's per-thread rows of
    ``2·W·D`` floats) or in the refinement steps (the left post-SGM volume ``V_s`` and the mismatch
    interpolation's walks, up to about 1 KiB per pixel when every pixel is a mismatch), whichever is largest.

    Args:
        height: image rows.
        width: image columns.
        max_disp: ``D``.
        batch: pairs per batch.
        left_right_check: whether the right view is processed too.
        num_features: descriptor channels of the network.
        work_bytes: bytes per element of the network's compute dtype.
        decision_chunk_bytes: activation budget of one decision-network step (0 for fast networks).
        one_volume: ``"float16"`` or ``"float32"`` for the one-volume chain, ``None`` for the two-volume chain.
        threads: threads of the native kernels (default: ``torch.get_num_threads()``).

    Returns:
        The estimate in bytes.
    """
    descriptors = 2 * batch * num_features * height * width * work_bytes
    per_pixel = batch * height * width * 64  # arms, prefix sums, maps of the refinement steps
    if one_volume is not None:
        if one_volume not in _STORAGE_BYTES:
            raise InputError(f"estimate_pipeline_memory: one_volume must be one of {sorted(_STORAGE_BYTES)} or None, "
                             f"got {one_volume!r}")
        stored = batch * max_disp * height * width * _STORAGE_BYTES[one_volume]
        rows = (threads or torch.get_num_threads()) * 2 * width * max_disp * 4
        network = descriptors * 3 // 2 + stored
        refine = stored + batch * height * width * _REFINE_PIXEL_BYTES
        return max(network, 2 * stored + rows, refine) + per_pixel + _OVERHEAD
    volume = batch * max_disp * height * width * 4
    return (5 if left_right_check else 4) * volume + descriptors + decision_chunk_bytes + per_pixel + _OVERHEAD


def available_memory(device: torch.device | str) -> int | None:
    """Free memory of ``device`` in bytes: CUDA free memory, or ``MemAvailable`` of ``/proc/meminfo`` on CPU.

    Returns:
        The byte count, or ``None`` where it cannot be determined (then no budget check is made).
    """
    dev = torch.device(device)
    if dev.type == "cuda" and torch.cuda.is_available():
        free, _ = torch.cuda.mem_get_info(dev)
        return int(free)
    if dev.type == "cpu":
        try:
            with open("/proc/meminfo", encoding="ascii") as fh:
                for line in fh:
                    if line.startswith("MemAvailable:"):
                        return int(line.split()[1]) * 1024
        except OSError:
            return None
    return None




def check_memory_budget(need: int, budget: int | None, *, height: int, width: int, max_disp: int, batch: int,
                        both_views: bool, device: torch.device | str) -> None:
    """Raise :class:`MemoryBudgetError` when ``need`` bytes exceed ``budget`` (``None``: no check).

    Args:
        need: the estimate of :func:`estimate_pipeline_memory`.
        budget: bytes the pair may use, or ``None``.
        height: image rows (for the message).
        width: image columns.
        max_disp: ``D``.
        batch: pairs per batch.
        both_views: whether the right view is processed too.
        device: where the pair runs.

    Raises:
        MemoryBudgetError: over budget, with the sizes and what to change.
    """
    if budget is not None and need > budget:
        raise MemoryBudgetError(
            f"StereoPipeline: a {height}x{width} pair with max_disp={max_disp} needs about "
            f"{need / 2**30:.2f} GiB ({'both views' if both_views else 'left view'}, "
            f"{batch} pair(s)), more than the budget of {budget / 2**30:.2f} GiB on {device}; "
            "downscale the images, lower max_disp, or raise the budget"
        )
