"""Matching-cost networks: shapes, receptive fields, heads, λ gates, shortcut variants, initialisation."""

from __future__ import annotations

import math
from typing import Any

import pytest
import torch
from torch import nn

from stereo_lightning.errors import InputError
from stereo_lightning.losses import HybridLoss
from stereo_lightning.models import (
    LambdaResMatch,
    MatchingNetwork,
    MCCNNAccurate,
    MCCNNFast,
    ResMatchAccurate,
    ResMatchFast,
    ResMatchHybrid,
)
from stereo_lightning.models.layers import (
    DecisionMLP,
    InnerResidualBlock,
    LambdaScale,
    OuterResidualBlock,
    l2_normalize,
    torch7_init_,
)

SHORTCUTS = ["lambda", "identity", "conv", "conv_lambda", "none"]

# (constructor, kwargs, expected patch size, expected output keys)
CONFIGS = [
    (MCCNNFast, {}, 9, {"similarity"}),
    (MCCNNFast, {"num_layers": 5, "num_features": 8}, 11, {"similarity"}),
    (MCCNNAccurate, {"num_features": 8, "fc_units": 16}, 9, {"logit"}),
    (MCCNNAccurate, {"num_layers": 5, "num_features": 8, "fc_layers": 3, "fc_units": 16}, 11, {"logit"}),
    (ResMatchFast, {"num_features": 8}, 11, {"similarity"}),
    (ResMatchAccurate, {"num_features": 8, "fc_units": 16}, 11, {"logit"}),
    (ResMatchHybrid, {"num_features": 8, "fc_units": 16, "in_channels": 3}, 11, {"similarity", "logit"}),
    (LambdaResMatch, {"num_stacks": 3, "num_features": 8, "fc_units": 16}, 7, {"similarity", "logit"}),
]
IDS = [f"{cls.__name__}-{i}" for i, (cls, *_rest) in enumerate(CONFIGS)]


@pytest.mark.parametrize(("cls", "kwargs", "patch", "keys"), CONFIGS, ids=IDS)
def test_patch_gives_one_descriptor(cls, kwargs, patch, keys) -> None:
    torch.manual_seed(0)
    net = cls(**kwargs)
    assert isinstance(net, MatchingNetwork)
    assert net.patch_size == patch
    c = net.in_channels
    left, right = torch.randn(5, c, patch, patch), torch.randn(5, c, patch, patch)
    desc = net.describe(left)
    assert desc.shape == (5, net.num_features, 1, 1)
    out = net(left, right)
    assert set(out) == keys
    assert all(v.shape == (5,) for v in out.values())
    cost = net.pair_cost(out)
    assert cost.shape == (5,)
    if "logit" in out:
        torch.testing.assert_close(cost, torch.sigmoid(out["logit"]))
    else:
        torch.testing.assert_close(cost, -out["similarity"])
    # one pixel less than the receptive field: no valid output
    with pytest.raises(ValueError, match="receptive field"):
        net.describe(torch.randn(1, c, patch - 1, patch - 1))
    with pytest.raises(ValueError, match="left"):
        net(torch.randn(1, c, patch - 1, patch - 1), torch.randn(1, c, patch - 1, patch - 1))
    with pytest.raises(ValueError, match="right"):
        net(left, torch.randn(5, c, patch + 2, patch + 2))
    with pytest.raises(ValueError, match="channels"):
        net.describe(torch.randn(1, c + 1, patch, patch))


@pytest.mark.parametrize(("cls", "kwargs", "patch", "keys"), CONFIGS, ids=IDS)
def test_same_padding_keeps_size(cls, kwargs, patch, keys) -> None:
    net = cls(**kwargs)
    image = torch.randn(2, net.in_channels, 13, 17)
    desc = net.describe(image, same_padding=True)
    assert desc.shape == (2, net.num_features, 13, 17)
    # an unpadded pass over the same image shrinks each side by (p - 1) / 2
    assert net.describe(image).shape[-2:] == (13 - patch + 1, 17 - patch + 1)


