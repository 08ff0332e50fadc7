"""Tests of the dataset readers on fixture trees, the real manifest and the procedural generator."""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from stereo_lightning.data.datamodules import ValidationPairs
from stereo_lightning.data.datasets.base import DatasetLayoutError, StereoDataset
from stereo_lightning.data.datasets.eth3d import ETH3DDataset
from stereo_lightning.data.datasets.kitti import Kitti2012Dataset, Kitti2015Dataset
from stereo_lightning.data.datasets.manifest import ManifestDataset
from stereo_lightning.data.datasets.middlebury import (
    MiddEval3Dataset,
    Middlebury2014Dataset,
    MiddleburyLegacyDataset,
    downsample_disparity_half,
    downsample_image_half,
    left_right_consistency,
)
from stereo_lightning.data.datasets.synthetic import SyntheticStereoDataset, render_synthetic_pair
from stereo_lightning.data.patch_builder import build_patch_file
from stereo_lightning.data.patches import PatchAugmentation, PatchPairDataset
from stereo_lightning.data.splits import num_val_items, select_split, split_indices
from stereo_lightning.data.transforms import to_gray
from stereo_lightning.data.validation import validate_dataset
from tests.data import fixtures as fx


def _u8(x: np.ndarray) -> torch.Tensor:
    """What a reader returns for an image written by the fixtures: (C,H,W) float in [0,1]."""
    q = fx.quantize8(x).astype(np.float32) / 255.0
    if q.ndim == 2:
        q = q[:, :, None]
    return torch.from_numpy(q).permute(2, 0, 1)


def _fixture_samples(
    ds: StereoDataset, ids: Sequence[str], scene: Callable[[int], dict[str, np.ndarray]]
) -> Iterator[tuple[int, dict[str, Any], dict[str, np.ndarray]]]:
    """Check that ``ds`` reads the fixture ``ids`` in order; yield each index, sample and the scene written there."""
    assert ds.ids == list(ids) and len(ds) == len(ids)
    for k in range(len(ids)):
        yield k, ds[k], scene(k)


@pytest.fixture(scope="module")
def trees(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("trees")
    out = {
        "k12": fx.make_kitti2012_tree(base / "kitti2012"),
        "k15": fx.make_kitti2015_tree(base / "kitti2015"),
        "me3": fx.make_middeval3_tree(base / "MiddEval3"),
        "mb14": fx.make_middlebury2014_tree(base / "mb2014"),
        "eth": fx.make_eth3d_tree(base / "eth3d"),
        "manifest": fx.make_manifest(base / "manifest"),
    }
    for year in (2001, 2003, 2005, 2006):
        out[f"legacy{year}"] = fx.make_legacy_tree(base / f"mb{year}", year)
    return out


# --------------------------------------------------------------------------------------- splits
def test_split_indices_reference_procedure() -> None:
    train, val = split_indices(194, num_val=40, seed=42)
    assert len(val) == 40 and len(train) == 154
    assert sorted(train + val) == list(range(194))
    perm = torch.randperm(194, generator=torch.Generator().manual_seed(42)).tolist()
    assert val == sorted(perm[:40])
    assert split_indices(194, num_val=40, seed=42) == (train, val)
    assert split_indices(194, num_val=40, seed=1)[1] != val
    assert num_val_items(10, 0.25) == 3 and num_val_items(10, 0.2) == 2 and num_val_items(3, 0.5) == 2
    with pytest.raises(ValueError, match="num_val"):
        num_val_items(3, num_val=4)
    keys = [f"s{i}" for i in range(10)]
    tr, va = select_split(keys, "train"), select_split(keys, "val")
    assert set(tr).isdisjoint(va) and sorted(tr + va) == sorted(keys) and len(va) == 2
    assert select_split(keys, "all") == keys


# -------------------------------------------------------------------------------------- KITTI
@pytest.mark.parametrize("cls, key", [(Kitti2012Dataset, "k12"), (Kitti2015Dataset, "k15")])
def test_kitti_samples_match_fixture(trees: dict[str, Path], cls: type, key: str) -> None:
    ds = cls(trees[key])
    for k, s, scene in _fixture_samples(ds, fx.KITTI_FRAMES, fx.fixture_scene):
        valid = fx.kitti_valid(k)
        assert s["id"] == fx.KITTI_FRAMES[k] and s["max_disp"] == 228
        torch.testing.assert_close(s["left"], _u8(scene["left"]))
        torch.testing.assert_close(s["right"], _u8(scene["right"]))
        expected = np.where(valid, np.floor(scene["disp"].astype(np.float64) * 256) / 256, 0).astype(np.float32)
        assert s["disp"].shape == (1, 16, 32) and s["disp"].dtype == torch.float32
        torch.testing.assert_close(s["disp"][0], torch.from_numpy(expected))
        assert torch.equal(s["valid"], torch.from_numpy(valid))
        assert torch.equal(s["nonocc"], torch.from_numpy(valid & scene["nonocc"]))
        assert s["nonocc"].sum() < s["valid"].sum()
    noc = cls(trees[key], ground_truth="noc")[0]
    assert torch.equal(noc["valid"], noc["nonocc"]) and torch.equal(noc["valid"], ds[0]["nonocc"])
    if cls is Kitti2015Dataset:
        assert torch.equal(ds[0]["obj_map"], torch.from_numpy(fx.fixture_scene(0)["disp"] > fx.FIXTURE_MAX_DISP / 2))


def test_kitti_root_variants_subsets_and_channels(trees: dict[str, Path]) -> None:
    root = trees["k12"]
    inner = Kitti2012Dataset(root / "training")  # root pointing at training/ itself
    assert inner.ids == Kitti2012Dataset(root).ids
    test = Kitti2012Dataset(root, subset="testing")
    assert test.ids == ["000000", "000001"]
    assert "disp" not in test[0] and "valid" not in test[0] and test[0]["max_disp"] == 228
    gray = Kitti2012Dataset(root, channels=1)[1]
    scene = fx.fixture_scene(1)
    torch.testing.assert_close(gray["left"], _u8(scene["left"].mean(axis=2)))  # native image_0, not converted
    forced = Kitti2012Dataset(root, channels=3, gray_source=True)[1]
    assert forced["left"].shape == (3, 16, 32) and torch.equal(forced["left"][0], forced["left"][2])
    k15 = Kitti2015Dataset(trees["k15"], channels=1)[0]
    torch.testing.assert_close(k15["left"], to_gray(_u8(fx.fixture_scene(0)["left"])))
    with pytest.raises(DatasetLayoutError, match="gray_source"):
        Kitti2012Dataset(trees["k15"], gray_source=True)


def test_kitti_errors(trees: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="colored_0") as err:
        Kitti2012Dataset(tmp_path / "missing")
    assert str(tmp_path / "missing") in str(err.value) and "disp_noc" in str(err.value)
    with pytest.raises(DatasetLayoutError, match="image_2"):
        Kitti2015Dataset(tmp_path)  # exists but empty: the message shows the layout
    broken = tmp_path / "broken"
    shutil.copytree(trees["k12"] / "training", broken / "training")
    os.remove(broken / "training" / "colored_1" / "000001_10.png")
    with pytest.raises(DatasetLayoutError, match="left/right count mismatch") as err:
        Kitti2012Dataset(broken)
    assert "000001_10.png" in str(err.value)
    with pytest.raises(ValueError, match="subset"):
        Kitti2012Dataset(trees["k12"], subset="train")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="channels"):
        Kitti2012Dataset(trees["k12"], channels=2)  # type: ignore[arg-type]


