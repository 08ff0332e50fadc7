"""Cost-patch files (format, atomicity, resumption, DDP shards) and the 9x9xD cost-patch dataset / DataModule."""

from __future__ import annotations

import json
import math
import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import torch
from lightning.pytorch import LightningModule, Trainer
from torch.utils.data import DataLoader, Dataset

from stereo_lightning.data import cost_patches
from stereo_lightning.data.cost_patches import (
    CHUNKS,
    PAD_VALUE,
    CostPatchDataset,
    cost_patch_file_status,
    cost_patch_fingerprint,
    cut_window,
    default_cost_patch_path,
    pipeline_description,
    read_cost_patch_info,
    shard_dir,
    shard_path,
)
from stereo_lightning.data.datamodules import CostPatchDataModule
from stereo_lightning.data.datasets.synthetic import SyntheticStereoDataset
from stereo_lightning.data.samplers import EpochShuffleSampler
from stereo_lightning.data.storage import ExistingFileError
from stereo_lightning.models.gdn import OUT_OF_RANGE_COST
from stereo_lightning.models.loading import load_matching_network
from stereo_lightning.models.matching.mccnn import MCCNNFast
from stereo_lightning.postprocess.pipeline import StereoPipeline
from stereo_lightning.tasks.cost_patches import (
    CostVolumeBuilder,
    aggregated_left_cost,
    build_cost_patch_file,
    image_samples,
)

SYNTH = {"num_pairs": 3, "height": 32, "width": 48, "max_disp": 16, "channels": 1}
REPO = Path(__file__).resolve().parents[2]


def _net(seed: int = 0) -> MCCNNFast:
    torch.manual_seed(seed)
    return MCCNNFast(in_channels=1, num_layers=2, num_features=8).eval()


def _pipe(**overrides: Any) -> StereoPipeline:
    return StereoPipeline.preset("middlebury_fast", backend="torch", **overrides)


def _data(**overrides: Any) -> SyntheticStereoDataset:
    return SyntheticStereoDataset(**{**SYNTH, **overrides})


def _build(path: Path, net: MCCNNFast | None = None, data: Dataset | None = None, **kwargs: Any) -> Path:
    return build_cost_patch_file(net or _net(), kwargs.pop("pipeline", None) or _pipe(), data or _data(), path,
                                 accelerator="cpu", progress=False, **kwargs)


class _Injected(Exception):
    """A failure injected into a build."""


class _Recording(Dataset):
    """Delegates to a dataset, records the indices read, raises or kills the process at ``fail_at``."""

    def __init__(self, base: Dataset, fail_at: int | None = None, kill: bool = False) -> None:
        self.base, self.fail_at, self.kill, self.read = base, fail_at, kill, []

    def fingerprint(self) -> str:
        return self.base.fingerprint()  # type: ignore[attr-defined]

    def __len__(self) -> int:
        return len(self.base)  # type: ignore[arg-type]

    def __getitem__(self, i: int) -> Any:
        if i == self.fail_at:
            if self.kill:
                os.kill(os.getpid(), 9)
            raise RuntimeError(f"failure injected at image {i}")
        self.read.append(i)
        return self.base[i]


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _build(tmp_path_factory.mktemp("cost") / "train.h5")


# ------------------------------------------------------------------------------------------------------ format


def test_pad_value_is_the_stored_form_of_the_gdn_out_of_range_cost() -> None:
    assert PAD_VALUE == 1.0 - math.tanh(OUT_OF_RANGE_COST)