def test_similarity_is_cosine_of_descriptors() -> None:
    torch.manual_seed(0)
    net = MCCNNFast(num_features=16)
    left, right = torch.randn(4, 1, 9, 9), torch.randn(4, 1, 9, 9)
    ul, ur = net.describe(left).flatten(1), net.describe(right).flatten(1)
    nl = (ul.pow(2).sum(1, keepdim=True) + 1e-5).sqrt()
    nr = (ur.pow(2).sum(1, keepdim=True) + 1e-5).sqrt()
    expected = (ul / nl * ur / nr).sum(1)
    torch.testing.assert_close(net(left, right)["similarity"], expected)
    assert torch.all(net(left, left)["similarity"] > 0.999)
    # MC-CNN-fast: no ReLU after the last convolution, so descriptors take negative values
    assert (ul < 0).any()
    # hybrid: the similarity is the cosine, the decision head sees the raw descriptors
    hyb = ResMatchHybrid(num_stacks=1, num_features=8, fc_units=8)
    u = hyb.describe(left[..., :3, :3]).flatten(1)
    norm2 = u.pow(2).sum(1)
    torch.testing.assert_close(hyb(left[..., :3, :3], left[..., :3, :3])["similarity"], norm2 / (norm2 + 1e-5))
    raw = ResMatchFast(num_stacks=1, num_features=8, normalize_fast=False)
    d = raw.describe(left[..., :3, :3]).flatten(1)
    torch.testing.assert_close(raw(left[..., :3, :3], left[..., :3, :3])["similarity"], d.pow(2).sum(1))


def test_accurate_has_relu_after_last_conv() -> None:
    net = MCCNNAccurate(num_features=8, fc_units=8)
    assert (net.describe(torch.randn(20, 1, 9, 9)) >= 0).all()


def test_forward_triplet_equals_two_forwards() -> None:
    torch.manual_seed(0)
    net = ResMatchHybrid(num_stacks=2, num_features=8, fc_units=8)
    left, pos, neg = (torch.randn(3, 1, 5, 5) for _ in range(3))
    out_pos, out_neg = net.forward_triplet(left, pos, neg)
    ref_pos, ref_neg = net(left, pos), net(left, neg)
    for key in ("similarity", "logit"):
        torch.testing.assert_close(out_pos[key], ref_pos[key])
        torch.testing.assert_close(out_neg[key], ref_neg[key])
    with pytest.raises(ValueError, match="batch sizes"):
        net.forward_triplet(left, pos[:2], neg)


def test_decision_layer_counts() -> None:
    def linear_sizes(net):
        return [(m.in_features, m.out_features) for m in net.decision.layers]

    assert linear_sizes(MCCNNAccurate()) == [(224, 384), (384, 384), (384, 384), (384, 384), (384, 1)]
    assert len(MCCNNAccurate(num_layers=5, fc_layers=3).decision.layers) == 4
    assert len(ResMatchAccurate().decision.layers) == 5  # 4 hidden
    assert len(ResMatchHybrid().decision.layers) == 6  # 5 hidden, as in the code
    assert len(LambdaResMatch(head="accurate", fc_layers=3).decision.layers) == 4
    assert ResMatchFast().decision is None
    assert MCCNNFast().decision is None


def test_reference_parameter_counts() -> None:
    # MC-CNN-fast KITTI: 1->64 then 3 x 64->64 3x3 convs with biases
    assert sum(p.numel() for p in MCCNNFast().parameters()) == (9 * 64 + 64) + 3 * (9 * 64 * 64 + 64)
    conv112 = 9 * 112 * 112 + 112
    tower = (9 * 112 + 112) + 4 * conv112 + 5 * 2 * 2 * conv112  # scaling convs + 10 inner blocks of 2 convs
    lambdas = 10 + 5
    fc = (224 * 384 + 384) + 3 * (384 * 384 + 384) + (384 + 1)
    assert sum(p.numel() for p in ResMatchAccurate().parameters()) == tower + lambdas + fc


