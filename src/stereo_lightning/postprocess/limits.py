"""What a pipeline accepts: the smallest image and the widest disparity range, for the checks before any pair runs.

:func:`minimum_image_side` is the largest window of the chain, which every image side must reach: the matching
network's patch (its border fix, :func:`~stereo_lightning.models.cost_volume.fix_border`, drops ``(p - 1) / 2``
columns, and the one-volume chain starts its search there), the median window and the Global Disparity Network's
window. CBCA's crosses are clipped at the image border and SGM runs on any size, so they set no minimum.
:func:`disparity_limit` is the largest ``max_disp`` the pipeline scores: the Global Disparity Network's
``num_disp``, and no limit with winner-takes-all.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from stereo_lightning.postprocess.gdn import GDNSelector

if TYPE_CHECKING:
    from stereo_lightning.models.matching.base import MatchingNetwork
    from stereo_lightning.postprocess.pipeline import StereoPipeline

__all__ = ["disparity_limit", "minimum_image_side"]


def minimum_image_side(pipeline: StereoPipeline, network: MatchingNetwork) -> tuple[int, str]:
    """The smallest height and width that ``pipeline`` runs on with ``network``, and the window that sets it.

    Example:
        >>> from stereo_lightning.models import MCCNNFast
        >>> from stereo_lightning.postprocess import StereoPipeline
        >>> minimum_image_side(StereoPipeline(), MCCNNFast(num_layers=5))
        (11, 'the 11x11 patch of the matching network (MCCNNFast)')

    Args:
        pipeline: the post-processing chain.
        network: the matching-cost network.

    Returns:
        ``(side, window)``: the side in pixels (at the resolution the network runs at) and a description of the
        window, for messages.
    """
    patch = int(network.full_receptive_field)
    windows = [(patch, f"the {patch}x{patch} patch of the matching network ({type(network).__name__})")]
    if pipeline.median is not None:
        size = int(pipeline.median.size)
        windows.append((size, f"the {size}x{size} median"))
    selector = pipeline.selector
    if isinstance(selector, GDNSelector):
        size = int(selector.network.patch_size)
        windows.append((size, f"the {size}x{size} window of the Global Disparity Network"))
    return max(windows, key=lambda window: window[0])


def disparity_limit(pipeline: StereoPipeline) -> int | None:
    """The largest ``max_disp`` the pipeline scores: its Global Disparity Network's ``num_disp``, else ``None``."""
    selector = pipeline.selector
    return int(selector.num_disp) if isinstance(selector, GDNSelector) else None
