"""What a pipeline accepts: the smallest image and the widest disparity range, for the checks before any pair runs.

:func:`minimum_image_size` is the one size rule of the chain: an image must be wider than the border of the matching
network's patch. The border fix (:func:`~stereo_lightning.models.cost_volume.fix_border`) copies the costs of
column ``(p - 1) / 2`` into the columns before it, and the one-volume chain starts its search there, so a narrower
image has no column to copy from. The other windows set no minimum: CBCA's crosses are clipped at the image
border, SGM, the median, the gated Gaussian and the Global Disparity Network pad, and any height works.
:func:`disparity_limit` is the largest ``max_disp`` the pipeline scores: the Global Disparity Network's
``num_disp``, and no limit with winner-takes-all.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from stereo_lightning.postprocess.gdn import GDNSelector

if TYPE_CHECKING:
    from stereo_lightning.models.matching.base import MatchingNetwork
    from stereo_lightning.postprocess.pipeline import StereoPipeline

__all__ = ["disparity_limit", "minimum_image_size"]


def minimum_image_size(network: MatchingNetwork) -> tuple[int, int, str]:
    """The smallest ``(H, W)`` the pipeline runs on with ``network`` (at run resolution), and why.

    Example:
        >>> from stereo_lightning.models import MCCNNFast
        >>> minimum_image_size(MCCNNFast(num_layers=5))
        (1, 6, 'the 11x11 patch of the matching network (MCCNNFast) leaves 5 border columns')

    Args:
        network: the matching-cost network.

    Returns:
        ``(height, width, reason)``: the smallest sides in pixels and a description of the rule, for messages.
    """
    border = int(network.border_width)
    patch = int(network.patch_size)
    return 1, border + 1, (f"the {patch}x{patch} patch of the matching network ({type(network).__name__}) leaves "
                           f"{border} border columns")


def disparity_limit(pipeline: StereoPipeline) -> int | None:
    """The largest ``max_disp`` the pipeline scores: its Global Disparity Network's ``num_disp``, else ``None``."""
    selector = pipeline.selector
    return int(selector.num_disp) if isinstance(selector, GDNSelector) else None