def test_full_receptive_field() -> None:
    assert MCCNNFast().full_receptive_field == 9
    assert ResMatchFast().full_receptive_field == 1 + 2 * (5 + 5 * 2)
    assert ResMatchHybrid().full_receptive_field == 51
    net = ResMatchFast(num_stacks=2, num_features=4)
    r = net.full_receptive_field
    assert r == 13
    m = (r - 1) // 2
    # the padded tower's descriptor at (m, m) sees rows and columns 0 .. r - 1, and nothing beyond
    x = torch.randn(1, 1, r + 4, r + 4)
    ref = net.describe(x, same_padding=True)[..., m, m]
    inside, outside = x.clone(), x.clone()
    inside[..., r - 1, :] += 5.0
    outside[..., r, :] += 5.0
    outside[..., :, r] += 5.0
    assert not torch.allclose(net.describe(inside, same_padding=True)[..., m, m], ref)
    torch.testing.assert_close(net.describe(outside, same_padding=True)[..., m, m], ref)


def test_lambda_names_and_values() -> None:
    hyb = ResMatchHybrid()
    values = hyb.lambda_values()
    assert len(values) == 15  # 10 inner + 5 outer
    assert set(values) == {f"stack{i}.inner{k}" for i in range(5) for k in range(2)} | {
        f"stack{i}.outer" for i in range(5)
    }
    assert all(v == 1.0 for v in values.values())
    assert hyb.outer_lambda_products() == {f"stack{i}": 2.0 for i in range(5)}
    fast = ResMatchFast()
    assert set(fast.lambda_values()) == {f"stack{i}.inner0" for i in range(5)}
    assert fast.outer_lambda_products() == {}  # one inner block: no outer shortcut
    assert MCCNNFast().lambda_values() == {} and MCCNNFast().outer_lambda_products() == {}
    with torch.no_grad():
        block = hyb.stacks[2].block
        block.shortcut.scale.weight.fill_(0.5)
        block.inner[0].shortcut.scale.weight.fill_(0.2)
        block.inner[1].shortcut.scale.weight.fill_(3.0)
    assert hyb.lambda_values()["stack2.inner1"] == pytest.approx(3.0)
    assert hyb.outer_lambda_products()["stack2"] == pytest.approx(0.5 + 0.2 * 3.0)
    # identity shortcuts count as 1, missing ones as 0, convolution shortcuts have no scalar weight
    assert LambdaResMatch(num_stacks=1, inner_shortcut="identity").outer_lambda_products() == {"stack0": 2.0}
    assert LambdaResMatch(num_stacks=1, inner_shortcut="none").outer_lambda_products() == {"stack0": 1.0}
    assert LambdaResMatch(num_stacks=1, inner_shortcut="conv").outer_lambda_products() == {}
    assert LambdaResMatch(num_stacks=1, outer_shortcut="none").outer_lambda_products() == {}
    assert set(LambdaResMatch(num_stacks=1, inner_shortcut="conv_lambda").lambda_values()) == {
        "stack0.inner0", "stack0.inner1", "stack0.outer"
    }


def test_lambda_gradient_tiny_case() -> None:
    # y = f(x) + λ x  =>  d(sum y)/dλ = sum x
    torch.manual_seed(0)
    block = InnerResidualBlock(2, "lambda")
    x = torch.randn(1, 2, 4, 4)
    block(x).sum().backward()
    grad = block.shortcut.scale.weight.grad
    torch.testing.assert_close(grad, x.sum())
    # outer block: y = g(x) + λ0 x  =>  dL/dλ0 = <dL/dy, x>
    outer = OuterResidualBlock(2, 2, "lambda", "lambda")
    w = torch.randn(1, 2, 4, 4)
    (outer(x) * w).sum().backward()
    torch.testing.assert_close(outer.shortcut.scale.weight.grad, (w * x).sum())
    # second-level check against finite differences for an inner λ
    lam = outer.inner[1].shortcut.scale.weight
    analytic = lam.grad.clone()
    eps = 1e-3
    with torch.no_grad():
        lam += eps
        up = (outer(x) * w).sum()
        lam -= 2 * eps
        down = (outer(x) * w).sum()
        lam += eps
    assert analytic.item() == pytest.approx(((up - down) / (2 * eps)).item(), rel=1e-3, abs=1e-4)


def test_all_lambdas_get_nonzero_gradients() -> None:
    torch.manual_seed(0)
    net = ResMatchHybrid(num_features=8, fc_units=16)
    left, pos, neg = (torch.randn(4, 1, 11, 11) for _ in range(3))
    out_pos, out_neg = net.forward_triplet(left, pos, neg)
    HybridLoss()(out_pos, out_neg)["loss"].backward()
    lambdas = [m.weight for m in net.modules() if isinstance(m, LambdaScale)]
    assert len(lambdas) == 15
    assert all(p.grad is not None and p.grad.abs() > 0 for p in lambdas)
    assert all(p.grad is not None for p in net.parameters())