def test_kitti_split_defaults_and_ids(trees: dict[str, Path]) -> None:
    with pytest.warns(UserWarning, match="num_val=40"):
        train = Kitti2012Dataset(trees["k12"], split="train")
    with pytest.warns(UserWarning):
        val = Kitti2012Dataset(trees["k12"], split="val")
    assert len(val) == 1 and len(train) == 2 and set(train.ids).isdisjoint(val.ids)
    a = Kitti2015Dataset(trees["k15"], split="val", num_val=2, split_seed=3)
    b = Kitti2015Dataset(trees["k15"], split="val", num_val=2, split_seed=3)
    assert a.ids == b.ids and len(a) == 2
    explicit = Kitti2012Dataset(trees["k12"], split="val", ids=["000002", "000000"])
    assert explicit.ids == ["000002", "000000"]  # ids override the split, order kept
    with pytest.raises(KeyError, match="000009"):
        Kitti2012Dataset(trees["k12"], ids=["000009"])


# ---------------------------------------------------------------------------------- MiddEval3
def test_middeval3(trees: dict[str, Path]) -> None:
    ds = MiddEval3Dataset(trees["me3"])
    for k, s, scene in _fixture_samples(ds, fx.MIDDEVAL3_SCENES, fx.fixture_scene):
        valid = fx.middeval3_valid(k)
        assert s["max_disp"] == fx.FIXTURE_MAX_DISP + k  # calib ndisp
        torch.testing.assert_close(s["left"], _u8(scene["left"]))
        assert torch.equal(s["valid"], torch.from_numpy(valid))
        torch.testing.assert_close(s["disp"][0], torch.from_numpy(np.where(valid, scene["disp"], 0)))
        assert torch.equal(s["nonocc"], torch.from_numpy(valid & scene["nonocc"]))  # 128 = occluded
        assert ("disp_right" in s) == (k == 0)
    torch.testing.assert_close(ds[0]["disp_right"][0], torch.from_numpy(fx.fixture_scene(0)["disp_right"]))
    assert MiddEval3Dataset(trees["me3"] / "trainingH").ids == ds.ids
    test = MiddEval3Dataset(trees["me3"], subset="test")
    assert test.ids == ["Australia", "Bicycle2"] and "disp" not in test[0]
    with pytest.raises(DatasetLayoutError, match="trainingQ"):
        MiddEval3Dataset(trees["me3"], resolution="Q")
    with pytest.raises(ValueError, match="resolution"):
        MiddEval3Dataset(trees["me3"], resolution="X")  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ Middlebury 2014
