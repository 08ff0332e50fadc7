"""The classic confidence of a prediction (:mod:`stereo_lightning.metrics.prediction`) against plain references."""

from __future__ import annotations

import pytest
import torch

from stereo_lightning.errors import InputError
from stereo_lightning.metrics.confidence import confidence_lrd, confidence_measure
from stereo_lightning.metrics.prediction import (
    PREDICTION_MEASURES,
    most_confident,
    prediction_confidence,
    right_view_volume,
)

DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.gpu)]


def _reference_right(cost: torch.Tensor) -> torch.Tensor:
    num_disp, w = cost.shape[1], cost.shape[-1]
    right = torch.full_like(cost, float(cost.max()))
    for d in range(num_disp):
        for x in range(w):
            if x + d < w:
                right[:, d, :, x] = cost[:, d, :, x + d]
    return right


@pytest.mark.parametrize("device", DEVICES)
def test_right_view_volume_matches_a_plain_loop(device: str) -> None:
    cost = torch.rand(2, 6, 3, 9, generator=torch.Generator().manual_seed(0)).to(device)
    assert torch.equal(right_view_volume(cost), _reference_right(cost))
    wide = torch.rand(1, 7, 2, 4, generator=torch.Generator().manual_seed(1)).to(device)  # D > W
    assert torch.equal(right_view_volume(wide), _reference_right(wide))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("measure", PREDICTION_MEASURES)
def test_each_measure_at_the_argmin_is_the_cost_volume_measure(measure: str, device: str) -> None:
    cost = torch.rand(1, 8, 5, 12, generator=torch.Generator().manual_seed(2)).to(device).half()
    disp = cost.float().argmin(dim=1, keepdim=True).float()
    got = prediction_confidence(measure, cost, disp)
    right = _reference_right(cost.float())
    expected = (confidence_lrd(cost.float(), right, disp) if measure == "lrd"
                else confidence_measure(measure, cost.float(), None, disp))  # type: ignore[arg-type]
    assert got.dtype == torch.float32 and got.shape == (1, 1, 5, 12)
    torch.testing.assert_close(got, expected)


def test_the_final_disparity_is_rounded_and_holes_take_the_argmin() -> None:
    cost = torch.rand(1, 8, 4, 6, generator=torch.Generator().manual_seed(3))
    argmin = cost.argmin(dim=1, keepdim=True).float()
    disp = (argmin + 0.3).clone()
    disp[0, 0, 0, 0] = float("nan")
    disp[0, 0, 1, 1] = -1.0
    disp[0, 0, 2, 2] = 7.9  # clamped to the last plane
    got = prediction_confidence("msm", cost, disp)
    index = argmin.long()
    index[0, 0, 2, 2] = 7
    torch.testing.assert_close(got, -cost.gather(1, index))
    with pytest.raises(InputError, match=r"confidence_measure must be one of"):
        prediction_confidence("ref", cost, disp)


def test_most_confident_keeps_the_top_share() -> None:
    conf = torch.rand(7, 9, generator=torch.Generator().manual_seed(4))
    valid = torch.rand(7, 9, generator=torch.Generator().manual_seed(5)) > 0.3
    conf[0, 0] = float("nan")
    keep = most_confident(conf, 0.25, valid)
    usable = valid & ~torch.isnan(conf)
    assert int(keep.sum()) == round(0.25 * int(usable.sum()))
    assert not (keep & ~usable).any()
    assert conf[keep].min() > conf[usable & ~keep].max()
    assert torch.equal(most_confident(conf, 1.0, valid), usable)
    ties = most_confident(torch.ones(2, 3), 0.5)
    assert ties.tolist() == [[True, True, True], [False, False, False]]  # ties: first in order
    for bad in (0.0, 1.5, -0.1):
        with pytest.raises(InputError, match=r"density must be in \(0, 1\]"):
            most_confident(conf, bad)
