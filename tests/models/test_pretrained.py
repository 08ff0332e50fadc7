"""Pretrained MC-CNN weights from the CNES ``mccnn`` package: key mapping, errors, parity with the package."""

from __future__ import annotations

import importlib.util
import itertools
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from stereo_lightning.models import MCCNNAccurate, MCCNNFast
from stereo_lightning.models.layers import l2_normalize
from stereo_lightning.models.pretrained import (
    MCCNN_PIP_HINT,
    convert_mccnn_state_dict,
    load_mccnn_pretrained,
    mccnn_weights_path,
)

HAS_MCCNN = importlib.util.find_spec("mc_cnn") is not None
needs_mccnn = pytest.mark.skipif(
    not HAS_MCCNN, reason=f"the CNES 'mccnn' package is not installed (`{MCCNN_PIP_HINT}`)"
)


# ----------------------------------------------------------------------------- synthetic package-layout checkpoints
def _package_layout(
    num_layers: int, features: int, in_channels: int = 1, fc_layers: int = 0, fc_units: int = 16, seed: int = 0
) -> dict[str, Tensor]:
    """A state dict laid out like the package's ``FastMcCnn`` / ``AccMcCnn`` (Sequential with ReLUs in between)."""
    g = torch.Generator().manual_seed(seed)
    state = {}
    for i in range(num_layers):
        c_in = in_channels if i == 0 else features
        state[f"conv_blocks.{2 * i}.weight"] = torch.randn(features, c_in, 3, 3, generator=g) * 0.3
        state[f"conv_blocks.{2 * i}.bias"] = torch.randn(features, generator=g) * 0.1
    if fc_layers:
        sizes = [2 * features] + [fc_units] * fc_layers + [1]
        for j, (a, b) in enumerate(itertools.pairwise(sizes)):
            state[f"fl_blocks.{2 * j}.weight"] = torch.randn(b, a, generator=g) / a**0.5
            state[f"fl_blocks.{2 * j}.bias"] = torch.randn(b, generator=g) * 0.1
    return state


def _reference_tower(state: dict[str, Tensor], x: Tensor, relu_last: bool) -> Tensor:
    """The package's unpadded tower, written out from the raw tensors."""
    n = sum(1 for k in state if k.startswith("conv_blocks") and k.endswith("weight"))
    for i in range(n):
        x = F.conv2d(x, state[f"conv_blocks.{2 * i}.weight"], state[f"conv_blocks.{2 * i}.bias"])
        if i < n - 1 or relu_last:
            x = F.relu(x)
    return x


def _reference_similarity(state: dict[str, Tensor], ul: Tensor, ur: Tensor) -> Tensor:
    """The package's accurate head: ``sigmoid(MLP(concat(u_L, u_R)))``, a similarity (1 = match)."""
    x = torch.cat([ul, ur], dim=1)
    n = sum(1 for k in state if k.startswith("fl_blocks") and k.endswith("weight"))
    for j in range(n):
        x = F.linear(x, state[f"fl_blocks.{2 * j}.weight"], state[f"fl_blocks.{2 * j}.bias"])
        x = F.relu(x) if j < n - 1 else torch.sigmoid(x)
    return x.squeeze(1)


def test_convert_fast_reads_architecture_from_shapes() -> None:
    state = _package_layout(num_layers=4, features=8, in_channels=3)
    kind, kwargs, ours = convert_mccnn_state_dict({"model": state, "epoch": 3})
    assert kind == "fast"
    assert kwargs == {"in_channels": 3, "num_layers": 4, "num_features": 8}
    assert sorted(ours) == sorted(MCCNNFast(**kwargs).state_dict())
    assert torch.equal(ours["convs.3.weight"], state["conv_blocks.6.weight"])
    assert ours["convs.0.weight"].data_ptr() != state["conv_blocks.0.weight"].data_ptr()


