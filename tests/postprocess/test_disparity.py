"""Disparity selection and refinement kernels vs the plain-loop reference, plus analytic cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stereo_lightning.errors import InputError
from stereo_lightning.postprocess.disparity import (
    CORRECT,
    MISMATCH,
    OCCLUSION,
    PAPER_THRESHOLDS,
    DisparitySelector,
    GatedGaussianFilter,
    LeftRightCheck,
    MedianFilter,
    OutlierInterpolation,
    SubpixelRefinement,
    WinnerTakesAll,
    gated_gaussian_filter,
    interpolate_mismatches,
    interpolate_occlusions,
    left_right_labels,
    median_filter,
    subpixel_refinement,
    winner_takes_all,
)
from tests.postprocess import reference as ref
from tests.postprocess.helpers import BACKENDS, NATIVE, SHAPES, ad_volume, shifted_pair


def random_maps(shape: tuple[int, int, int, int], seed: int, fractional: bool = False):
    batch, num_disp, height, width = shape
    g = torch.Generator().manual_seed(seed)
    disp_l = torch.randint(0, num_disp, (batch, 1, height, width), generator=g).float()
    disp_r = torch.randint(0, num_disp, (batch, 1, height, width), generator=g).float()
    if fractional:
        disp_l = disp_l + torch.rand(disp_l.shape, generator=g) * 0.99
        disp_r = disp_r + torch.rand(disp_r.shape, generator=g) * 0.99
    conf_l = torch.rand(batch, 1, height, width, generator=g)
    conf_r = torch.rand(batch, 1, height, width, generator=g)
    return disp_l, disp_r, conf_l, conf_r


# --- winner takes all ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
def test_wta_matches_reference_and_breaks_ties_to_the_first(shape: tuple[int, int, int, int]) -> None:
    g = torch.Generator().manual_seed(sum(shape))
    cost = torch.randint(0, 3, shape, generator=g).float()  # many ties
    disp = winner_takes_all(cost)
    assert disp.shape == (shape[0], 1, shape[2], shape[3]) and disp.dtype == torch.float32
    np.testing.assert_array_equal(disp.numpy(), ref.wta_reference(cost.numpy()))


def test_selector_interface() -> None:
    cost = torch.rand(2, 5, 4, 6)
    disp, conf = WinnerTakesAll()(cost)
    assert conf is None and torch.equal(disp, winner_takes_all(cost))
    assert isinstance(WinnerTakesAll(), DisparitySelector)
    with pytest.raises(TypeError):
        DisparitySelector()  # type: ignore[abstract]

    class ConstantConfidence(DisparitySelector):
        def forward(self, cost: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
            disp = winner_takes_all(cost)
            return disp, torch.full_like(disp, 0.5)

    _, conf = ConstantConfidence()(cost)
    assert conf is not None and conf.shape == (2, 1, 4, 6)


# --- left-right check ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("with_conf", [False, True])
@pytest.mark.parametrize("fractional", [False, True])
def test_labels_match_reference(shape: tuple[int, int, int, int], with_conf: bool, fractional: bool) -> None:
    disp_l, disp_r, conf_l, conf_r = random_maps(shape, sum(shape) + 7 * with_conf, fractional)
    num_disp = shape[1]
    kwargs = {"conf_left": conf_l, "conf_right": conf_r} if with_conf else {}
    labels = left_right_labels(disp_l, disp_r, max_disp=num_disp, **kwargs)
    assert labels.dtype == torch.int8 and labels.shape == (shape[0], shape[2], shape[3])
    expected = ref.left_right_labels_reference(disp_l.numpy(), disp_r.numpy(), num_disp,
                                               conf_l.numpy() if with_conf else None,
                                               conf_r.numpy() if with_conf else None)
    np.testing.assert_array_equal(labels.numpy(), expected)
    assert set(np.unique(expected)) >= {CORRECT, OCCLUSION}


def test_confidence_clause_rescues_inconsistent_pixels() -> None:
    disp_l = torch.full((1, 1, 1, 8), 2.0)
    disp_r = torch.full((1, 1, 1, 8), 6.0)  # never consistent with 2
    conf_l = torch.full_like(disp_l, 0.9)
    conf_r = torch.full_like(disp_l, 0.75)
    plain = left_right_labels(disp_l, disp_r, max_disp=4)
    assert (plain[0, 0, 2:] != CORRECT).all()
    rescued = left_right_labels(disp_l, disp_r, conf_l, conf_r, max_disp=4)
    assert (rescued[0, 0, 2:] == CORRECT).all() and (rescued[0, 0, :2] == OCCLUSION).all()
    # Both comparisons are strict: a margin of exactly 0.125 (binary exact) does not pass.
    at_margin = left_right_labels(torch.full_like(disp_l, 2.0), disp_r, torch.full_like(disp_l, 0.875),
                                  torch.full_like(disp_l, 0.75), max_disp=4, tau_margin=0.125)
    assert (at_margin[0, 0, 2:] != CORRECT).all()
    module = LeftRightCheck(tau_confidence=0.95)
    assert (module(disp_l, disp_r, 4, conf_l, conf_r)[0, 0, 2:] != CORRECT).all()


# Thresholds exact in binary, so that the integer disparities and quarter-step confidences hit them exactly and the
# strict and inclusive comparisons differ; τ4 differs from τ1 in every case.
THRESHOLD_CASES = [
    {"tau_consistency": 1.0, "tau_confidence": 0.75, "tau_margin": 0.25, "tau_mismatch": 2.0},
    {"tau_consistency": 2.0, "tau_confidence": 0.5, "tau_margin": 0.0, "tau_mismatch": 1.0},
    {"tau_consistency": 0.5, "tau_confidence": 0.25, "tau_margin": 0.5, "tau_mismatch": 3.0},
]


@pytest.mark.parametrize("shape", SHAPES[:3])
@pytest.mark.parametrize("thresholds", THRESHOLD_CASES, ids=["t1<t4", "t1>t4", "t1<<t4"])
@pytest.mark.parametrize("comparison", ["strict", "inclusive"])
def test_four_thresholds_match_reference(shape: tuple[int, int, int, int], thresholds: dict[str, float],
                                         comparison: str) -> None:
    disp_l, disp_r, _, _ = random_maps(shape, 3 + sum(shape))
    g = torch.Generator().manual_seed(sum(shape))
    conf_l = torch.randint(0, 5, disp_l.shape, generator=g).float() / 4
    conf_r = torch.randint(0, 5, disp_l.shape, generator=g).float() / 4
    num_disp = shape[1]
    for conf in ((None, None), (conf_l, conf_r)):
        labels = left_right_labels(disp_l, disp_r, *conf, max_disp=num_disp, tau_comparison=comparison,  # type: ignore[arg-type]
                                   **thresholds)
        expected = ref.left_right_labels_reference(
            disp_l.numpy(), disp_r.numpy(), num_disp, *(None if c is None else c.numpy() for c in conf),
            inclusive=comparison == "inclusive", **thresholds)
        np.testing.assert_array_equal(labels.numpy(), expected)
    module = LeftRightCheck(tau_comparison=comparison, **thresholds)  # type: ignore[arg-type]
    np.testing.assert_array_equal(module(disp_l, disp_r, num_disp, conf_l, conf_r).numpy(), expected)


def test_each_threshold_has_its_own_effect() -> None:
    # Row of 8 pixels, left disparity 2 everywhere: x = 2..7 look at D_R(x - 2) = 4 (disagreement 2).
    disp_l = torch.full((1, 1, 1, 8), 2.0)
    disp_r = torch.full((1, 1, 1, 8), 4.0)
    base = left_right_labels(disp_l, disp_r, max_disp=6)
    # |d' - 4| < 1.1 for d' = 3, 4, 5 (d' <= x): mismatch from x = 3 on; x = 0, 1 have x - d < 0.
    assert base[0, 0].tolist() == [OCCLUSION] * 3 + [MISMATCH] * 5
    narrow4 = left_right_labels(disp_l, disp_r, max_disp=6, tau_mismatch=0.5)[0, 0]
    assert narrow4.tolist() == [OCCLUSION] * 4 + [MISMATCH] * 4  # only d' = 4
    # τ1 alone turns the failed pixels correct; τ4 alone does not.
    assert left_right_labels(disp_l, disp_r, max_disp=6, tau_consistency=2.5)[0, 0, 2:].eq(CORRECT).all()
    wide4 = left_right_labels(disp_l, disp_r, max_disp=6, tau_mismatch=4.5)[0, 0]
    assert wide4.tolist() == [OCCLUSION] * 2 + [MISMATCH] * 6  # |d' - 4| < 4.5 for d' = 0..5 <= x
    none4 = left_right_labels(disp_l, disp_r, max_disp=6, tau_mismatch=0.0)[0, 0]
    assert none4.eq(OCCLUSION).all()
    # Exactly at the threshold: only the paper's inclusive comparison accepts.
    assert left_right_labels(disp_l, disp_r, max_disp=6, tau_consistency=2.0)[0, 0, 2:].ne(CORRECT).all()
    inclusive = left_right_labels(disp_l, disp_r, max_disp=6, tau_consistency=2.0, tau_comparison="inclusive")
    assert inclusive[0, 0, 2:].eq(CORRECT).all()
    conf = torch.full_like(disp_l, 0.75), torch.full_like(disp_l, 0.5)
    strict = left_right_labels(disp_l, disp_r, *conf, max_disp=6, tau_confidence=0.75, tau_margin=0.25)
    assert strict[0, 0, 2:].ne(CORRECT).all()
    paper = left_right_labels(disp_l, disp_r, *conf, max_disp=6, tau_confidence=0.75, tau_margin=0.25,
                              tau_comparison="inclusive")
    assert paper[0, 0, 2:].eq(CORRECT).all()
    with pytest.raises(ValueError, match="tau_comparison"):
        left_right_labels(disp_l, disp_r, max_disp=6, tau_comparison="paper")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="tau_comparison"):
        LeftRightCheck(tau_comparison="loose")  # type: ignore[arg-type]


def test_paper_thresholds() -> None:
    assert PAPER_THRESHOLDS == {"tau_consistency": 1.0, "tau_confidence": 0.7, "tau_margin": 0.1,
                                "tau_mismatch": 1.0, "tau_comparison": "inclusive"}
    module = LeftRightCheck(**PAPER_THRESHOLDS)
    assert "tau_mismatch=1.0" in repr(module) and "inclusive" in repr(module)
    defaults = LeftRightCheck()
    assert (defaults.tau_consistency, defaults.tau_confidence, defaults.tau_margin, defaults.tau_mismatch,
            defaults.tau_comparison) == (1.1, 0.7, 0.1, 1.1, "strict")


def test_labels_of_a_shifted_texture() -> None:
    d0, num_disp, width = 4, 9, 26
    left, right = shifted_pair(8, width, d0)
    disp_l = winner_takes_all(ad_volume(left, right, num_disp, -1))
    disp_r = winner_takes_all(ad_volume(left, right, num_disp, 1))
    assert (disp_l[0, 0, :, d0:] == d0).all() and (disp_r[0, 0, :, : width - d0] == d0).all()
    labels = left_right_labels(disp_l, disp_r, max_disp=num_disp)[0]
    assert (labels[:, d0:] == CORRECT).all()
    # x <= d0 - 2 cannot reach any consistent d' (d' <= x): occlusion. At x = d0 - 1 the < 1.1 tolerance admits
    # d' = d0 - 1, so that column is correct or mismatch depending on the texture.
    assert (labels[:, : d0 - 1] == OCCLUSION).all()
    assert (labels[:, d0 - 1] != OCCLUSION).all()


# --- interpolation ------------------------------------------------------------------------------------------------


def random_labels(shape: tuple[int, int, int], seed: int, weights: tuple[float, float, float]) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.multinomial(torch.tensor(weights), shape[0] * shape[1] * shape[2], replacement=True,
                             generator=g).view(shape).to(torch.int8)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("weights", [(0.5, 0.25, 0.25), (0.1, 0.45, 0.45), (0.0, 0.5, 0.5), (0.0, 1.0, 0.0)])
def test_interpolation_matches_reference(shape: tuple[int, int, int, int], weights: tuple[float, float, float],
                                         backend: str) -> None:
    disp, _, _, _ = random_maps(shape, sum(shape), fractional=True)
    labels = random_labels((shape[0], shape[2], shape[3]), sum(shape) + 1, weights)
    occ = interpolate_occlusions(disp, labels)
    np.testing.assert_array_equal(occ.numpy(), ref.interpolate_occlusions_reference(disp.numpy(), labels.numpy()))
    mis = interpolate_mismatches(occ, labels, backend)  # type: ignore[arg-type]
    np.testing.assert_array_equal(mis.numpy(), ref.interpolate_mismatches_reference(occ.numpy(), labels.numpy()))
    torch.testing.assert_close(OutlierInterpolation()(disp, labels), mis)


def test_occlusions_walk_left_then_right() -> None:
    disp = torch.tensor([[[[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]]]])
    labels = torch.tensor([[[OCCLUSION, OCCLUSION, CORRECT, OCCLUSION, MISMATCH, OCCLUSION]]], dtype=torch.int8)
    out = interpolate_occlusions(disp, labels)
    # the first two have nothing on their left and take the first correct pixel on the right
    assert out.flatten().tolist() == [3.0, 3.0, 3.0, 3.0, 5.0, 3.0]


@NATIVE
def test_native_mismatch_interpolation_equals_the_tensor_code_on_a_larger_map() -> None:
    disp, _, _, _ = random_maps((2, 40, 33, 71), 5, fractional=True)
    labels = random_labels((2, 33, 71), 6, (0.2, 0.7, 0.1))
    assert torch.equal(interpolate_mismatches(disp, labels, "native"), interpolate_mismatches(disp, labels, "torch"))
    # int64 labels: "auto" runs the tensor code, "native" names what it needs.
    torch.testing.assert_close(interpolate_mismatches(disp, labels.long()), interpolate_mismatches(disp, labels))
    with pytest.raises(ValueError, match="int8 CPU labels"):
        interpolate_mismatches(disp, labels.long(), "native")


@pytest.mark.parametrize("backend", BACKENDS)
def test_mismatch_rounding_is_half_away_from_zero(backend: str) -> None:
    # From (x=1, y=0) the direction (-0.5, 1) visits x = round(0.5) = 1 (C round), not 0 (banker's rounding).
    disp = torch.arange(12, dtype=torch.float32).view(1, 1, 3, 4)
    labels = torch.full((1, 3, 4), MISMATCH, dtype=torch.int8)
    labels[0, 1, 1] = CORRECT  # reached by (0, 1), (-0.5, 1) and (0.5, 1) from (1, 0)
    labels[0, 1, 0] = CORRECT
    out = interpolate_mismatches(disp, labels, backend)  # type: ignore[arg-type]
    expected = ref.interpolate_mismatches_reference(disp.numpy(), labels.numpy())
    np.testing.assert_array_equal(out.numpy(), expected)
    assert out[0, 0, 0, 1] == 5.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_mismatch_without_any_reachable_pixel_keeps_its_value(backend: str) -> None:
    disp = torch.rand(1, 1, 4, 5)
    labels = torch.full((1, 4, 5), MISMATCH, dtype=torch.int8)
    assert torch.equal(interpolate_mismatches(disp, labels, backend), disp)  # type: ignore[arg-type]


# --- sub-pixel refinement -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
def test_subpixel_matches_reference(shape: tuple[int, int, int, int]) -> None:
    g = torch.Generator().manual_seed(sum(shape))
    cost = torch.rand(shape, generator=g)
    disp = winner_takes_all(cost)
    disp[0, 0, 0, 0] = 2.7  # truncated like the reference kernel
    out = subpixel_refinement(disp, cost)
    np.testing.assert_allclose(out.numpy(), ref.subpixel_reference(disp.numpy(), cost.numpy()), atol=1e-6)
    torch.testing.assert_close(SubpixelRefinement()(disp, cost), out)


def test_subpixel_recovers_a_parabola_and_skips_borders() -> None:
    num_disp = 8
    d = torch.arange(num_disp, dtype=torch.float32).view(1, num_disp, 1, 1)
    centres = torch.tensor([3.3, 4.8, 0.2, 6.9, 2.5]).view(1, 1, 1, 5)
    cost = (d - centres) ** 2
    disp = winner_takes_all(cost)
    out = subpixel_refinement(disp, cost)
    torch.testing.assert_close(out[0, 0, 0, :2], centres[0, 0, 0, :2])
    assert out[0, 0, 0, 2] == 0.0 and out[0, 0, 0, 3] == 7.0  # d = 0 and d = D - 1 are not refined
    flat = torch.zeros(1, num_disp, 1, 1)  # zero curvature: unchanged
    assert subpixel_refinement(torch.full((1, 1, 1, 1), 3.0), flat).item() == 3.0


# --- median and gated Gaussian ------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("size", [1, 3, 5, 7])
def test_median_matches_reference(shape: tuple[int, int, int, int], size: int, backend: str) -> None:
    disp, _, _, _ = random_maps(shape, sum(shape) + size, fractional=True)
    out = median_filter(disp, size, backend)  # type: ignore[arg-type]
    np.testing.assert_array_equal(out.numpy(), ref.median_reference(disp.numpy(), size))
    if size == 5:
        torch.testing.assert_close(MedianFilter(backend=backend)(disp), out)  # type: ignore[arg-type]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize(("sigma", "threshold"), [(0.7, 2.0), (1.3, 3.5), (2.0, 0.5)])
def test_gated_gaussian_matches_reference(shape: tuple[int, int, int, int], sigma: float, threshold: float,
                                          backend: str) -> None:
    disp, _, _, _ = random_maps(shape, sum(shape), fractional=True)
    out = gated_gaussian_filter(disp, sigma, threshold, backend)  # type: ignore[arg-type]
    np.testing.assert_allclose(out.numpy(), ref.gated_gaussian_reference(disp.numpy(), sigma, threshold),
                               rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(GatedGaussianFilter(sigma, threshold, backend)(disp), out)  # type: ignore[arg-type]


@NATIVE
@pytest.mark.parametrize("shape", [(1, 1, 40, 57), (2, 1, 23, 300)])
def test_native_filters_equal_the_tensor_code_on_larger_maps(shape: tuple[int, int, int, int]) -> None:
    g = torch.Generator().manual_seed(7)
    disp = (torch.rand(shape, generator=g) * 12).round(decimals=1)  # ties, so the sort order matters too
    for size in (3, 5, 9):
        torch.testing.assert_close(median_filter(disp, size, "native"), median_filter(disp, size, "torch"),
                                   rtol=0, atol=0)
    for sigma, threshold in ((2.0, 1.5), (6.0, 2.0)):
        torch.testing.assert_close(gated_gaussian_filter(disp, sigma, threshold, "native"),
                                   gated_gaussian_filter(disp, sigma, threshold, "torch"), rtol=0, atol=0)


@NATIVE
def test_filters_fall_back_to_the_tensor_code_where_the_native_kernels_do_not_apply() -> None:
    disp = torch.rand(1, 1, 9, 12, dtype=torch.float64) * 5
    # float64: "auto" runs the tensor code, "native" says what it needs.
    torch.testing.assert_close(median_filter(disp, 5), median_filter(disp, 5, "torch"))
    torch.testing.assert_close(gated_gaussian_filter(disp, 1.0, 2.0), gated_gaussian_filter(disp, 1.0, 2.0, "torch"))
    with pytest.raises(InputError, match="median_filter: backend='native' needs float32 CPU"):
        median_filter(disp, 5, "native")
    with pytest.raises(InputError, match="gated_gaussian_filter: backend='native' needs float32 CPU"):
        gated_gaussian_filter(disp, 1.0, 2.0, "native")
    # NaN sorts last in the tensor median; "auto" keeps that behaviour.
    holes = disp.float()
    holes[0, 0, 4, 5] = float("nan")
    torch.testing.assert_close(median_filter(holes, 3), median_filter(holes, 3, "torch"), equal_nan=True)
    with pytest.raises(ValueError, match="without NaN"):
        median_filter(holes, 3, "native")
    with pytest.raises(InputError, match="backend must be"):
        median_filter(holes, 3, "cuda")  # type: ignore[arg-type]


def test_gated_gaussian_keeps_a_step_edge() -> None:
    disp = torch.zeros(1, 1, 6, 10)
    disp[..., 5:] = 10.0
    torch.testing.assert_close(gated_gaussian_filter(disp, 2.0, 5.0), disp)
    blurred = gated_gaussian_filter(disp, 2.0, 20.0)  # the gate passes everything: an ordinary Gaussian
    assert 0 < blurred[0, 0, 0, 4] < 5 < blurred[0, 0, 0, 5] < 10


# --- errors and devices -------------------------------------------------------------------------------------------


def test_errors_name_the_argument() -> None:
    disp = torch.rand(1, 1, 4, 5)
    labels = torch.zeros(1, 4, 5, dtype=torch.int8)
    with pytest.raises(ValueError, match="cost"):
        winner_takes_all(torch.rand(4, 5))
    with pytest.raises(ValueError, match="disp_right"):
        left_right_labels(disp, torch.rand(1, 1, 4, 6), max_disp=3)
    with pytest.raises(ValueError, match="conf_left and conf_right"):
        left_right_labels(disp, disp, conf_left=disp, max_disp=3)
    with pytest.raises(ValueError, match="max_disp"):
        left_right_labels(disp, disp, max_disp=0)
    with pytest.raises(ValueError, match="disp_left"):
        left_right_labels(-disp, disp, max_disp=3)
    with pytest.raises(ValueError, match="labels"):
        interpolate_occlusions(disp, labels[:, :3])
    with pytest.raises(TypeError, match="labels"):
        interpolate_mismatches(disp, labels.float())
    with pytest.raises(ValueError, match="disp"):
        subpixel_refinement(torch.rand(1, 1, 4, 6), torch.rand(1, 3, 4, 5))
    with pytest.raises(ValueError, match="size"):
        median_filter(disp, 4)
    with pytest.raises(InputError, match="sigma"):
        gated_gaussian_filter(disp, 0.0, 1.0)
    with pytest.raises(ValueError, match="threshold"):
        GatedGaussianFilter(1.0, 0.0)
    with pytest.raises(ValueError, match="disp"):
        median_filter(torch.rand(1, 2, 4, 5))


@pytest.mark.gpu
def test_cuda_matches_cpu() -> None:
    shape = (2, 12, 20, 30)
    g = torch.Generator().manual_seed(21)
    cost = torch.rand(shape, generator=g)
    disp_l, disp_r, conf_l, conf_r = random_maps(shape, 22)
    labels = left_right_labels(disp_l, disp_r, conf_l, conf_r, max_disp=12)
    cuda = {k: v.cuda() for k, v in {"l": disp_l, "r": disp_r, "cl": conf_l, "cr": conf_r, "c": cost}.items()}
    assert torch.equal(winner_takes_all(cuda["c"]).cpu(), winner_takes_all(cost))
    labels_gpu = left_right_labels(cuda["l"], cuda["r"], cuda["cl"], cuda["cr"], max_disp=12)
    assert torch.equal(labels_gpu.cpu(), labels)
    filled = OutlierInterpolation()(disp_l, labels)
    assert torch.equal(OutlierInterpolation()(cuda["l"], labels_gpu).cpu(), filled)
    torch.testing.assert_close(subpixel_refinement(cuda["l"], cuda["c"]).cpu(), subpixel_refinement(disp_l, cost))
    assert torch.equal(median_filter(cuda["l"]).cpu(), median_filter(disp_l))
    smoothed = gated_gaussian_filter(disp_l, 1.5, 3.0)
    torch.testing.assert_close(gated_gaussian_filter(cuda["l"], 1.5, 3.0).cpu(), smoothed)
