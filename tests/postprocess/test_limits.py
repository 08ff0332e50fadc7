"""What a pipeline accepts: the smallest image side (its largest window) and the widest disparity range."""

from __future__ import annotations

from stereo_lightning.models import MCCNNFast
from stereo_lightning.models.gdn import GlobalDisparityNetwork
from stereo_lightning.postprocess import GDNSelector, StereoPipeline
from stereo_lightning.postprocess.limits import disparity_limit, minimum_image_side


def test_the_largest_window_sets_the_minimum_side() -> None:
    small = MCCNNFast(in_channels=1, num_layers=2, num_features=8)  # 5x5 patch
    assert minimum_image_side(StereoPipeline(median=False), small) == (
        5, "the 5x5 patch of the matching network (MCCNNFast)")
    assert minimum_image_side(StereoPipeline(median_size=7), small) == (7, "the 7x7 median")
    assert minimum_image_side(StereoPipeline(), MCCNNFast(num_layers=5, num_features=8))[0] == 11
    gdn = StereoPipeline(selector=GDNSelector.from_network(GlobalDisparityNetwork(8)))
    assert minimum_image_side(gdn, small) == (9, "the 9x9 window of the Global Disparity Network")


def test_only_a_gdn_limits_the_disparity_range() -> None:
    assert disparity_limit(StereoPipeline()) is None
    assert disparity_limit(StereoPipeline(selector=GDNSelector.from_network(GlobalDisparityNetwork(24)))) == 24
