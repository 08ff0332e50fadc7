"""A damaged shard of a complete cost-patch file: found when the file is opened, rebuilt or named in one line."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import h5py
import pytest

from stereo_lightning.data.cost_patches import (
    CostPatchDataset,
    cost_patch_file_status,
    read_cost_patch_info,
    shard_dir,
    shard_path,
)
from stereo_lightning.errors import InputError
from tests.data.test_cost_patches import _datamodule


def _shard(path: Path, k: int = 1) -> Path:
    return shard_path(shard_dir(path, read_cost_patch_info(path)["fingerprint"]), k)


def _truncate(shard: Path) -> None:
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])


def _overwrite_tail(shard: Path) -> None:
    data = bytearray(shard.read_bytes())
    data[-64:] = bytes(255 - b for b in data[-64:])  # same size, other bytes: a bad sector, a stray write
    shard.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", [_truncate, _overwrite_tail], ids=["truncated", "overwritten"])
def test_a_damaged_shard_of_the_default_cache_is_rebuilt_alone(damage: Callable[[Path], None], tmp_path: Path) -> None:
    module = _datamodule(tmp_path)
    module.prepare_data()
    path = module.cost_patch_path
    shard = _shard(path)
    intact = shard.read_bytes()
    others = {k: _shard(path, k).stat().st_mtime_ns for k in (0, 2)}
    damage(shard)
    assert cost_patch_file_status(path, module.fingerprint) == "damaged"
    fresh = _datamodule(tmp_path)
    fresh.prepare_data()  # the next fit's prepare_data
    assert cost_patch_file_status(path, module.fingerprint) == "current"
    with h5py.File(shard, "r") as f, h5py.File(path, "r") as joined:
        assert f["volume"].shape == joined["volumes/1"].shape and len(shard.read_bytes()) > 0
    assert {k: _shard(path, k).stat().st_mtime_ns for k in (0, 2)} == others  # only the damaged one recomputed
    assert len(shard.read_bytes()) == len(intact)
    fresh.setup("fit")
    assert len(fresh.train_set) > 0


@pytest.mark.parametrize("damage", [_truncate, _overwrite_tail], ids=["truncated", "overwritten"])
def test_a_damaged_shard_of_a_given_file_is_named_in_one_line(damage: Callable[[Path], None], tmp_path: Path) -> None:
    given = tmp_path / "given.h5"
    _datamodule(tmp_path, cost_patches=str(given)).prepare_data()
    shard = _shard(given)
    damage(shard)
    with pytest.raises(InputError, match=rf"given\.h5 is damaged: shard {shard} of image 1: .*force_rebuild") as err:
        _datamodule(tmp_path, cost_patches=str(given)).prepare_data()
    assert "\n" not in str(err.value)
    with pytest.raises(InputError, match=rf"damaged: shard {shard} of image 1"):
        CostPatchDataset(given, num_disp=16)  # opened without a build: named too
    _datamodule(tmp_path, cost_patches=str(given), force_rebuild=True).prepare_data()
    assert cost_patch_file_status(given) == "current"
