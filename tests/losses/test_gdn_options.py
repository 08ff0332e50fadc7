"""ReflectiveLoss options: the ground-truth-centred and window targets and the pixels the confidence trains on."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from stereo_lightning.errors import InputError
from stereo_lightning.losses import CODE_TARGET_WEIGHTS, ReflectiveLoss, weighted_nll, window_nll


def _target_weights(y0: float, num_disp: int = 20, option: str = "centred") -> torch.Tensor:
    """The per-class weights of one target, read off the NLL's gradient with respect to the log-probabilities."""
    log_prob = torch.zeros(1, num_disp, requires_grad=True)
    weighted_nll(log_prob, torch.tensor([y0]), option).backward()  # type: ignore[arg-type]
    assert log_prob.grad is not None
    return -log_prob.grad[0]


def test_centred_target_is_the_code_target_at_half_pixels() -> None:
    want = torch.zeros(20)
    want[5:11] = torch.tensor(CODE_TARGET_WEIGHTS) / 30.0  # k - 2 ... k + 3 for y0 = 7.5
    assert torch.allclose(_target_weights(7.5), want, atol=1e-6)
    assert torch.allclose(_target_weights(7.5, option="code"), want, atol=1e-6)


def test_centred_target_peaks_on_integer_ground_truth() -> None:
    got = _target_weights(7.0)
    want = torch.zeros(20)
    want[4:11] = torch.tensor([0.5, 2.5, 7.0, 10.0, 7.0, 2.5, 0.5]) / 30.0
    assert torch.allclose(got, want, atol=1e-6)
    assert int(got.argmax()) == 7
    code = _target_weights(7.0, option="code")  # the code's window peaks on 7 and 8: +0.5 px
    assert torch.allclose(code[7], code[8])


@pytest.mark.parametrize("y0", [3.0, 3.2, 7.77, 11.5, 12.99])
def test_centred_target_sums_to_one_and_is_symmetric_about_the_truth(y0: float) -> None:
    got = _target_weights(y0, num_disp=30)
    assert torch.isclose(got.sum(), torch.tensor(1.0), atol=1e-5)
    mean = float((got * torch.arange(30.0)).sum())
    assert abs(mean - y0) < 1e-4


def test_centred_target_is_clipped_at_the_borders() -> None:
    got = _target_weights(0.0)
    assert torch.isclose(got.sum(), torch.tensor((10.0 + 7.0 + 2.5 + 0.5) / 30.0), atol=1e-6)


def _outputs(batch: int = 8, num_disp: int = 12) -> dict[str, torch.Tensor]:
    torch.manual_seed(0)
    scores = torch.randn(batch, num_disp)
    return {"log_prob": F.log_softmax(scores, 1), "confidence_logit": torch.randn(batch)}


def test_without_a_mask_both_confidence_options_agree() -> None:
    out, target = _outputs(), torch.rand(8) * 11
    a = ReflectiveLoss(confidence_pixels="visible")(out, target)
    b = ReflectiveLoss(confidence_pixels="all")(out, target)
    assert torch.equal(a["loss"], b["loss"])


def test_the_nll_trains_on_visible_pixels_and_the_confidence_as_asked() -> None:
    out, target = _outputs(), torch.rand(8) * 11
    visible = torch.tensor([True, True, False, True, False, True, True, True])
    sub = {k: v[visible] for k, v in out.items()}
    ref = ReflectiveLoss()(sub, target[visible])  # the visible samples alone
    seen = ReflectiveLoss(confidence_pixels="visible")(out, target, visible)
    for key in ("loss", "nll", "bce", "label_rate", "accuracy_1px"):
        assert torch.allclose(seen[key], ref[key], atol=1e-6), key
    every = ReflectiveLoss(confidence_pixels="all")(out, target, visible)
    full = ReflectiveLoss()(out, target)
    assert torch.allclose(every["nll"], ref["nll"]) and torch.allclose(every["bce"], full["bce"])
    assert not torch.allclose(every["bce"], seen["bce"])