def test_round_trip_matches_direct_computation(built: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    data, net, pipe = _data(), _net(), _pipe()
    info = read_cost_patch_info(built)
    fingerprint, source = cost_patch_fingerprint(net, pipe, data)
    assert info["fingerprint"] == fingerprint and info["source"] == source
    assert info["preset"] == pipeline_description(pipe)
    assert info["num_images"] == 3 and info["num_disp"] == 16 and list(info["max_disp"]) == [16] * 3
    assert info["ids"] == [data[k]["id"] for k in range(3)]
    assert (info["sizes"] == [[32, 48]] * 3).all()
    with h5py.File(built, "r") as f:
        assert f.attrs["layout"] == "HWD" and f["volumes/0"].is_virtual and f["samples"].is_virtual
        all_samples = f["samples"][()]
        for k in range(3):
            sample = data[k]
            expected = aggregated_left_cost(net, pipe, sample["left"], sample["right"], 16).numpy()
            assert expected.dtype == np.float16 and expected.shape == (32, 48, 16)
            np.testing.assert_array_equal(f[f"volumes/{k}"][()], expected)
            rows, _ = image_samples(sample, 16, k, "test")
            np.testing.assert_array_equal(all_samples[info["offsets"][k]:info["offsets"][k + 1]], rows)
    assert info["num_samples"] == len(all_samples) > 0
    # Values are 1 - tanh(C): inside (0, 2); samples are real-valued, 0-indexed, inside the image and the range.
    assert 0.0 <= expected.min() and expected.max() <= 2.0
    assert (all_samples[:, 3] % 1 != 0).any() and (all_samples[:, 3] <= 15).all()
    with h5py.File(shard_path(shard_dir(built, fingerprint), 0), "r") as f:
        assert f["volume"].chunks == (*CHUNKS, 16) and f["volume"].compression == "lzf"
    # The virtual datasets resolve relative to the file: read from another working directory after a move.
    moved = tmp_path / "moved"
    moved.mkdir()
    os.symlink(built, moved / built.name)
    os.symlink(shard_dir(built, fingerprint), moved / shard_dir(built, fingerprint).name)
    monkeypatch.chdir(tmp_path)
    with h5py.File(moved / built.name, "r") as f:
        np.testing.assert_array_equal(f["volumes/2"][()], expected)


def _reference_window(volume: np.ndarray, row: int, col: int, p: int, num_disp: int) -> np.ndarray:
    h, w, d = volume.shape
    half = p // 2
    padded = np.zeros((h + 2 * half, w + 2 * half, num_disp), np.float32)
    padded[half:half + h, half:half + w, :d] = volume
    return padded[row:row + p, col:col + p].transpose(2, 0, 1)


def test_cut_window_matches_numpy_reference_at_borders(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    volume = rng.random((7, 10, 5)).astype(np.float16)
    with h5py.File(tmp_path / "v.h5", "w") as f:
        f.create_dataset("v", data=volume, chunks=(4, 4, 5), compression="lzf")
    with h5py.File(tmp_path / "v.h5", "r") as f:
        for row in range(7):
            for col in range(10):
                for num_disp in (5, 8):
                    expected = _reference_window(volume.astype(np.float32), row, col, 9, num_disp)
                    np.testing.assert_array_equal(cut_window(volume, row, col, 9, num_disp), expected)
                    np.testing.assert_array_equal(cut_window(f["v"], row, col, 9, num_disp), expected)
    assert cut_window(volume, 0, 0, 9, 8)[5:].max() == PAD_VALUE == 0.0
    with pytest.raises(ValueError, match="more than num_disp"):
        cut_window(volume, 0, 0, 9, 4)


def test_dataset_pads_fewer_disparities_and_names_a_scene_with_more(built: Path) -> None:
    small, padded = CostPatchDataset(built, 16, return_position=True), CostPatchDataset(built, 20)
    with h5py.File(built, "r") as f:
        for i in (0, len(small) // 2, len(small) - 1):
            a, b = small[i], padded[i]
            assert a["cost"].shape == (16, 9, 9) and b["cost"].shape == (20, 9, 9) and a["cost"].dtype == torch.float32
            torch.testing.assert_close(b["cost"][:16], a["cost"])
            assert (b["cost"][16:] == PAD_VALUE).all()
            k, (row, col) = int(a["image"]), a["pos"].tolist()
            ref = _reference_window(f[f"volumes/{k}"][()].astype(np.float32), row, col, 9, 16)
            np.testing.assert_array_equal(a["cost"].numpy(), ref)
            assert float(a["disp"]) == pytest.approx(float(f["samples"][i, 3]))
    with pytest.raises(ValueError, match=r"scene 'synthetic_0_00000'.*16 disparities.*num_disp=12"):
        CostPatchDataset(built, 12)


# --------------------------------------------------------------------------------------- fingerprint, atomic, resume


def test_fingerprint_changes_with_network_preset_and_data(tmp_path: Path) -> None:
    path = tmp_path / "c.h5"
    _build(path)
    first = read_cost_patch_info(path)["fingerprint"]
    mtime = path.stat().st_mtime_ns
    assert _build(path) == path and path.stat().st_mtime_ns == mtime  # current: reused
    seen = {first}
    for kwargs in ({"net": _net(seed=1)}, {"pipeline": _pipe(sgm_penalty_p1=1.0)},
                   {"data": _data(seed=3)}, {"crop_bottom": 24}):
        _build(path, overwrite=True, **kwargs)
        fp = read_cost_patch_info(path)["fingerprint"]
        assert fp not in seen
        seen.add(fp)
        # The shards of earlier builds of this file are removed after the join.
        assert [p.name for p in tmp_path.glob("c.parts-*")] == [shard_dir(path, fp).name]
    assert read_cost_patch_info(path)["sizes"][0].tolist() == [24, 48]


def test_a_file_of_another_build_is_kept_unless_overwrite_or_force(tmp_path: Path) -> None:
    path = tmp_path / "c.h5"
    _build(path)
    first = read_cost_patch_info(path)["fingerprint"]
    before = path.read_bytes()
    recording = _Recording(_data(num_pairs=2))
    with pytest.raises(ExistingFileError) as err:
        _build(path, net=_net(seed=1), data=recording)
    message = str(err.value)
    assert f"cost-patch file {path} holds other data: 3 images" in message
    assert "Asked for: 2 images" in message and "differs in images, dataset, network, fingerprint" in message
    assert "--force" in message and "--data.cost_patches" in message
    assert recording.read == [] and path.read_bytes() == before  # refused before any image was computed
    assert [p.name for p in tmp_path.glob("c.parts-*")] == [shard_dir(path, first).name]
    assert read_cost_patch_info(path)["fingerprint"] == first
    other = tmp_path / "notes.h5"
    other.write_text("my notes")
    with pytest.raises(ExistingFileError, match="is not an HDF5 file"):
        _build(other)
    assert other.read_text() == "my notes"
    _build(path, net=_net(seed=1), data=recording, force=True)
    assert read_cost_patch_info(path)["num_images"] == 2 and recording.read == [0, 1]
    assert first[:12] not in " ".join(p.name for p in tmp_path.glob("c.parts-*"))


def test_datamodule_rebuilds_its_default_file_but_a_given_one_only_with_force_rebuild(tmp_path: Path) -> None:
    given = tmp_path / "given.h5"
    _datamodule(tmp_path, cost_patches=str(given)).prepare_data()
    before = given.read_bytes()
    with pytest.raises(ExistingFileError, match=r"given\.h5 holds other data"):
        _datamodule(tmp_path, cost_patches=str(given), matching=_net(seed=1)).prepare_data()
    assert given.read_bytes() == before
    forced = _datamodule(tmp_path, cost_patches=str(given), matching=_net(seed=1), force_rebuild=True)
    forced.prepare_data()
    assert read_cost_patch_info(given)["fingerprint"] == forced.fingerprint
    cached = _datamodule(tmp_path)
    cached.prepare_data()
    with h5py.File(cached.cost_patch_path, "a") as f:
        f.attrs["fingerprint"] = "0" * 64  # as if another build had the same default name
    cached.prepare_data()
    assert cost_patch_file_status(cached.cost_patch_path, cached.fingerprint) == "current"


def test_exception_mid_build_leaves_no_complete_file_and_resume_reads_only_the_rest(tmp_path: Path) -> None:
    path = tmp_path / "c.h5"
    failing = _Recording(_data(), fail_at=2)
    with pytest.raises(RuntimeError, match="failure injected"):
        _build(path, data=failing)
    assert cost_patch_file_status(path) == "missing"
    fingerprint = cost_patch_fingerprint(_net(), _pipe(), _Recording(_data()))[0]
    parts = shard_dir(path, fingerprint)
    assert sorted(p.name for p in parts.iterdir()) == ["000000.h5", "000001.h5"]  # no temporary files
    resumed = _Recording(_data())
    _build(path, data=resumed)
    assert resumed.read == [2] and cost_patch_file_status(path, fingerprint) == "current"
    reference = _build(tmp_path / "ref.h5")
    with h5py.File(path, "r") as a, h5py.File(reference, "r") as b:
        for k in range(3):
            np.testing.assert_array_equal(a[f"volumes/{k}"][()], b[f"volumes/{k}"][()])
        np.testing.assert_array_equal(a["samples"][()], b["samples"][()])
    # A missing shard makes the final file incomplete, so it is rebuilt rather than read.
    shard_path(parts, 1).unlink()
    assert cost_patch_file_status(path) == "incomplete"
    with pytest.raises(ValueError, match="incomplete"):
        read_cost_patch_info(path)


def test_failure_while_writing_a_shard_or_the_final_file_leaves_nothing_complete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "c.h5"
    real_commit = os.replace  # the rename that publishes a shard or the final file (stereo_lightning.files)
    calls: list[Path] = []

    def commit(tmp: Any, out: Any) -> None:
        calls.append(Path(out))
        if len(calls) in (2, 5):  # shard 1; then, after resuming with shards 1 and 2, the final file
            raise _Injected
        real_commit(tmp, out)

    monkeypatch.setattr(os, "replace", commit)
    with pytest.raises(_Injected):
        _build(path)
    parts = next(tmp_path.glob("c.parts-*"))
    assert [p.name for p in parts.iterdir()] == ["000000.h5"] and cost_patch_file_status(path) == "missing"
    with pytest.raises(_Injected):
        _build(path)
    assert calls[-1] == path and cost_patch_file_status(path) == "missing"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.parts-" + parts.name.split("-")[-1]]
    monkeypatch.setattr(os, "replace", real_commit)
    _build(path)
    assert cost_patch_file_status(path) == "current"


def _run_script(tmp_path: Path, body: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    script = tmp_path / "script.py"
    script.write_text(textwrap.dedent(f"""
        import sys, torch
        sys.path.insert(0, {str(REPO / "src")!r}); sys.path.insert(0, {str(REPO)!r})
        from tests.data.test_cost_patches import _Recording, _data, _net, _pipe
        from stereo_lightning.tasks.cost_patches import build_cost_patch_file
        torch.set_num_threads(1)
    """) + textwrap.dedent(body))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO / "src")}
    return subprocess.run([sys.executable, str(script)], check=False, cwd=tmp_path, env=env, capture_output=True,
                          text=True,
                          timeout=timeout)


@pytest.mark.skipif(sys.platform != "linux", reason="SIGKILL test written for Linux")
def test_killed_build_resumes_from_the_last_complete_image(tmp_path: Path) -> None:
    path = tmp_path / "c.h5"
    proc = _run_script(tmp_path, f"""
        build_cost_patch_file(_net(), _pipe(), _Recording(_data(), fail_at=2, kill=True), {str(path)!r},
                              accelerator="cpu", progress=False)
    """)
    assert proc.returncode == -9, proc.stderr[-2000:]
    assert cost_patch_file_status(path) == "missing"
    parts = next(tmp_path.glob("c.parts-*"))
    assert sorted(p.name for p in parts.iterdir()) == ["000000.h5", "000001.h5"]
    # a shard being written when its process was killed: its temporary stays until the next build removes it
    from stereo_lightning.data.storage import temporary_path

    stale = temporary_path(parts / "000002.h5")
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                          check=True).stdout.strip()
    stale = stale.with_name(stale.name.replace(f".tmp-{os.getpid()}", f".tmp-{dead}"))
    stale.write_bytes(b"partial shard")
    resumed = _Recording(_data())
    _build(path, data=resumed)
    assert resumed.read == [2] and cost_patch_file_status(path) == "current"
    assert not stale.exists() and not list(tmp_path.rglob("*.tmp-*"))


@pytest.mark.skipif(sys.platform != "linux", reason="gloo DDP test written for Linux")
def test_two_process_ddp_writes_per_rank_shards_and_rank0_joins_them(tmp_path: Path) -> None:
    path = tmp_path / "ddp.h5"
    proc = _run_script(tmp_path, f"""
        out = build_cost_patch_file(_net(), _pipe(), _data(num_pairs=5), {str(path)!r}, accelerator="cpu",
                                    devices=2, strategy="ddp", progress=False)
        import torch.distributed as dist
        from pathlib import Path
        Path(f"rank{{dist.get_rank()}}.txt").write_text(f"{{dist.get_world_size()}} {{out.is_file()}}")
    """)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # Both ranks return once the joined file exists.
    assert [(tmp_path / f"rank{r}.txt").read_text() for r in (0, 1)] == ["2 True", "2 True"]
    info = read_cost_patch_info(path)
    assert info["num_images"] == 5
    parts = shard_dir(path, info["fingerprint"])
    ranks = []
    for k in range(5):
        with h5py.File(shard_path(parts, k), "r") as f:
            ranks.append(int(f.attrs["rank"]))
    assert sorted(set(ranks)) == [0, 1]
    reference = _build(tmp_path / "single.h5", data=_data(num_pairs=5))
    with h5py.File(path, "r") as a, h5py.File(reference, "r") as b:
        for k in range(5):
            # The ranks may run with another thread count than the single process: a float32 sum can then round
            # to the neighbouring float16 value (seen on a loaded machine), so one fp16 step is allowed.
            np.testing.assert_allclose(a[f"volumes/{k}"][()].astype(np.float32), b[f"volumes/{k}"][()].astype(
                np.float32), rtol=1e-3, atol=1e-3)
        np.testing.assert_array_equal(a["samples"][()], b["samples"][()])


# ------------------------------------------------------------------------------------------------------ DataModule


def _datamodule(tmp_path: Path, **kwargs: Any) -> CostPatchDataModule:
    builder = CostVolumeBuilder(kwargs.pop("matching", None) or _net(), _pipe(), accelerator="cpu")
    defaults: dict[str, Any] = {"builder": builder, "train_dataset": _data(),
                                "val_dataset": _data(num_pairs=1, seed=9), "num_disp": 16, "batch_size": 64,
                                "cache_dir": str(tmp_path / "cache"), "return_position": True, "progress": False,
                                "sampling": "patches"}
    defaults.update(kwargs)
    return CostPatchDataModule(**defaults)


def _epoch(loader: DataLoader, epoch: int) -> list[tuple[int, int, int]]:
    loader.sampler.set_epoch(epoch)  # type: ignore[attr-defined]
    out = []
    for batch in loader:
        assert batch["cost"].shape[1:] == (16, 9, 9) and batch["cost"].dtype == torch.float32
        assert batch["disp"].dtype == torch.float32 and batch["pos"].shape[1] == 2
        assert batch["image"].dtype == torch.long
        out += [(int(k), int(r), int(c)) for k, (r, c) in zip(batch["image"], batch["pos"], strict=True)]
    return out


def test_datamodule_builds_on_first_use_and_shuffles_every_sample_once_per_epoch(tmp_path: Path) -> None:
    dm = _datamodule(tmp_path)
    dm.prepare_data()
    assert dm.cost_patch_path == default_cost_patch_path("synthetic", dm.fingerprint, tmp_path / "cache")
    assert dm.cost_patch_path.name.startswith("synthetic_") and cost_patch_file_status(dm.cost_patch_path) == "current"
    mtime = dm.cost_patch_path.stat().st_mtime_ns
    dm.prepare_data()
    assert dm.cost_patch_path.stat().st_mtime_ns == mtime
    dm.setup("fit")
    loader = dm.train_dataloader()
    with h5py.File(dm.cost_patch_path, "r") as f:
        table = sorted(tuple(int(v) for v in row[:3]) for row in f["samples"][()])
    first, second, again = _epoch(loader, 0), _epoch(loader, 1), _epoch(loader, 0)
    assert sorted(first) == table and sorted(second) == table  # every sample exactly once
    assert first != second and first == again  # a new order every epoch, seeded
    val = list(dm.val_dataloader())
    assert len(val) == 1 and val[0]["left"].shape == (1, 1, 32, 48) and "disp" in val[0]


def test_workers_open_their_own_handles(tmp_path: Path) -> None:
    dm = _datamodule(tmp_path)
    dm.prepare_data()
    dm.setup("fit")
    ds = dm.train_set
    assert ds is not None
    ds[0]  # opens a handle in this process
    state = pickle.loads(pickle.dumps(ds)).__dict__
    assert state["_file"] is None and state["_samples"] is None and state["_volumes"] == {}
    single = _epoch(dm.train_dataloader(), 2)
    dm.num_workers = 2
    assert _epoch(dm.train_dataloader(), 2) == single


def test_load_matching_network_sources(tmp_path: Path) -> None:
    net = _net()
    assert load_matching_network(net) is net
    with pytest.raises(FileNotFoundError, match=r"missing\.ckpt not found"):
        load_matching_network(str(tmp_path / "missing.ckpt"))
    # A MatchingCostTask checkpoint without a recorded configuration, loaded into an injected architecture.
    from stereo_lightning.losses import HingeLoss
    from stereo_lightning.tasks import MatchingCostTask

    torch.save({"state_dict": MatchingCostTask(network=net, loss=HingeLoss()).state_dict(),
                "pytorch-lightning_version": "2.6"}, tmp_path / "net.ckpt")
    loaded = load_matching_network(str(tmp_path / "net.ckpt"),
                                   network=MCCNNFast(in_channels=1, num_layers=2, num_features=8))
    assert cost_patches.network_fingerprint(loaded) == cost_patches.network_fingerprint(net)
    pytest.importorskip("mc_cnn")
    assert type(load_matching_network("mccnn_fast_mb")).__name__ == "MCCNNFast"


def test_build_cost_patches_command_with_a_pretrained_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("mc_cnn")
    from stereo_lightning.tools.build_cost_patches import build_cost_patches

    out = Path(build_cost_patches("mccnn_fast_mb", "synthetic", num_disp=16, cache_dir=str(tmp_path),
                                  accelerator="cpu", progress=False, num_pairs=5, height=32, width=48, max_disp=16))
    assert out.parent == tmp_path and out.name.startswith("synthetic_")
    info = read_cost_patch_info(out)
    assert info["num_images"] == 4 and info["num_disp"] == 16  # the seeded 80/20 split: 4 training pairs
    val = [p for p in tmp_path.glob("synthetic_val_*.h5")]
    assert len(val) == 1 and read_cost_patch_info(val[0])["num_images"] == 1
    assert info["source"]["network"] == cost_patches.network_fingerprint(load_matching_network("mccnn_fast_mb"))
    assert "4 images" in capsys.readouterr().out


class _Recorder(LightningModule):
    """Consumes cost-patch batches and records the samples seen in each epoch."""

    def __init__(self) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(()))
        self.seen: dict[int, list[tuple[int, int, int]]] = {}

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        rows = [(int(k), int(r), int(c)) for k, (r, c) in zip(batch["image"], batch["pos"], strict=True)]
        self.seen.setdefault(self.current_epoch, []).extend(rows)
        return (self.weight * batch["cost"].mean()) ** 2

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        assert batch["left"].dim() == 4 and batch["disp"].shape[0] == 1

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.SGD(self.parameters(), lr=0.1)