@pytest.mark.parametrize("which", ["inner", "outer"])
def test_shortcut_variants_build_and_differ(which: str) -> None:
    x, y = torch.randn(4, 1, 7, 7), torch.randn(4, 1, 7, 7)
    outputs = {}
    counts = {}
    for kind in SHORTCUTS:
        torch.manual_seed(0)
        kw = {f"{which}_shortcut": kind}
        net = LambdaResMatch(head="hybrid", num_stacks=3, num_features=8, fc_units=8, **kw)
        counts[kind] = sum(p.numel() for p in net.parameters())
        with torch.no_grad():
            for m in net.modules():
                if isinstance(m, LambdaScale):
                    m.weight.fill_(0.7)
        outputs[kind] = net.describe(x)
        assert set(net(x, y)) == {"similarity", "logit"}
    for a in SHORTCUTS:
        for b in SHORTCUTS:
            if a < b:
                assert not torch.allclose(outputs[a], outputs[b]), (a, b)
    n_blocks = 6 if which == "inner" else 3
    conv = 8 * 8 + 8
    assert counts["lambda"] - counts["identity"] == n_blocks
    assert counts["identity"] - counts["none"] == 0
    assert counts["conv"] - counts["identity"] == n_blocks * conv
    assert counts["conv_lambda"] - counts["conv"] == n_blocks


def test_lambda_one_equals_identity_shortcut() -> None:
    torch.manual_seed(0)
    lam = LambdaResMatch(head="fast", num_stacks=2, num_features=8)
    ident = LambdaResMatch(
        head="fast", num_stacks=2, num_features=8, inner_shortcut="identity", outer_shortcut="identity"
    )
    missing, unexpected = ident.load_state_dict(lam.state_dict(), strict=False)
    assert not missing and all(k.endswith("scale.weight") for k in unexpected)
    x, y = torch.randn(3, 1, 5, 5), torch.randn(3, 1, 5, 5)
    torch.testing.assert_close(lam(x, y)["similarity"], ident(x, y)["similarity"])


def test_relu_after_block_variant() -> None:
    torch.manual_seed(0)
    code = LambdaResMatch(head="accurate", num_stacks=2, num_features=8, fc_units=8)
    torch.manual_seed(0)
    paper = LambdaResMatch(head="accurate", num_stacks=2, num_features=8, fc_units=8, relu_after_block=True)
    x = torch.randn(6, 1, 5, 5)
    assert not torch.allclose(code.describe(x), paper.describe(x))
    flags = [blk.relu_after for stack in paper.stacks for blk in stack.block.inner]
    assert flags == [True, True, True, False]  # the descriptor itself is not rectified
    assert not any(blk.relu_after for stack in code.stacks for blk in stack.block.inner)


def test_torch7_initialisation() -> None:
    torch.manual_seed(0)
    for net in (MCCNNFast(), MCCNNAccurate(), ResMatchHybrid()):
        for m in net.modules():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                bound = 1.0 / math.sqrt(m.weight[0].numel())
                assert m.weight.abs().max() <= bound and m.bias.abs().max() <= bound
                if m.weight.numel() > 10000:  # uniform: std = bound / sqrt(3), fills the range
                    assert m.weight.std().item() == pytest.approx(bound / math.sqrt(3), rel=0.05)
                    assert m.weight.abs().max() > 0.95 * bound
        assert all(m.weight.item() == 1.0 for m in net.modules() if isinstance(m, LambdaScale))
    lin = nn.Linear(100, 3)
    with torch.no_grad():
        lin.weight.fill_(5.0)
    torch7_init_(lin)
    assert lin.weight.abs().max() <= 0.1