def test_downsample_disparity_half_takes_second_smallest() -> None:
    d = np.array([[1.0, 5.0, 2.0, 2.0], [np.inf, 3.0, np.inf, np.inf]], dtype=np.float32)
    out, valid = downsample_disparity_half(d)
    np.testing.assert_array_equal(out, [[1.5, 1.0]])  # sorted (1,3,5,inf)[1] / 2 ; (2,2,inf,inf)[1] / 2
    assert valid.all()
    out, valid = downsample_disparity_half(np.array([[1.0, np.inf], [np.inf, np.inf]]))
    assert not valid.any() and out[0, 0] == 0
    img = np.arange(5 * 7 * 1, dtype=np.float32).reshape(5, 7, 1)
    half = downsample_image_half(img)
    assert half.shape == (2, 3, 1)
    assert half[0, 0, 0] == pytest.approx(img[:2, :2].mean())


def test_left_right_consistency() -> None:
    d0 = np.array([[0.0, 1.0, 1.0, 3.0]])
    d1 = np.array([[1.0, 1.0, 2.0, 0.0]])
    ones = np.ones_like(d0, dtype=bool)
    # x=0: d1[0]=1 vs 0 -> |0-1| <= 1 visible; x=1: d1[0]=1 ok; x=2: d1[1]=1 ok; x=3: d1[0]=1 vs 3 -> occluded
    np.testing.assert_array_equal(left_right_consistency(d0, ones, d1, ones), [[True, True, True, False]])
    d0b = np.array([[2.0, 0.0, 0.0, 0.0]])  # x - d < 0 is never visible
    assert not left_right_consistency(d0b, ones, d1, ones)[0, 0]
    with pytest.raises(ValueError, match="same"):
        left_right_consistency(d0, ones, d1[:, :2], ones[:, :2])


def test_middlebury2014_half_size(trees: dict[str, Path]) -> None:
    ds = Middlebury2014Dataset(trees["mb14"])
    for k, s, scene in _fixture_samples(ds, fx.MB2014_SCENES, fx.mb2014_scene):
        full = np.where(fx.mb2014_valid(k), scene["disp"], np.inf)
        blocks = np.sort((full / 2).reshape(16, 2, 32, 2).transpose(0, 2, 1, 3).reshape(16, 32, 4), axis=-1)[..., 1]
        assert s["max_disp"] == fx.MB2014_NDISP // 2
        assert s["left"].shape == (3, 16, 32)
        assert torch.equal(s["valid"], torch.from_numpy(np.isfinite(blocks)))
        torch.testing.assert_close(s["disp"][0], torch.from_numpy(np.where(np.isfinite(blocks), blocks, 0)))
        img = fx.quantize8(scene["left"]).astype(np.float32) / 255
        area = img.reshape(16, 2, 32, 2, 3).mean(axis=(1, 3))  # INTER_AREA of an exact 2x reduction
        torch.testing.assert_close(s["left"], torch.from_numpy(area).permute(2, 0, 1))
        dr = s["disp_right"][0].numpy()
        expected_nonocc = left_right_consistency(s["disp"][0].numpy(), s["valid"].numpy(), dr, dr > 0)
        assert torch.equal(s["nonocc"], torch.from_numpy(expected_nonocc))
        assert 0.5 < s["nonocc"].float().mean() < s["valid"].float().mean()
    assert not ds[0]["valid"][2:4, 5:10].any()  # the invalid full-size block stays invalid
    assert bool(ds[0]["valid"][10, 20])  # a lone invalid pixel does not invalidate its block


def test_middlebury2014_full_size_variants_and_groups(trees: dict[str, Path]) -> None:
    full = Middlebury2014Dataset(trees["mb14"], half_size=False, ids=["Backpack"])[0]
    scene = fx.mb2014_scene(1)
    assert full["max_disp"] == fx.MB2014_NDISP and full["left"].shape == (3, 32, 64)
    torch.testing.assert_close(full["disp"][0], torch.from_numpy(np.where(fx.mb2014_valid(1), scene["disp"], 0)))
    e = Middlebury2014Dataset(trees["mb14"], variant="E", half_size=False)
    assert e.ids == [f"{n}_E" for n in fx.MB2014_SCENES]
    torch.testing.assert_close(e[0]["right"], _u8(fx.mb2014_scene(0)["right"] * 0.6))
    amb = Middlebury2014Dataset(trees["mb14"], variant="ambient:L1e1", half_size=False)[2]
    torch.testing.assert_close(amb["left"], _u8(fx.mb2014_scene(2)["left"] * 0.8))
    every = Middlebury2014Dataset(trees["mb14"], variant="all")
    assert len(every) == 3 * 6 and "Backpack_L2e0" in every.ids and "Bicycle1_L" in every.ids
    val = Middlebury2014Dataset(trees["mb14"], variant="all", split="val", val_fraction=0.34)
    train = Middlebury2014Dataset(trees["mb14"], variant="all", split="train", val_fraction=0.34)
    scenes_val = {i.split("_")[0] for i in val.ids}
    assert len(scenes_val) == 1 and len(val) == 6  # a scene's variants stay together
    assert scenes_val.isdisjoint({i.split("_")[0] for i in train.ids})
    picked = Middlebury2014Dataset(trees["mb14"], variant="all", ids=["Backpack", "Adirondack_E"])
    assert picked.ids == ["Backpack", "Adirondack_E"]  # an exact sample id wins over its scene group
    legacy_named = Middlebury2014Dataset(trees["mb14"], variant="E", ids=["Bicycle1"])  # a group selects its samples
    assert legacy_named.ids == ["Bicycle1_E"]
    perfect = Middlebury2014Dataset(trees["mb14"], calibration="perfect")
    assert perfect.ids == ["Adirondack"]
    with pytest.raises(DatasetLayoutError, match="ambient:L3e0"):
        Middlebury2014Dataset(trees["mb14"], variant="ambient:L3e0")
    with pytest.raises(ValueError, match="variant"):
        Middlebury2014Dataset(trees["mb14"], variant="X")


