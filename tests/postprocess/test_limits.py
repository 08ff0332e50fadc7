"""What a pipeline accepts: the smallest image (wider than the network's border) and the widest disparity range."""

from __future__ import annotations

import pytest
import torch

from stereo_lightning.models import MCCNNAccurate, MCCNNFast
from stereo_lightning.models.gdn import GlobalDisparityNetwork
from stereo_lightning.postprocess import GDNSelector, StereoPipeline
from stereo_lightning.postprocess.limits import disparity_limit, minimum_image_size


@pytest.mark.parametrize("preset", ["middlebury_fast", "middlebury_accurate"])
@pytest.mark.parametrize("accurate", [False, True])
def test_the_minimum_size_is_the_one_the_chain_runs_on(preset: str, accurate: bool) -> None:
    """One pixel narrower fails inside the chain (the border fix); the minimum itself runs, at any height."""
    network = (MCCNNAccurate(num_layers=3, num_features=8, fc_layers=2, fc_units=8) if accurate
               else MCCNNFast(num_layers=3, num_features=8)).eval()
    height, width, reason = minimum_image_size(network)
    assert (height, width) == (1, 4) and reason.startswith("the 7x7 patch of the matching network (")
    pipeline = StereoPipeline.preset(preset)
    for shape in ((1, width), (40, width)):
        image = torch.rand(1, 1, *shape)
        assert pipeline.run_network(network, image, image, 8)["disp"].shape[-2:] == shape
    with pytest.raises(ValueError, match="border"):
        image = torch.rand(1, 1, 40, width - 1)
        pipeline.run_network(network, image, image, 8)


def test_only_a_gdn_limits_the_disparity_range() -> None:
    assert disparity_limit(StereoPipeline()) is None
    assert disparity_limit(StereoPipeline(selector=GDNSelector.from_network(GlobalDisparityNetwork(24)))) == 24
