"""The Middlebury 2001-2014 patch data module: every year trains, the 2014 validation rule, the lightings."""

from __future__ import annotations

from pathlib import Path

import pytest

from stereo_lightning.data import MiddleburyPatchDataModule, PatchAugmentation
from stereo_lightning.data.patches import read_patch_file_info
from tests.data import fixtures


@pytest.fixture(scope="module")
def mb_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return fixtures.make_middlebury_tree(tmp_path_factory.mktemp("mb") / "middlebury")


def module(root: Path, tmp_path: Path, **kwargs: object) -> MiddleburyPatchDataModule:
    kwargs.setdefault("val_scenes", 2)
    kwargs.setdefault("val_variant_scene", 2)
    return MiddleburyPatchDataModule(str(root), patch_file=str(tmp_path / "mb.h5"), **kwargs)  # type: ignore[arg-type]


def test_validation_rule_and_training_sets(mb_root: Path, tmp_path: Path) -> None:
    dm = module(mb_root, tmp_path)
    scenes = sorted(fixtures.MB2014_SCENES)
    # 2014 scenes 1..val_scenes in sorted order with im1, then scene val_variant_scene with im1E and im1L
    assert dm.val_ids == [scenes[0], scenes[1], f"{scenes[1]}_E", f"{scenes[1]}_L"]
    train = dm.train_datasets()
    assert list(train[0].ids) == [scenes[2]]  # type: ignore[attr-defined]
    assert train[0].variant == "lightings"  # type: ignore[attr-defined]
    years = [getattr(ds, "year", 2014) for ds in train]
    assert years == [2014, 2001, 2003, 2005, 2006]
    assert dm.augmentation == PatchAugmentation.middlebury()
    assert dm.max_disp == fixtures.MB2014_NDISP // 2  # half size


def test_patch_file_keeps_the_2014_lightings(mb_root: Path, tmp_path: Path) -> None:
    """The ambient lightings reach the patch file, so d_exp / d_light have images to draw from."""
    dm = module(mb_root, tmp_path, channels=3)
    dm.setup("fit")
    info = read_patch_file_info(dm.patch_path)
    ids = [str(i) for i in info["ids"]]
    scenes = sorted(fixtures.MB2014_SCENES)
    assert ids[0] == scenes[2] and scenes[0] not in ids and scenes[1] not in ids
    assert len(ids) == 1 + sum(len(fixtures.LEGACY_SCENES[y]) for y in (2001, 2003, 2005, 2006))
    assert list(info["lightings"][0]) == [2, 1]  # L1: e0, e1; L2: e0
    assert all(len(lights) == 0 for lights in info["lightings"][1:])
    assert dm.train_set is not None and len(dm.train_set) > 0
    item = dm.train_set[0]
    assert item["left"].shape == (3, 11, 11)


def test_without_lightings_and_years_subset(mb_root: Path, tmp_path: Path) -> None:
    dm = module(mb_root, tmp_path, lightings=False, years=[2005, 2014], val_variant_scene=None)
    assert dm.val_ids == sorted(fixtures.MB2014_SCENES)[:2]
    train = dm.train_datasets()
    assert train[0].variant == "default"  # type: ignore[attr-defined]
    assert [getattr(ds, "year", 2014) for ds in train] == [2014, 2005]


def test_bad_options(mb_root: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="years"):
        module(mb_root, tmp_path, years=[2002])
    with pytest.raises(ValueError, match="train_ids"):
        module(mb_root, tmp_path, train_ids=["Adirondack"])
    with pytest.raises(ValueError, match="val_variant_scene"):
        module(mb_root, tmp_path, val_scenes=2, val_variant_scene=3)
    with pytest.raises(ValueError, match="holds 3 scenes"):
        module(mb_root, tmp_path, val_scenes=10, val_variant_scene=5).split_datasets()
    missing = fixtures.make_middlebury_tree(tmp_path / "only2014", years=(2014,))
    with pytest.raises(FileNotFoundError, match="2001"):
        module(missing, tmp_path).train_datasets()