def test_middlebury2014_lightings_variant_feeds_the_patch_file(trees: dict[str, Path], tmp_path: Path) -> None:
    ds = Middlebury2014Dataset(trees["mb14"], variant="lightings", half_size=False, channels=1)
    assert ds.ids == list(fx.MB2014_SCENES)  # one sample per scene
    sample = ds[2]
    assert [len(e) for e in sample["lightings"]] == [2, 1]  # L1: e0, e1; L2: e0
    scene = fx.mb2014_scene(2)
    for (li, ei), gain in (((0, 0), 0.5), ((0, 1), 0.8), ((1, 0), 0.7)):
        left, right = sample["lightings"][li][ei]
        torch.testing.assert_close(left, to_gray(_u8(scene["left"] * gain)))
        torch.testing.assert_close(right, to_gray(_u8(scene["right"] * gain)))
    torch.testing.assert_close(sample["left"], to_gray(_u8(scene["left"])))  # the main pair stays im0 / im1
    # A changed ambient image changes the fingerprint (the patch file is rebuilt).
    copy = tmp_path / "mb14"
    shutil.copytree(trees["mb14"], copy)
    before = Middlebury2014Dataset(copy, variant="lightings", half_size=False, channels=1).fingerprint()
    image = copy / f"{fx.MB2014_SCENES[0]}-imperfect" / "ambient" / "L2" / "im1e0.png"
    os.utime(image, (time.time() + 100, time.time() + 100))
    assert Middlebury2014Dataset(copy, variant="lightings", half_size=False, channels=1).fingerprint() != before
    path = build_patch_file(ds, tmp_path / "mb14.h5", channels=1, progress=False)
    patches = PatchPairDataset(path, patch_size=9, augmentation=PatchAugmentation.middlebury(), return_params=True)
    assert patches.lightings == [[2, 1]] * 3
    item = patches[0]
    assert item["left"].shape == (1, 9, 9) and item["params"]["left_lighting"] in (0.0, 1.0)
    # Validation reads the main pair only.
    val = ValidationPairs(Middlebury2014Dataset(trees["mb14"], variant="lightings", half_size=False, channels=1))
    assert "lightings" not in val[0] and not val.dataset.with_lightings


# ---------------------------------------------------------------------------------- legacy
@pytest.mark.parametrize("year", [2001, 2003, 2005, 2006])
def test_legacy_years(trees: dict[str, Path], year: int) -> None:
    ds = MiddleburyLegacyDataset(trees[f"legacy{year}"], year=year)
    names = dict(fx.LEGACY_SCENES[year])
    assert ds.ids == sorted(names)  # 2005/2006: the scene without GT is skipped
    for s in ds:
        k = [n for n, _ in fx.LEGACY_SCENES[year]].index(s["id"])
        scale = names[s["id"]]
        scene = fx.legacy_scene(year, k)
        gt8 = fx.quantize_gt8(scene["disp"], fx.legacy_valid(k), scale)
        torch.testing.assert_close(s["disp"][0], torch.from_numpy(gt8 / np.float32(scale)))
        assert torch.equal(s["valid"], torch.from_numpy(gt8 > 0))
        assert s["max_disp"] == math.ceil(256 / scale)
        assert float(s["disp"].max()) < s["max_disp"]
        if s["id"] in ("tsukuba", "teddy"):  # mask files (teddy's is a palette PNG)
            assert torch.equal(s["nonocc"], torch.from_numpy(scene["nonocc"] & fx.legacy_valid(k)))
        else:
            assert "disp_right" in s and s["nonocc"].sum() < s["valid"].sum()
        if s["id"] == "map":
            torch.testing.assert_close(s["left"][0], _u8(scene["left"].mean(axis=2))[0])  # gray PGM -> 3 channels
    scaled = MiddleburyLegacyDataset(trees[f"legacy{year}"], year=year, disp_scale=1.0, max_disp=300)
    assert scaled[0]["max_disp"] == 300 and float(scaled[0]["disp"].max()) > float(ds[0]["disp"].max())
    no_lr = MiddleburyLegacyDataset(trees[f"legacy{year}"], year=year, lr_check=False, ids=[ds.ids[0]])[0]
    if ds.ids[0] not in ("tsukuba", "teddy"):
        assert torch.equal(no_lr["nonocc"], no_lr["valid"])


