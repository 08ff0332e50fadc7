"""Titles, colour bars and legends: present where promised (pixel checks), sizes and dtypes of the pictures."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stereo_lightning.callbacks.disparity_images import LogDisparityImages
from stereo_lightning.errors import InputError
from stereo_lightning.tasks.comparison import LABELS, _picture
from stereo_lightning.viz import (
    KITTI_ERROR_COLORS,
    annotated_disparity,
    colorbar,
    colorize_disparity,
    disparity_comparison,
    error_legend,
    error_map,
    error_rate,
    make_stereo_grid,
    text_band,
)

GAP = 4


def _ink(region: np.ndarray) -> int:
    """Dark (text) pixels of a region."""
    return int((region.max(axis=-1) < 100).sum())


def _has(picture: np.ndarray, colour: tuple[int, int, int]) -> bool:
    return bool((picture == np.array(colour, dtype=np.uint8)).all(-1).any())


def _pair(h: int = 60, w: int = 250, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    target = np.tile(np.linspace(1.0, 40.0, w), (h, 1))
    target[:5] = 0.0  # no ground truth
    valid = target > 0
    pred = target + rng.normal(0.0, 2.0, target.shape)
    left = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    return left, target, valid, pred


# ---------------------------------------------------------------------------------------------------------------------
# building blocks
# ---------------------------------------------------------------------------------------------------------------------
def test_text_band_height_is_the_same_for_any_text_and_long_text_fits() -> None:
    empty, short, long = (text_band(t, 200) for t in ("", "left", "a very long title that cannot fit at this size"))
    assert empty.shape == short.shape == long.shape and empty.dtype == np.uint8 and empty.shape[1] == 200
    assert _ink(empty) == 0 and _ink(short) > 20 and _ink(long) > 20
    assert _ink(long[:, :2]) == 0 and _ink(long[:, -2:]) == 0  # shrunk inside the band
    with pytest.raises(InputError, match="width"):
        text_band("x", 0)


def test_grid_titles_add_a_band_above_titled_rows_only() -> None:
    tiles = [np.zeros((20, 100, 3), np.uint8)] * 2
    plain = make_stereo_grid([tiles, tiles], gap=GAP)
    titled = make_stereo_grid([tiles, tiles], gap=GAP, titles=[["left", None]])
    band = text_band("left", 100)
    assert titled.shape == (plain.shape[0] + band.shape[0], plain.shape[1], 3)
    np.testing.assert_array_equal(titled[: band.shape[0], :100], band)  # the title over its column
    assert _ink(titled[: band.shape[0], 100 + GAP :]) == 0  # no title over the second one
    np.testing.assert_array_equal(titled[band.shape[0] :], plain)  # the tiles below are unchanged
    np.testing.assert_array_equal(make_stereo_grid([tiles], gap=GAP, titles=None), make_stereo_grid([tiles], gap=GAP))
    with pytest.raises(InputError, match="titles"):
        make_stereo_grid([tiles], titles=[["a", "b", "c"]])
    with pytest.raises(InputError, match="titles"):
        make_stereo_grid([tiles], titles="left")  # type: ignore[arg-type]


def test_colorbar_runs_from_the_lowest_to_the_highest_colour_with_labels() -> None:
    bar = colorbar(300, 64.0)
    assert bar.dtype == np.uint8 and bar.ndim == 3 and bar.shape[1] == 300 and bar.shape[0] < 120
    rows = [r for r in range(bar.shape[0]) if _has(bar[r : r + 1], tuple(colorize_disparity(np.array([[0.0]]),
                                                                                               max_disp=64.0)[0, 0]))]
    assert rows, "the bar's lowest colour is missing"
    row = bar[rows[0]]
    coloured = np.flatnonzero(~(row == 255).all(-1) & ~(row == 0).all(-1))
    low, high = (colorize_disparity(np.array([[v]]), max_disp=64.0)[0, 0] for v in (0.0, 64.0))
    np.testing.assert_array_equal(row[coloured[0]], low)
    np.testing.assert_array_equal(row[coloured[-1]], high)
    assert _ink(bar[rows[-1] + 2 :]) > 50  # tick labels and caption under the bar
    with pytest.raises(InputError, match="min_disp < max_disp"):
        colorbar(300, 0.0)
    with pytest.raises(InputError, match="width"):
        colorbar(8, 10.0)


def test_error_legends_show_every_colour_of_the_error_maps() -> None:
    overlay = error_legend(400, 2.0)
    assert overlay.dtype == np.uint8 and overlay.shape[1] == 400
    for colour in ((0, 255, 0), (255, 0, 0), (0, 0, 0)):
        assert _has(overlay, colour), colour
    assert _ink(overlay) > 100
    kitti = error_legend(400, 3.0, style="kitti")
    for *_, r, g, b in KITTI_ERROR_COLORS:
        assert _has(kitti, (r, g, b)), (r, g, b)
    assert error_legend(120, 2.0).shape[0] > overlay.shape[0]  # entries wrap onto more lines when narrow
    with pytest.raises(InputError, match="style"):
        error_legend(400, 2.0, style="jet")  # type: ignore[arg-type]


def test_error_rate_is_the_share_of_red_pixels() -> None:
    _, target, valid, pred = _pair()
    pred[10, :7] = np.inf  # holes count as wrong
    picture = error_map(pred, target, valid, threshold=2.0)
    red, green = ((picture == np.array(c, np.uint8)).all(-1).sum() for c in ((255, 0, 0), (0, 255, 0)))
    assert error_rate(pred, target, valid, 2.0) == pytest.approx(100.0 * red / (red + green))
    assert np.isnan(error_rate(pred, target, np.zeros_like(valid), 2.0))


# ---------------------------------------------------------------------------------------------------------------------
# composite pictures
# ---------------------------------------------------------------------------------------------------------------------
def test_comparison_has_titles_error_maps_colour_bar_and_legend() -> None:
    left, target, valid, pred = _pair()
    h, w = target.shape
    maps = {"SGBM": pred, "WTA": pred + 1.0}
    picture = disparity_comparison(maps, target, valid, left, max_disp=48.0, threshold=2.0, rates={"SGBM": 12.5})
    band = text_band("left", w).shape[0]
    assert picture.dtype == np.uint8 and picture.shape[1] == 4 * w + 3 * GAP
    bar, legend = colorbar(w, 48.0), error_legend(w, 2.0)
    assert picture.shape[0] == 2 * band + h + GAP + max(h, bar.shape[0], legend.shape[0])
    wta = error_rate(pred + 1.0, target, valid, 2.0)
    titles = ["left", "ground truth", "SGBM  bad-2 12.50 %", f"WTA  bad-2 {wta:.2f} %"]
    for c, title in enumerate(titles):
        x = c * (w + GAP)
        np.testing.assert_array_equal(picture[:band, x : x + w], text_band(title, w), err_msg=title)
    np.testing.assert_array_equal(picture[band : band + h, :w], left)
    np.testing.assert_array_equal(picture[band : band + h, 2 * (w + GAP) : 3 * w + 2 * GAP],
                                  colorize_disparity(pred, max_disp=48.0))
    y = band + h + GAP  # the second row: colour bar | legend | error maps (titled)
    np.testing.assert_array_equal(picture[y + band : y + band + bar.shape[0], :w], bar)
    np.testing.assert_array_equal(picture[y + band : y + band + legend.shape[0], w + GAP : 2 * w + GAP], legend)
    assert _ink(picture[y : y + band, : 2 * w + GAP]) == 0  # no titles over the keys
    x = 2 * (w + GAP)
    np.testing.assert_array_equal(picture[y : y + band, x : x + w], text_band("SGBM errors", w))
    np.testing.assert_array_equal(picture[y + band : y + band + h, x : x + w],
                                  error_map(pred, target, valid, threshold=2.0))


def test_comparison_without_ground_truth_puts_the_bar_under_the_row() -> None:
    _, _, _, pred = _pair()
    h, w = pred.shape
    picture = disparity_comparison({"GDN": pred}, max_disp=48.0)
    band = text_band("GDN", w).shape[0]
    bar = colorbar(w, 48.0)
    assert picture.shape == (band + h + GAP + bar.shape[0], w, 3)
    np.testing.assert_array_equal(picture[:band], text_band("GDN", w))
    np.testing.assert_array_equal(picture[-bar.shape[0] :], bar)
    with pytest.raises(InputError, match="maps"):
        disparity_comparison({})


def test_small_tiles_are_enlarged_so_the_text_stays_readable() -> None:
    _, target, valid, pred = _pair(h=16, w=32)
    picture = disparity_comparison({"WTA": pred}, target, valid, max_disp=48.0)
    assert picture.shape[1] == 2 * 240 + GAP  # two columns (ground truth, WTA) of 240 px


def test_validation_images_are_titled_and_keyed() -> None:
    left, target, valid, pred = _pair()
    h, w = target.shape
    example = {"disp": torch.from_numpy(pred)[None].float(), "target": torch.from_numpy(target)[None].float(),
               "mask": torch.from_numpy(valid), "max_disp": 48,
               "left": torch.from_numpy(left).permute(2, 0, 1).float() / 255}
    picture = LogDisparityImages.render(example, 3.0)
    band = text_band("left", w).shape[0]
    assert picture.dtype == np.uint8 and picture.shape[1] == 3 * w + 2 * GAP
    rate = error_rate(pred.astype(np.float32), target.astype(np.float32), valid, 3.0)
    np.testing.assert_array_equal(picture[:band, 2 * (w + GAP) :], text_band(f"prediction  bad-3 {rate:.2f} %", w))
    assert _has(picture, (0, 255, 0)) and _ink(picture[band + h + GAP :, :w]) > 50  # error map, colour bar labels
    no_left = LogDisparityImages.render({**example, "left": None}, 3.0)
    assert no_left.shape[1] == 2 * w + GAP
    np.testing.assert_array_equal(no_left[:band, :w], text_band("ground truth", w))


def test_quickstart_picture_titles_carry_the_table_rates() -> None:
    left, target, valid, pred = _pair()
    w = target.shape[1]
    sample = {"left": torch.from_numpy(left).permute(2, 0, 1).float() / 255, "disp": torch.from_numpy(target)[None],
              "valid": torch.from_numpy(valid), "max_disp": 48}
    disps = {name: torch.from_numpy(pred + k)[None, None] for k, name in enumerate(("sgbm", "wta", "gdn_cr"))}
    rates = {"sgbm": 30.0, "wta": 20.0, "gdn_cr": 5.0}
    picture = _picture(sample, disps, 2.0, rates)
    band = text_band("left", w).shape[0]
    assert picture.shape[1] == 5 * w + 4 * GAP
    for c, name in enumerate(("sgbm", "wta", "gdn_cr"), start=2):
        x = c * (w + GAP)
        title = text_band(f"{LABELS[name]}  bad-2 {rates[name]:.2f} %", w)
        np.testing.assert_array_equal(picture[:band, x : x + w], title)


def test_annotated_disparity_keeps_the_map_and_adds_caption_and_bar() -> None:
    _, _, _, pred = _pair(h=40, w=120)
    pred[0, :3] = np.inf
    picture = annotated_disparity(pred, 48.0, title="kit_a")
    assert picture.dtype == np.uint8 and picture.shape[1] == 320 and picture.shape[0] > 40 + 40
    np.testing.assert_array_equal(picture[:40, :120], colorize_disparity(pred, max_disp=48.0))
    assert (picture[0, :3] == 0).all()  # holes stay black at their pixels
    bar = colorbar(320, 48.0, scale=0.5)
    np.testing.assert_array_equal(picture[-bar.shape[0] :], bar)
    caption = picture[40 : picture.shape[0] - bar.shape[0]]
    np.testing.assert_array_equal(caption, text_band("kit_a", 320, scale=0.5))
    wide = annotated_disparity(np.tile(np.linspace(0, 9, 800), (30, 1)))
    assert wide.shape[1] == 800 and _ink(wide[30:]) > 100