def test_convert_accurate_negates_the_output_layer_only() -> None:
    state = _package_layout(num_layers=3, features=6, fc_layers=2, fc_units=10)
    kind, kwargs, ours = convert_mccnn_state_dict({f"module.{k}": v for k, v in state.items()})
    assert kind == "accurate"
    assert kwargs == {"in_channels": 1, "num_layers": 3, "num_features": 6, "fc_layers": 2, "fc_units": 10}
    assert sorted(ours) == sorted(MCCNNAccurate(**kwargs).state_dict())
    assert torch.equal(ours["decision.layers.1.weight"], state["fl_blocks.2.weight"])
    assert torch.equal(ours["decision.layers.2.weight"], -state["fl_blocks.4.weight"])
    assert torch.equal(ours["decision.layers.2.bias"], -state["fl_blocks.4.bias"])


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda s: s.update({"conv_blocks.1.running_mean": torch.zeros(4)}), "unmatched key.*running_mean"),
        (lambda s: s.update({"head.weight": torch.zeros(4)}), "unmatched key.*head.weight"),
        (lambda s: s.update({"conv_blocks.2.weight": torch.zeros(4, 5, 3, 3)}), r"conv_blocks.2.weight has shape"),
        (lambda s: s.update({"conv_blocks.0.weight": torch.zeros(4, 1, 5, 5)}), r"\(F, C, 3, 3\)"),
        (lambda s: s.update({"conv_blocks.4.bias": torch.zeros(3)}), r"conv_blocks.4.bias has shape"),
        (lambda s: s.pop("conv_blocks.2.bias"), r"conv_blocks.2 has no \['bias'\]"),
        (lambda s: s.update({"conv_blocks.8.weight": torch.zeros(4, 4, 3, 3)}), "Sequential indices"),
        (lambda s: s.update({"fl_blocks.0.weight": torch.zeros(1, 7), "fl_blocks.0.bias": torch.zeros(1)}), ">= 2"),
        (lambda s: s.update({"conv_blocks.0.bias": torch.zeros(4, dtype=torch.long)}), "floating-point"),
    ],
)
def test_convert_fails_loudly(edit, match) -> None:
    state = _package_layout(num_layers=3, features=4)
    edit(state)
    with pytest.raises((ValueError, TypeError), match=match):
        convert_mccnn_state_dict(state)


def test_convert_rejects_bad_decision_shapes() -> None:
    state = _package_layout(num_layers=2, features=4, fc_layers=2, fc_units=8)
    state["fl_blocks.0.weight"] = torch.zeros(8, 9)
    with pytest.raises(ValueError, match=r"fl_blocks.0.weight has shape \(8, 9\), expected \(8, 8\)"):
        convert_mccnn_state_dict(state)
    state = _package_layout(num_layers=2, features=4, fc_layers=2, fc_units=8)
    state["fl_blocks.4.weight"] = torch.zeros(2, 8)
    with pytest.raises(ValueError, match=r"fl_blocks.4.weight has shape \(2, 8\), expected \(1, 8\)"):
        convert_mccnn_state_dict(state)
    with pytest.raises(TypeError, match="mapping"):
        convert_mccnn_state_dict([1, 2])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="empty"):
        convert_mccnn_state_dict({})


def test_loaded_synthetic_checkpoint_matches_the_reference_computation(tmp_path: Path) -> None:
    """Save package-layout checkpoints, load them, and compare with the package's formulas written out."""
    torch.manual_seed(1)
    patches = torch.randn(3, 7, 1, 7, 7)  # (left, pos, neg) x B x 1 x 7 x 7 (3 layers -> 7x7)
    fast_state = _package_layout(num_layers=3, features=8, seed=2)
    torch.save({"model": fast_state, "epoch": 1}, tmp_path / "fast.pt")
    fast = load_mccnn_pretrained("fast", tmp_path / "fast.pt")
    assert isinstance(fast, MCCNNFast) and not fast.training and fast.patch_size == 7
    ref = [F.normalize(_reference_tower(fast_state, p, relu_last=False), dim=1).flatten(1) for p in patches]
    expected = -(ref[0] * ref[1]).sum(1)
    torch.testing.assert_close(fast.pair_cost(fast(patches[0], patches[1])), expected, atol=1e-4, rtol=0)

    acc_state = _package_layout(num_layers=3, features=8, fc_layers=2, fc_units=12, seed=3)
    torch.save({"model": acc_state}, tmp_path / "acc.pt")
    acc = load_mccnn_pretrained("accurate", tmp_path / "acc.pt")
    assert isinstance(acc, MCCNNAccurate) and len(acc.decision.layers) == 3
    ul, ur = (_reference_tower(acc_state, p, relu_last=True).flatten(1) for p in patches[:2])
    similarity = _reference_similarity(acc_state, ul, ur)
    # Package cost = -similarity; ours = 1 - similarity.
    torch.testing.assert_close(acc.pair_cost(acc(patches[0], patches[1])), 1 - similarity, atol=1e-6, rtol=0)