def test_legacy_errors(trees: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(DatasetLayoutError, match=r"view1\.png"):
        MiddleburyLegacyDataset(trees["legacy2001"], year=2005)  # wrong year: nothing found, layout shown
    with pytest.raises(ValueError, match="year"):
        MiddleburyLegacyDataset(trees["legacy2001"], year=2004)  # type: ignore[arg-type]
    shutil.copytree(trees["legacy2005"] / "Art", tmp_path / "Art")
    os.remove(tmp_path / "Art" / "view5.png")
    with pytest.raises(DatasetLayoutError, match="right image"):
        MiddleburyLegacyDataset(tmp_path, year=2005)


# ------------------------------------------------------------------------------------ ETH3D
def test_eth3d(trees: dict[str, Path], tmp_path: Path) -> None:
    ds = ETH3DDataset(trees["eth"])
    for k, s, scene in _fixture_samples(ds, fx.ETH3D_SCENES, lambda k: fx.fixture_scene(50 + k)):
        valid = fx.middeval3_valid(k)
        torch.testing.assert_close(s["disp"][0], torch.from_numpy(np.where(valid, scene["disp"], 0)))
        if k < 2:
            assert s["max_disp"] == fx.FIXTURE_MAX_DISP + k
            assert torch.equal(s["nonocc"], torch.from_numpy(valid & scene["nonocc"]))
        else:  # disp0.pfm, no calib: ceil(max GT) + 1
            assert s["max_disp"] == math.ceil(float(scene["disp"][valid].max())) + 1
            assert torch.equal(s["nonocc"], s["valid"])
    assert ETH3DDataset(trees["eth"], max_disp=50)[0]["max_disp"] == 50
    # official archives side by side
    for name in fx.ETH3D_SCENES[:2]:
        src = trees["eth"] / name
        (tmp_path / "two_view_training" / name).mkdir(parents=True)
        (tmp_path / "two_view_training_gt" / name).mkdir(parents=True)
        for f in ("im0.png", "im1.png", "calib.txt"):
            shutil.copy(src / f, tmp_path / "two_view_training" / name / f)
        for f in ("disp0GT.pfm", "mask0nocc.png"):
            shutil.copy(src / f, tmp_path / "two_view_training_gt" / name / f)
    split = ETH3DDataset(tmp_path)
    assert split.ids == list(fx.ETH3D_SCENES[:2])
    assert torch.equal(split[1]["disp"], ds[1]["disp"]) and torch.equal(split[1]["nonocc"], ds[1]["nonocc"])
    with pytest.raises(DatasetLayoutError, match=r"im0\.png"):
        ETH3DDataset(tmp_path / "two_view_training_gt")


# --------------------------------------------------------------------------------- manifest
def test_manifest_fixture(trees: dict[str, Path]) -> None:
    ds = ManifestDataset(trees["manifest"])
    assert ds.ids == ["kit_a", "pfm_b", "png8_c", "npz_d", "nogt_e"]
    a, b, c, d, e = (ds[i] for i in range(5))
    s = fx.fixture_scene(60)
    valid = fx.kitti_valid(60)
    expected = np.where(valid, np.floor(s["disp"].astype(np.float64) * 256) / 256, 0).astype(np.float32)
    torch.testing.assert_close(a["disp"][0], torch.from_numpy(expected))
    assert torch.equal(a["nonocc"], a["valid"])
    s = fx.fixture_scene(61)
    torch.testing.assert_close(b["left"], _u8(s["left"]))  # RGBA -> RGB
    torch.testing.assert_close(b["disp_right"][0], torch.from_numpy(s["disp_right"]))
    s = fx.fixture_scene(62)
    gt8 = fx.quantize_gt8(s["disp"], fx.legacy_valid(0), 4.0)
    torch.testing.assert_close(c["disp"][0], torch.from_numpy(gt8 / np.float32(4.0)))
    assert torch.equal(c["nonocc"], torch.from_numpy(s["nonocc"] & (gt8 > 0)))  # palette mask, valid_value 255
    s = fx.fixture_scene(63)
    assert torch.equal(d["nonocc"], torch.from_numpy(s["nonocc"] & fx.middeval3_valid(2)))  # nonzero mask
    assert d["max_disp"] == int(np.floor(s["disp"][fx.middeval3_valid(2)].max())) + 1  # no max_disp: from GT
    assert "disp" not in e and e["max_disp"] == fx.FIXTURE_MAX_DISP
    assert ManifestDataset(trees["manifest"], include="PFM").ids == ["pfm_b", "npz_d"]
    assert ManifestDataset(trees["manifest"], exclude=r"^kit|no GT").ids == ["pfm_b", "png8_c", "npz_d"]
    val = ManifestDataset(trees["manifest"], split="val", val_fraction=0.4)
    train = ManifestDataset(trees["manifest"], split="train", val_fraction=0.4)
    assert len(val) == 2 and len(train) == 3 and set(val.ids).isdisjoint(train.ids)


def _manifest_with(tmp_path: Path, trees: dict[str, Path], edit) -> Path:
    data = json.loads(trees["manifest"].read_text())
    edit(data["scenes"])
    out = tmp_path / "scenes.json"
    out.write_text(json.dumps(data))
    shutil.copytree(trees["manifest"].parent / "files", tmp_path / "files", dirs_exist_ok=True)
    return out


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s[1]["disp"].update(encoding="tiff"), "pfm_b.*encoding"),
        (lambda s: s[0]["disp"].update(scale=-1), "kit_a.*scale"),
        (lambda s: s[2].update(id="kit_a"), "kit_a.*duplicate"),
        (lambda s: s[2].update(id="bad id/x"), "file-system safe"),
        (lambda s: s[4].pop("max_disp"), "nogt_e.*max_disp"),
        (lambda s: s[3].update(max_disp=0), "npz_d.*max_disp"),
        (lambda s: s[0]["disp"].update(invalid="nan"), "kit_a.*invalid"),
        (lambda s: s[2]["nonocc_mask"].update(valid_value=300), "png8_c.*valid_value"),
        (lambda s: s[0].update(max_disp=2), "kit_a.*exclusive bound"),
    ],
)
def test_manifest_validation(tmp_path: Path, trees: dict[str, Path], edit, message: str) -> None:
    path = _manifest_with(tmp_path, trees, edit)
    with pytest.raises(ValueError, match=message) as err:
        ds = ManifestDataset(path)
        for i in range(len(ds)):
            ds[i]
    assert str(path) in str(err.value)


