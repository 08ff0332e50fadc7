"""PipelineTask: predict / test on fixture manifests with a tiny random network, weight sources, scoring helpers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from lightning.pytorch import Trainer
from lightning.pytorch.loggers import TensorBoardLogger

from stereo_lightning.callbacks import DisparityWriter
from stereo_lightning.data import StereoPairDataModule
from stereo_lightning.errors import InputError
from stereo_lightning.io import read_image, read_pfm
from stereo_lightning.losses import HingeLoss
from stereo_lightning.models import GlobalDisparityNetwork, MCCNNFast
from stereo_lightning.postprocess import GDNSelector, MemoryBudgetError, StereoPipeline, WinnerTakesAll
from stereo_lightning.postprocess.resize import restore_original_size
from stereo_lightning.reporting import format_metrics_table, pair_metrics, write_rows_json
from stereo_lightning.tasks import MatchingCostTask, PipelineTask
from tests.data import fixtures
from tests.postprocess.gdn_checkpoint import save_gdn_checkpoint


def tiny_network(seed: int = 0) -> MCCNNFast:
    torch.manual_seed(seed)
    return MCCNNFast(in_channels=1, num_layers=2, num_features=8)


def trainer(tmp_path: Path, **kwargs: object) -> Trainer:
    options = {"accelerator": "cpu", "logger": False, "enable_progress_bar": False, "enable_checkpointing": False,
               "enable_model_summary": False, "default_root_dir": str(tmp_path)}
    options.update(kwargs)
    return Trainer(**options)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def manifest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return fixtures.make_manifest(tmp_path_factory.mktemp("manifest"))


def test_predict_writes_pfms_of_the_image_size(manifest: Path, tmp_path: Path) -> None:
    task = PipelineTask(network=tiny_network(), pipeline=StereoPipeline.preset("kitti2015_fast"))
    data = StereoPairDataModule(manifest=str(manifest))
    out = tmp_path / "out"
    predictions = trainer(tmp_path, callbacks=[DisparityWriter(str(out))]).predict(task, datamodule=data)
    ids = data.pairs.ids
    assert [p["id"] for p in predictions] == ids and len(ids) == 5
    for sample_id in ids:
        disp = read_pfm(out / f"{sample_id}.pfm")
        assert disp.shape == fixtures.FIXTURE_SHAPE and disp.dtype == np.float32
        assert np.isfinite(disp).all() and (disp >= 0).all() and (disp < fixtures.FIXTURE_MAX_DISP).all()
        picture = read_image(out / f"{sample_id}.png")  # the map, then its title and colour bar under it
        assert picture.ndim == 3 and picture.shape[0] > fixtures.FIXTURE_SHAPE[0]
        assert picture.shape[1] >= fixtures.FIXTURE_SHAPE[1]
    first = predictions[0]
    assert first["disp"].shape == (1, *fixtures.FIXTURE_SHAPE) and first["confidence"] is None
    assert first["timings"]["cost_volume"] > 0 and first["seconds"] >= first["timings"]["sgm"]
    np.testing.assert_array_equal(read_pfm(out / f"{ids[0]}.pfm"), first["disp"][0].numpy())


def test_test_scores_both_masks_and_prints_the_table(manifest: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    results = tmp_path / "res" / "pairs.json"
    task = PipelineTask(network=tiny_network(), pipeline=StereoPipeline.preset("middlebury_fast"),
                        results_file=str(results), num_logged_images=2)
    data = StereoPairDataModule(manifest=str(manifest), exclude="no GT")
    logger = TensorBoardLogger(str(tmp_path), name="tb")
    metrics = trainer(tmp_path, logger=logger).test(task, datamodule=data)[0]
    for key in ("test/bad1_all", "test/bad2_noc", "test/bad4_all", "test/d1_all", "test/epe_noc", "test/density_all"):
        assert key in metrics, key
    assert metrics["test/density_all"] == pytest.approx(100.0)
    rows = json.loads(results.read_text())
    assert [r["id"] for r in rows] == data.pairs.ids and len(rows) == 4
    mean_bad2 = sum(r["bad2_all"] for r in rows) / len(rows)
    assert metrics["test/bad2_all"] == pytest.approx(mean_bad2, rel=1e-4)
    printed = capsys.readouterr().out
    assert "| pair | bad-1 | bad-2 |" in printed and "**mean**" in printed and rows[0]["id"] in printed
    assert results.with_suffix(".md").read_text().count("**mean**") == 2
    event_files = list((tmp_path / "tb").rglob("events.out.tfevents.*"))
    assert event_files and event_files[0].stat().st_size > 1000  # images and the table were logged


def test_test_needs_ground_truth(manifest: Path, tmp_path: Path) -> None:
    task = PipelineTask(network=tiny_network(), pipeline=StereoPipeline.preset("middlebury_fast"))
    data = StereoPairDataModule(manifest=str(manifest), include="no GT")
    with pytest.raises(ValueError, match=r"nogt_e.*has no ground truth"):
        trainer(tmp_path).test(task, datamodule=data)


def test_full_resolution_scoring_and_restored_prediction_size(manifest: Path, tmp_path: Path) -> None:
    task = PipelineTask(network=tiny_network(), pipeline=StereoPipeline.preset("middlebury_fast"),
                        results_file=str(tmp_path / "r.json"))
    data = StereoPairDataModule(manifest=str(manifest), include="PFM pairs", downscale=2)
    trainer(tmp_path).test(task, datamodule=data)
    rows = json.loads((tmp_path / "r.json").read_text())
    assert all((r["height"], r["width"]) == fixtures.FIXTURE_SHAPE for r in rows)
    assert all(r["max_disp"] == fixtures.FIXTURE_MAX_DISP // 2 for r in rows)
    half = PipelineTask(network=tiny_network(), pipeline=StereoPipeline.preset("middlebury_fast"),
                        full_resolution=False, results_file=str(tmp_path / "h.json"))
    trainer(tmp_path).test(half, datamodule=data)
    rows = json.loads((tmp_path / "h.json").read_text())
    assert all((r["height"], r["width"]) == (8, 16) for r in rows)
    predictions = trainer(tmp_path).predict(task, datamodule=data)
    assert all(p["disp"].shape == (1, *fixtures.FIXTURE_SHAPE) for p in predictions)
    assert predictions[0]["max_disp"] == fixtures.FIXTURE_MAX_DISP


def test_crop_bottom_prediction_is_pasted_into_the_full_size(manifest: Path, tmp_path: Path) -> None:
    task = PipelineTask(network=tiny_network(), pipeline=StereoPipeline.preset("kitti2015_fast"))
    data = StereoPairDataModule(manifest=str(manifest), include="kit_a", crop_bottom=10)
    (prediction,) = trainer(tmp_path).predict(task, datamodule=data)
    disp = prediction["disp"][0]
    assert disp.shape == fixtures.FIXTURE_SHAPE
    assert bool(torch.isnan(disp[:6]).all()) and bool(torch.isfinite(disp[6:]).all())


def test_restore_original_size() -> None:
    half = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]]]])
    full = restore_original_size(half, (5, 4), crop_top=1, downscale=2)
    assert full.shape == (1, 1, 5, 4) and bool(torch.isnan(full[0, 0, 0]).all())
    assert full[0, 0, 1:].tolist() == [[2, 2, 4, 4], [2, 2, 4, 4], [6, 6, 8, 8], [6, 6, 8, 8]]
    assert torch.equal(restore_original_size(half, (2, 2)), half)


def test_pair_metrics_by_hand() -> None:
    target = torch.tensor([[[10.0, 10.0, 10.0, 10.0, 0.0]]])
    pred = torch.tensor([[[10.5, 11.5, 13.0, float("nan"), 3.0]]])
    valid = target > 0
    nonocc = torch.tensor([[[True, True, False, False, False]]])
    m = pair_metrics(pred, target, valid, nonocc, thresholds=(1.0, 2.0))
    assert m["bad1_all"] == pytest.approx(75.0) and m["bad2_all"] == pytest.approx(50.0)
    assert m["bad1_noc"] == pytest.approx(50.0) and m["bad2_noc"] == pytest.approx(0.0)
    assert m["epe_all"] == pytest.approx((0.5 + 1.5 + 3.0) / 3)
    assert m["density_all"] == pytest.approx(75.0) and m["density_noc"] == pytest.approx(100.0)
    assert m["bias_all"] == pytest.approx((0.5 + 1.5 + 3.0) / 3) and m["bias_1px_all"] == pytest.approx(0.5)
    assert m["d1_all"] == pytest.approx(25.0)  # 13 vs 10 is not > 3 px; only the hole is wrong
    table = format_metrics_table([{"id": "a", "seconds": 1.0, **m}], (1.0, 2.0), "noc")
    assert "| a | 50.00 | 0.00 |" in table and "**mean**" in table
    empty = pair_metrics(pred, target, torch.zeros_like(valid), thresholds=(1.0,))
    assert math.isnan(empty["bad1_all"]) and "n/a" in format_metrics_table([{"id": "e", **empty}], (1.0,))


# ------------------------------------------------------------------------------------------------- weights
def save_matching_checkpoint(path: Path, network: MCCNNFast) -> Path:
    task = MatchingCostTask(network=network, loss=HingeLoss())
    torch.save({"state_dict": task.state_dict(), "pytorch-lightning_version": "2.6"}, path)
    return path


def test_checkpoint_weights_replace_the_injected_network(tmp_path: Path) -> None:
    trained = tiny_network(seed=1)
    path = save_matching_checkpoint(tmp_path / "mc.ckpt", trained)
    task = PipelineTask(network=tiny_network(seed=2), checkpoint=str(path),
                        pipeline=StereoPipeline.preset("kitti2015_fast"))
    for key, value in trained.state_dict().items():
        assert torch.equal(task.network.state_dict()[key], value)
    with pytest.raises(ValueError, match=r"mc\.ckpt.*do not fit"):
        PipelineTask(network=MCCNNFast(in_channels=1, num_layers=3, num_features=8), checkpoint=str(path))
    with pytest.raises(FileNotFoundError, match=r"missing\.ckpt"):
        PipelineTask(network=tiny_network(), checkpoint=str(tmp_path / "missing.ckpt"))
    (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"junk\.ckpt is not a PyTorch checkpoint"):
        PipelineTask(network=tiny_network(), checkpoint=str(tmp_path / "junk.ckpt"))


def test_network_source_errors() -> None:
    with pytest.raises(ValueError, match="no network"):
        PipelineTask()
    with pytest.raises(ValueError, match="not both"):
        PipelineTask(pretrained="mccnn_fast_mb", checkpoint="x.ckpt")
    with pytest.raises(ValueError, match="pretrained_path needs a pretrained name"):
        PipelineTask(network=tiny_network(), pretrained_path="w.pt")
    with pytest.raises(TypeError, match="pipeline must be a StereoPipeline"):
        PipelineTask(network=tiny_network(), pipeline="middlebury_fast")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="memory_budget_gb"):
        PipelineTask(network=tiny_network(), memory_budget_gb=-1.0)


def test_pretrained_weights_load() -> None:
    pytest.importorskip("mc_cnn")
    task = PipelineTask(pretrained="mccnn_fast_mb", pipeline=StereoPipeline.preset("middlebury_fast", median=False))
    assert task.network.in_channels == 1 and task.network.patch_size == 11 and task.pipeline.median is None
    injected = MCCNNFast(in_channels=1, num_layers=5, num_features=64)
    task = PipelineTask(network=injected, pretrained="mccnn_fast_mb")
    assert task.network is injected
    with pytest.raises(ValueError, match="do not fit"):
        PipelineTask(network=tiny_network(), pretrained="mccnn_fast_mb")


def test_memory_budget_is_enforced_per_pair(manifest: Path, tmp_path: Path) -> None:
    task = PipelineTask(network=tiny_network(), pipeline=StereoPipeline.preset("kitti2015_fast"), memory_budget_gb=1e-6)
    data = StereoPairDataModule(manifest=str(manifest), include="kit_a")
    with pytest.raises(MemoryBudgetError, match="16x32 pair with max_disp=8"):
        trainer(tmp_path).predict(task, datamodule=data)


@pytest.mark.slow
def test_pretrained_fast_pipeline_on_a_real_pair(realdata: Path, tmp_path: Path) -> None:
    """MC-CNN fast + the Middlebury fast preset on Middlebury 2001 'bull' (measured: 0.26 % bad-2, SGBM 1.03 %)."""
    pytest.importorskip("mc_cnn")
    task = PipelineTask(pretrained="mccnn_fast_mb", pipeline=StereoPipeline.preset("middlebury_fast"),
                        results_file=str(tmp_path / "r.json"))
    data = StereoPairDataModule(manifest=str(realdata / "scenes.json"), include="mb2001_bull")
    trainer(tmp_path).test(task, datamodule=data)
    (row,) = json.loads((tmp_path / "r.json").read_text())
    assert row["bad2_all"] < 1.0 and row["density_all"] == 100.0


def test_rows_json_is_strict_json(tmp_path: Path) -> None:
    path = tmp_path / "rows.json"
    write_rows_json(path, [{"id": "a", "bad2_noc": float("nan"), "epe_all": np.float32(1.5), "n": np.int64(3)}])

    def reject(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    assert json.loads(path.read_text(), parse_constant=reject) == [{"id": "a", "bad2_noc": None, "epe_all": 1.5,
                                                                    "n": 3}]


# ------------------------------------------------------------------------------------------------- GDN selector
def test_gdn_checkpoint_becomes_the_selector_of_both_views(manifest: Path, tmp_path: Path) -> None:
    ckpt = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=fixtures.FIXTURE_MAX_DISP, seed=1)
    task = PipelineTask(network=tiny_network(), pipeline=StereoPipeline.preset("middlebury_fast"),
                        gdn_checkpoint=str(ckpt))
    selector = task.pipeline.selector
    assert isinstance(selector, GDNSelector) and selector.network.precision == "auto"
    data = StereoPairDataModule(manifest=str(manifest), include="kit_a")
    prediction = trainer(tmp_path).predict(task, datamodule=data)[0]
    assert prediction["confidence"] is not None and prediction["confidence"].shape == (1, *fixtures.FIXTURE_SHAPE)
    # The same chain by hand: the checkpoint's selector in the same pipeline, at the task's compute dtype
    # (bfloat16 on a CPU with native bf16, float32 elsewhere).
    reference = StereoPipeline.preset("middlebury_fast", selector=GDNSelector.from_checkpoint(ckpt))
    sample = data.pairs[0]
    out = reference.run_network(task.network, sample["left"][None], sample["right"][None], sample["max_disp"],
                                dtype=task.compute_dtype)
    torch.testing.assert_close(prediction["disp"], out["disp"][0])
    torch.testing.assert_close(prediction["confidence"], out["confidence"][0])
    assert PipelineTask(network=tiny_network(), gdn_checkpoint=str(ckpt), gdn_precision="fp32") \
        .pipeline.selector.network.precision == "fp32"  # type: ignore[union-attr]


def test_gdn_checkpoint_keeps_an_injected_selector_s_options(tmp_path: Path) -> None:
    ckpt = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=10)
    injected = GDNSelector(GlobalDisparityNetwork(4), border="extend", tile_rows=3, restrict_to_volume=False)
    task = PipelineTask(network=tiny_network(), pipeline=StereoPipeline(selector=injected), gdn_checkpoint=str(ckpt))
    selector = task.pipeline.selector
    assert isinstance(selector, GDNSelector) and selector.num_disp == 10
    assert (selector.border, selector.tile_rows, selector.restrict_to_volume) == ("extend", 3, False)

    class Custom(WinnerTakesAll):
        pass

    with pytest.raises(ValueError, match=r"gdn_checkpoint or a custom pipeline\.selector"):
        PipelineTask(network=tiny_network(), pipeline=StereoPipeline(selector=Custom()), gdn_checkpoint=str(ckpt))
    with pytest.raises(FileNotFoundError, match=r"missing\.ckpt not found"):
        PipelineTask(network=tiny_network(), gdn_checkpoint=str(tmp_path / "missing.ckpt"))


def test_a_gdn_narrower_than_a_pair_fails_naming_it(manifest: Path, tmp_path: Path) -> None:
    ckpt = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=fixtures.FIXTURE_MAX_DISP - 1)
    task = PipelineTask(network=tiny_network(), gdn_checkpoint=str(ckpt))
    data = StereoPairDataModule(manifest=str(manifest), include="pfm_b")
    with pytest.raises(ValueError, match=rf"pair 'pfm_b' has max_disp {fixtures.FIXTURE_MAX_DISP}.*gdn\.ckpt"):
        trainer(tmp_path).predict(task, datamodule=data)


@pytest.mark.parametrize(("native", "expected"), [(True, torch.bfloat16), (False, None)])
def test_auto_dtype_is_bfloat16_only_where_the_device_runs_it_natively(
        monkeypatch: pytest.MonkeyPatch, native: bool, expected: torch.dtype | None) -> None:
    import stereo_lightning.models.gdn_input as gdn_module
    import stereo_lightning.tasks.pipeline as task_module

    seen: list[torch.device] = []

    def fake_native_bf16(device: torch.device | str) -> bool:
        seen.append(torch.device(device))
        return native

    monkeypatch.setattr(task_module, "native_bf16", fake_native_bf16)
    task = PipelineTask(network=tiny_network())
    assert task.network_dtype == "auto" and task.compute_dtype is expected and seen == [torch.device("cpu")]
    # An explicit dtype is never overridden by the detection.
    assert PipelineTask(network=tiny_network(), dtype="float32").compute_dtype is torch.float32
    assert PipelineTask(network=tiny_network(), dtype=None).compute_dtype is None
    assert PipelineTask(network=tiny_network(), dtype="bfloat16").compute_dtype is torch.bfloat16
    with pytest.raises(ValueError, match="dtype must be"):
        PipelineTask(network=tiny_network(), dtype="int8")  # type: ignore[arg-type]
    # The CPU rule: the AVX512-BF16 / AMX-BF16 flags of /proc/cpuinfo when torch has no capability probe.
    monkeypatch.setattr(gdn_module.torch, "cpu", None, raising=False)
    for flags, want in ((" fpu avx2 fma", False), (" fpu avx512f avx512_bf16", True), (" fpu amx_bf16 amx_tile", True)):
        gdn_module._cpu_native_bf16.cache_clear()
        monkeypatch.setattr("builtins.open", lambda *a, _f=flags, **k: __import__("io").StringIO(f"flags\t:{_f}\n"))
        assert gdn_module.native_bf16("cpu") is want
    monkeypatch.undo()
    gdn_module._cpu_native_bf16.cache_clear()


def test_predict_writes_timing_rows_to_the_results_file(manifest: Path, tmp_path: Path) -> None:
    rows_file = tmp_path / "rows.json"
    task = PipelineTask(network=tiny_network(), pipeline=StereoPipeline.preset("kitti2015_fast"),
                        results_file=str(rows_file))
    data = StereoPairDataModule(manifest=str(manifest))
    trainer(tmp_path).predict(task, datamodule=data)
    rows = json.loads(rows_file.read_text())
    assert [row["id"] for row in rows] == data.pairs.ids
    first = rows[0]
    assert (first["height"], first["width"]) == fixtures.FIXTURE_SHAPE
    assert {"cost_volume", "sgm", "median", "bilateral", "total"} <= set(first["timings"])
    assert first["seconds"] >= first["timings"]["sgm"] > 0


def test_scene_sizes_come_from_the_headers_at_run_resolution(manifest: Path) -> None:
    from stereo_lightning.tasks.scene_sizes import scene_sizes

    data = StereoPairDataModule(manifest=str(manifest), crop_bottom=10, downscale=2)
    data.setup("predict")
    scenes = scene_sizes(data.pairs)
    assert scenes is not None and [s.id for s in scenes] == data.pairs.ids
    by_id = {s.id: s for s in scenes}
    assert by_id["kit_a"].size == fixtures.FIXTURE_SHAPE and by_id["kit_a"].run_size == (5, 16)
    assert by_id["kit_a"].max_disp == 4 and by_id["npz_d"].max_disp is None  # npz_d's bound is in its GT only
    assert by_id["kit_a"].describe().endswith("(pair 'kit_a') is 16x32 (H x W; 5x16 as run)")


def test_a_bound_known_only_from_the_ground_truth_is_checked_before_the_first_pair(manifest: Path,
                                                                                 tmp_path: Path) -> None:
    data = StereoPairDataModule(manifest=str(manifest), include="npz_d")
    data.setup("predict")
    bound = int(data.pairs[0]["max_disp"])
    ckpt = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=bound - 1)
    task = PipelineTask(network=tiny_network(), pipeline=StereoPipeline.preset("middlebury_fast"),
                        gdn_checkpoint=str(ckpt))
    with pytest.raises(InputError, match=rf"pair 'npz_d' has max_disp {bound} but .* num_disp={bound - 1}"):
        task.check_pairs(data.pairs)
