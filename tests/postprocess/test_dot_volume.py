"""The native dot-product volume kernel against a plain float64 reference and against the tensor code."""

from __future__ import annotations

import pytest
import torch

from stereo_lightning.errors import InputError
from stereo_lightning.models import cost_volume
from stereo_lightning.models.cost_volume import dot_product_cost_volume, dot_product_left_volume

from .helpers import NATIVE

# (B, F, H, W, D): widths below and above the vector block (16 / 8 columns), D above W, odd channel counts.
SHAPES = [(1, 5, 3, 7, 9), (2, 16, 5, 37, 20), (1, 64, 4, 100, 33), (1, 3, 2, 40, 40), (2, 7, 3, 53, 17)]


def _reference_left(feat_l: torch.Tensor, feat_r: torch.Tensor, max_disp: int, invalid: float) -> torch.Tensor:
    """``C_L[b, d, y, x] = -<l(x), r(x - d)>`` in float64, one disparity at a time."""
    bsz, _, height, width = feat_l.shape
    out = torch.full((bsz, max_disp, height, width), invalid, dtype=torch.float64)
    fl, fr = feat_l.double(), feat_r.double()
    for d in range(min(max_disp, width)):
        out[:, d, :, d:] = -(fl[..., d:] * fr[..., : width - d]).sum(1)
    return out


def _features(shape: tuple[int, ...], seed: int, channels_last: bool) -> tuple[torch.Tensor, torch.Tensor]:
    bsz, nf, height, width, _ = shape
    g = torch.Generator().manual_seed(seed)
    pair = [torch.randn(bsz, nf, height, width, generator=g) for _ in range(2)]
    if channels_last:
        pair = [t.contiguous(memory_format=torch.channels_last) for t in pair]
    return pair[0], pair[1]


@NATIVE
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("storage", [torch.float32, torch.float16])
def test_native_left_volume_matches_the_float64_reference(shape: tuple[int, ...], storage: torch.dtype) -> None:
    feat_l, feat_r = _features(shape, seed=sum(shape), channels_last=shape[0] == 1)
    max_disp = shape[-1]
    ref = _reference_left(feat_l, feat_r, max_disp, invalid=0.75)
    got = dot_product_left_volume(feat_l, feat_r, max_disp, storage=storage, invalid_value=0.75, backend="native")
    assert got.dtype == storage and got.shape == ref.shape and got.is_contiguous()
    tol = 1e-5 * shape[1] if storage == torch.float32 else 2e-3 * ref.abs().max().item()
    assert (got.double() - ref).abs().max().item() <= tol
    invalid = torch.ones_like(ref, dtype=torch.bool)
    for d in range(min(max_disp, shape[3])):
        invalid[:, d, :, d:] = False
    assert (got[invalid] == 0.75).all()
    # the tensor code gives the same values within float32 rounding (then the same float16 roundings, or one ulp)
    torch_vol = dot_product_left_volume(feat_l, feat_r, max_disp, storage=storage, invalid_value=0.75,
                                        backend="torch")
    ulp = 1e-5 * shape[1] if storage == torch.float32 else 1e-3 * ref.abs().max().item()
    assert (got.double() - torch_vol.double()).abs().max().item() <= ulp


@NATIVE
@pytest.mark.parametrize("shape", SHAPES[:3])
def test_native_both_views_equal_the_tensor_code(shape: tuple[int, ...]) -> None:
    feat_l, feat_r = _features(shape, seed=3, channels_last=True)
    max_disp = shape[-1]
    native_l, native_r = dot_product_cost_volume(feat_l, feat_r, max_disp, backend="native")
    torch_l, torch_r = dot_product_cost_volume(feat_l, feat_r, max_disp, backend="torch")
    torch.testing.assert_close(native_l, torch_l, rtol=0, atol=1e-5 * shape[1])
    torch.testing.assert_close(native_r, torch_r, rtol=0, atol=1e-5 * shape[1])
    ref = _reference_left(feat_l, feat_r, max_disp, invalid=1.0)
    torch.testing.assert_close(native_l.double(), ref, rtol=0, atol=1e-5 * shape[1])


@NATIVE
def test_native_bfloat16_products_are_float32_sums_of_the_rounded_features() -> None:
    feat_l, feat_r = _features((1, 64, 4, 60, 24), seed=5, channels_last=True)
    rounded = [t.to(torch.bfloat16).float() for t in (feat_l, feat_r)]
    ref = _reference_left(rounded[0], rounded[1], 24, invalid=1.0)
    native_vol = dot_product_left_volume(feat_l, feat_r, 24, dtype=torch.bfloat16, backend="native")
    torch_vol = dot_product_left_volume(feat_l, feat_r, 24, dtype=torch.bfloat16, backend="torch")
    scale = ref.abs().max().item()
    assert (native_vol.double() - ref).abs().max().item() <= 1e-5 * 64
    # the tensor code rounds each sum to bfloat16 (8 significant bits): within that of the native volume
    assert (torch_vol.double() - ref).abs().max().item() <= 2**-8 * scale
    assert (torch_vol.double() - ref).abs().max().item() > (native_vol.double() - ref).abs().max().item()


def test_backend_choice_and_fallback_without_a_registered_builder(monkeypatch: pytest.MonkeyPatch) -> None:
    feat_l, feat_r = _features((1, 4, 3, 12, 5), seed=7, channels_last=False)
    with pytest.raises(InputError, match="backend"):
        dot_product_left_volume(feat_l, feat_r, 5, backend="fast")
    with pytest.raises(InputError, match="float64"):
        dot_product_left_volume(feat_l.double(), feat_r.double(), 5, backend="native")
    expected = _reference_left(feat_l, feat_r, 5, invalid=1.0)
    monkeypatch.setattr(cost_volume, "_native_dot_volume", None)
    got = dot_product_left_volume(feat_l, feat_r, 5)  # auto: the tensor code
    torch.testing.assert_close(got.double(), expected, rtol=0, atol=1e-5)
    with pytest.raises(InputError, match="no native builder"):
        dot_product_left_volume(feat_l, feat_r, 5, backend="native")
    with pytest.raises(InputError, match="no native builder"):
        dot_product_cost_volume(feat_l, feat_r, 5, backend="native")


def test_auto_uses_the_registered_builder(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[torch.Size, torch.dtype, bool]] = []

    def builder(left_rows: torch.Tensor, right_rows: torch.Tensor, out: torch.Tensor, invalid: float,
                required: bool) -> bool:
        calls.append((left_rows.shape, out.dtype, required))
        return False  # unavailable: the caller runs the tensor code

    monkeypatch.setattr(cost_volume, "_native_dot_volume", builder)
    feat_l, feat_r = _features((1, 4, 3, 12, 5), seed=8, channels_last=False)
    got = dot_product_left_volume(feat_l, feat_r, 5, storage=torch.float16)
    assert calls == [(torch.Size([1, 3, 12, 4]), torch.float16, False)]
    torch.testing.assert_close(got.double(), _reference_left(feat_l, feat_r, 5, 1.0), rtol=0, atol=1e-2)
    dot_product_left_volume(feat_l, feat_r, 5, backend="torch")
    assert len(calls) == 1