def test_fit_builds_the_file_in_prepare_data_and_lightning_drives_the_epoch_shuffle(tmp_path: Path) -> None:
    dm = _datamodule(tmp_path, batch_size=256)
    model = _Recorder()
    trainer = Trainer(accelerator="cpu", devices=1, max_epochs=2, logger=False, enable_checkpointing=False,
                      enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0)
    trainer.fit(model, datamodule=dm)
    assert cost_patch_file_status(dm.cost_patch_path, dm.fingerprint) == "current"
    with h5py.File(dm.cost_patch_path, "r") as f:
        table = sorted(tuple(int(v) for v in row[:3]) for row in f["samples"][()])
    assert sorted(model.seen[0]) == table and sorted(model.seen[1]) == table and model.seen[0] != model.seen[1]
    # Under DDP every rank takes its share of the same shuffled order.
    assert dm.train_set is not None
    shares = [list(EpochShuffleSampler(dm.train_set, num_replicas=2, rank=r, seed=0)) for r in (0, 1)]
    assert sorted(i for share in shares for _, i in share)[: len(dm.train_set)] == list(range(len(dm.train_set)))


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="gloo DDP test written for Linux")
def test_two_process_ddp_fit_builds_once_and_splits_each_epoch(tmp_path: Path) -> None:
    proc = _run_script(tmp_path, f"""
        import json
        from pathlib import Path
        from lightning.pytorch import Trainer
        from tests.data.test_cost_patches import _Recorder, _datamodule
        dm = _datamodule(Path({str(tmp_path)!r}), batch_size=256)
        model = _Recorder()
        trainer = Trainer(accelerator="cpu", devices=2, strategy="ddp", max_epochs=2, logger=False,
                          enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                          num_sanity_val_steps=0)
        trainer.fit(model, datamodule=dm)
        Path(f"seen{{trainer.global_rank}}.json").write_text(json.dumps({{"path": str(dm.cost_patch_path),
                                                                         "seen": model.seen}}))
    """)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ranks = [json.loads((tmp_path / f"seen{r}.json").read_text()) for r in (0, 1)]
    path = Path(ranks[0]["path"])
    assert ranks[1]["path"] == str(path) and cost_patch_file_status(path) == "current"
    with h5py.File(path, "r") as f:
        table = sorted(tuple(int(v) for v in row[:3]) for row in f["samples"][()])
    for epoch in ("0", "1"):
        shares = [[tuple(s) for s in r["seen"][epoch]] for r in ranks]
        assert len(shares[0]) == len(shares[1]) == (len(table) + 1) // 2
        assert set(shares[0]) | set(shares[1]) == set(table)
        if len(table) % 2 == 0:
            assert sorted(shares[0] + shares[1]) == table  # disjoint shares, nothing repeated
    assert ranks[0]["seen"]["0"] != ranks[0]["seen"]["1"]
