"""The accurate chain on a random-texture pair with a known shift: no systematic sub-pixel error (docs/pipeline.md).

The CNES accurate Middlebury weights were trained with negatives on one side of the match only; scored in the
reference's left-first order alone, their chain predicts about +0.2 to +0.45 px too much on such a pair. Scoring
both input orders (``symmetric_decision``) removes the shift.
"""

from __future__ import annotations

from typing import Any

import pytest
import torch
import torch.nn.functional as F

from stereo_lightning.models import MCCNNAccurate
from stereo_lightning.postprocess import StereoPipeline

HEIGHT, WIDTH, MAX_DISP = 48, 96, 12


def shifted_pair(shift2: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A random texture seen at disparity ``shift2 / 2``: both views are 2×2 means of one twice-finer texture."""
    g = torch.Generator().manual_seed(seed)
    tex = torch.rand(1, 1, 2 * HEIGHT + 8, 2 * WIDTH + 24, generator=g)
    k = torch.tensor([1.0, 4.0, 6.0, 4.0, 1.0])
    tex = F.conv2d(tex, ((k[:, None] * k[None]) / 256)[None, None], padding=2)
    tex = (tex - tex.amin()) / (tex.amax() - tex.amin())
    rows = slice(4, 4 + 2 * HEIGHT)
    left = F.avg_pool2d(tex[..., rows, : 2 * WIDTH], 2)  # left pixel x sees what the right one sees at x - d
    right = F.avg_pool2d(tex[..., rows, shift2 : shift2 + 2 * WIDTH], 2)
    return left, right


def signed_error(pipe: StereoPipeline, net: MCCNNAccurate, shift2: int) -> float:
    """Mean signed error of the chain over the interior pixels within 1 px of the true disparity."""
    left, right = shifted_pair(shift2)
    disp = pipe.run_network(net, left, right, MAX_DISP)["disp"]
    err = disp[0, 0, 8:-8, 16:-8] - shift2 / 2
    near = err[err.abs() <= 1]
    assert near.numel() > 0.9 * err.numel()
    return float(near.mean())


@pytest.fixture(scope="module")
def cnes_accurate() -> MCCNNAccurate:
    pytest.importorskip("mc_cnn", reason="the pretrained weights come from `pip install --no-deps mccnn==1.4.1`")
    from stereo_lightning.models.pretrained import load_mccnn_pretrained

    net = load_mccnn_pretrained("accurate")
    assert isinstance(net, MCCNNAccurate)
    return net


@pytest.mark.parametrize("shift2", [8, 9], ids=["integer", "half-integer"])
def test_accurate_chain_has_no_shift_on_a_known_disparity(cnes_accurate: MCCNNAccurate, shift2: int) -> None:
    torch.manual_seed(0)
    pipe = StereoPipeline.preset("middlebury_accurate", "parity", symmetric_decision=True)
    assert abs(signed_error(pipe, cnes_accurate, shift2)) < 0.1
    # the reference's single input order keeps the weights' one-sided minimum: the shift this option removes
    reference = StereoPipeline.preset("middlebury_accurate", "parity")
    assert signed_error(reference, cnes_accurate, shift2) > 0.15


def test_symmetric_decision_auto_follows_the_network(cnes_accurate: MCCNNAccurate) -> None:
    assert cnes_accurate.one_sided_decision
    ours, parity = StereoPipeline.preset("middlebury_accurate"), StereoPipeline.preset("middlebury_accurate", "parity")
    assert ours.symmetric_decision == "auto" and parity.symmetric_decision is False
    assert ours.symmetric_for(cnes_accurate) and not parity.symmetric_for(cnes_accurate)
    built = MCCNNAccurate(num_features=8, fc_layers=1, fc_units=8)  # trained here: negatives of random sign
    assert not built.one_sided_decision and not ours.symmetric_for(built)
    assert StereoPipeline(symmetric_decision=True).symmetric_for(built)


def test_symmetric_decision_rejects_other_values() -> None:
    from stereo_lightning.errors import InputError

    value: Any = "yes"
    with pytest.raises(InputError, match="symmetric_decision"):
        StereoPipeline(symmetric_decision=value)


@pytest.mark.parametrize("candidates", [None, 4], ids=["preset", "4-candidates"])
def test_accurate_ours_chain_has_no_shift(cnes_accurate: MCCNNAccurate, candidates: int | None) -> None:
    """The ``ours`` chain (4 passes after SGM, occlusion fill only, candidate disparities) keeps the shift out."""
    torch.manual_seed(0)
    overrides: dict[str, Any] = {} if candidates is None else {"decision_candidates": candidates}
    pipe = StereoPipeline.preset("middlebury_accurate", **overrides)
    assert pipe.interpolate == "occlusions" and pipe.decision_candidates == (candidates or 8)
    for shift2 in (8, 9):
        assert abs(signed_error(pipe, cnes_accurate, shift2)) < 0.1