def test_manifest_file_errors(tmp_path: Path, trees: dict[str, Path]) -> None:
    path = _manifest_with(tmp_path, trees, lambda s: s[1].update(left="files/missing.png"))
    dataset = ManifestDataset(path)  # the files are checked for every scene at once, not at the first missing one
    with pytest.raises(FileNotFoundError, match=r"pfm_b.*missing\.png: not found"):
        validate_dataset(dataset, ground_truth=True, where="ManifestDataset")
    with pytest.raises(FileNotFoundError, match=r"pfm_b.*missing\.png"):
        dataset[1]
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"broken\.json.*JSON"):
        ManifestDataset(tmp_path / "broken.json")
    (tmp_path / "empty.json").write_text('{"scenes": []}')
    with pytest.raises(ValueError, match="empty"):
        ManifestDataset(tmp_path / "empty.json")
    with pytest.raises(FileNotFoundError, match="Expected layout"):
        ManifestDataset(tmp_path / "nowhere.json")
    with pytest.raises(ValueError, match="no scene left"):
        ManifestDataset(trees["manifest"], include="^zzz")


@pytest.mark.realdata
def test_manifest_real_scenes(realdata: Path) -> None:
    ds = ManifestDataset(realdata / "scenes.json")
    spec = json.loads((realdata / "scenes.json").read_text())["scenes"]
    assert ds.ids == [s["id"] for s in spec] and len(ds) >= 18
    for i in range(len(ds)):
        s = ds[i]
        _, h, w = s["left"].shape
        assert s["left"].shape == s["right"].shape and s["left"].shape[0] == 3
        assert s["disp"].shape == (1, h, w) and s["valid"].shape == (h, w)
        gt = s["disp"][0][s["valid"]]
        assert float(gt.min()) >= 0 and float(gt.max()) < s["max_disp"] == spec[i]["max_disp"], s["id"]
        frac = float(s["valid"].float().mean())
        assert (0.2 if s["id"].startswith("kitti") else 0.45) < frac <= 1.0, (s["id"], frac)
        assert bool((s["nonocc"] <= s["valid"]).all()) and float(s["nonocc"].float().mean()) > 0.2
        if "disp_right" in s:
            assert s["disp_right"].shape == (1, h, w)
    teddy = ds[ds.ids.index("mb2003_teddy")]
    assert 0.7 < float(teddy["nonocc"].float().mean()) < float(teddy["valid"].float().mean())  # palette mask read


@pytest.mark.realdata
def test_benchmark_readers_on_real_copies(realdata: Path) -> None:
    kitti = Kitti2012Dataset(realdata / "rob501_todavis/stereo/kitti")  # KITTI 2012 without the training/ level
    s = kitti[0]
    assert kitti.ids == ["000070"] and s["left"].shape == (3, 376, 1241)
    noc = ManifestDataset(realdata / "scenes.json", ids=["kitti2012_000070"])[0]  # the manifest reads disp_noc
    assert torch.equal(s["nonocc"], noc["valid"]) and s["valid"].sum() > s["nonocc"].sum()
    close = (s["disp"][0][s["nonocc"]] - noc["disp"][0][noc["valid"]]).abs() < 1e-6
    assert float(close.float().mean()) > 0.99  # disp_occ and disp_noc disagree on a few pixels
    exact = Kitti2012Dataset(realdata / "rob501_todavis/stereo/kitti", ground_truth="noc")[0]
    assert torch.equal(exact["disp"], noc["disp"]) and torch.equal(exact["valid"], noc["valid"])
    assert Kitti2012Dataset(realdata / "rob501_todavis/stereo/kitti", channels=1)[0]["left"].shape == (1, 376, 1241)
    eth = ETH3DDataset(realdata / "tum_cvchallenge_louisfaul/images")[0]
    assert eth["id"] == "terrace" and eth["max_disp"] == 713  # calib ndisp
    legacy = MiddleburyLegacyDataset(realdata / "ethanli_sgm/Data", year=2005)
    assert legacy.ids == ["Cloth3", "Reindeer", "Wood2"]
    r = legacy[1]
    assert float(r["disp"].max()) < 128 and 0.6 < float(r["nonocc"].float().mean()) < float(r["valid"].float().mean())


