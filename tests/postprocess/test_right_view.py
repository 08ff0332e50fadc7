"""The right view of a learned selector (mirrored / as is / WTA) and the thresholds of the confidence clause."""

from __future__ import annotations

import pytest
import torch
from torch import Tensor

from stereo_lightning.errors import InputError
from stereo_lightning.models.gdn import GlobalDisparityNetwork
from stereo_lightning.postprocess.disparity import CORRECT, DisparitySelector, winner_takes_all
from stereo_lightning.postprocess.gdn import GDNSelector
from stereo_lightning.postprocess.pipeline import StereoPipeline

D, H, W = 8, 12, 24


def _gdn() -> GDNSelector:
    torch.manual_seed(0)
    return GDNSelector(GlobalDisparityNetwork(D, precision="fp32"))


def _pair() -> tuple[Tensor, Tensor, Tensor]:
    """A random left volume (its first d columns of plane d invalid) and two normalised images."""
    gen = torch.Generator().manual_seed(1)
    cost = torch.rand(1, D, H, W, generator=gen)
    for d in range(D):
        cost[:, d, :, :d] = 1.0
    return cost, torch.randn(1, 1, H, W, generator=gen), torch.randn(1, 1, H, W, generator=gen)


@pytest.mark.parametrize("sgm", [False, True])
def test_mirrored_selection_of_the_mirrored_pair_is_the_flipped_left_selection(sgm: bool) -> None:
    """The right volume of the mirrored pair (flip(R), flip(L)) is flip(C_L): mirrored, it is C_L again."""
    cost, left, right = _pair()
    selector = _gdn()
    pipe = StereoPipeline(selector=selector, sgm=sgm, swap_right_roles=True, backend="torch",
                          right_selector="gdn_mirrored")
    post_left, disp_left, conf_left = pipe.select(cost, -1, left, right)
    post_right, disp_right, conf_right = pipe.select(cost.flip(-1), 1, right.flip(-1), left.flip(-1))
    torch.testing.assert_close(post_right, post_left.flip(-1))
    assert conf_left is not None and conf_right is not None
    torch.testing.assert_close(disp_right, disp_left.flip(-1), rtol=0, atol=0)
    torch.testing.assert_close(conf_right, conf_left.flip(-1))
    # unmirrored, the network sees another volume (it is not symmetric in x): other disparities
    as_is = StereoPipeline(selector=selector, sgm=sgm, swap_right_roles=True, backend="torch", right_selector="gdn")
    assert not torch.equal(as_is.select(cost.flip(-1), 1, right.flip(-1), left.flip(-1))[1], disp_right)


def test_right_selector_wta_and_the_default() -> None:
    cost, left, right = _pair()
    pipe = StereoPipeline(selector=_gdn(), sgm=False, right_selector="wta")
    _, disp, conf = pipe.select(cost, 1, left, right)
    assert conf is None
    torch.testing.assert_close(disp, winner_takes_all(cost))
    assert StereoPipeline().right_selector == "auto"
    # winner-takes-all is the same under every option
    wta = [StereoPipeline(sgm=False, right_selector=m).select(cost, 1, left, right)[1]  # type: ignore[arg-type]
           for m in ("wta", "gdn", "gdn_mirrored")]
    assert torch.equal(wta[0], wta[1]) and torch.equal(wta[0], wta[2])
    with pytest.raises(InputError, match="right_selector"):
        StereoPipeline(right_selector="mirror")  # type: ignore[arg-type]


class _Calibrated(DisparitySelector):
    """Winner-takes-all with a fixed confidence and a calibration, as a GDN with stored τ2 / τ3 has."""

    def __init__(self, refinement: object) -> None:
        super().__init__()
        self.refinement = refinement

    def forward(self, cost: Tensor) -> tuple[Tensor, Tensor | None]:
        return winner_takes_all(cost), torch.full_like(cost[:, :1], 0.8)


