"""Global Disparity Network: layer sizes, initialisation, heads, patch vs dense modes, tiling, precision."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch import Tensor

from stereo_lightning.losses.gdn import ReflectiveLoss
from stereo_lightning.models.gdn import (
    GlobalDisparityNetwork,
    cost_to_gdn_input,
    native_bf16,
    pad_disparity_planes,
    write_gdn_input,
)

D = 16


def make_net(num_disp: int = D, seed: int = 0, **kwargs: object) -> GlobalDisparityNetwork:
    torch.manual_seed(seed)
    kwargs.setdefault("precision", "fp32")
    return GlobalDisparityNetwork(num_disp, **kwargs)  # type: ignore[arg-type]


def reference_forward(net: GlobalDisparityNetwork, x: Tensor, padding: int) -> tuple[Tensor, Tensor]:
    """Plain float32 forward with ``padding`` on every 3×3 convolution: ``(scores (B, D, h, w), logit (B, h, w))``."""
    h = x
    for conv in net.convs:
        h = F.relu(F.conv2d(h, conv.weight, padding=padding))
    for i, fc in enumerate(net.fc):
        h = F.conv2d(h, fc.weight, fc.bias)
        if i < 2 or net.relu_after_fc3:
            h = F.relu(h)
    scores = h
    hidden = F.relu(torch.einsum("bchw,oc->bohw", scores, net.conf_hidden.weight)
                    + net.conf_hidden.bias[None, :, None, None])
    logit = torch.einsum("bchw,oc->bohw", hidden, net.conf_out.weight)[:, 0] + net.conf_out.bias[0]
    return scores, logit


def windows(volume: Tensor, size: int = 9) -> Tensor:
    """Every ``size × size`` window of ``(1, D, H, W)`` centred on an image pixel, zero outside: ``(H*W, D, s, s)``."""
    r = size // 2
    padded = F.pad(volume, (r, r, r, r))
    patches = padded.unfold(2, size, 1).unfold(3, size, 1)  # (1, D, H, W, s, s)
    return patches[0].permute(1, 2, 0, 3, 4).reshape(-1, volume.shape[1], size, size)


# ---------------------------------------------------------------------------------------------- structure
def test_layer_sizes_no_conv_bias_and_parameter_count() -> None:
    net = make_net(D)
    assert net.patch_size == 9 and net.num_disp == D
    shapes = [tuple(c.weight.shape) for c in net.convs]
    assert shapes == [(D, D, 3, 3), (2 * D, D, 3, 3), (2 * D, 2 * D, 3, 3), (D, 2 * D, 3, 3)]
    assert all(c.bias is None for c in net.convs)
    assert [tuple(f.weight.shape) for f in net.fc] == [(D, D, 1, 1)] * 3
    assert all(f.bias is None for f in net.fc)
    assert tuple(net.conf_hidden.weight.shape) == (D, D) and tuple(net.conf_out.weight.shape) == (1, D)
    assert sum(p.numel() for p in net.parameters()) == 85 * D * D + 2 * D + 1
    with_bias = make_net(D, fc_bias=True)
    assert sum(p.numel() for p in with_bias.parameters()) == 85 * D * D + 5 * D + 1
    assert all(f.bias is not None and bool((f.bias == 0).all()) for f in with_bias.fc)


def test_parameter_count_at_kitti_size() -> None:
    net = GlobalDisparityNetwork(228, precision="fp32")
    assert sum(p.numel() for p in net.parameters()) == 85 * 228 * 228 + 2 * 228 + 1 == 4_419_097
    # 9x9 -> 7 -> 5 -> 3 -> 1: 2*9*D^2*(49 + 2*25 + 4*9 + 2) + head ≈ 40 MFLOP forward at D = 128.
    assert GlobalDisparityNetwork(128).flops_per_sample() == 2 * 9 * 128**2 * 137 + 2 * (4 * 128**2 + 128)


def test_initialisation_statistics() -> None:
    net = make_net(32)
    for conv in (*net.convs, *net.fc):
        w = conv.weight.detach()
        k = w.shape[2] * w.shape[3]
        std = math.sqrt(2.0 / (k * w.shape[0]))
        assert abs(w.std().item() / std - 1) < 0.1, conv
        assert abs(w.mean().item()) < 0.1 * std
    for lin in (net.conf_hidden, net.conf_out):
        bound = 1 / math.sqrt(lin.in_features)
        w = lin.weight.detach()
        assert w.abs().max().item() <= bound
        if w.numel() > 100:
            assert abs(w.std().item() / (bound / math.sqrt(3)) - 1) < 0.1
        assert bool((lin.bias == 0).all())


def test_invalid_arguments() -> None:
    with pytest.raises(ValueError, match="num_disp"):
        GlobalDisparityNetwork(0)
    with pytest.raises(ValueError, match="precision"):
        GlobalDisparityNetwork(8, precision="fp16")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="tile_rows"):
        GlobalDisparityNetwork(8, tile_rows=0)
    net = make_net(8)
    with pytest.raises(ValueError, match=r"num_disp=8"):
        net(torch.rand(2, 9, 9, 9))
    with pytest.raises(ValueError, match="forward_dense"):
        net(torch.rand(2, 8, 11, 11))
    with pytest.raises(ValueError, match="border"):
        net.forward_dense(torch.rand(1, 8, 5, 5), border="mirror")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------- patch mode
def test_patch_forward_outputs_and_reference() -> None:
    net = make_net(D)
    x = torch.rand(5, D, 9, 9)
    out = net(x)
    assert set(out) == {"log_prob", "scores", "confidence", "confidence_logit"}
    assert out["log_prob"].shape == (5, D) and out["scores"].shape == (5, D)
    assert out["confidence"].shape == (5,) and out["confidence_logit"].shape == (5,)
    assert all(v.dtype == torch.float32 for v in out.values())
    torch.testing.assert_close(out["log_prob"].exp().sum(1), torch.ones(5))
    torch.testing.assert_close(out["confidence"], torch.sigmoid(out["confidence_logit"]))
    scores, logit = reference_forward(net, x, padding=0)
    torch.testing.assert_close(out["scores"], scores[:, :, 0, 0], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out["confidence_logit"], logit[:, 0, 0], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out["log_prob"], F.log_softmax(scores[:, :, 0, 0], 1), rtol=1e-5, atol=1e-5)


def test_relu_after_fc3_option() -> None:
    x = torch.rand(64, D, 9, 9)
    plain, relu = make_net(D), make_net(D, relu_after_fc3=True)
    relu.load_state_dict(plain.state_dict())
    s_plain, s_relu = plain(x)["scores"], relu(x)["scores"]
    assert bool((s_plain < 0).any()), "FC3 scores are unrectified by default"
    assert bool((s_relu >= 0).all())
    torch.testing.assert_close(s_relu, F.relu(s_plain))
    scores, _ = reference_forward(relu, x, padding=0)
    torch.testing.assert_close(s_relu, scores[:, :, 0, 0], rtol=1e-5, atol=1e-5)


def test_confidence_gradient_reaches_the_trunk() -> None:
    net = make_net(D)
    x, y = torch.rand(32, D, 9, 9), torch.rand(32) * (D - 1)
    loss = ReflectiveLoss(nll_weight=0.0, confidence_weight=1.0)(net(x), y)["loss"]
    loss.backward()
    for module in (*net.convs, *net.fc, net.conf_hidden, net.conf_out):
        grad = module.weight.grad
        assert grad is not None and grad.abs().sum() > 0, module
    # and the NLL alone does not touch the confidence head
    net.zero_grad(set_to_none=True)
    ReflectiveLoss(nll_weight=1.0, confidence_weight=0.0)(net(x), y)["loss"].backward()
    assert net.conf_out.weight.grad is None or net.conf_out.weight.grad.abs().sum() == 0
    assert net.convs[0].weight.grad is not None and net.convs[0].weight.grad.abs().sum() > 0


# ---------------------------------------------------------------------------------------------- dense mode
def test_dense_interior_equals_patch_mode() -> None:
    net = make_net(D)
    height, width = 13, 15
    volume = torch.rand(1, D, height, width)
    dense = net.forward_dense(volume)
    patch = net(windows(volume))
    logp = patch["log_prob"].view(height, width, D).permute(2, 0, 1)
    conf = patch["confidence"].view(height, width)
    inner = (slice(4, height - 4), slice(4, width - 4))
    torch.testing.assert_close(dense["log_prob"][0][(slice(None), *inner)], logp[(slice(None), *inner)],
                               rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(dense["confidence"][0, 0][inner], conf[inner], rtol=1e-5, atol=1e-5)
    # at the border the reference network's zero-padded features differ from the zero-cut training patches
    assert (dense["log_prob"][0, :, 0, 0] - logp[:, 0, 0]).abs().max() > 1e-4


def test_dense_on_zero_extended_volume_equals_patches_everywhere() -> None:
    net = make_net(D)
    height, width = 9, 12
    volume = torch.rand(1, D, height, width)
    patch = net(windows(volume))
    logp = patch["log_prob"].view(height, width, D).permute(2, 0, 1)
    conf = patch["confidence"].view(height, width)
    big = net.forward_dense(F.pad(volume, (4, 4, 4, 4)))  # a large volume, zero around the image
    extend = net.forward_dense(volume, border="extend", tile_rows=4)
    for out in (big["log_prob"][0, :, 4:-4, 4:-4], extend["log_prob"][0]):
        torch.testing.assert_close(out, logp, rtol=1e-5, atol=1e-5)
    for out in (big["confidence"][0, 0, 4:-4, 4:-4], extend["confidence"][0, 0]):
        torch.testing.assert_close(out, conf, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("channels_last", [False, True])
def test_tiling_equals_untiled_reference(channels_last: bool) -> None:
    net = make_net(D, channels_last=channels_last)
    volume = torch.rand(2, D, 11, 10)
    scores, logit = reference_forward(net, volume, padding=1)
    ref_logp = F.log_softmax(scores, dim=1)
    for rows in (1, 3, 4, 7, 11, 50):
        out = net.forward_dense(volume, tile_rows=rows)
        assert out["log_prob"].shape == (2, D, 11, 10) and out["confidence"].shape == (2, 1, 11, 10)
        torch.testing.assert_close(out["log_prob"], ref_logp, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(out["confidence_logit"][:, 0], logit, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(out["confidence"], torch.sigmoid(out["confidence_logit"]))


def test_select_matches_forward_dense_and_input_writer() -> None:
    net = make_net(D, tile_rows=5)
    cost = torch.randn(1, D - 3, 12, 9)
    x = cost_to_gdn_input(cost, D)
    full = net.forward_dense(x)
    with torch.inference_mode():
        sel = net.select(cost, input_writer=write_gdn_input, tile_rows=2)
    assert set(sel) == {"disp", "confidence", "confidence_logit", "prob"}
    assert all(v.shape == (1, 1, 12, 9) and v.dtype == torch.float32 for v in sel.values())
    torch.testing.assert_close(sel["disp"], full["log_prob"].argmax(1, keepdim=True).float())
    torch.testing.assert_close(sel["prob"], full["log_prob"].exp().amax(1, keepdim=True), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(sel["confidence"], full["confidence"], rtol=1e-5, atol=1e-6)


def test_auto_tile_rows_follows_the_budget() -> None:
    small = GlobalDisparityNetwork(228, memory_budget=64 * 2**20)
    big = GlobalDisparityNetwork(228, memory_budget=2**30)
    rows_small = small.auto_tile_rows(1, 1242, torch.bfloat16)
    rows_big = big.auto_tile_rows(1, 1242, torch.bfloat16)
    assert 1 <= rows_small < rows_big
    per_row = 1 * (1242 + 8) * 228 * (5 * 2 + 12)
    assert (rows_big + 8) * per_row <= 2**30
    assert GlobalDisparityNetwork(4, memory_budget=1).auto_tile_rows(1, 10, torch.float32) == 1


def test_pad_disparity_planes() -> None:
    x = torch.rand(2, 5, 3, 3)
    y = pad_disparity_planes(x, 8, 0.25)
    assert y.shape == (2, 8, 3, 3) and torch.equal(y[:, :5], x) and bool((y[:, 5:] == 0.25).all())
    assert pad_disparity_planes(x, 5, 0.0) is x
    with pytest.raises(ValueError, match=r"6 disparity planes.*num_disp=4"):
        pad_disparity_planes(torch.rand(1, 6, 2, 2), 4, 0.0)
    c = cost_to_gdn_input(torch.zeros(1, 2, 1, 1), 3)
    torch.testing.assert_close(c.flatten(), torch.tensor([1.0, 1.0, 0.0]))
    with pytest.raises(ValueError, match=r"3 disparity planes.*num_disp=2"):
        cost_to_gdn_input(torch.zeros(1, 3, 1, 1), 2)
    # written into a strided bfloat16 view, 1 - tanh is formed in float32 first (small inputs keep their precision)
    cost = torch.linspace(-1, 6, 40).view(1, 5, 2, 4)
    out = torch.zeros(1, 2, 4, 7, dtype=torch.bfloat16).permute(0, 3, 1, 2)
    write_gdn_input(cost, out, pad_cost=2.0)
    torch.testing.assert_close(out[:, :5].float(), (1 - torch.tanh(cost)).bfloat16().float())
    assert bool((out[:, 5:] == torch.tensor(1 - math.tanh(2.0)).bfloat16()).all())


# ---------------------------------------------------------------------------------------------- precision
def test_native_bf16_and_compute_dtype() -> None:
    assert isinstance(native_bf16("cpu"), bool)
    assert native_bf16("meta") is False
    assert make_net(4, precision="fp32").compute_dtype("cpu") == torch.float32
    assert make_net(4, precision="bf16").compute_dtype("cpu") == torch.bfloat16
    auto = make_net(4, precision="auto")
    assert auto.compute_dtype("cpu") == (torch.bfloat16 if native_bf16("cpu") else torch.float32)


def test_bf16_close_to_fp32() -> None:
    fp32 = make_net(32, precision="fp32")
    bf16 = make_net(32, precision="bf16")
    bf16.load_state_dict(fp32.state_dict())
    x = torch.rand(64, 32, 9, 9)
    a, b = fp32(x), bf16(x)
    assert all(v.dtype == torch.float32 for v in b.values())
    assert (a["log_prob"] - b["log_prob"]).abs().max() < 0.1
    assert (a["confidence"] - b["confidence"]).abs().max() < 0.02
    volume = torch.rand(1, 32, 10, 12)
    da, db = fp32.select(volume), bf16.select(volume)
    assert (da["confidence"] - db["confidence"]).abs().max() < 0.02
    assert (da["prob"] - db["prob"]).abs().max() < 0.02
    # bf16 rounding may swap near-tied scores, never more than a few pixels of the map
    assert (da["disp"] != db["disp"]).float().mean() < 0.1
    # training in bf16 still yields float32 gradients on the float32 parameters
    ReflectiveLoss()(bf16(x), torch.rand(64) * 31)["loss"].backward()
    assert bf16.convs[0].weight.grad is not None and bf16.convs[0].weight.grad.dtype == torch.float32


def test_half_precision_patches_are_accepted() -> None:
    # cost-patch files store 1 - tanh(C) in float16
    net = make_net(D)
    x = torch.rand(6, D, 9, 9)
    out, out_half = net(x), net(x.half())
    assert all(v.dtype == torch.float32 for v in out_half.values())
    torch.testing.assert_close(out_half["log_prob"], net(x.half().float())["log_prob"])
    assert (out_half["log_prob"] - out["log_prob"]).abs().max() < 1e-2


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_tiling_in_inference_mode(precision: str) -> None:
    # under inference mode the CPU path fuses the ReLUs into the convolutions; the bands must still agree
    net = make_net(D, precision=precision)
    volume = torch.rand(1, D, 13, 11)
    scores, logit = reference_forward(net, volume, padding=1)
    tol = 1e-5 if precision == "fp32" else 3e-2
    with torch.inference_mode():
        outs = [net.select(volume, tile_rows=rows) for rows in (2, 5, 13)]
    for out in outs:
        torch.testing.assert_close(out["confidence_logit"][:, 0], logit, rtol=tol, atol=tol)
        agree = (out["disp"] == scores.argmax(1, keepdim=True).float()).float().mean()
        assert agree == 1 if precision == "fp32" else agree > 0.9


def test_dense_options_relu_after_fc3_and_fc_bias() -> None:
    net = make_net(D, relu_after_fc3=True, fc_bias=True)
    with torch.no_grad():
        for fc in net.fc:
            fc.bias.uniform_(-0.5, 0.5)
        net.conf_out.bias.fill_(0.3)
    volume = torch.rand(1, D, 8, 9)
    scores, logit = reference_forward(net, volume, padding=1)
    for grad in (True, False):
        with torch.set_grad_enabled(grad):
            out = net.forward_dense(volume, tile_rows=3)
        torch.testing.assert_close(out["log_prob"], F.log_softmax(scores, 1), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(out["confidence_logit"][:, 0], logit, rtol=1e-5, atol=1e-5)
