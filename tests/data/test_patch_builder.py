"""Tests for stereo_lightning.data.patch_builder: training-pixel filters, HDF5 layout, staleness, atomic writes."""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import Dataset, Subset

from stereo_lightning.data.patch_builder import (
    build_patch_file,
    remove_nonvisible,
    remove_occluded,
    training_disparity,
    training_positions,
)
from stereo_lightning.data.patches import (
    FORMAT_VERSION,
    patch_file_fingerprint,
    patch_file_status,
    read_patch_file_info,
)
from stereo_lightning.data.storage import ExistingFileError, dataset_fingerprint
from stereo_lightning.data.transforms import normalize_image, to_gray


class PairList(Dataset):
    """StereoSample dicts held in memory, with an optional failure at one index."""

    def __init__(self, samples: list[dict], fail_at: int | None = None, fingerprint: str | None = None) -> None:
        self.samples = samples
        self.fail_at = fail_at
        if fingerprint is not None:
            self.fingerprint = lambda: fingerprint

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> dict:
        if i == self.fail_at:
            raise RuntimeError(f"disk error while reading sample {i}")
        return self.samples[i]


def shifted_pair(h: int, w: int, d: int, seed: int, sid: str, occluder: bool = False) -> dict:
    """Random RGB texture; the right view is the left one shifted by ``d`` (x_right = x_left - d)."""
    g = torch.Generator().manual_seed(seed)
    left = torch.rand(3, h, w, generator=g)
    right = torch.roll(left, shifts=-d, dims=-1)
    disp = torch.full((1, h, w), float(d))
    if occluder:  # a closer block in the middle of the rows: hides pixels to its left in the right view
        disp[:, :, w // 2 : w // 2 + 4] = float(d + 3)
    nonocc = torch.ones(h, w, dtype=torch.bool)
    nonocc[0] = False
    return {"id": sid, "left": left, "right": right, "disp": disp, "valid": torch.ones(h, w, dtype=torch.bool),
            "nonocc": nonocc, "max_disp": d + 8}


def reference_filters(row: list[float]) -> list[float]:
    """Pixel-loop transcription of remove_nonvisible followed by remove_occluded (PIPELINE_SPEC §0)."""
    d = [0.0 if v >= x else v for x, v in enumerate(row)]
    out = list(d)
    for x in range(len(d)):
        for i in range(1, len(d) - x):
            if (x + i) - d[x + i] < x - d[x]:
                out[x] = 0.0
                break
    return out


# ---------------------------------------------------------------------------------------------------- filters


def test_filters_on_hand_made_row() -> None:
    #            x: 0  1  2  3  4  5  6  7  8  9 10 11
    row = torch.tensor([0, 0, 3, 3, 3, 3, 6, 6, 6, 2, 2, 2], dtype=torch.float32)
    visible = remove_nonvisible(row)
    # d >= x drops x = 2, 3 (d = 3) and x = 6 (d = 6); x is the 0-indexed column
    assert visible.tolist() == [0, 0, 0, 0, 3, 3, 0, 6, 6, 2, 2, 2]
    kept = remove_occluded(visible)
    # x = 5 lands at 2 but x = 7 lands at 1, further left: occluded. x = 4 (lands at 1) is not strictly beaten.
    assert kept.tolist() == [0, 0, 0, 0, 3, 0, 0, 6, 6, 2, 2, 2]
    assert training_disparity(row[None]).tolist() == [kept.tolist()]


def test_filters_match_pixel_loop_reference() -> None:
    g = torch.Generator().manual_seed(0)
    rows = torch.randint(0, 9, (64, 20), generator=g).float() + torch.rand(64, 20, generator=g).round(decimals=1)
    rows[torch.rand(64, 20, generator=g) < 0.2] = 0
    got = remove_occluded(remove_nonvisible(rows))
    expected = torch.tensor([reference_filters(r) for r in rows.tolist()])
    assert torch.equal(got, expected)
    assert (got == 0).sum() > (rows == 0).sum()  # the filters did remove something


def test_training_positions_use_mask_threshold_and_index() -> None:
    disp = torch.zeros(1, 4, 10)
    disp[0, 1, 5] = 2.0
    disp[0, 2, 6] = 0.4  # below the 0.5 threshold
    disp[0, 3, 7] = 3.25
    mask = torch.ones(4, 10, dtype=torch.bool)
    mask[3, 7] = False
    pos = training_positions(disp, mask, image_index=7)
    assert pos.dtype == torch.float32
    assert pos.tolist() == [[7.0, 1.0, 5.0, 2.0]]
    pos_all = training_positions(disp, None, image_index=0)
    assert pos_all[:, 1:].tolist() == [[1.0, 5.0, 2.0], [3.0, 7.0, 3.25]]
    with pytest.raises(ValueError, match="mask"):
        training_positions(disp, torch.ones(3, 10, dtype=torch.bool))
    with pytest.raises(ValueError, match="disp"):
        training_positions(torch.zeros(2, 4, 10))


# -------------------------------------------------------------------------------------------------- round trip


def test_round_trip_gray(tmp_path: Path) -> None:
    samples = [shifted_pair(24, 40, 3, 0, "a", occluder=True), shifted_pair(20, 36, 5, 1, "b")]
    path = build_patch_file(PairList(samples), tmp_path / "p.h5", channels=1, progress=False)
    info = read_patch_file_info(path)
    assert info["num_images"] == 2 and info["channels"] == 1
    assert info["ids"] == ["a", "b"]
    assert info["original_size"].tolist() == [[24, 40], [20, 36]]
    assert info["max_disp"].tolist() == [11, 13]
    assert info["crop_top"].tolist() == [0, 0]
    with h5py.File(path, "r") as f:
        assert bool(f.attrs["complete"]) and int(f.attrs["format_version"]) == FORMAT_VERSION
        positions = f["positions"][()]
        for k, s in enumerate(samples):
            for key in ("left", "right"):
                stored = f[f"images/{k}/{key}"]
                assert stored.dtype == np.float32 and stored.shape == (1, *s[key].shape[-2:])
                assert stored.chunks is not None
                arr = stored[()]
                assert abs(arr.mean()) < 1e-5 and abs(arr.std(ddof=1) - 1) < 1e-4
                np.testing.assert_allclose(arr, normalize_image(to_gray(s[key])).numpy(), atol=1e-6)
    offsets = info["offsets"]
    assert offsets[-1] == positions.shape[0] == info["num_positions"]
    for k, s in enumerate(samples):
        pos = positions[offsets[k] : offsets[k + 1]]
        assert (pos[:, 0] == k).all()
        expected = training_positions(s["disp"], s["nonocc"], image_index=k).numpy()
        np.testing.assert_array_equal(pos, expected)
        rows, cols, d = pos[:, 1].astype(int), pos[:, 2].astype(int), pos[:, 3]
        assert (d > 0.5).all() and (d < cols).all()  # visible: x - d > 0
        assert (rows > 0).all()  # row 0 is outside nonocc
        np.testing.assert_array_equal(d, s["disp"][0].numpy()[rows, cols])
    # the occluder hides the pixels just left of it: x - 3 > (w//2) - 6 for x in (w//2 - 3, w//2)
    first = positions[offsets[0] : offsets[1]]
    hidden = (first[:, 2] >= 40 // 2 - 2) & (first[:, 2] < 40 // 2)
    assert not hidden.any()
    assert ((first[:, 2] == 40 // 2 - 3) & (first[:, 3] == 3)).any()


def test_round_trip_colour_and_crop(tmp_path: Path) -> None:
    samples = [shifted_pair(30, 40, 4, 2, "c")]
    path = build_patch_file(PairList(samples), tmp_path / "c.h5", channels=3, crop_bottom=12, progress=False)
    info = read_patch_file_info(path)
    assert info["image_sizes"].tolist() == [[3, 12, 40]]
    assert info["original_size"].tolist() == [[30, 40]] and info["crop_top"].tolist() == [18]
    with h5py.File(path, "r") as f:
        left = f["images/0/left"][()]
        positions = f["positions"][()]
    np.testing.assert_allclose(left, normalize_image(samples[0]["left"][:, 18:]).numpy(), atol=1e-6)
    assert positions[:, 1].max() == 11
    assert positions.shape[0] == 12 * (40 - 5)  # every row is in nonocc after the crop; cols 5..39 are visible


def test_gray_input_is_repeated_for_colour(tmp_path: Path) -> None:
    s = shifted_pair(16, 24, 2, 3, "g")
    s["left"], s["right"] = s["left"][:1], s["right"][:1]
    path = build_patch_file(PairList([s]), tmp_path / "g.h5", channels=3, progress=False)
    with h5py.File(path, "r") as f:
        left = f["images/0/left"][()]
    assert left.shape == (3, 16, 24)
    np.testing.assert_array_equal(left[0], left[2])


def test_several_datasets_are_numbered_in_order(tmp_path: Path) -> None:
    a = PairList([shifted_pair(16, 24, 2, 4, "a0")])
    b = PairList([shifted_pair(16, 24, 3, 5, "b0"), shifted_pair(16, 24, 3, 6, "b1")])
    path = build_patch_file([a, b], tmp_path / "ab.h5", crop_bottom=[8, None], progress=False)
    info = read_patch_file_info(path)
    assert info["ids"] == ["a0", "b0", "b1"]
    assert info["source"].tolist() == [0, 1, 1]
    assert info["image_sizes"][:, 1].tolist() == [8, 16, 16]


def test_bad_inputs_raise(tmp_path: Path) -> None:
    s = shifted_pair(16, 24, 2, 0, "x")
    with pytest.raises(ValueError, match="channels"):
        build_patch_file(PairList([s]), tmp_path / "x.h5", channels=2, progress=False)
    no_gt = {k: v for k, v in s.items() if k not in ("disp", "valid", "nonocc")}
    with pytest.raises(ValueError, match=r"datasets\[0\]\[0\].*disp"):
        build_patch_file(PairList([no_gt]), tmp_path / "x.h5", progress=False)
    bad = dict(s, right=s["right"][:, :, :-1])
    with pytest.raises(ValueError, match="differ in shape"):
        build_patch_file(PairList([bad]), tmp_path / "x.h5", progress=False)
    empty = dict(s, disp=torch.zeros(1, 16, 24))
    with pytest.raises(ValueError, match="no training position"):
        build_patch_file(PairList([empty]), tmp_path / "x.h5", progress=False)
    with pytest.raises(ValueError, match="crop_bottom"):
        build_patch_file(PairList([s]), tmp_path / "x.h5", crop_bottom=-3, progress=False)
    assert not any(tmp_path.iterdir())  # failed builds leave nothing behind
    with pytest.raises(FileNotFoundError):
        read_patch_file_info(tmp_path / "missing.h5")


# --------------------------------------------------------------------------------------------------- staleness


def test_reuse_rebuild_and_force(tmp_path: Path) -> None:
    ds = PairList([shifted_pair(16, 24, 2, 0, "a")], fingerprint="v1")
    path = tmp_path / "s.h5"
    build_patch_file(ds, path, progress=False)
    inode = os.stat(path).st_ino
    fp = patch_file_fingerprint(ds)
    assert patch_file_status(path, fp) == "current"
    build_patch_file(ds, path, progress=False)  # same inputs: reused
    assert os.stat(path).st_ino == inode
    build_patch_file(ds, path, force=True, progress=False)
    assert os.stat(path).st_ino != inode
    inode = os.stat(path).st_ino
    # changing an option or the dataset's fingerprint rebuilds, when the caller allows replacing the file
    assert patch_file_status(path, patch_file_fingerprint(ds, channels=3)) == "stale"
    with pytest.raises(ExistingFileError, match="differs in channels"):
        build_patch_file(ds, path, channels=3, progress=False)
    assert os.stat(path).st_ino == inode
    build_patch_file(ds, path, channels=3, overwrite=True, progress=False)
    assert os.stat(path).st_ino != inode and read_patch_file_info(path)["channels"] == 3
    inode = os.stat(path).st_ino
    build_patch_file(ds, path, channels=3, crop_bottom=8, overwrite=True, progress=False)
    assert os.stat(path).st_ino != inode
    inode = os.stat(path).st_ino
    ds.fingerprint = lambda: "v2"
    build_patch_file(ds, path, channels=3, crop_bottom=8, overwrite=True, progress=False)
    assert os.stat(path).st_ino != inode


def test_a_complete_file_of_other_data_is_kept_and_described(tmp_path: Path) -> None:
    path = tmp_path / "mine.h5"
    big = PairList([shifted_pair(16, 24, 2, i, f"scene{i}") for i in range(5)], fingerprint="kitti")
    build_patch_file(big, path, progress=False)
    before = path.read_bytes()
    small = PairList([shifted_pair(16, 24, 2, 0, "other")], fingerprint="synthetic")
    with pytest.raises(ExistingFileError) as err:
        build_patch_file(small, path, crop_bottom=8, progress=False)
    message = str(err.value)
    assert f"patch file {path} holds other data: 5 images" in message
    assert "ids [scene0, scene1, scene2, scene3, ...]" in message and "PairList:kitti" in message
    assert "Asked for: 1 images" in message and "PairList:synthetic" in message
    assert "differs in images, datasets, crop_bottom, fingerprint" in message
    assert "--force" in message and "--data.force_rebuild true" in message and "--data.patch_file" in message
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["mine.h5"]
    # force rebuilds it (and implies overwrite)
    build_patch_file(small, path, crop_bottom=8, force=True, progress=False)
    assert read_patch_file_info(path)["ids"] == ["other"]


def test_files_that_are_not_patch_files_are_kept(tmp_path: Path) -> None:
    ds = PairList([shifted_pair(16, 24, 2, 0, "a")], fingerprint="v1")
    text = tmp_path / "notes.h5"
    text.write_bytes(b"not an hdf5 file")
    with pytest.raises(ExistingFileError, match="is not an HDF5 file"):
        build_patch_file(ds, text, progress=False)
    assert text.read_bytes() == b"not an hdf5 file"
    foreign = tmp_path / "features.h5"
    with h5py.File(foreign, "w") as f:
        f.create_dataset("x", data=np.arange(3))
    assert patch_file_status(foreign) == "incomplete"
    with pytest.raises(ExistingFileError, match="is an HDF5 file but not a patch file"):
        build_patch_file(ds, foreign, progress=False)
    with h5py.File(foreign, "r") as f:
        assert list(f) == ["x"]
    build_patch_file(ds, foreign, overwrite=True, progress=False)
    assert patch_file_status(foreign, patch_file_fingerprint(ds)) == "current"


def test_file_without_complete_is_rebuilt(tmp_path: Path) -> None:
    ds = PairList([shifted_pair(16, 24, 2, 0, "a")], fingerprint="v1")
    path = tmp_path / "i.h5"
    build_patch_file(ds, path, progress=False)
    with h5py.File(path, "a") as f:
        del f.attrs["complete"]
    assert patch_file_status(path, patch_file_fingerprint(ds)) == "incomplete"
    with pytest.raises(ValueError, match="incomplete"):
        read_patch_file_info(path)
    build_patch_file(ds, path, progress=False)  # an interrupted build of this project: rebuilt without asking
    assert patch_file_status(path, patch_file_fingerprint(ds)) == "current"
    path.write_bytes(b"not an hdf5 file")
    assert patch_file_status(path) == "unreadable"
    build_patch_file(ds, path, overwrite=True, progress=False)
    assert patch_file_status(path) == "current"


def test_interrupted_build_leaves_no_file_and_keeps_old_one(tmp_path: Path) -> None:
    samples = [shifted_pair(16, 24, 2, i, f"s{i}") for i in range(3)]
    path = tmp_path / "a.h5"
    with pytest.raises(RuntimeError, match="disk error"):
        build_patch_file(PairList(samples, fail_at=1, fingerprint="x"), path, progress=False)
    assert not path.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary file either
    good = PairList(samples, fingerprint="good")
    build_patch_file(good, path, progress=False)
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="disk error"):
        build_patch_file(PairList(samples, fail_at=2, fingerprint="new"), path, overwrite=True, progress=False)
    assert path.read_bytes() == before  # the good file is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.h5"]


# ------------------------------------------------------------------------------------------------ fingerprints


def test_dataset_fingerprint_prefers_own_and_hashes_content_otherwise() -> None:
    s = shifted_pair(8, 12, 2, 0, "a")
    assert dataset_fingerprint(PairList([s], fingerprint="abc")).endswith(":abc")
    plain = PairList([s])
    fp = dataset_fingerprint(plain)
    assert fp.startswith("content:") and fp == dataset_fingerprint(PairList([dict(s)]))
    changed = dict(s, disp=s["disp"] + 1)
    assert dataset_fingerprint(PairList([changed])) != fp
    sub = dataset_fingerprint(Subset(PairList([s, changed]), [1]))
    assert sub != dataset_fingerprint(Subset(PairList([s, changed]), [0]))


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    from stereo_lightning.data.storage import remove_stale_temporaries, temporary_path

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                          check=True)
    dead_pid = int(dead.stdout)
    mine = temporary_path(tmp_path / "kitti_ab12.h5")  # this process: alive
    stale = tmp_path / mine.name.replace(f".tmp-{os.getpid()}", f".tmp-{dead_pid}")
    other = tmp_path / stale.name.replace("kitti_ab12", "mb_cd34")
    foreign_host = tmp_path / f"kitti_ab12.tmp-{dead_pid}-someothernode.h5"
    for path in (mine, stale, other, foreign_host):
        path.write_bytes(b"x" * 16)
    assert remove_stale_temporaries(tmp_path, "kitti_ab12") == [stale]
    assert mine.exists() and other.exists() and foreign_host.exists()  # live process, other file, other host
    assert remove_stale_temporaries(tmp_path) == [other]


def test_the_refusal_of_another_file_is_an_input_error_on_the_command_line(tmp_path: Path) -> None:
    """``build-patches`` over a file it did not write: one line naming the file, exit status 2 (bad input)."""
    import subprocess
    import sys

    target = tmp_path / "notes.h5"
    target.write_text("my notes")
    done = subprocess.run([sys.executable, "-m", "stereo_lightning", "build-patches", "--dataset", "synthetic",
                           "--output", str(target)], capture_output=True, text=True, timeout=300, check=False)
    errors = [line for line in done.stderr.splitlines() if line.startswith("stereo-lightning: error:")]
    assert done.returncode == 2 and len(errors) == 1 and "Traceback" not in done.stderr, done.stderr
    assert str(target) in errors[0] and "is not an HDF5 file" in errors[0]
    assert target.read_text() == "my notes"
