"""Dense training tiles of a cost-patch file (CostTileDataset), the data module's tile mode and the realdata split."""

from __future__ import annotations

import pickle
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from stereo_lightning.data.cost_patches import NO_SAMPLE, CostTileDataset, cut_region
from stereo_lightning.data.splits import REALDATA_VAL_IDS
from stereo_lightning.errors import InputError
from tests.data.test_cost_patches import _datamodule, built  # noqa: F401  # the module-scoped file fixture

REPO = Path(__file__).resolve().parents[2]
SCENES = REPO.parent / "shared" / "realdata" / "scenes.json"


def test_tiles_hold_the_stored_samples_and_the_volume_around_them(built: Path) -> None:  # noqa: F811
    tiles = CostTileDataset(built, num_disp=16, tile_size=8, seed=3)
    with h5py.File(built, "r") as f:
        samples = f["samples"][()]
        volumes = [f[f"volumes/{k}"][()] for k in range(int(f.attrs["num_images"]))]
    assert len(tiles) == -(-len(samples) // 64)
    seen = 0
    for i in range(len(tiles)):
        item = tiles[(1, i)]
        k, top, left = tiles.tile_origin(1, i)
        assert item["cost"].shape == (16, 16, 16) and item["disp"].shape == (8, 8)
        np.testing.assert_array_equal(item["cost"].numpy(), cut_region(volumes[k], top - 4, left - 4, 16, 16, 16))
        inside = samples[(samples[:, 0] == k) & (samples[:, 1] >= top) & (samples[:, 1] < top + 8)
                         & (samples[:, 2] >= left) & (samples[:, 2] < left + 8)]
        expected = np.full((8, 8), NO_SAMPLE, np.float32)
        expected[inside[:, 1].astype(int) - top, inside[:, 2].astype(int) - left] = inside[:, 3]
        np.testing.assert_array_equal(item["disp"].numpy(), expected)
        assert len(inside) >= 1  # a tile is placed around a drawn sample
        seen += len(inside)
    assert seen > 0
    # seeded by (seed, epoch, index): the same item again, another one in another epoch
    assert torch.equal(tiles[(1, 0)]["disp"], tiles[(1, 0)]["disp"])
    assert any(tiles.tile_origin(1, i) != tiles.tile_origin(2, i) for i in range(len(tiles)))
    state = pickle.loads(pickle.dumps(tiles)).__dict__
    assert state["_targets"] is None and state["_file"] is None and state["_samples"] is None
    with pytest.raises(IndexError):
        tiles[len(tiles)]
    with pytest.raises(InputError, match="tile_size"):
        CostTileDataset(built, num_disp=16, tile_size=0)


def test_a_tile_larger_than_the_image_is_zero_outside_and_has_no_sample_there(built: Path) -> None:  # noqa: F811
    tiles = CostTileDataset(built, num_disp=20, tile_size=40)  # images are 32 x 48, D = 16 < 20
    item = tiles[0]
    _, top, _ = tiles.tile_origin(0, 0)
    assert top == 0
    assert float(item["cost"][:, 4 + 32:].abs().sum()) == 0.0  # below the image
    assert float(item["cost"][16:].abs().sum()) == 0.0  # the padded planes
    assert bool((item["disp"][32:] == NO_SAMPLE).all())


def test_datamodule_serves_tiles_by_default(tmp_path: Path) -> None:
    dm = _datamodule(tmp_path, sampling="tiles", tile_size=8, batch_size=None)
    assert dm.batch_size == 4
    dm.prepare_data()
    dm.setup("fit")
    assert isinstance(dm.train_set, CostTileDataset)
    batch = next(iter(dm.train_dataloader()))
    assert batch["cost"].shape == (4, 16, 16, 16) and batch["disp"].shape == (4, 8, 8)
    with pytest.raises(ValueError, match="sampling"):
        _datamodule(tmp_path, sampling="pixels")


@pytest.mark.skipif(not SCENES.is_file(), reason="../shared/realdata/scenes.json is absent")
def test_realdata_rest_that_fits_leaves_out_the_validation_families_and_the_wide_scenes() -> None:
    from stereo_lightning.data.datamodules import CostPatchDataModule

    dm = CostPatchDataModule("manifest", str(SCENES), val_ids=list(REALDATA_VAL_IDS), num_disp=128)
    train = list(dm.train_images.ids)  # type: ignore[attr-defined]
    assert dm.val_images is not None and list(dm.val_images.ids) == list(REALDATA_VAL_IDS)  # type: ignore[attr-defined]
    assert not set(train) & set(REALDATA_VAL_IDS)
    assert not [i for i in train if i.startswith(("kitti", "sceneflow"))]
    assert "eth3d_terrace_2s" in train and len(train) == 20
    families = {"cloth", "wood", "laundry", "moebius", "reindeer", "playroom", "recycle"}
    assert not [i for i in train if any(f in i for f in families)]
