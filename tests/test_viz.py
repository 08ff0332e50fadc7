"""Pictures: shapes, dtypes, colours of valid/invalid pixels, layout arithmetic."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from stereo_lightning.errors import InputError
from stereo_lightning.viz import (
    KITTI_ERROR_COLORS,
    colorize_disparity,
    error_map,
    make_stereo_grid,
    plot_curve,
    to_chw_float,
)

GREEN, RED, BLACK = (0, 255, 0), (255, 0, 0), (0, 0, 0)


def _ramp(h: int = 6, w: int = 10) -> np.ndarray:
    return np.tile(np.linspace(0.0, 30.0, w), (h, 1))


def _is_rgb_u8(img: np.ndarray, shape: tuple[int, int]) -> bool:
    return isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.shape == (*shape, 3)


# ---------------------------------------------------------------------------------------------------------------------
# colorize_disparity
# ---------------------------------------------------------------------------------------------------------------------
def test_colorize_shapes_ends_and_invalid_black() -> None:
    d = _ramp()
    d[0, 0], d[0, 1], d[0, 2] = np.nan, np.inf, -2.0
    valid = np.ones(d.shape, dtype=bool)
    valid[1, 1] = False
    img = colorize_disparity(d, max_disp=30.0, valid=valid)
    assert _is_rgb_u8(img, d.shape)
    for y, x in [(0, 0), (0, 1), (0, 2), (1, 1)]:
        assert tuple(img[y, x]) == BLACK
    # OpenCV jet: 0 -> dark blue, max -> dark red; no valid pixel is black
    assert tuple(img[2, 0]) == (0, 0, 128) and tuple(img[2, -1]) == (128, 0, 0)
    ok = np.isfinite(d) & (d >= 0) & valid
    assert (img[ok].sum(axis=1) > 0).all()


def test_colorize_accepts_tensors_and_channel_axis() -> None:
    d = _ramp().astype(np.float32)
    a = colorize_disparity(d, max_disp=40.0)
    np.testing.assert_array_equal(colorize_disparity(torch.from_numpy(d)[None], 40.0), a)
    np.testing.assert_array_equal(colorize_disparity(d[..., None], 40.0), a)
    valid = torch.from_numpy(d > 10)
    assert (colorize_disparity(d, 40.0, valid=valid[None])[~valid.numpy()] == 0).all()


def test_colorize_default_range_zero_rule_and_colormaps() -> None:
    d = _ramp()
    d[:, 0] = 0.0
    auto = colorize_disparity(d)
    assert tuple(auto[0, -1]) == (128, 0, 0)  # the largest value takes the top colour
    assert tuple(auto[0, 0]) != BLACK
    assert tuple(colorize_disparity(d, zero_is_invalid=True)[0, 0]) == BLACK
    turbo = colorize_disparity(d, 30.0, colormap="turbo")
    assert _is_rgb_u8(turbo, d.shape) and not np.array_equal(turbo, auto)
    gray = colorize_disparity(d, 30.0, colormap="gray")
    assert (np.diff(gray[0, :, 0].astype(int)) >= 0).all() and gray[0, -1, 0] == 255
    empty = colorize_disparity(np.full((3, 4), np.nan))
    assert (empty == 0).all()


def test_colorize_errors() -> None:
    with pytest.raises(InputError, match="unknown `colormap`"):
        colorize_disparity(_ramp(), colormap="nope")
    with pytest.raises(ValueError, match=r"`disp` must be \(H,W\)"):
        colorize_disparity(np.zeros((2, 3, 4)))
    with pytest.raises(ValueError, match="`valid` has shape"):
        colorize_disparity(_ramp(), valid=np.ones((2, 2), dtype=bool))
    with pytest.raises(TypeError, match="`valid` must be a bool mask"):
        colorize_disparity(_ramp(), valid=np.ones((6, 10)))
    with pytest.raises(TypeError, match="`disp` must be a numpy array or a torch tensor"):
        colorize_disparity([[1.0, 2.0]])  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------------------------------
# error_map
# ---------------------------------------------------------------------------------------------------------------------
def test_error_map_overlay_colours() -> None:
    target = np.array([[10.0, 10.0, 10.0, 0.0, 10.0, 10.0]])
    pred = np.array([[12.0, 13.0, 13.5, 50.0, np.nan, -1.0]])
    img = error_map(pred, target, threshold=3.0)
    assert _is_rgb_u8(img, target.shape)
    assert [tuple(c) for c in img[0]] == [GREEN, GREEN, RED, BLACK, RED, RED]
    valid = np.array([[True, False, True, True, True, True]])
    img = error_map(torch.from_numpy(pred), torch.from_numpy(target), valid)
    assert [tuple(c) for c in img[0]] == [GREEN, BLACK, RED, RED, RED, RED]  # a zero target counts when valid says so


def test_error_map_relative_threshold() -> None:
    target = np.array([[100.0, 10.0]])
    pred = np.array([[104.0, 14.0]])  # both 4 px; 4 % and 40 %
    assert [tuple(c) for c in error_map(pred, target)[0]] == [RED, RED]
    assert [tuple(c) for c in error_map(pred, target, rel_threshold=0.05)[0]] == [GREEN, RED]


def test_error_map_kitti_log_colours() -> None:
    target = np.full((1, 6), 20.0)
    target[0, 5] = 0.0
    pred = target + np.array([[0.0, 1.0, 2.5, 5.0, 100.0, 3.0]])
    pred[0, 3] = np.nan
    img = error_map(pred, target, style="kitti", threshold=3.0)
    colours = {tuple(row[2:]) for row in KITTI_ERROR_COLORS}
    assert tuple(img[0, 0]) == KITTI_ERROR_COLORS[0][2:]  # no error
    assert tuple(img[0, 1]) == KITTI_ERROR_COLORS[3][2:]  # 1/3 of the threshold -> [0.25, 0.5)
    assert tuple(img[0, 2]) == KITTI_ERROR_COLORS[4][2:]  # 0.83 -> [0.5, 1)
    assert tuple(img[0, 3]) == KITTI_ERROR_COLORS[-1][2:]  # hole -> darkest red
    assert tuple(img[0, 4]) == KITTI_ERROR_COLORS[-1][2:]  # 33x the threshold
    assert tuple(img[0, 5]) == BLACK
    assert all(tuple(c) in colours for c in img[0, :5])


def test_error_map_errors() -> None:
    with pytest.raises(ValueError, match="different shapes"):
        error_map(np.zeros((2, 3)), np.zeros((3, 2)))
    with pytest.raises(InputError, match="`style` must be"):
        error_map(np.zeros((2, 3)), np.ones((2, 3)), style="fancy")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="`threshold` must be positive"):
        error_map(np.zeros((2, 3)), np.ones((2, 3)), threshold=0)


# ---------------------------------------------------------------------------------------------------------------------
# make_stereo_grid / to_chw_float
# ---------------------------------------------------------------------------------------------------------------------
def test_grid_layout_and_resizing() -> None:
    a = np.full((10, 20, 3), 50, dtype=np.uint8)
    b = np.full((5, 10), 100, dtype=np.uint8)  # gray, half width -> resized to 20x10
    c = np.full((8, 20, 3), 0.5, dtype=np.float32)  # float in [0, 1]
    grid = make_stereo_grid([[a, b], [c]], gap=3)
    assert grid.shape == (10 + 3 + 8, 20 + 3 + 20, 3) and grid.dtype == np.uint8
    assert (grid[:10, :20] == 50).all() and (grid[:10, 23:] == 100).all()
    assert (grid[13:, :20] == 128).all()
    assert (grid[:, 20:23] == 255).all() and (grid[10:13] == 255).all()  # white gaps
    assert (grid[13:, 23:] == 255).all()  # a short row is padded with the background


def test_grid_accepts_tensors_and_tile_width() -> None:
    t = torch.rand(3, 8, 16)
    grid = make_stereo_grid([[t, t.numpy().transpose(1, 2, 0)]], gap=0, tile_width=8, background=0)
    assert grid.shape == (4, 16, 3)
    np.testing.assert_array_equal(grid[:, :8], grid[:, 8:])


def test_grid_errors() -> None:
    with pytest.raises(ValueError, match="non-empty list of lists"):
        make_stereo_grid([])
    with pytest.raises(ValueError, match="row 0 of `rows`"):
        make_stereo_grid([[]])
    with pytest.raises(ValueError, match=r"`rows\[0\]\[1\]` must be an \(H,W\)"):
        make_stereo_grid([[np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4, 2), np.uint8)]])
    with pytest.raises(TypeError, match="must be uint8, bool or float"):
        make_stereo_grid([[np.zeros((4, 4), np.int32)]])


def test_to_chw_float() -> None:
    img = np.random.default_rng(0).integers(0, 256, (5, 7, 3)).astype(np.uint8)
    chw = to_chw_float(img)
    assert isinstance(chw, torch.Tensor) and chw.dtype == torch.float32 and chw.shape == (3, 5, 7)
    torch.testing.assert_close(chw * 255, torch.from_numpy(img).permute(2, 0, 1).float())
    assert to_chw_float(img[..., 0]).shape == (3, 5, 7)


# ---------------------------------------------------------------------------------------------------------------------
# plot_curve
# ---------------------------------------------------------------------------------------------------------------------
def test_plot_curve_draws_each_curve() -> None:
    x = np.linspace(0.05, 1.0, 20)
    img = plot_curve(x, [x**2, np.sqrt(x)], labels=["a", "b"], title="t", x_label="x", y_label="y", size=(240, 320))
    assert _is_rgb_u8(img, (240, 320))
    for colour in [(31, 119, 180), (255, 127, 14)]:  # first two palette colours are present
        assert (np.abs(img.astype(int) - colour).sum(axis=2) == 0).sum() > 20
    assert (img == 255).all(axis=2).mean() > 0.5  # mostly white background


def test_plot_curve_inputs() -> None:
    y = np.array([1.0, np.nan, 3.0, np.inf, 2.0, 2.5])
    img = plot_curve(np.arange(6), y)  # non-finite points break the line
    assert img.shape == (360, 480, 3)
    img2 = plot_curve(torch.arange(4.0), torch.ones(2, 4), y_range=(0.0, 2.0))  # 2-D ys: one row per curve
    assert img2.dtype == np.uint8
    assert plot_curve([0, 1, 2], [5, 5, 5]).shape == (360, 480, 3)  # constant data widen the range
    with pytest.raises(ValueError, match="2 labels for 1 curves"):
        plot_curve(np.arange(3), np.arange(3), labels=["a", "b"])
    with pytest.raises(ValueError, match="curve 0 has 3 x values and 4 y values"):
        plot_curve(np.arange(3), np.arange(4))
    with pytest.raises(ValueError, match="axis range must be finite"):
        plot_curve(np.arange(3), np.arange(3), x_range=(1.0, 1.0))
    with pytest.raises(ValueError, match="`size` must be at least"):
        plot_curve(np.arange(3), np.arange(3), size=(10, 10))


# ---------------------------------------------------------------------------------------------------------------------
# Real data
# ---------------------------------------------------------------------------------------------------------------------
def test_colorize_real_kitti_ground_truth(realdata: Path) -> None:
    scenes = json.loads((realdata / "scenes.json").read_text())["scenes"]
    kitti = [s for s in scenes if s["disp"]["encoding"] == "png16" and s["disp"]["invalid"] == "zero"]
    if not kitti:
        pytest.skip("no PNG16 ground truth in scenes.json")
    scene = kitti[0]
    raw = cv2.imread(str(realdata / scene["disp"]["path"]), cv2.IMREAD_UNCHANGED)
    assert raw is not None and raw.dtype == np.uint16
    disp = raw.astype(np.float32) / scene["disp"]["scale"]
    img = colorize_disparity(disp, max_disp=scene["max_disp"], zero_is_invalid=True)
    black = (img == 0).all(axis=2)
    np.testing.assert_array_equal(black, disp == 0)
    err = error_map(disp + 1.0, disp, threshold=3.0)
    assert (err[disp > 0] == GREEN).all() and (err[disp == 0] == 0).all()