def test_wrong_files_give_errors_naming_them(tmp_path: Path) -> None:
    text = tmp_path / "notes.pt"
    text.write_text("not a checkpoint")
    with pytest.raises(ValueError, match=r"notes\.pt is not a readable PyTorch checkpoint"):
        load_mccnn_pretrained("fast", text)
    other = tmp_path / "other_net.pt"
    torch.save(nn.Linear(3, 2).state_dict(), other)
    with pytest.raises(ValueError, match=r"other_net\.pt is not an mccnn MC-CNN checkpoint: unmatched key.*weight"):
        load_mccnn_pretrained("fast", other)
    fast_file = tmp_path / "fast_weights.pt"
    torch.save({"model": _package_layout(num_layers=2, features=4)}, fast_file)
    with pytest.raises(ValueError, match=r"fast_weights\.pt holds MC-CNN-fast weights, but variant='accurate'"):
        load_mccnn_pretrained("accurate", fast_file)
    with pytest.raises(FileNotFoundError, match=r"missing\.pt not found"):
        load_mccnn_pretrained("fast", tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="variant must be one of"):
        load_mccnn_pretrained("hybrid", fast_file)  # type: ignore[arg-type]


def test_missing_package_names_the_pip_command(monkeypatch: pytest.MonkeyPatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "mc_cnn" else real(name, *a))
    with pytest.raises(ModuleNotFoundError, match=r"pip install --no-deps mccnn==1\.4\.1"):
        mccnn_weights_path("fast")
    with pytest.raises(ModuleNotFoundError, match="mccnn"):
        load_mccnn_pretrained("accurate")


def test_weights_path_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="variant"):
        mccnn_weights_path("slow")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="dataset"):
        mccnn_weights_path("fast", "kitti")  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- parity with the installed package
def _package_fast() -> nn.Module:
    mod = pytest.importorskip("mc_cnn.model.mc_cnn_fast", reason=f"mccnn not installed (`{MCCNN_PIP_HINT}`)")
    net = mod.FastMcCnn()
    net.load_state_dict(torch.load(mccnn_weights_path("fast"), map_location="cpu", weights_only=True)["model"])
    return net.eval()


def _package_accurate(infer: bool) -> nn.Module:
    mod = pytest.importorskip("mc_cnn.model.mc_cnn_accurate", reason=f"mccnn not installed (`{MCCNN_PIP_HINT}`)")
    net = mod.AccMcCnnInfer() if infer else mod.AccMcCnn()
    state = torch.load(mccnn_weights_path("accurate"), map_location="cpu", weights_only=True)["model"]
    net.load_state_dict(state)
    return net.eval()


def _texture(h: int, w: int, seed: int) -> Tensor:
    """A smooth random texture (descriptor norms like those of real images), standardised."""
    g = torch.Generator().manual_seed(seed)
    x = F.avg_pool2d(torch.randn(1, 1, h + 2, w + 2, generator=g), 3, stride=1)
    return (x - x.mean()) / x.std()


def _stereo_pair(h: int, w: int, shift: int, seed: int) -> tuple[Tensor, Tensor]:
    """Left image and a right image whose content is the left one shifted by ``shift`` (plus noise)."""
    big = _texture(h, w + shift, seed)  # left(x) = big(x) = right(x - shift)
    left = big[..., :w].contiguous()
    right = big[..., shift:].contiguous() + 0.05 * _texture(h, w, seed + 1)
    return left, right


