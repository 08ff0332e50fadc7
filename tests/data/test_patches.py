"""Tests for stereo_lightning.data.patches: augmentation presets and ranges, warps, patch pairs, reproducibility."""

from __future__ import annotations

import dataclasses
import functools
import math
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, Dataset

from stereo_lightning.data.patch_builder import build_patch_file
from stereo_lightning.data.patches import (
    EpochShuffleSampler,
    PatchAugmentation,
    PatchPairDataset,
    WarpParams,
    extract_patch,
    patch_inverse_transform,
    patch_source_window,
    patch_transform,
    sample_warp_params,
)

# Integer frequencies over the image: a sum of these sinusoids has exactly the same mean and std whatever the
# horizontal shift, so the per-image normalisation keeps right(x) = left(x + d) exactly, also for sub-pixel d.
_WAVES = ((3, 1, 0.3), (5, 0, 1.1), (2, 2, 2.0), (7, 1, 0.7))


def waves(h: int, w: int, shift: float = 0.0, channels: int = 1) -> torch.Tensor:
    """``(C, h, w)`` smooth periodic texture in [0, 1], sampled at ``x + shift``."""
    y, x = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    out = []
    for c in range(channels):
        f = torch.full_like(x, 0.5)
        for kx, ky, phase in _WAVES:
            f += 0.1 * torch.sin(2 * math.pi * (kx * (x + shift) / w + ky * y / h) + phase + c)
        out.append(f)
    return torch.stack(out).float()


def normalised_waves(x: np.ndarray, y: np.ndarray, h: int, w: int, channel: int = 0) -> np.ndarray:
    """Analytic value of the normalised ``waves`` image at real coordinates."""
    f = np.full_like(x, 0.5, dtype=np.float64)
    for kx, ky, phase in _WAVES:
        f += 0.1 * np.sin(2 * math.pi * (kx * x / w + ky * y / h) + phase + channel)
    mean, std = _wave_stats(h, w)
    return (f - mean) / std


@functools.cache
def _wave_stats(h: int, w: int) -> tuple[float, float]:
    grid = waves(h, w).double()[0]
    return float(grid.mean()), float(grid.std())


class Pairs(Dataset):
    def __init__(self, samples: list[dict]) -> None:
        self.samples = samples

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> dict:
        return self.samples[i]


def gt(h: int, w: int, d: float) -> dict:
    return {"disp": torch.full((1, h, w), d), "valid": torch.ones(h, w, dtype=torch.bool),
            "nonocc": torch.ones(h, w, dtype=torch.bool), "max_disp": 32}


@pytest.fixture(scope="module")
def roll_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Random textures whose right view is the left one rolled by an integer disparity."""
    g = torch.Generator().manual_seed(0)
    samples = []
    for i, d in enumerate((4, 7)):
        left = torch.nn.functional.avg_pool2d(torch.rand(3, 40, 64, generator=g)[None], 3, 1, 1)[0]
        samples.append({"id": f"r{i}", "left": left, "right": torch.roll(left, -d, dims=-1), **gt(40, 64, d)})
    path = tmp_path_factory.mktemp("patches") / "roll.h5"
    return build_patch_file(Pairs(samples), path, channels=3, progress=False)


@pytest.fixture(scope="module")
def wave_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Smooth texture with a sub-pixel disparity of 5.3."""
    h, w, d = 36, 60, 5.3
    sample = {"id": "w", "left": waves(h, w), "right": waves(h, w, shift=d), **gt(h, w, d)}
    path = tmp_path_factory.mktemp("patches") / "waves.h5"
    return build_patch_file(Pairs([sample]), path, channels=1, progress=False)


# ------------------------------------------------------------------------------------------------ presets


