"""Dense (tile) training forward of the GDN against the 9x9 patch mode, and the residual-to-WTA start."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stereo_lightning.data.cost_patches import cut_region, cut_window
from stereo_lightning.errors import InputError
from stereo_lightning.losses.gdn import ReflectiveLoss
from stereo_lightning.models.gdn import GlobalDisparityNetwork

D = 12


def _net(seed: int = 0, **kwargs: object) -> GlobalDisparityNetwork:
    torch.manual_seed(seed)
    kwargs.setdefault("precision", "fp32")
    return GlobalDisparityNetwork(D, **kwargs)  # type: ignore[arg-type]


def _volume(height: int, width: int, planes: int = D, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).random((height, width, planes)).astype(np.float32)


def _tile_and_patches(volume: np.ndarray, top: int, left: int, size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The tile (with its 4-pixel margin) at (top, left) and the 9x9 patches of its output pixels (row-major)."""
    tile = torch.from_numpy(cut_region(volume, top - 4, left - 4, size + 8, size + 8, D))[None]
    patches = torch.stack([torch.from_numpy(cut_window(volume, top + r, left + c, 9, D))
                           for r in range(size) for c in range(size)])
    return tile, patches


@pytest.mark.parametrize("residual", [None, 3.0])
@pytest.mark.parametrize(("top", "left"), [(0, 0), (5, 9), (11, 14)])  # corner, inside, past the bottom-right
def test_tile_forward_and_gradients_equal_the_patch_mode_at_every_sample_pixel(
        residual: float | None, top: int, left: int) -> None:
    volume = _volume(17, 21, planes=D - 3)  # fewer planes than D: padded, as the stored volumes
    size = 7
    tile, patches = _tile_and_patches(volume, top, left, size)
    rng = np.random.default_rng(2)
    pixels = torch.from_numpy(rng.random((1, size, size)) < 0.6)
    target = torch.from_numpy(rng.uniform(0, D - 4, int(pixels.sum())).astype(np.float32))
    loss = ReflectiveLoss()

    net_t, net_p = _net(residual_scale=residual), _net(residual_scale=residual)
    if residual is not None:  # a trained-looking FC3 (the start zero-initialises it)
        for net in (net_t, net_p):
            torch.manual_seed(5)
            torch.nn.init.normal_(net.fc[2].weight, std=0.3)
    dense = net_t.forward_tiles(tile, pixels)
    patch = net_p(patches[pixels.reshape(-1)])
    for key in ("log_prob", "scores", "confidence", "confidence_logit"):
        torch.testing.assert_close(dense[key], patch[key], rtol=1e-5, atol=1e-5)
    loss(dense, target)["loss"].backward()
    loss(patch, target)["loss"].backward()
    for (name, a), (_, b) in zip(net_t.named_parameters(), net_p.named_parameters(), strict=True):
        assert a.grad is not None and b.grad is not None, name
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-4, atol=1e-6, msg=name)


def test_forward_tiles_without_a_mask_scores_every_output_pixel_and_checks_its_inputs() -> None:
    net = _net()
    tile = torch.rand(2, D, 13, 15)
    out = net.forward_tiles(tile)
    assert out["log_prob"].shape == (2 * 5 * 7, D) and out["confidence"].shape == (2 * 5 * 7,)
    with pytest.raises(ValueError, match="mask"):
        net.forward_tiles(tile, torch.ones(2, 5, 6, dtype=torch.bool))
    with pytest.raises(ValueError, match="larger than 8"):
        net.forward_tiles(torch.rand(1, D, 8, 20))


def test_residual_start_is_winner_takes_all_in_every_mode() -> None:
    net = _net(residual_scale=10.0).eval()
    assert float(net.residual_scale.detach()) == 10.0 and float(net.fc[2].weight.abs().sum()) == 0.0
    x = torch.rand(2, D, 23, 31)
    x[0, :, 3, 4] = 0.5  # a tie: the first maximum, as WTA's argmax
    wta = x.argmax(dim=1, keepdim=True).float()
    with torch.no_grad():
        for rows in (None, 5):
            assert torch.equal(net.select(x, tile_rows=rows)["disp"], wta)
        dense = net.forward_dense(x)["log_prob"]
        assert torch.equal(dense.argmax(dim=1, keepdim=True).float(), wta)
        tiles = net.forward_tiles(torch.nn.functional.pad(x, (4, 4, 4, 4)))
        assert torch.equal(tiles["scores"].argmax(dim=1).float(), wta.permute(0, 2, 3, 1).reshape(-1))
    # and the learnable scale is a parameter the optimizer sees; the paper's network has none
    assert "residual_scale" in dict(net.named_parameters())
    assert "residual_scale" not in dict(_net().named_parameters())


def test_residual_dense_mode_equals_the_patch_mode_with_extend_border_and_in_bf16_stays_wta() -> None:
    net = _net(residual_scale=2.0)
    torch.nn.init.normal_(net.fc[2].weight, std=0.2)
    net.eval()
    volume = _volume(10, 11)
    x = torch.from_numpy(volume).permute(2, 0, 1)[None]
    patches = torch.stack([torch.from_numpy(cut_window(volume, r, c, 9, D)) for r in range(10) for c in range(11)])
    with torch.no_grad():
        dense = net.forward_dense(x, border="extend")["log_prob"]
        patch = net(patches)["log_prob"]
    torch.testing.assert_close(dense.permute(0, 2, 3, 1).reshape(-1, D), patch, rtol=1e-5, atol=1e-5)
    start = _net(residual_scale=10.0, precision="bf16").eval()
    with torch.no_grad():  # the residual is float32 even where the network computes in bfloat16
        assert torch.equal(start.select(x)["disp"], x.argmax(dim=1, keepdim=True).float())


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), True, "1"])
def test_residual_scale_must_be_a_positive_number(bad: object) -> None:
    with pytest.raises(InputError, match="residual_scale"):
        GlobalDisparityNetwork(D, residual_scale=bad)  # type: ignore[arg-type]


def test_a_bare_state_dict_of_a_residual_network_loads_with_its_learned_scale(tmp_path: object) -> None:
    from pathlib import Path

    from stereo_lightning.models.loading import load_gdn

    net = _net(residual_scale=5.0)
    with torch.no_grad():
        net.residual_scale.fill_(7.5)  # type: ignore[union-attr]
    path = Path(str(tmp_path)) / "gdn.pt"
    torch.save({f"network.{k}": v for k, v in net.state_dict().items()}, path)
    loaded = load_gdn(path)
    assert loaded.residual_scale is not None and float(loaded.residual_scale.detach()) == 7.5
    torch.testing.assert_close(loaded.fc[2].weight, net.fc[2].weight)
