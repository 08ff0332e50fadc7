"""The disparity-equivariant GDN: equivariance along d, any D, dense == per-window, gradients, options."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from stereo_lightning.errors import InputError
from stereo_lightning.models import EquivariantGDN, GlobalDisparityNetwork, shift_gdn_input


def _net(num_disp: int = 24, **options: object) -> EquivariantGDN:
    torch.manual_seed(0)
    net = EquivariantGDN(num_disp, precision="fp32", **options)  # type: ignore[arg-type]
    with torch.no_grad():  # non-trivial weights everywhere (the residual option zeroes the last score layer)
        net.score_out.weight.normal_(0.0, 0.3)
        net.base_scale.fill_(0.7)
    return net.eval()


def _windows(volume: torch.Tensor) -> torch.Tensor:
    """Every 9x9 window of a zero-extended (B, D, H, W) volume, as (B * H * W, D, 9, 9), row-major."""
    batch, planes, height, width = volume.shape
    padded = F.pad(volume, (4, 4, 4, 4))
    patches = padded.unfold(2, 9, 1).unfold(3, 9, 1)  # (B, D, H, W, 9, 9)
    return patches.permute(0, 2, 3, 1, 4, 5).reshape(batch * height * width, planes, 9, 9)


def test_is_a_gdn_by_interface() -> None:
    net = _net()
    assert isinstance(net, GlobalDisparityNetwork)
    assert net.patch_size == 9 and net.num_disp == 24
    out = net(torch.rand(5, 24, 9, 9))
    assert out["log_prob"].shape == (5, 24) and out["confidence_logit"].shape == (5,)
    assert torch.allclose(out["log_prob"].exp().sum(1), torch.ones(5), atol=1e-5)
    assert torch.allclose(out["confidence"], torch.sigmoid(out["confidence_logit"]))


@pytest.mark.parametrize("options", [{}, {"input_shift": True}, {"residual_scale": 1.0}])
def test_shifting_the_cost_along_d_shifts_the_scores(options: dict[str, bool]) -> None:
    net = _net(**options)
    torch.manual_seed(1)
    shift, planes = 5, 30
    x = torch.rand(4, planes, 9, 9) * 0.9 + 0.05
    x[:, planes - shift:] = 0.0  # impossible matches at the far end: the shift moves them to the front
    shifted = torch.zeros_like(x)
    shifted[:, shift:] = x[:, :planes - shift]
    with torch.no_grad():
        a, b = net(x), net(shifted)
    # Every score whose receptive field (4 layers x 1 plane each way) stays inside the real planes moves with them.
    reach = 4
    assert torch.allclose(b["scores"][:, shift + reach:planes - reach], a["scores"][:, reach:planes - shift - reach],
                          atol=1e-5)
    assert not torch.allclose(b["scores"][:, reach:planes - reach], a["scores"][:, reach:planes - reach], atol=1e-3)


def test_one_network_scores_any_d() -> None:
    net = _net(num_disp=16)
    for planes in (3, 16, 57):
        out = net(torch.rand(2, planes, 9, 9))
        assert out["log_prob"].shape == (2, planes)
        assert net.select(torch.rand(1, planes, 6, 7))["disp"].max() < planes


@pytest.mark.parametrize("options", [{}, {"input_shift": True, "residual_scale": 1.0}])
def test_forward_valid_equals_the_per_window_forwards(options: dict[str, bool]) -> None:
    net = _net(**options)
    torch.manual_seed(2)
    tile = torch.rand(2, 24, 13, 15)
    with torch.no_grad():
        dense = net.forward_valid(tile)
        windows = tile.unfold(2, 9, 1).unfold(3, 9, 1).permute(0, 2, 3, 1, 4, 5).reshape(-1, 24, 9, 9)
        single = net(windows)
    assert dense["log_prob"].shape == (2, 24, 5, 7)
    assert torch.allclose(dense["log_prob"].permute(0, 2, 3, 1).reshape(-1, 24), single["log_prob"], atol=1e-5)
    assert torch.allclose(dense["confidence_logit"].reshape(-1), single["confidence_logit"], atol=1e-5)


@pytest.mark.parametrize("tile_rows", [1, 3, 100])
def test_dense_extend_equals_per_window_and_does_not_depend_on_bands(tile_rows: int) -> None:
    net = _net(input_shift=True)
    torch.manual_seed(3)
    volume = torch.rand(2, 24, 7, 11)
    with torch.no_grad():
        dense = net.forward_dense(volume, border="extend", tile_rows=tile_rows)
        single = net(_windows(volume))
        sel = net.select(volume, border="extend", tile_rows=tile_rows, max_disp=20)
    lp = dense["log_prob"].permute(0, 2, 3, 1).reshape(-1, 24)
    assert torch.allclose(lp, single["log_prob"], atol=1e-5)
    assert torch.allclose(dense["confidence_logit"].reshape(-1), single["confidence_logit"], atol=1e-5)
    assert torch.equal(sel["disp"].reshape(-1).long(), lp[:, :20].argmax(1))
    picked = lp.gather(1, sel["disp"].reshape(-1, 1).long()).exp().reshape(-1)
    assert torch.allclose(sel["prob"].reshape(-1), picked, atol=1e-5)


def test_pad_border_zero_pads_every_convolution() -> None:
    """``border="pad"`` equals the trunk run with zero-padded 3-D convolutions (no band effects)."""
    net = _net()
    torch.manual_seed(4)
    volume = torch.rand(1, 24, 8, 10)
    with torch.no_grad():
        h = volume.unsqueeze(1)
        for conv in net.convs:
            h = F.relu(F.conv3d(h, conv.weight, conv.bias, padding=(1, 1, 1)))
        hidden = F.relu(F.conv3d(h, net.score_hidden.weight, net.score_hidden.bias))
        scores = F.conv3d(hidden, net.score_out.weight, net.score_out.bias)[:, 0]
        ref = F.log_softmax(scores, dim=1)
        got = [net.forward_dense(volume, border="pad", tile_rows=r)["log_prob"] for r in (2, 8)]
    assert torch.allclose(got[0], ref, atol=1e-5) and torch.allclose(got[1], ref, atol=1e-5)
    assert not torch.allclose(net.forward_dense(volume, border="extend")["log_prob"], ref, atol=1e-3)


def test_forward_tiles_returns_the_selected_pixels() -> None:
    net = _net()
    tile = torch.rand(2, 24, 12, 13)
    pixels = torch.rand(2, 4, 5) > 0.5
    with torch.no_grad():
        valid = net.forward_valid(tile)
        picked = net.forward_tiles(tile, pixels)
        every = net.forward_tiles(tile)
    assert torch.allclose(picked["log_prob"], valid["log_prob"].permute(0, 2, 3, 1)[pixels], atol=1e-6)
    assert torch.equal(picked["confidence_logit"], valid["confidence_logit"][pixels])
    assert every["log_prob"].shape == (2 * 4 * 5, 24)
    with pytest.raises(ValueError, match="pixels"):
        net.forward_tiles(tile, pixels[:, :3])


def test_residual_start_is_winner_takes_all() -> None:
    torch.manual_seed(5)
    net = EquivariantGDN(24, residual_scale=1.0, precision="fp32").eval()
    volume = torch.rand(2, 24, 6, 9)
    volume[:, 20:] = 0.0  # padded planes (input 0) never win
    out = net.select(volume, border="extend")
    assert torch.equal(out["disp"][:, 0].long(), volume.argmax(1))


def test_gradients_reach_every_parameter() -> None:
    net = _net(residual_scale=1.0).train()
    x = torch.rand(6, 24, 9, 9, requires_grad=True)
    out = net(x)
    (out["log_prob"][:, 3].sum() + out["confidence_logit"].sum()).backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), name
    assert x.grad is not None and bool(torch.isfinite(x.grad).all())


def test_forward_valid_gradients_equal_the_per_window_gradients() -> None:
    tile = torch.rand(1, 24, 11, 10)
    grads = []
    for dense in (True, False):
        net = _net(input_shift=True).train()
        if dense:
            loss = net.forward_valid(tile)["log_prob"][:, 2].sum()
        else:
            windows = tile.unfold(2, 9, 1).unfold(3, 9, 1).permute(0, 2, 3, 1, 4, 5).reshape(-1, 24, 9, 9)
            loss = net(windows)["log_prob"][:, 2].sum()
        loss.backward()
        grads.append(torch.cat([p.grad.reshape(-1) for p in net.parameters() if p.grad is not None]))
    assert torch.allclose(grads[0], grads[1], rtol=1e-4, atol=1e-5)


def test_shift_gdn_input_is_the_shifted_cost() -> None:
    cost = torch.rand(2, 10, 3, 4) * 6.0 + 1.0
    cost[0, :, 0, 0] = math.inf  # every plane impossible: stays 0
    x = 1.0 - torch.tanh(cost)
    want = 1.0 - torch.tanh(cost - cost.amin(dim=1, keepdim=True))
    want[0, :, 0, 0] = 0.0
    got = shift_gdn_input(x.double()).float()
    assert torch.allclose(got, want, atol=1e-5)
    assert torch.allclose(got[1].amax(0), torch.ones(3, 4))


def test_bad_options_are_input_errors() -> None:
    with pytest.raises(InputError, match="channels"):
        EquivariantGDN(8, channels=(4, 4))
    with pytest.raises(InputError, match="odd"):
        EquivariantGDN(8, disparity_kernel=2)
    with pytest.raises(InputError, match="num_disp"):
        EquivariantGDN(0)
    with pytest.raises(InputError, match="residual_scale"):
        EquivariantGDN(8, residual_scale=0.0)
    with pytest.raises(ValueError, match="windows"):
        _net()(torch.rand(1, 24, 11, 11))