@needs_mccnn
@pytest.mark.parametrize("dataset", ["mb", "dfc"])
@pytest.mark.parametrize("variant", ["fast", "accurate"])
def test_shipped_weights_architecture(variant: str, dataset: str) -> None:
    path = mccnn_weights_path(variant, dataset)  # type: ignore[arg-type]
    assert path.is_file() and path.parent.name == "weights" and path.parent.parent.name == "mc_cnn"
    assert path.name.startswith(f"mc_cnn_{variant}_")
    net = load_mccnn_pretrained(variant, dataset=dataset)  # type: ignore[arg-type]
    assert net.num_layers == 5 and net.patch_size == 11 and net.in_channels == 1
    if variant == "fast":
        assert isinstance(net, MCCNNFast) and net.num_features == 64
    else:
        assert isinstance(net, MCCNNAccurate) and net.num_features == 112
        assert len(net.decision.layers) == 4 and net.decision.layers[0].out_features == 384


@needs_mccnn
def test_fast_descriptors_and_patch_cost_equal_the_package() -> None:
    pkg = _package_fast()
    net = load_mccnn_pretrained("fast")
    image = _texture(30, 36, seed=0)
    with torch.no_grad():
        raw = pkg.conv_blocks(image)
        torch.testing.assert_close(net.describe(image), raw, atol=2e-6, rtol=1e-5)
        # Full-image (same-padded) descriptors agree wherever the 11x11 window lies inside the image.
        torch.testing.assert_close(net.describe(image, same_padding=True)[..., 5:-5, 5:-5], raw, atol=2e-6, rtol=1e-5)
        torch.manual_seed(0)
        sample = torch.cat([_texture(11, 11, seed=s) for s in range(12)]).view(4, 3, 11, 11)
        left, pos, _neg = pkg(sample, training=True)
        expected = -(left * pos).flatten(1).sum(1)
        ours = net.pair_cost(net(sample[:, 0:1], sample[:, 1:2]))
    # The only difference is the L2 normalisation: x / sqrt(|x|^2 + 1e-5) here, x / max(|x|, 1e-12) there.
    torch.testing.assert_close(ours, expected, atol=5e-5, rtol=0)
    desc = net.describe(torch.cat([sample[:, 0:1], sample[:, 1:2]])).flatten(1)
    exact = -(l2_normalize(desc[:4], eps=1e-12) * l2_normalize(desc[4:], eps=1e-12)).sum(1)
    torch.testing.assert_close(exact, expected, atol=2e-6, rtol=0)


@needs_mccnn
def test_fast_cost_volume_equals_the_package_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("STEREO_LIGHTNING_TOWER_PRECISION", "float")  # the package's kernel is the float tower's
    bind = pytest.importorskip("mc_cnn.cost_volume_cpp.cost_volume_bind", reason="mccnn cost-volume kernel missing")
    pkg = _package_fast()
    net = load_mccnn_pretrained("fast")
    num_d, shift = 9, 4
    left, right = _stereo_pair(34, 52, shift, seed=3)
    with torch.no_grad():
        fl, fr = (pkg(x[0, 0], training=False).numpy() for x in (left, right))
    hwc = [np.ascontiguousarray(f.transpose(1, 2, 0)) for f in (fl, fr)]
    cv = bind.cv_pixelmajor(hwc[0], hwc[1], -(num_d - 1), 0)  # (H-10, W-10, D), disparities -(D-1) .. 0
    theirs = torch.from_numpy(cv).permute(2, 0, 1).flip(0)  # plane d <-> package disparity -d
    cost_l, cost_r = net.cost_volume(left, right, num_d)
    ours = cost_l[0, :, 5:-5, 5:-5]
    known = torch.isfinite(theirs)
    assert known[:, :, num_d:-8].all()  # the package leaves only borders undefined
    torch.testing.assert_close(ours[known], theirs[known], atol=5e-5, rtol=0)
    # The shift is found by both at every interior pixel of the synthetic pair.
    interior = (slice(None), slice(num_d, -8))
    assert (theirs.argmin(0)[interior] == shift).float().mean() > 0.95
    assert torch.equal(ours.argmin(0)[interior], theirs.argmin(0)[interior])
    # The package has no cost where x - d < 0 (NaN); ours is 1 there, the maximum cost.
    assert torch.isnan(theirs[3, :, :3]).all() and (cost_l[0, 3, :, :3] == 1).all()
    # Both views hold the same pair scores (away from the fixBorder columns).
    torch.testing.assert_close(cost_r[0, 3, :, 5:44], cost_l[0, 3, :, 8:47])