def test_presets_follow_the_spec_table() -> None:
    k = PatchAugmentation.kitti()
    assert (k.pos, k.neg_low, k.neg_high) == (1, 4, 10)
    assert (k.rotate, k.scale, k.hscale, k.trans, k.hshear) == (7, 1, 0.9, 0, 0.1)
    assert (k.brightness, k.contrast) == (0.7, 1.3)
    assert (k.d_vtrans, k.d_rotate, k.d_hscale, k.d_hshear) == (0, 0, 1, 0)
    assert (k.d_brightness, k.d_contrast) == (0.3, 1)
    assert not k.hflip and not k.vflip and k.enabled
    m = PatchAugmentation.middlebury()
    assert (m.pos, m.neg_low, m.neg_high) == (0.5, 1.5, 6)
    assert (m.rotate, m.scale, m.hscale, m.trans, m.hshear) == (28, 0.8, 0.8, 0, 0.1)
    assert (m.brightness, m.contrast) == (1.3, 1.1)
    assert (m.d_vtrans, m.d_rotate, m.d_hscale, m.d_hshear) == (1, 3, 0.9, 0.3)
    assert (m.d_brightness, m.d_contrast) == (0.7, 1.1)
    assert (m.d_exp, m.d_light) == (0.2, 0.2) and (k.d_exp, k.d_light) == (0, 0)
    assert PatchAugmentation.middlebury(neg_high=18).neg_high == 18
    n = PatchAugmentation.none()
    assert (n.pos, n.neg_low, n.neg_high) == (1, 4, 10)
    rng = np.random.default_rng(0)
    left, right = sample_warp_params(n, rng)
    assert left == WarpParams() and right == WarpParams()
    names = {f.name for f in dataclasses.fields(PatchAugmentation)}
    assert names == {"pos", "neg_low", "neg_high", "rotate", "scale", "hscale", "trans", "hshear", "brightness",
                     "contrast", "d_vtrans", "d_rotate", "d_hscale", "d_hshear", "d_brightness", "d_contrast",
                     "hflip", "vflip", "d_exp", "d_light", "enabled"}
    with pytest.raises(ValueError, match="probability"):
        PatchAugmentation(d_exp=1.5)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [("scale", 1.2, "scale"), ("contrast", 0.9, "contrast"), ("neg_low", 12.0, "neg_low"), ("pos", -1.0, "pos"),
     ("d_hscale", 0.0, "d_hscale"), ("rotate", float("nan"), "rotate")],
)
def test_augmentation_rejects_bad_ranges(field: str, value: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PatchAugmentation(**{field: value})


def test_sampled_parameters_stay_in_and_cover_their_ranges() -> None:
    aug = dataclasses.replace(PatchAugmentation.middlebury(), trans=2.0)
    rng = np.random.default_rng(1)
    draws = [sample_warp_params(aug, rng) for _ in range(4000)]
    left = {k: np.array([getattr(p[0], k) for p in draws]) for k in ("sx", "sy", "shear", "phi", "tx", "ty",
                                                                     "brightness", "contrast")}
    right = {k: np.array([getattr(p[1], k) for p in draws]) for k in left}

    def covers(values: np.ndarray, lo: float, hi: float, slack: float = 0.03) -> bool:
        span = hi - lo
        return values.min() >= lo and values.max() <= hi and values.min() < lo + slack * span and \
            values.max() > hi - slack * span

    assert covers(left["sy"], 0.8, 1.0)  # s ~ U(scale, 1), sy = s
    assert covers(left["sx"] / left["sy"], 0.8, 1.0)  # sx = s * U(hscale, 1)
    assert covers(left["phi"], -math.radians(28), math.radians(28))
    assert covers(left["shear"], -0.1, 0.1)
    assert covers(left["tx"], -2, 2) and covers(left["ty"], -2, 2)
    assert covers(left["brightness"], -1.3, 1.3)
    assert covers(left["contrast"], 1 / 1.1, 1.1)
    assert covers(right["sx"] / left["sx"], 0.9, 1.0)
    np.testing.assert_array_equal(right["sy"], left["sy"])
    np.testing.assert_array_equal(right["tx"], left["tx"])
    assert covers(right["ty"] - left["ty"], -1, 1)
    assert covers(right["shear"] - left["shear"], -0.3, 0.3)
    assert covers(right["phi"] - left["phi"], -math.radians(3), math.radians(3))
    assert covers(right["brightness"] - left["brightness"], -0.7, 0.7)
    assert covers(right["contrast"] / left["contrast"], 1 / 1.1, 1.1)
    assert (left["sx"] > 0).all()  # no flips unless enabled
    flipped = [sample_warp_params(dataclasses.replace(aug, hflip=True), rng)[0].sx for _ in range(2000)]
    assert 0.45 < np.mean(np.array(flipped) < 0) < 0.55


# -------------------------------------------------------------------------------------------------- warps


def test_patch_transform_is_the_spec_chain() -> None:
    p = WarpParams(sx=0.9, sy=0.8, shear=0.07, phi=0.3, tx=1.5, ty=-0.5)

    def h(m: list[list[float]]) -> np.ndarray:
        return np.array([*m, [0.0, 0.0, 1.0]])

    c, s = math.cos(0.3), math.sin(0.3)
    chain = [h([[1, 0, 5], [0, 1, 5]]), h([[1, 0.07, 0], [0, 1, 0]]), h([[c, s, 0], [-s, c, 0]]),
             h([[0.9, 0, 0], [0, 0.8, 0]]), h([[1, 0, 1.5], [0, 1, -0.5]]), h([[1, 0, -30.25], [0, 1, -12.0]])]
    expected = np.linalg.multi_dot(chain)[:2]
    np.testing.assert_allclose(patch_transform(12.0, 30.25, 11, p), expected, atol=1e-12)
    # the patch centre is the source point (col - tx, row - ty) before translation: (col, row) when t = 0
    plain = patch_transform(12.0, 30.25, 11)
    np.testing.assert_allclose(plain @ [30.25, 12.0, 1.0], [5.0, 5.0])


def test_closed_form_inverse() -> None:
    rng = np.random.default_rng(2)
    aug = dataclasses.replace(PatchAugmentation.middlebury(), trans=1.5, hflip=True, vflip=True)
    for _ in range(20):
        left, right = sample_warp_params(aug, rng)
        for params in (left, right, None):
            row, col = rng.uniform(0, 100, 2)
            forward = np.vstack([patch_transform(row, col, 11, params), [0, 0, 1]])
            np.testing.assert_allclose(patch_inverse_transform(row, col, 11, params), np.linalg.inv(forward)[:2],
                                       atol=1e-9)


def test_extract_patch_samples_the_warped_coordinates() -> None:
    h, w = 48, 64
    image = ((waves(h, w)[0].double() - waves(h, w)[0].double().mean()) / waves(h, w)[0].double().std()).numpy()
    p = WarpParams(sx=0.85, sy=0.95, shear=0.1, phi=math.radians(12), tx=0.4, ty=-0.7, brightness=0.2,
                   contrast=1.2)
    ws, row, col = 11, 20.3, 31.6
    patch = extract_patch(image.astype(np.float32), row, col, ws, p)
    inverse = np.linalg.inv(np.vstack([patch_transform(row, col, ws, p), [0, 0, 1]]))
    v, u = np.meshgrid(np.arange(ws, dtype=np.float64), np.arange(ws, dtype=np.float64), indexing="ij")
    src = inverse @ np.stack([u.ravel(), v.ravel(), np.ones(ws * ws)])
    expected = normalised_waves(src[0], src[1], h, w).reshape(ws, ws) * 1.2 + 0.2
    assert patch.shape == (1, ws, ws) and patch.dtype == np.float32
    # bicubic with OpenCV's 1/32-pixel coordinate grid on a texture of period ~9 px (values span about ±2.5);
    # the same check with the rotation sign flipped is off by 0.5 on average
    np.testing.assert_allclose(patch[0], expected, atol=0.08)
    assert np.abs(patch[0] - expected).mean() < 0.03
    # zero fill outside the image
    outside = extract_patch(image.astype(np.float32), 5.0, -20.0, ws)
    np.testing.assert_array_equal(outside, 0)
    with pytest.raises(ValueError, match="image"):
        extract_patch(np.zeros((2, 3, 4, 5), np.float32), 1, 1, ws)


def test_source_window_covers_bicubic_support() -> None:
    rng = np.random.default_rng(3)
    image = rng.standard_normal((50, 70, 3)).astype(np.float32)
    aug = PatchAugmentation.middlebury()
    for _ in range(50):
        params, _ = sample_warp_params(aug, rng)
        row, col = rng.uniform(-5, 55), rng.uniform(-5, 75)
        m = patch_transform(row, col, 11, params)
        inverse = np.linalg.inv(np.vstack([m, [0, 0, 1]]))[:2]
        r0, r1, c0, c1 = patch_source_window(inverse, 11, 50, 70)
        full = extract_patch(image, row, col, 11, params)
        if r0 >= r1 or c0 >= c1:
            np.testing.assert_allclose(full, params.brightness, atol=1e-6)
            continue
        window = np.ascontiguousarray(image[r0:r1, c0:c1])
        cut = extract_patch(window, row - r0, col - c0, 11, params)
        np.testing.assert_allclose(cut, full, atol=1e-4)  # OpenCV's fixed-point coordinates


# -------------------------------------------------------------------------------------------------- dataset


def test_items_shapes_and_colour(roll_file: Path, wave_file: Path) -> None:
    colour = PatchPairDataset(roll_file, patch_size=9)
    item = colour[0]
    assert set(item) == {"left", "pos", "neg"}
    for key in ("left", "pos", "neg"):
        assert item[key].shape == (3, 9, 9) and item[key].dtype == torch.float32
    gray = PatchPairDataset(wave_file, patch_size=11, return_params=True)
    item = gray[5]
    assert item["left"].shape == (1, 11, 11)
    assert {"o_pos", "o_neg", "left_phi", "right_contrast", "disp"} <= set(item["params"])
    assert len(gray) == 36 * (60 - 6)  # columns with d >= x (x <= 5.3) are not visible
    with pytest.raises(IndexError):
        gray[len(gray)]
    assert torch.equal(gray[-1]["left"], gray[len(gray) - 1]["left"])


def test_offset_statistics(wave_file: Path) -> None:
    ds = PatchPairDataset(wave_file, augmentation=PatchAugmentation.kitti(), return_params=True, seed=3)
    params = [ds[i]["params"] for i in range(0, len(ds), 2)]
    o_pos = np.array([p["o_pos"] for p in params])
    o_neg = np.array([p["o_neg"] for p in params])
    assert o_pos.min() >= -1 and o_pos.max() <= 1 and o_pos.min() < -0.95 and o_pos.max() > 0.95
    assert np.abs(o_neg).min() >= 4 and np.abs(o_neg).max() <= 10
    assert np.abs(o_neg).min() < 4.1 and np.abs(o_neg).max() > 9.9
    assert 0.45 < np.mean(o_neg > 0) < 0.55
    phis = np.degrees([p["left_phi"] for p in params])
    assert np.abs(phis).max() <= 7 and np.abs(phis).max() > 6.5
    assert all(p["right_phi"] == p["left_phi"] for p in params)  # d_rotate = 0 for KITTI


def test_positive_matches_left_without_augmentation(roll_file: Path) -> None:
    aug = dataclasses.replace(PatchAugmentation.none(), pos=0.0, enabled=False)
    ds = PatchPairDataset(roll_file, patch_size=9, augmentation=aug, return_params=True)
    checked = 0
    for i in range(0, len(ds), 7):
        item = ds[i]
        p = item["params"]
        if not (4 <= p["col"] - p["disp"] and p["col"] + 4 < 64 and 4 <= p["row"] < 36):
            continue  # the right patch would reach past the image border (zero fill)
        torch.testing.assert_close(item["pos"], item["left"], atol=1e-5, rtol=0)
        assert (item["neg"] - item["left"]).abs().mean() > 0.2
        checked += 1
    assert checked > 50


def test_subpixel_offsets_are_applied(wave_file: Path) -> None:
    h, w = 36, 60
    ds = PatchPairDataset(wave_file, augmentation=dataclasses.replace(PatchAugmentation.none(), enabled=False),
                          return_params=True)
    u = np.arange(11) - 5.0
    checked = 0
    for i in range(0, len(ds), 37):
        item = ds[i]
        p = item["params"]
        # every patch (offsets up to ±10, half size 5, bicubic taps 2) stays inside the image
        if not (17 <= p["col"] - p["disp"] and p["col"] - p["disp"] + 17 < w and 7 <= p["row"] < h - 7):
            continue
        checked += 1
        rows = p["row"] + u[:, None] + 0 * u[None]
        for key, offset in (("left", None), ("pos", p["o_pos"]), ("neg", p["o_neg"])):
            # right(x) = left(x + d): the right patch centred at col - d + o samples left at col + o
            x = p["col"] + (0.0 if offset is None else offset) + u[None, :] + 0 * u[:, None]
            expected = normalised_waves(x, rows, h, w)
            # bicubic error on this texture (see test_extract_patch_samples_the_warped_coordinates); a 0.1 px
            # offset error would already move values by about 0.1
            np.testing.assert_allclose(item[key][0].numpy(), expected, atol=0.08)
            assert np.abs(item[key][0].numpy() - expected).mean() < 0.03
        assert (item["neg"] - item["left"]).abs().mean() > 0.3
    assert checked > 10


def test_photometric_augmentation_is_affine_in_intensity(wave_file: Path) -> None:
    plain = PatchPairDataset(wave_file, augmentation=dataclasses.replace(PatchAugmentation.none(), enabled=False))
    photo_aug = dataclasses.replace(PatchAugmentation.none(), brightness=0.7, contrast=1.3, d_brightness=0.3)
    photo = PatchPairDataset(wave_file, augmentation=photo_aug, return_params=True)
    for i in (3, 400, 1200):
        a, b = plain[i], photo[i]
        p = b["params"]
        assert p["left_brightness"] != 0 and p["right_brightness"] != p["left_brightness"]
        torch.testing.assert_close(b["left"], a["left"] * p["left_contrast"] + p["left_brightness"],
                                   atol=1e-5, rtol=0)


def test_reproducible_per_seed_epoch_and_index(roll_file: Path) -> None:
    ds = PatchPairDataset(roll_file, augmentation=PatchAugmentation.middlebury(), seed=5)
    other = PatchPairDataset(roll_file, augmentation=PatchAugmentation.middlebury(), seed=5)
    a, b = ds[(2, 17)], other[(2, 17)]
    for key in a:
        assert torch.equal(a[key], b[key])
    c = ds[(3, 17)]
    assert not torch.equal(a["left"], c["left"])
    assert torch.equal(ds[17]["left"], ds[(0, 17)]["left"])
    ds.set_epoch(2)
    assert ds.epoch == 2 and torch.equal(ds[17]["left"], a["left"])
    seeded = PatchPairDataset(roll_file, augmentation=PatchAugmentation.middlebury(), seed=6)
    assert not torch.equal(seeded[(2, 17)]["left"], a["left"])


def test_windowed_reads_match_in_memory(roll_file: Path) -> None:
    aug = PatchAugmentation.middlebury()
    mem = PatchPairDataset(roll_file, augmentation=aug, in_memory=True)
    win = PatchPairDataset(roll_file, augmentation=aug, in_memory=False)
    for i in range(0, len(mem), 311):
        a, b = mem[(1, i)], win[(1, i)]
        for key in a:
            torch.testing.assert_close(a[key], b[key], atol=1e-4, rtol=0)


def test_pickling_drops_handles_and_caches(roll_file: Path) -> None:
    ds = PatchPairDataset(roll_file, in_memory=False)
    ds[0]
    mem = PatchPairDataset(roll_file).preload()
    assert len(mem._cache) == mem.num_images
    blob = pickle.dumps(ds)
    assert len(blob) < 20000
    copy = pickle.loads(blob)
    assert copy._file is None and torch.equal(copy[(0, 3)]["neg"], ds[(0, 3)]["neg"])
    mem_copy = pickle.loads(pickle.dumps(mem))
    assert mem_copy._cache == {} and torch.equal(mem_copy[(0, 3)]["pos"], mem[(0, 3)]["pos"])


def test_sampler_yields_epoch_pairs_and_splits_ranks(roll_file: Path) -> None:
    ds = PatchPairDataset(roll_file)
    sampler = EpochShuffleSampler(ds, seed=1)
    sampler.set_epoch(4)
    items = list(sampler)
    assert len(items) == len(ds) and {e for e, _ in items} == {4}
    assert sorted(i for _, i in items) == list(range(len(ds)))
    first = [i for _, i in items]
    sampler.set_epoch(5)
    assert [i for _, i in sampler] != first
    ranks = [EpochShuffleSampler(ds, num_replicas=2, rank=r, seed=1) for r in (0, 1)]
    for r in ranks:
        r.set_epoch(4)
    parts = [[i for _, i in r] for r in ranks]
    assert set(parts[0]).isdisjoint(parts[1]) or len(ds) % 2 == 1
    assert set(parts[0]) | set(parts[1]) == set(range(len(ds)))


def _batches(ds: PatchPairDataset, workers: int, epochs: int) -> list[list[torch.Tensor]]:
    sampler = EpochShuffleSampler(ds, seed=0)
    loader = DataLoader(ds, batch_size=16, sampler=sampler, num_workers=workers, persistent_workers=workers > 0)
    out = []
    for epoch in range(epochs):
        sampler.set_epoch(epoch)
        batches = []
        for j, batch in enumerate(loader):
            batches.append(torch.cat([batch["left"], batch["pos"], batch["neg"]], dim=1))
            if j == 2:
                break
        out.append(batches)
    return out


def test_dataloader_workers_give_the_same_batches(roll_file: Path) -> None:
    ds = PatchPairDataset(roll_file, augmentation=PatchAugmentation.kitti())
    serial = _batches(ds, 0, 2)
    parallel = _batches(ds, 2, 2)  # persistent workers: the epoch must reach them through the indices
    for e in range(2):
        for a, b in zip(serial[e], parallel[e], strict=True):
            assert torch.equal(a, b)
    assert not torch.equal(serial[0][0], serial[1][0])


# ------------------------------------------------------------------------------------------------ lightings


@pytest.fixture(scope="module")
def lighting_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One pair with two extra lightings (2 and 1 exposures), each view a different texture rolled by d = 5."""
    g = torch.Generator().manual_seed(3)

    def texture() -> torch.Tensor:
        return torch.nn.functional.avg_pool2d(torch.rand(1, 1, 40, 64, generator=g), 3, 1, 1)[0]

    def pair() -> tuple[torch.Tensor, torch.Tensor]:
        t = texture()
        return t, torch.roll(t, -5, dims=-1)

    main = pair()
    sample = {"id": "lit", "left": main[0], "right": main[1], **gt(40, 64, 5),
              "lightings": [[pair(), pair()], [pair()]]}
    path = tmp_path_factory.mktemp("patches") / "lightings.h5"
    return build_patch_file(Pairs([sample]), path, channels=1, progress=False)


def _lighting_views(path: Path, **probabilities: float) -> tuple[PatchPairDataset, list[dict]]:
    aug = dataclasses.replace(PatchAugmentation.none(), pos=0.0, enabled=False, **probabilities)
    ds = PatchPairDataset(path, patch_size=9, augmentation=aug, return_params=True)
    return ds, [ds[i] for i in range(0, len(ds), 5)]


def test_lightings_are_stored_and_the_right_view_follows_the_left_one(lighting_file: Path) -> None:
    ds, items = _lighting_views(lighting_file)
    assert ds.lightings == [[2, 1]]
    views = {(int(it["params"]["left_lighting"]), int(it["params"]["left_exposure"])) for it in items}
    assert views == {(0, 0), (0, 1), (1, 0)}  # every stored acquisition is drawn; never the main pair
    checked = 0
    for it in items:
        p = it["params"]
        assert (p["right_lighting"], p["right_exposure"]) == (p["left_lighting"], p["left_exposure"])
        if 4 <= p["col"] - p["disp"] and p["col"] + 4 < 64 and 4 <= p["row"] < 36:
            # Each acquisition is its own texture: the positive matches only when both come from the same one.
            torch.testing.assert_close(it["pos"], it["left"], atol=1e-5, rtol=0)
            checked += 1
    assert checked > 50


def test_d_light_and_d_exp_change_the_right_acquisition(lighting_file: Path) -> None:
    _, items = _lighting_views(lighting_file, d_light=1.0)
    for it in items:
        p = it["params"]
        assert p["right_lighting"] == max(0, p["left_lighting"] - 1)
        assert p["right_exposure"] == min(p["left_exposure"], (2, 1)[int(p["right_lighting"])] - 1)
    moved = [it for it in items if it["params"]["left_lighting"] == 1]
    assert moved and all((it["pos"] - it["left"]).abs().mean() > 0.1 for it in moved)
    _, items = _lighting_views(lighting_file, d_exp=1.0)
    pairs = {(int(it["params"]["left_exposure"]), int(it["params"]["right_exposure"]))
             for it in items if it["params"]["left_lighting"] == 0}
    assert pairs == {(0, 0), (0, 1), (1, 0), (1, 1)}
    assert all(it["params"]["right_lighting"] == it["params"]["left_lighting"] for it in items)


def test_lighting_windows_match_in_memory(lighting_file: Path) -> None:
    aug = dataclasses.replace(PatchAugmentation.middlebury(), d_exp=0.5, d_light=0.5)
    mem = PatchPairDataset(lighting_file, augmentation=aug, in_memory=True).preload()
    win = PatchPairDataset(lighting_file, augmentation=aug, in_memory=False)
    assert len(mem._cache) == 4  # the main pair and the three acquisitions
    for i in range(0, len(mem), 97):
        a, b = mem[(2, i)], win[(2, i)]
        for key in a:
            torch.testing.assert_close(a[key], b[key], atol=1e-4, rtol=0)
