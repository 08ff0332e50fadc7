"""Tests for stereo_lightning.data.transforms: paired crops, channels, half resolution (one rule), compose."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stereo_lightning.data.datasets import SyntheticStereoDataset
from stereo_lightning.data.transforms import (
    BottomCrop,
    CenterCrop,
    Compose,
    HalfResolution,
    Normalize,
    RandomCrop,
    ToChannels,
    half_disparity,
    half_ground_truth,
    half_image,
    half_nonocc,
    normalize_image,
    to_channels,
    to_gray,
)


def sample(h: int = 10, w: int = 14, lightings: bool = False) -> dict:
    g = torch.Generator().manual_seed(0)
    s = {
        "id": "s", "max_disp": 9,
        "left": torch.rand(3, h, w, generator=g), "right": torch.rand(3, h, w, generator=g),
        "disp": torch.rand(1, h, w, generator=g) * 8, "disp_right": torch.rand(1, h, w, generator=g) * 8,
        "valid": torch.rand(h, w, generator=g) > 0.2, "orig_size": torch.tensor([h, w]),
    }
    s["nonocc"] = s["valid"] & (torch.rand(h, w, generator=g) > 0.3)
    if lightings:
        s["lightings"] = [[(torch.rand(3, h, w, generator=g), torch.rand(3, h, w, generator=g))]]
    return s


def test_to_channels_both_ways_and_errors() -> None:
    rgb = torch.rand(2, 3, 4, 5)
    assert torch.equal(to_channels(rgb, 1), to_gray(rgb))
    assert to_channels(rgb, 3) is rgb
    gray = torch.rand(1, 4, 5)
    three = to_channels(gray, 3)
    assert three.shape == (3, 4, 5) and three.is_contiguous() and torch.equal(three[2], gray[0])
    with pytest.raises(ValueError, match="channels"):
        to_channels(gray, 2)
    with pytest.raises(ValueError, match=r"C in \(1, 3\)"):
        to_channels(torch.rand(2, 4, 5), 1)
    out = ToChannels(1)(sample(lightings=True))
    assert out["left"].shape == (1, 10, 14) and out["lightings"][0][0][1].shape == (1, 10, 14)


def test_bottom_and_centre_crop_cut_every_map_together() -> None:
    s = sample(lightings=True)
    out = BottomCrop(6)(s)
    for key in ("left", "right", "disp", "disp_right"):
        assert torch.equal(out[key], s[key][..., 4:, :])
    for key in ("valid", "nonocc"):
        assert torch.equal(out[key], s[key][4:])
    assert torch.equal(out["lightings"][0][0][0], s["lightings"][0][0][0][:, 4:])
    assert torch.equal(out["orig_size"], s["orig_size"]) and BottomCrop(6).top(10) == 4
    assert torch.equal(BottomCrop(20)(s)["left"], s["left"]) and torch.equal(BottomCrop(None)(s)["disp"], s["disp"])
    centre = CenterCrop((4, 6))(out)
    assert torch.equal(centre["disp"], s["disp"][:, 5:9, 4:10]) and torch.equal(centre["valid"], s["valid"][5:9, 4:10])
    assert CenterCrop((100, 6))(s)["left"].shape == (3, 10, 6)  # a larger side keeps the image's
    assert s["left"].shape == (3, 10, 14)  # the input is not modified
    with pytest.raises(ValueError, match="rows"):
        BottomCrop(0)
    with pytest.raises(ValueError, match="positive sides"):
        CenterCrop((0, 3))


def test_random_crop_is_seeded_and_consistent() -> None:
    s = sample()
    a = RandomCrop((5, 7), torch.Generator().manual_seed(3))(s)
    b = RandomCrop((5, 7), torch.Generator().manual_seed(3))(s)
    assert torch.equal(a["left"], b["left"]) and a["left"].shape == (3, 5, 7)
    # find the window in the full image and check the other maps were cut at the same place
    hits = [(t, x) for t in range(6) for x in range(8) if torch.equal(s["left"][:, t:t + 5, x:x + 7], a["left"])]
    assert len(hits) == 1
    t, x = hits[0]
    assert torch.equal(a["disp"], s["disp"][:, t:t + 5, x:x + 7])
    assert torch.equal(a["nonocc"], s["nonocc"][t:t + 5, x:x + 7])
    assert torch.equal(a["orig_size"], s["orig_size"])  # size entries are never cut
    crops = {RandomCrop((5, 7), torch.Generator().manual_seed(k))(s)["left"][0, 0, 0].item() for k in range(10)}
    assert len(crops) > 1  # the position follows the generator


def half_reference(disp: np.ndarray, valid: np.ndarray, nonocc: np.ndarray) -> tuple[np.ndarray, ...]:
    """Plain per-block loops: 2nd-smallest valid d/2; non-occluded when all four pixels are."""
    h, w = disp.shape[0] // 2, disp.shape[1] // 2
    d, v, n = np.zeros((h, w), np.float32), np.zeros((h, w), bool), np.zeros((h, w), bool)
    for r in range(h):
        for c in range(w):
            block = [(disp[2 * r + i, 2 * c + j] / 2, valid[2 * r + i, 2 * c + j], nonocc[2 * r + i, 2 * c + j])
                     for i in range(2) for j in range(2)]
            values = sorted(x for x, ok, _ in block if ok)
            if len(values) >= 2:
                d[r, c], v[r, c] = values[1], True
            n[r, c] = v[r, c] and all(noc and ok for _, ok, noc in block)
    return d, v, n


@pytest.mark.parametrize("shape", [(8, 10), (9, 11), (2, 2)])
def test_half_ground_truth_matches_the_reference(shape: tuple[int, int]) -> None:
    g = torch.Generator().manual_seed(1)
    disp = torch.rand(1, *shape, generator=g) * 20
    valid = torch.rand(shape, generator=g) > 0.3
    nonocc = valid & (torch.rand(shape, generator=g) > 0.2)
    d, v, n = half_ground_truth(disp, valid, nonocc)
    rd, rv, rn = half_reference(disp[0].numpy(), valid.numpy(), nonocc.numpy())
    assert d.shape == (1, shape[0] // 2, shape[1] // 2)
    np.testing.assert_array_equal(v.numpy(), rv)
    np.testing.assert_array_equal(n.numpy(), rn)
    np.testing.assert_allclose(d[0].numpy(), rd)


def test_half_resolution_edge_cases() -> None:
    # one occluded pixel out of four makes the block occluded (the 2-of-4 rule would keep it)
    nonocc = torch.tensor([[True, True], [True, False]])
    assert not half_nonocc(nonocc)[0, 0]
    assert half_nonocc(torch.ones(2, 2, dtype=torch.bool))[0, 0]
    # non-occluded but invalid pixels do not count: nonocc is restricted to valid first
    valid = torch.tensor([[True, True], [True, False]])
    d, v, n = half_ground_truth(torch.ones(1, 2, 2), valid, torch.ones(2, 2, dtype=torch.bool))
    assert bool(v[0, 0]) and not bool(n[0, 0])
    # a block with one valid pixel is invalid, its disparity 0; non-finite disparities count as invalid
    d, v = half_disparity(torch.tensor([[4.0, float("inf")], [float("nan"), 2.0]]), torch.ones(2, 2, dtype=torch.bool))
    assert float(d[0, 0]) == 2.0 and bool(v[0, 0])
    d, v = half_disparity(torch.tensor([[4.0, 1.0], [1.0, 1.0]]), torch.tensor([[True, False], [False, False]]))
    assert not bool(v[0, 0]) and float(d[0, 0]) == 0.0
    # without a nonocc mask, nonocc follows valid
    _, v, n = half_ground_truth(torch.rand(4, 4), torch.ones(4, 4, dtype=torch.bool))
    assert torch.equal(v, n)
    with pytest.raises(ValueError, match="too small"):
        half_disparity(torch.ones(1, 5), torch.ones(1, 5, dtype=torch.bool))
    with pytest.raises(ValueError, match="too small"):
        half_image(torch.ones(3, 1, 5))


def test_half_resolution_sample() -> None:
    s = sample(9, 14, lightings=True)
    out = HalfResolution()(s)
    assert out["left"].shape == (3, 4, 7) and out["lightings"][0][0][0].shape == (3, 4, 7)
    torch.testing.assert_close(out["left"], s["left"][:, :8].reshape(3, 4, 2, 7, 2).mean(dim=(2, 4)))
    assert out["max_disp"] == 5 and "disp_right" not in out
    assert torch.equal(out["full_disp"], s["disp"]) and torch.equal(out["full_nonocc"], s["nonocc"])
    d, v, n = half_ground_truth(s["disp"], s["valid"], s["nonocc"])
    assert torch.equal(out["disp"], d) and torch.equal(out["valid"], v) and torch.equal(out["nonocc"], n)
    assert "full_disp" not in HalfResolution(keep_full=False)(s)
    no_gt = {k: s[k] for k in ("id", "left", "right", "max_disp")}
    assert set(HalfResolution()(no_gt)) == {"id", "left", "right", "max_disp"}


def test_normalize_and_compose() -> None:
    s = sample(lightings=True)
    out = Compose([ToChannels(1), None, BottomCrop(6), Normalize()])(s)
    expected = normalize_image(to_gray(s["left"])[:, 4:])
    assert torch.equal(out["left"], expected) and out["left"].is_contiguous()
    torch.testing.assert_close(out["lightings"][0][0][1], normalize_image(to_gray(s["lightings"][0][0][1])[:, 4:]))
    assert out["disp"].shape == (1, 6, 14) and out is not s
    assert "ToChannels(channels=1)" in repr(Compose([ToChannels(1)]))
    with pytest.raises(TypeError, match="callables"):
        Compose([3])  # type: ignore[list-item]


def test_dataset_transform_argument_takes_a_paired_transform() -> None:
    ds = SyntheticStereoDataset(num_pairs=2, height=24, width=40, max_disp=8,
                                transform=Compose([ToChannels(1), CenterCrop((16, 32))]))
    s = ds[0]
    assert s["left"].shape == (1, 16, 32) and s["disp"].shape == (1, 16, 32) and s["valid"].shape == (16, 32)