# -------------------------------------------------------------------------- base behaviour
ALL_READERS = [
    (Kitti2012Dataset, "k12", {"num_val": 1}),
    (Kitti2015Dataset, "k15", {"num_val": 1}),
    (MiddEval3Dataset, "me3", {}),
    (Middlebury2014Dataset, "mb14", {}),
    (MiddleburyLegacyDataset, "legacy2003", {"year": 2003}),
    (ETH3DDataset, "eth", {}),
    (ManifestDataset, "manifest", {}),
]


@pytest.mark.parametrize("cls, key, kwargs", ALL_READERS, ids=[c[0].__name__ for c in ALL_READERS])
def test_splits_are_disjoint_and_reproducible(trees: dict[str, Path], cls: type, key: str, kwargs: dict) -> None:
    everything = cls(trees[key], **kwargs).ids
    train = cls(trees[key], split="train", **kwargs).ids
    val = cls(trees[key], split="val", **kwargs).ids
    assert val and train and set(train).isdisjoint(val) and sorted(train + val) == sorted(everything)
    assert cls(trees[key], split="val", **kwargs).ids == val
    other_seeds = {tuple(cls(trees[key], split="val", split_seed=seed, **kwargs).ids) for seed in range(6)}
    assert len(other_seeds) > 1  # the seed matters


@pytest.mark.parametrize("cls, key, kwargs", ALL_READERS, ids=[c[0].__name__ for c in ALL_READERS])
def test_missing_root_shows_layout(tmp_path: Path, cls: type, key: str, kwargs: dict) -> None:
    missing = tmp_path / "not_here"
    with pytest.raises(FileNotFoundError) as err:
        cls(missing, **kwargs)
    assert str(missing) in str(err.value) and "Expected layout" in str(err.value)
    assert cls.layout().splitlines()[0] in str(err.value)


def test_fingerprint(trees: dict[str, Path], tmp_path: Path) -> None:
    root = tmp_path / "k"
    shutil.copytree(trees["k12"], root)
    a = Kitti2012Dataset(root).fingerprint()
    assert a == Kitti2012Dataset(root).fingerprint() and len(a) == 64
    assert a != Kitti2012Dataset(root, channels=1).fingerprint()
    assert a != Kitti2012Dataset(root, ids=["000001"]).fingerprint()
    f = root / "training" / "disp_occ" / "000001_10.png"
    st = f.stat()
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    assert Kitti2012Dataset(root).fingerprint() != a
    assert Kitti2012Dataset(root, ids=["000000"]).fingerprint() == Kitti2012Dataset(root, ids=["000000"]).fingerprint()
    m = ManifestDataset(trees["manifest"]).fingerprint()
    assert m != ManifestDataset(trees["manifest"], exclude="kit").fingerprint()


def test_collate_and_layout(trees: dict[str, Path]) -> None:
    batch = next(iter(DataLoader(MiddEval3Dataset(trees["me3"], ids=["Jadeplant", "Motorcycle"]), batch_size=2)))
    assert batch["left"].shape == (2, 3, 16, 32) and batch["disp"].shape == (2, 1, 16, 32)
    assert batch["valid"].dtype == torch.bool and batch["max_disp"].tolist() == [9, 10]
    assert "disp_occ_0/000000_10.png" in Kitti2015Dataset.layout()
    assert StereoDataset.layout().startswith("(defined")
    with pytest.raises(IndexError):
        MiddEval3Dataset(trees["me3"])[3]
    assert MiddEval3Dataset(trees["me3"])[-1]["id"] == "Motorcycle"


def test_transform_is_applied(trees: dict[str, Path]) -> None:
    def flip_ids(sample):
        sample["id"] = sample["id"].upper()
        return sample

    assert ETH3DDataset(trees["eth"], transform=flip_ids)[0]["id"] == "DELIVERY_AREA_1L"


# -------------------------------------------------------------------------------- synthetic
def _warp(right: np.ndarray, disp: np.ndarray) -> np.ndarray:
    """Sample ``right`` (H,W,C) at ``x - disp`` with bilinear interpolation."""
    h, w, _ = right.shape
    gx = 2 * (np.arange(w)[None, :] - disp) / (w - 1) - 1
    gy = np.broadcast_to(2 * np.arange(h)[:, None] / (h - 1) - 1, (h, w))
    grid = torch.from_numpy(np.stack([gx, gy], axis=-1)[None]).float()
    img = torch.from_numpy(right).permute(2, 0, 1)[None]
    return F.grid_sample(img, grid, mode="bilinear", align_corners=True)[0].permute(1, 2, 0).numpy()