def test_l2_normalize_and_decision_mlp() -> None:
    x = torch.tensor([[3.0, 4.0], [0.0, 0.0]])
    expected = x / torch.tensor([[math.sqrt(25 + 1e-5)], [math.sqrt(1e-5)]])
    torch.testing.assert_close(l2_normalize(x), expected)
    assert l2_normalize(x.bfloat16()).dtype == torch.bfloat16
    mlp = DecisionMLP(3, hidden=4, num_hidden=2)
    ul, ur = torch.randn(5, 3), torch.randn(5, 3)
    h = torch.cat([ul, ur], 1)
    for layer in list(mlp.layers)[:-1]:
        h = torch.relu(layer(h))
    torch.testing.assert_close(mlp(ul, ur), mlp.layers[-1](h).squeeze(1))
    with pytest.raises(ValueError, match="num_hidden"):
        DecisionMLP(3, 4, 0)


def test_bad_configurations_raise() -> None:
    with pytest.raises(ValueError, match="head"):
        LambdaResMatch(head="slow")
    with pytest.raises(ValueError, match="inner_shortcut"):
        LambdaResMatch(inner_shortcut="B")
    with pytest.raises(ValueError, match="fc_layers"):
        LambdaResMatch(head="fast", fc_layers=3)
    with pytest.raises(ValueError, match="num_layers"):
        MCCNNFast(num_layers=0)
    with pytest.raises(ValueError, match="num_stacks"):
        LambdaResMatch(num_stacks=0)
    net = MCCNNFast(num_features=4)
    with pytest.raises(KeyError, match="similarity"):
        net.pair_cost({"logit": torch.zeros(2)})
    with pytest.raises(ValueError, match="desc_left"):
        net.score(torch.zeros(2, 5), torch.zeros(2, 5))
    with pytest.raises(ValueError, match=r"\(B, C, H, W\)"):
        net.describe(torch.zeros(1, 9, 9))


def test_bfloat16_describe_without_copying_the_network() -> None:
    torch.manual_seed(0)
    net = ResMatchHybrid(num_stacks=2, num_features=8, fc_units=8)
    x = torch.randn(2, 1, 12, 12)
    ref = net.describe(x, same_padding=True)
    got = net.describe(x.bfloat16(), same_padding=True)
    assert got.dtype == torch.bfloat16
    assert got.is_contiguous(memory_format=torch.channels_last)
    assert next(net.parameters()).dtype == torch.float32
    assert (got.float() - ref).abs().max() < 0.05 * ref.abs().max()


def test_a_failed_fused_convolution_relu_is_turned_off_for_its_dtype_only(monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    from stereo_lightning.models import layers

    monkeypatch.setattr(layers, "_fused_relu_failed", set())

    def fake(x: torch.Tensor, *args: object) -> torch.Tensor:
        if x.dtype == torch.bfloat16:
            raise RuntimeError("no bf16 kernel")
        return x + 1

    monkeypatch.setattr(torch.ops.mkldnn, "_convolution_pointwise", fake, raising=False)
    w = torch.zeros(1, 1, 1, 1)
    assert layers._fused_conv_relu(torch.zeros(1, 1, 2, 2, dtype=torch.bfloat16), w, None, 0) is None
    out = layers._fused_conv_relu(torch.zeros(1, 1, 2, 2), w, None, 0)  # float32 still takes the fused path
    assert out is not None and torch.equal(out, torch.ones(1, 1, 2, 2))
    assert layers._fused_relu_failed == {torch.bfloat16}


@pytest.mark.parametrize("build, message", [
    (lambda: MCCNNAccurate(num_layers=0), "MCCNNAccurate: num_layers must be an int >= 1, got 0"),
    (lambda: MCCNNFast(in_channels=0), "MCCNNFast: in_channels must be an int >= 1, got 0"),
    (lambda: MCCNNFast(num_features=2.5), "MCCNNFast: num_features must be an int >= 1, got 2.5"),
    (lambda: ResMatchFast(inner_blocks=0), "ResMatchFast: inner_blocks must be an int >= 1, got 0"),
    (lambda: ResMatchAccurate(outer_shortcut="B"), "ResMatchAccurate: outer_shortcut must be 'lambda', "),
    (lambda: LambdaResMatch(head="slow"), "LambdaResMatch: head must be 'fast', 'accurate' or 'hybrid', got 'slow'"),
])
def test_a_bad_network_argument_is_an_input_error_naming_the_class(build: Any, message: str) -> None:
    with pytest.raises(InputError) as err:
        build()
    assert str(err.value).startswith(message)