def test_the_label_threshold_moves_the_reflective_label() -> None:
    out = _outputs()
    argmax = out["log_prob"].argmax(1).float()
    target = argmax + 1.5  # 1.5 px off: wrong at 1 px, right at 2 px
    target = target.clamp(max=11.0)
    at1 = ReflectiveLoss(label_threshold=1.0)(out, target)
    at2 = ReflectiveLoss(label_threshold=2.0)(out, target)
    assert float(at2["label_rate"]) > float(at1["label_rate"])


def test_bad_options_are_input_errors() -> None:
    with pytest.raises(InputError, match="confidence_pixels"):
        ReflectiveLoss(confidence_pixels="occluded")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="centred"):
        ReflectiveLoss(target_weights="center")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="visible"):
        ReflectiveLoss()(_outputs(), torch.rand(8), torch.ones(3, dtype=torch.bool))


def _plain_window_nll(log_prob: torch.Tensor, target: torch.Tensor, radius: float) -> torch.Tensor:
    """The window NLL one sample at a time: -log of the summed probabilities of the classes within reach."""
    losses = []
    for lp, y0 in zip(log_prob, target, strict=True):
        mass = sum(float(lp[i].exp()) for i in range(lp.shape[0]) if abs(i - float(y0)) <= radius)
        losses.append(-torch.log(torch.tensor(mass, dtype=torch.float64)))
    return torch.stack(losses).mean()


@pytest.mark.parametrize("radius", [0.5, 1.0, 2.0, 3.5])
def test_window_nll_is_the_log_mass_within_the_radius(radius: float) -> None:
    gen = torch.Generator().manual_seed(3)
    log_prob = F.log_softmax(torch.randn(6, 16, generator=gen) * 3, dim=1)
    target = torch.tensor([0.0, 0.4, 7.0, 7.5, 14.2, 15.0])  # the borders and integer / half / real values
    got = window_nll(log_prob, target, radius)
    assert torch.allclose(got.double(), _plain_window_nll(log_prob, target, radius), atol=1e-5)


def test_window_nll_is_indifferent_to_the_shape_inside_the_window() -> None:
    """All mass inside the window: zero loss and zero gradient however it is spread; outside mass is punished."""
    scores = torch.full((2, 12), -30.0)
    scores[0, 5] = 0.0  # a sharp peak on the truth
    scores[1, 3:8] = 0.0  # flat over the window 5 +- 2
    scores.requires_grad_(True)
    loss = window_nll(F.log_softmax(scores, dim=1), torch.tensor([5.0, 5.0]), 2.0)
    loss.backward()
    assert float(loss) < 1e-6
    assert scores.grad is not None and float(scores.grad.abs().max()) < 1e-6
    moved = torch.full((1, 12), -30.0)
    moved[0, 8] = 0.0  # 3 px away: outside
    assert float(window_nll(F.log_softmax(moved, dim=1), torch.tensor([5.0]), 2.0)) > 10.0


def test_the_window_target_in_the_reflective_loss() -> None:
    gen = torch.Generator().manual_seed(4)
    log_prob = F.log_softmax(torch.randn(8, 20, generator=gen), dim=1)
    target = torch.rand(8, generator=gen) * 19
    logit = torch.randn(8, generator=gen)
    loss = ReflectiveLoss(target_weights="window", window_radius=1.5, label_threshold=2.0)
    terms = loss({"log_prob": log_prob, "confidence_logit": logit}, target)
    assert torch.allclose(terms["nll"], window_nll(log_prob, target, 1.5))
    label = ((log_prob.argmax(1).float() - target).abs() <= 2.0).float()
    want = 0.85 * window_nll(log_prob, target, 1.5) + 0.15 * F.binary_cross_entropy_with_logits(logit, label)
    assert torch.allclose(terms["loss"], want)


def test_window_options_are_input_errors() -> None:
    with pytest.raises(InputError, match="window_radius"):
        ReflectiveLoss(target_weights="window", window_radius=0.2)
    with pytest.raises(InputError, match="radius"):
        window_nll(torch.zeros(1, 4), torch.tensor([1.0]), 0.3)
    with pytest.raises(InputError, match="window_nll"):
        weighted_nll(torch.zeros(1, 4), torch.tensor([1.0]), "window")  # type: ignore[arg-type]