def test_synthetic_sample_contract_and_determinism() -> None:
    ds = SyntheticStereoDataset(num_pairs=6, height=40, width=64, max_disp=16, seed=3)
    assert len(ds) == 6 and ds.ids[0] == "synthetic_3_00000"
    late_first = ds[4]
    s = ds[0]
    assert torch.equal(ds[4]["left"], late_first["left"])  # independent of reading order
    assert not torch.equal(s["left"], late_first["left"])
    assert torch.equal(SyntheticStereoDataset(num_pairs=6, height=40, width=64, max_disp=16, seed=3)[4]["disp"],
                       late_first["disp"])
    assert not torch.equal(SyntheticStereoDataset(num_pairs=6, height=40, width=64, max_disp=16, seed=4)[4]["disp"],
                           late_first["disp"])
    assert s["left"].shape == (3, 40, 64) and s["left"].dtype == torch.float32
    assert 0.0 <= float(s["left"].min()) and float(s["left"].max()) <= 1.0
    assert s["valid"].all() and s["max_disp"] == 16
    for key in ("disp", "disp_right"):
        assert 0.0 <= float(s[key].min()) and float(s[key].max()) < 16
        assert not torch.equal(s[key], s[key].round())  # sub-pixel ground truth
    assert SyntheticStereoDataset(num_pairs=2, channels=1)[0]["left"].shape == (1, 96, 160)
    val = SyntheticStereoDataset(num_pairs=10, split="val")
    train = SyntheticStereoDataset(num_pairs=10, split="train")
    assert len(val) == 2 and set(val.ids).isdisjoint(train.ids)
    with pytest.raises(ValueError, match="max_disp"):
        SyntheticStereoDataset(width=32, max_disp=40)
    with pytest.raises(ValueError, match="root"):
        SyntheticStereoDataset(root="somewhere")


def test_synthetic_geometry_is_exact() -> None:
    fractions = []
    for index in range(8):
        p = render_synthetic_pair(96, 160, 32, seed=0, index=index, noise_std=0.0, photometric=0.0)
        disp, nonocc = p["disp"], p["nonocc"]
        x = np.arange(160)[None, :]
        assert not nonocc[(x - disp) < 0].any()  # leaving the right view is an occlusion
        fractions.append(nonocc.mean())
        err = np.abs(_warp(p["right"], disp) - p["left"]).mean(axis=2)
        assert err[nonocc].mean() < 0.02 and np.median(err[nonocc]) < 0.01
        wrong = np.abs(_warp(p["right"], disp + 2.0) - p["left"]).mean(axis=2)
        assert wrong[nonocc].mean() > 3 * err[nonocc].mean()
        # right GT agrees with left GT on visible pixels: d_R(x - d_L) == d_L up to the 1-px rounding
        xr = np.rint(x - disp).astype(int)
        d_r = np.take_along_axis(p["disp_right"], np.clip(xr, 0, 159), axis=1)
        assert np.median(np.abs(d_r - disp)[nonocc]) < 0.2
        # occluded pixels really are hidden: a nearer surface is seen at x - d
        occ = ~nonocc & ((x - disp) >= 1)
        if occ.any():
            assert np.mean(d_r[occ] > disp[occ] + 0.1) > 0.8
    assert 0.6 < np.mean(fractions) < 0.97


def test_synthetic_noise_and_speed() -> None:
    clean = render_synthetic_pair(96, 160, 32, seed=0, index=1, noise_std=0.0, photometric=0.0)
    noisy = render_synthetic_pair(96, 160, 32, seed=0, index=1)
    np.testing.assert_array_equal(clean["disp"], noisy["disp"])
    diff = np.abs(noisy["right"] - clean["right"])
    assert 0.003 < diff.mean() < 0.06
    render_synthetic_pair(96, 160, 32, seed=0, index=0)
    start = time.perf_counter()
    for i in range(20):
        render_synthetic_pair(96, 160, 32, seed=0, index=i)
    per_pair = (time.perf_counter() - start) / 20
    assert per_pair < 0.05, f"{per_pair * 1e3:.1f} ms per 160x96 pair"


def test_an_inferred_max_disp_is_logged_once(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    from stereo_lightning.data.datasets import ETH3DDataset
    from tests.data.fixtures import make_eth3d_tree

    dataset = ETH3DDataset(make_eth3d_tree(tmp_path / "eth3d"))
    index = dataset.ids.index("terrace_2s")  # ground truth, no calib.txt: max_disp comes from the ground truth
    with caplog.at_level("INFO", logger="stereo_lightning.data.datasets.base"):
        first = dataset[index]["max_disp"]
        dataset[index]
    lines = [r.message for r in caplog.records if "terrace_2s" in r.message]
    assert len(lines) == 1 and f"using {first} from its ground truth" in lines[0]