@needs_mccnn
def test_accurate_patch_cost_equals_the_package() -> None:
    pkg = _package_accurate(infer=False)
    net = load_mccnn_pretrained("accurate")
    sample = torch.cat([_texture(11, 11, seed=s) for s in range(15)]).view(5, 3, 11, 11)
    sample[:, 1] = sample[:, 0] + 0.05 * sample[:, 1]  # a near-match, so that both cost ranges are exercised
    with torch.no_grad():
        sim_pos, sim_neg = pkg(sample)
        torch.testing.assert_close(net.describe(sample[:, :1]), pkg.conv_blocks(sample[:, :1]), atol=2e-6, rtol=1e-5)
        out_pos, out_neg = net.forward_triplet(sample[:, 0:1], sample[:, 1:2], sample[:, 2:3])
    # Package cost = -sigmoid(z); ours = sigmoid(-z) = 1 + package cost.
    torch.testing.assert_close(net.pair_cost(out_pos), 1 - sim_pos.view(-1), atol=2e-6, rtol=0)
    torch.testing.assert_close(net.pair_cost(out_neg), 1 - sim_neg.view(-1), atol=2e-6, rtol=0)
    assert (sim_pos.view(-1) > sim_neg.view(-1)).all()


@needs_mccnn
def test_accurate_cost_volume_equals_the_package() -> None:
    pkg = _package_accurate(infer=True)
    net = load_mccnn_pretrained("accurate")
    num_d, shift = 6, 2
    left, right = _stereo_pair(24, 40, shift, seed=5)
    theirs = torch.from_numpy(pkg(left[0, 0], right[0, 0], -(num_d - 1), 0)).permute(2, 0, 1).flip(0)
    cost_l, _ = net.cost_volume(left, right, num_d)
    ours = cost_l[0, :, 5:-5, 5:-5]
    known = torch.isfinite(theirs)
    assert known[:, :, num_d:].all() and not known[1:, :, 0].any()
    torch.testing.assert_close(ours[known], theirs[known] + 1, atol=1e-5, rtol=0)
    # The sigmoid saturates at the match: the package's -s sits within float32 steps (6e-8) of -1 where our
    # 1 - s = sigmoid(-z) keeps full precision, so the two argmins are only compared where the package's best
    # two disparities are clearly apart.
    top2 = theirs[:, :, num_d:].topk(2, dim=0, largest=False).values
    clear = (top2[1] - top2[0]) > 1e-5
    assert clear.float().mean() > 0.3
    assert torch.equal(ours.argmin(0)[:, num_d:][clear], theirs.argmin(0)[:, num_d:][clear])
    # The Middlebury weights score d and d + 1 alike on an integer shift (the package trains positives at
    # floor(d) and floor(d) + 1, negatives only at smaller disparities): the source of their +0.5 px bias.
    picked = ours.argmin(0)[:, num_d:]
    assert ((picked == shift) | (picked == shift + 1)).all()
    assert (picked == shift + 1).float().mean() > 0.2


@needs_mccnn
@pytest.mark.realdata
def test_fast_weights_on_a_real_pair(realdata: Path) -> None:
    """WTA of the pretrained fast network on Middlebury 2001 ``bull`` (measured: 3.2 % bad-2)."""
    from stereo_lightning.data.datasets import ManifestDataset
    from stereo_lightning.data.transforms import normalize_image, to_gray
    from stereo_lightning.postprocess.disparity import winner_takes_all

    sample = ManifestDataset(realdata / "scenes.json", include="mb2001_bull")[0]
    left, right = (normalize_image(to_gray(sample[k]))[None] for k in ("left", "right"))
    net = load_mccnn_pretrained("fast")
    cost_l, _ = net.cost_volume(left, right, sample["max_disp"])
    disp = winner_takes_all(cost_l)[0, 0]
    valid = sample["valid"]
    bad2 = ((disp - sample["disp"][0]).abs()[valid] > 2).float().mean().item()
    assert bad2 < 0.05
