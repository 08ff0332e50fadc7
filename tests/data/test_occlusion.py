"""The ground-truth cross-check that gives ``nonocc`` to scenes with right-view ground truth and no mask."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from stereo_lightning.data.datasets import ManifestDataset, SyntheticStereoDataset
from stereo_lightning.data.occlusion import cross_check_visibility, occluded_fraction
from stereo_lightning.errors import InputError

HEIGHT, WIDTH = 6, 32
BACKGROUND, FRONT = 2, 6
FRONT_COLUMNS = (14, 22)  # a fronto-parallel box in the left view, at disparity 6 in front of a plane at 2


def _box_pair() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left GT, right GT and the exactly known visibility of the left pixels."""
    left = np.full((HEIGHT, WIDTH), float(BACKGROUND))
    left[:, FRONT_COLUMNS[0]:FRONT_COLUMNS[1]] = FRONT
    right = np.full((HEIGHT, WIDTH), float(BACKGROUND))
    right[:, FRONT_COLUMNS[0] - FRONT:FRONT_COLUMNS[1] - FRONT] = FRONT
    visible = np.ones((HEIGHT, WIDTH), dtype=bool)
    visible[:, :BACKGROUND] = False  # x - d < 0: outside the right image
    # background pixels whose right-view point lies behind the box: x - 2 in [8, 16) and x not on the box
    visible[:, FRONT_COLUMNS[0] - (FRONT - BACKGROUND):FRONT_COLUMNS[0]] = False
    return left, right, visible


def test_cross_check_finds_the_occluded_band() -> None:
    left, right, visible = _box_pair()
    ones = np.ones_like(visible)
    got = cross_check_visibility(left, ones, right, ones)
    np.testing.assert_array_equal(got, visible)
    assert occluded_fraction(ones, got) == pytest.approx((BACKGROUND + FRONT - BACKGROUND) / WIDTH)
    # a pixel without left or right ground truth is never visible
    no_left = ones.copy()
    no_left[0, 25] = False
    assert not cross_check_visibility(left, no_left, right, ones)[0, 25]
    no_right = ones.copy()
    no_right[0, 25 - BACKGROUND] = False
    assert not cross_check_visibility(left, ones, right, no_right)[0, 25]
    # within 1 px is visible, beyond it is not
    assert cross_check_visibility(left, ones, right + 1.0, ones)[0, 25]
    assert not cross_check_visibility(left, ones, right + 1.5, ones)[0, 25]
    with pytest.raises(InputError, match="same"):
        cross_check_visibility(left, ones, right[:, :5], ones[:, :5])


def test_cross_check_agrees_with_the_synthetic_geometry() -> None:
    """On generated pairs (exact occlusions from the geometry) the rule marks the same pixels, up to edge pixels."""
    pairs = SyntheticStereoDataset(num_pairs=2, height=64, width=96, max_disp=24, seed=3)
    for index in range(len(pairs)):
        sample = pairs[index]
        valid = sample["valid"].numpy()
        right = sample["disp_right"][0].numpy()
        got = cross_check_visibility(sample["disp"][0].numpy(), valid, right, np.isfinite(right))
        exact = sample["nonocc"].numpy()
        assert occluded_fraction(valid, exact) > 0.1
        assert float((got == exact)[valid].mean()) > 0.97
        assert occluded_fraction(valid, got) == pytest.approx(occluded_fraction(valid, exact), abs=0.015)


def _write_manifest(folder: Path, with_mask: bool) -> Path:
    left, right, _ = _box_pair()
    image = np.random.default_rng(0).integers(0, 255, (HEIGHT, WIDTH), dtype=np.uint8)
    for name, array in (("left.png", image), ("right.png", image), ("disp0.png", (left * 4).astype(np.uint8)),
                        ("disp1.png", (right * 4).astype(np.uint8)),
                        ("mask.png", np.full((HEIGHT, WIDTH), 255, dtype=np.uint8))):
        cv2.imwrite(str(folder / name), array)
    scene = {"id": "box", "left": "left.png", "right": "right.png", "max_disp": 8,
             "disp": {"path": "disp0.png", "encoding": "png8", "scale": 4.0},
             "disp_right": {"path": "disp1.png", "encoding": "png8", "scale": 4.0}}
    if with_mask:
        scene["nonocc_mask"] = {"path": "mask.png", "valid_value": 255}
    path = folder / "scenes.json"
    path.write_text(json.dumps({"scenes": [scene]}))
    return path


def test_manifest_nonocc_from_the_right_ground_truth(tmp_path: Path) -> None:
    _, _, visible = _box_pair()
    manifest = _write_manifest(tmp_path, with_mask=False)
    sample = ManifestDataset(manifest, channels=1)[0]
    np.testing.assert_array_equal(sample["nonocc"].numpy(), visible)
    off = ManifestDataset(manifest, channels=1, lr_check=False)[0]
    np.testing.assert_array_equal(off["nonocc"].numpy(), off["valid"].numpy())
    assert ManifestDataset(manifest, lr_check=False).fingerprint() != ManifestDataset(manifest).fingerprint()
    # a shipped mask wins over the cross-check
    masked = ManifestDataset(_write_manifest(tmp_path, with_mask=True), channels=1)[0]
    assert bool(masked["nonocc"].all())


def test_cross_check_on_real_scenes(realdata: Path) -> None:
    """Middlebury 2005 Art: about a quarter occluded, as the MiddEval3 mask of the same scene (ArtL) says."""
    data = ManifestDataset(realdata / "scenes.json", ids=["mb2005h_art", "mbe3q_artl"], channels=1)
    fractions = {s["id"]: occluded_fraction(s["valid"].numpy(), s["nonocc"].numpy()) for s in map(data.__getitem__,
                                                                                                   range(len(data)))}
    assert 0.2 < fractions["mb2005h_art"] < 0.28
    assert fractions["mb2005h_art"] == pytest.approx(fractions["mbe3q_artl"], abs=0.03)