def _correct_share(pipe: StereoPipeline) -> float:
    """Share of pixels labelled correct where the two views disagree (left 3, right 0; conf 0.8 vs 0.5)."""
    disp = torch.full((1, 1, H, W), 3.0)
    disp_right = torch.zeros_like(disp)
    conf, conf_right = torch.full_like(disp, 0.8), torch.full_like(disp, 0.5)
    _, labels = pipe.refine(disp, torch.rand(1, D, H, W), D, disp_right, conf, conf_right)
    assert labels is not None
    return float((labels[..., 3:] == CORRECT).float().mean())


@pytest.mark.parametrize(("refinement", "mode", "fires"), [
    (None, "auto", True),  # no calibration: the pipeline's τ2 = 0.7, τ3 = 0.1
    ({"tau_confidence": 0.9, "tau_margin": 0.1, "enabled": True}, "auto", False),  # the calibrated τ2 is above 0.8
    ({"tau_confidence": 0.9, "tau_margin": 0.1, "enabled": True}, "on", True),  # "on": the pipeline's
    ({"tau_confidence": 0.5, "tau_margin": 0.4, "enabled": True}, "auto", False),  # the calibrated τ3 is above 0.3
    ({"tau_confidence": 0.5, "tau_margin": 0.2}, "auto", True),
    ({"tau_confidence": 0.5, "tau_margin": 0.2, "enabled": False}, "auto", False),  # calibrated off
    ({"tau_confidence": 0.5, "tau_margin": 0.2, "enabled": False}, "on", True),
    (None, "off", False),
    ({"tau_confidence": 0.5, "tau_margin": 0.2}, "off", False),
])
def test_confidence_refinement(refinement: object, mode: str, fires: bool) -> None:
    pipe = StereoPipeline(selector=_Calibrated(refinement), confidence_refinement=mode,  # type: ignore[arg-type]
                          interpolate=False, subpixel=False, median=False, bilateral=False)
    assert _correct_share(pipe) == (1.0 if fires else 0.0)


def test_confidence_refinement_refuses_a_bad_calibration() -> None:
    with pytest.raises(InputError, match="confidence_refinement"):
        StereoPipeline(confidence_refinement="maybe")  # type: ignore[arg-type]
    for bad, match in ((0.5, "must be a dict"), ({"enabled": True}, "needs numbers")):
        pipe = StereoPipeline(selector=_Calibrated(bad), interpolate=False, subpixel=False, median=False,
                              bilateral=False)
        with pytest.raises(InputError, match=match):
            _correct_share(pipe)


@pytest.mark.parametrize(("refinement", "mode", "expected"), [
    (None, "auto", "gdn_mirrored"),  # the clause applies: the right view needs the selector's confidence
    ({"tau_confidence": 0.9, "tau_margin": 0.2, "enabled": True}, "auto", "gdn_mirrored"),
    ({"tau_confidence": 0.9, "tau_margin": 0.2, "enabled": False}, "auto", "wta"),  # calibrated off
    (None, "off", "wta"),
])
def test_right_selector_auto_follows_the_confidence_clause(refinement: object, mode: str, expected: str) -> None:
    cost, left, right = _pair()
    selector = _gdn()
    selector.refinement = refinement  # type: ignore[assignment]
    auto = StereoPipeline(selector=selector, sgm=False, confidence_refinement=mode)  # type: ignore[arg-type]
    fixed = StereoPipeline(selector=selector, sgm=False, right_selector=expected)  # type: ignore[arg-type]
    got, want = auto.select(cost, 1, left, right), fixed.select(cost, 1, left, right)
    assert torch.equal(got[1], want[1])
    assert (got[2] is None) == (expected == "wta")
    # without the left-right check there is no clause either
    no_check = StereoPipeline(selector=selector, sgm=False, left_right_check=False, interpolate=False)
    assert no_check.select(cost, 1, left, right)[2] is None
