"""The int16 one-volume SGM kernel: bit for bit the float32 kernel on integer inputs, close on real-valued ones."""

from __future__ import annotations

import pytest
import torch

from stereo_lightning.errors import InputError
from stereo_lightning.postprocess import native

from .helpers import NATIVE, ad_volume, shifted_pair

pytestmark = NATIVE

# integer penalties (P2 32 / 16 / 8, P1 = P2 / 4, the alpha1 transition P2 / 8) and costs: every float32 value is an
# integer (times 0.25 for the mean of the paths), so both kernels compute the same numbers
PENALTIES = dict(p2=32.0, ratio=0.25, q1=2.0, q2=2.0, alpha1=2.0, tau=0.3)
UNIT_SCALE = (0.0, 1.0, 40, [32, 16, 8], [8, 4, 2], [4, 2, 1])


def _run(raw: torch.Tensor, direction: int, border: int, precision: str, quantisation=None, invalid: float = 40.0,
         seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    bsz, _, height, width = raw.shape
    g = torch.Generator().manual_seed(seed)
    ref, other = torch.rand(bsz, height, width, generator=g), torch.rand(bsz, height, width, generator=g)
    work = torch.empty_like(raw)
    pen = PENALTIES
    disp = native.sgm4_one_volume(raw, work, ref, other, direction, border, invalid, pen["p2"], pen["ratio"],
                                  pen["q1"], pen["q2"], pen["alpha1"], pen["tau"], normalize=False, write_back=True,
                                  precision=precision, quantisation=quantisation)
    return disp, work


@pytest.mark.parametrize("shape", [(1, 5, 6, 7), (2, 6, 7, 9), (2, 7, 8, 70), (1, 40, 12, 150)])
@pytest.mark.parametrize("direction", [-1, 1])
@pytest.mark.parametrize("border", [0, 2])
@pytest.mark.parametrize("storage", [torch.float32, torch.float16])
def test_int16_equals_float32_bit_for_bit_on_integer_inputs(shape, direction, border, storage) -> None:
    g = torch.Generator().manual_seed(sum(shape) + direction + border)
    raw = torch.randint(0, 41, shape, generator=g).to(storage)  # 40 = the invalid cost
    disp_f, post_f = _run(raw.float(), direction, border, "float32")
    disp_i, post_i = _run(raw, direction, border, "int16", UNIT_SCALE)
    assert torch.equal(disp_i, disp_f)
    # the written-back volume: the float kernel's, shifted by its per-pixel minimum (exact integers / 4)
    shifted = post_f - post_f.min(dim=1, keepdim=True).values
    assert torch.equal(post_i.float(), shifted)


def test_int16_close_to_float32_on_a_real_valued_volume() -> None:
    left, right = shifted_pair(40, 90, 6, seed=3)
    noise = 0.05 * torch.rand(1, 24, 40, 90, generator=torch.Generator().manual_seed(4))
    raw = (ad_volume(left, right, 24, direction=-1) + noise).clamp(max=1.0)
    disp_f, post_f = _run(raw, -1, 0, "float32", invalid=1.0)
    disp_i, post_i = _run(raw, -1, 0, "int16", invalid=1.0)
    agree = (disp_f == disp_i).float().mean().item()
    assert agree > 0.99, agree
    shifted = post_f - post_f.min(dim=1, keepdim=True).values
    scale = native.int16_quantisation(0.0, 1.0, **{k: PENALTIES[k] for k in ("p2", "ratio", "q1", "q2", "alpha1")})[1]
    # four paths of a few hundred steps each, one rounding of half a quantum per cost and penalty
    assert (post_i - shifted).abs().max().item() < 200 * 4 / scale


def test_int16_quantisation_keeps_the_path_values_in_range() -> None:
    offset, scale, qmax, p2q, p1hq, p1vq = native.int16_quantisation(-1.0, 1.0, 24.3, 2.3 / 24.3, 4.0, 2.0, 1.5)
    assert offset == -1.0 and qmax == round(2.0 * scale)
    assert qmax + max(p2q) + max(p1hq + p1vq) <= native.INT16_PATH_LIMIT + 2
    assert p2q == [round(scale * p) for p in (24.3, 24.3 / 4, 24.3 / 8)]
    assert p1hq[0] == round(scale * 2.3) and p1vq[0] == round(scale * 2.3 / 1.5)


def test_precision_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("STEREO_LIGHTNING_SGM_PRECISION", raising=False)
    assert native.sgm_precision() == "float32"
    monkeypatch.setenv("STEREO_LIGHTNING_SGM_PRECISION", "int16")
    assert native.sgm_precision() == "int16"
    assert native.sgm_precision("float32") == "float32"
    monkeypatch.setenv("STEREO_LIGHTNING_SGM_PRECISION", "int8")
    with pytest.raises(InputError, match="STEREO_LIGHTNING_SGM_PRECISION"):
        native.sgm_precision()
    with pytest.raises(InputError, match="precision"):
        native.sgm_precision("half")
