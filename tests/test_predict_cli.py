"""``stereo-lightning predict`` end to end, the DisparityWriter, the pair data module and the SGBM tool."""

from __future__ import annotations

import inspect
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

import stereo_lightning.callbacks.writer as writer_module
from stereo_lightning.baselines import background_fill, sgbm_disparity
from stereo_lightning.callbacks import DisparityWriter
from stereo_lightning.cli import main
from stereo_lightning.data import StereoPairDataModule, scan_pair_folder
from stereo_lightning.data.datasets.manifest import ManifestDataset
from stereo_lightning.errors import UsageError
from stereo_lightning.io import read_image, read_kitti_disparity, read_pfm, write_image, write_pfm
from stereo_lightning.losses import HingeLoss
from stereo_lightning.models import MCCNNFast
from stereo_lightning.postprocess import StereoPipeline, preset_parameters
from stereo_lightning.tasks import MatchingCostTask
from stereo_lightning.tools.score import score
from stereo_lightning.tools.sgbm import sgbm
from tests.data import fixtures

ROOT = Path(__file__).resolve().parents[1]
PIPELINE_CONFIGS = sorted((ROOT / "configs" / "pipeline").glob("*.yaml"))
KITTI2015_FAST = {"class_path": "stereo_lightning.postprocess.StereoPipeline",
                  "init_args": preset_parameters("kitti2015_fast")}
TINY_NETWORK = {"class_path": "stereo_lightning.models.MCCNNFast",
                "init_args": {"in_channels": 1, "num_layers": 2, "num_features": 8}}


@pytest.fixture(scope="module")
def manifest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return fixtures.make_manifest(tmp_path_factory.mktemp("manifest"))


@pytest.fixture
def config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The tiny predict configuration (a 2-layer MC-CNN: a 5x5 patch, so images at least 3 pixels wide), written in
    ``tmp_path``, the working folder of the test."""
    monkeypatch.chdir(tmp_path)
    return write_config(tmp_path / "tiny.yaml")


def write_config(path: Path) -> Path:
    config = {
        "trainer": {"accelerator": "cpu", "logger": False, "enable_progress_bar": False,
                    "enable_model_summary": False},
        "model": {"class_path": "stereo_lightning.tasks.PipelineTask",
                  "init_args": {"network": TINY_NETWORK, "pipeline": KITTI2015_FAST}},
        "data": {"class_path": "stereo_lightning.data.StereoPairDataModule", "init_args": {"channels": 3}},
    }
    path.write_text(yaml.safe_dump(config))
    return path


# ------------------------------------------------------------------------------------------------- the CLI
def test_predict_cli_exact_form(manifest: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    config = write_config(tmp_path / "tiny.yaml")
    out = tmp_path / "out"
    cli = main(["predict", "--config", str(config), "--data.manifest", str(manifest), "--output_dir", str(out)])
    assert cli.trainer.state.finished
    ids = cli.datamodule.pairs.ids
    assert len(ids) == 5
    for pair_id in ids:
        assert read_pfm(out / f"{pair_id}.pfm").shape == fixtures.FIXTURE_SHAPE
        assert read_image(out / f"{pair_id}.png").shape[1:] == (320, 3)  # the 32-px map over a 320-px colour bar
    assert not list(out.glob(".*"))  # no temporary files left


def test_an_output_dir_that_is_a_file_stops_before_any_work(manifest: Path, tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    config = write_config(tmp_path / "tiny.yaml")
    target = tmp_path / "results.txt"
    target.write_text("keep me")
    with pytest.raises(UsageError, match=r"--output_dir .*results\.txt is a file, not a folder"):
        main(["predict", "--config", str(config), "--data.manifest", str(manifest), "--output_dir", str(target)])
    assert target.read_text() == "keep me" and not list(tmp_path.glob("*.pfm"))


def test_console_entry_returns_none_so_the_exit_status_is_zero(manifest: Path, tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    config = write_config(tmp_path / "tiny.yaml")
    argv = ["stereo-lightning", "predict", "--config", str(config), "--data.manifest", str(manifest),
            "--data.include", "kit_a", "--output_dir", str(tmp_path / "o")]
    monkeypatch.setattr(sys, "argv", argv)
    assert main() is None
    assert (tmp_path / "o" / "kit_a.pfm").is_file()


def test_output_dir_sets_a_configured_writer_and_test_writes_results(manifest: Path, tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    config = write_config(tmp_path / "tiny.yaml")
    spec = yaml.safe_load(config.read_text())
    spec["trainer"]["callbacks"] = [{"class_path": "stereo_lightning.callbacks.DisparityWriter",
                                     "init_args": {"output_dir": "elsewhere", "layout": "kitti2015", "pfm": False}}]
    config.write_text(yaml.safe_dump(spec))
    cli = main(["predict", "--config", str(config), "--data.manifest", str(manifest), "--data.include", "kit_a",
                "--output_dir", str(tmp_path / "sub")])
    writers = [cb for cb in cli.trainer.callbacks if isinstance(cb, DisparityWriter)]
    assert len(writers) == 1 and writers[0].output_dir == tmp_path / "sub"
    assert (tmp_path / "sub" / "disp_0" / "kit_a_10.png").is_file() and not (tmp_path / "elsewhere").exists()
    main(["test", "--config", str(config), "--data.manifest", str(manifest), "--data.exclude", "no GT",
          "--output_dir", str(tmp_path / "scores")])
    rows = json.loads((tmp_path / "scores" / "results.json").read_text())
    assert len(rows) == 4 and "bad2_all" in rows[0]


def save_matching_checkpoint(path: Path, network: MCCNNFast) -> Path:
    task = MatchingCostTask(network=network, loss=HingeLoss())
    torch.save({"state_dict": task.state_dict(), "pytorch-lightning_version": "2.6"}, path)
    return path


@pytest.mark.parametrize("config", PIPELINE_CONFIGS, ids=[c.stem for c in PIPELINE_CONFIGS])
def test_kitti_pipeline_configs_predict(config: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    data = yaml.safe_load(config.read_text())["data"]
    assert data["class_path"] == "stereo_lightning.data.StereoPairDataModule"
    name = data["init_args"]["dataset"]
    make_tree = fixtures.make_kitti2012_tree if name == "kitti2012" else fixtures.make_kitti2015_tree
    root = make_tree(tmp_path / name)
    torch.manual_seed(0)
    ckpt = save_matching_checkpoint(tmp_path / "net.ckpt", MCCNNFast(in_channels=1, num_layers=2, num_features=8))
    out = tmp_path / "sub"
    cli = main(["predict", "--config", str(config), "--model.checkpoint", str(ckpt),
                "--model.network", json.dumps(TINY_NETWORK), "--data.root", str(root), "--data.split", "all",
                "--trainer.accelerator=cpu", "--trainer.enable_progress_bar=false", "--trainer.logger=false",
                "--output_dir", str(out)])
    ids = cli.datamodule.pairs.ids
    assert ids
    for frame in ids:
        disp, valid = read_kitti_disparity(out / "disp_0" / f"{frame}_10.png")
        assert disp.shape == fixtures.FIXTURE_SHAPE and valid.mean() > 0.9
        assert (out / "extra" / f"{frame}.png").is_file()


GDN_CONFIG = ROOT / "configs" / "mb_mccnn_fast_gdn.yaml"


def test_gdn_config_exact_form_writes_pfms_and_confidences(manifest: Path, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """The documented commands of configs/mb_mccnn_fast_gdn.yaml, with a tiny GDN checkpoint made here."""
    from stereo_lightning.postprocess import GDNSelector
    from tests.postprocess.gdn_checkpoint import save_gdn_checkpoint

    pytest.importorskip("mc_cnn", reason="the pretrained weights come from `pip install --no-deps mccnn==1.4.1`")
    monkeypatch.chdir(tmp_path)  # logs/ go to the temporary folder
    ckpt = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=fixtures.FIXTURE_MAX_DISP + 2)
    out = tmp_path / "out"
    cli = main(["predict", "--config", str(GDN_CONFIG), "--model.gdn_checkpoint", str(ckpt),
                "--data.manifest", str(manifest), "--output_dir", str(out)])
    assert cli.trainer.state.finished
    selector = cli.model.pipeline.selector
    assert isinstance(selector, GDNSelector) and selector.num_disp == fixtures.FIXTURE_MAX_DISP + 2
    ids = cli.datamodule.pairs.ids
    assert len(ids) == 5
    for pair_id in ids:
        disp = read_pfm(out / f"{pair_id}.pfm")
        assert disp.shape == fixtures.FIXTURE_SHAPE and np.isfinite(disp).all()
        assert read_image(out / f"{pair_id}.png").shape[1:] == (320, 3)  # the 32-px map over a 320-px colour bar
        assert not (out / f"{pair_id}_conf.pfm").exists()
    # The confidence map on request: the option of the config's last callback, the DisparityWriter.
    conf_out = tmp_path / "conf"
    main(["predict", "--config", str(GDN_CONFIG), "--model.gdn_checkpoint", str(ckpt),
          "--data.manifest", str(manifest), "--data.include", "kit_a", "--output_dir", str(conf_out),
          "--trainer.callbacks.init_args.confidence", "true"])
    conf = read_pfm(conf_out / "kit_a_conf.pfm")
    assert conf.shape == fixtures.FIXTURE_SHAPE and bool(((conf >= 0) & (conf <= 1)).all())
    np.testing.assert_array_equal(read_pfm(conf_out / "kit_a.pfm"), read_pfm(out / "kit_a.pfm"))
    capsys.readouterr()
    main(["test", "--config", str(GDN_CONFIG), "--model.gdn_checkpoint", str(ckpt),
          "--data.manifest", str(manifest), "--data.exclude", "no GT"])
    printed = capsys.readouterr().out
    assert "| pair | bad-1 | bad-2 |" in printed and "**mean**" in printed and "kit_a" in printed


def test_gdn_config_print_config_shows_every_value(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["test", "--config", str(GDN_CONFIG), "--model.gdn_checkpoint", "x.ckpt", "--print_config"])
    assert exit_info.value.code in (0, None)
    printed = yaml.safe_load(capsys.readouterr().out)
    model = printed["model"]["init_args"]
    assert model["gdn_checkpoint"] == "x.ckpt" and model["gdn_precision"] == "auto"
    assert model["pretrained"] == "mccnn_fast_mb" and model["network"] is None
    args = model["pipeline"]["init_args"]
    plain = yaml.safe_load((ROOT / "configs" / "mb_mccnn_fast.yaml").read_text())
    for key, value in plain["model"]["init_args"]["pipeline"]["init_args"].items():  # the WTA config's pipeline
        assert args[key] == value, key
    assert args["selector"] is None  # installed from gdn_checkpoint
    assert (args["tau_consistency"], args["tau_confidence"], args["tau_margin"], args["tau_mismatch"],
            args["tau_comparison"]) == (1.1, 0.7, 0.1, 1.1, "strict")
    writer = printed["trainer"]["callbacks"][-1]
    assert writer["class_path"].endswith("DisparityWriter") and writer["init_args"]["confidence"] is False
    assert printed["data"]["init_args"]["manifest"] == plain["data"]["init_args"]["manifest"]


def test_gdn_config_errors(manifest: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A missing checkpoint and a GDN narrower than a scene's max_disp fail with the file / the scene named."""
    from tests.postprocess.gdn_checkpoint import save_gdn_checkpoint

    pytest.importorskip("mc_cnn", reason="the pretrained weights come from `pip install --no-deps mccnn==1.4.1`")
    monkeypatch.chdir(tmp_path)
    args = ["predict", "--config", str(GDN_CONFIG), "--data.manifest", str(manifest), "--data.include", "kit_a",
            "--output_dir", str(tmp_path / "out"), "--trainer.logger=false"]
    # A failed instantiation is raised as the task's own error (not inside jsonargparse's Union message).
    with pytest.raises(ValueError, match=r"gdn_middlebury\.ckpt not found.*--model\.gdn_checkpoint"):
        main(args)
    narrow = save_gdn_checkpoint(tmp_path / "narrow.ckpt", num_disp=fixtures.FIXTURE_MAX_DISP - 2)
    with pytest.raises(ValueError, match=rf"pair 'kit_a' has max_disp {fixtures.FIXTURE_MAX_DISP}.*num_disp=6"):
        main([*args, "--model.gdn_checkpoint", str(narrow)])
    assert not (tmp_path / "out" / "kit_a.pfm").exists()


# ------------------------------------------------------------------------------------------------- the writer
def prediction(pair_id: str = "scene", shape: tuple[int, int] = (6, 9), seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    disp = torch.rand(1, *shape, generator=g) * 10
    disp[0, 0, :2] = float("nan")  # a hole
    return {"id": pair_id, "disp": disp, "confidence": torch.rand(1, *shape, generator=g), "max_disp": 12,
            "seconds": 1.25, "cost_volume": torch.rand(12, *shape, generator=g).half()}


def test_writer_plain_layout(tmp_path: Path) -> None:
    writer = DisparityWriter(str(tmp_path), kitti_png=True, confidence=True, cost_volume=True)
    pred = prediction()
    written = writer.write_prediction(pred)
    assert {p.name for p in written} == {"scene.pfm", "scene.png", "scene_disp16.png", "scene_conf.pfm",
                                         "scene_cost.npy"}
    disp = read_pfm(tmp_path / "scene.pfm")
    expected = pred["disp"][0].numpy()
    assert np.isinf(disp[0, :2]).all()
    np.testing.assert_array_equal(disp[1:], expected[1:])
    kitti, valid = read_kitti_disparity(tmp_path / "scene_disp16.png")
    assert not valid[0, :2].any() and np.allclose(kitti[1:], np.floor(expected[1:] * 256) / 256)
    cost = np.load(tmp_path / "scene_cost.npy")
    assert cost.dtype == np.float16 and cost.shape == (12, 6, 9)
    assert read_image(tmp_path / "scene.png")[0, :2].max() == 0  # holes are black
    assert (tmp_path / "scene.pfm").stat().st_mode & 0o044  # not private like a temporary file
    # A prediction without confidence (winner-takes-all) writes no confidence file and warns once.
    with pytest.warns(UserWarning, match="'other' has no confidence map"):
        names = {p.name for p in writer.write_prediction({**pred, "id": "other", "confidence": None})}
    assert "other_conf.pfm" not in names and "other.pfm" in names


def test_writer_submission_layouts(tmp_path: Path) -> None:
    DisparityWriter(str(tmp_path / "k"), layout="kitti2012", pfm=False, color=False).write_prediction(
        prediction("000007"))
    disp, valid = read_kitti_disparity(tmp_path / "k" / "disp_0" / "000007_10.png")
    assert disp.shape == (6, 9) and not valid[0, :2].any() and valid[1:].all()
    assert not (tmp_path / "k" / "extra").exists()
    DisparityWriter(str(tmp_path / "m"), layout="middlebury", method_name="SL").write_prediction(
        prediction("Adirondack"))
    scene = tmp_path / "m" / "Adirondack"
    assert read_pfm(scene / "disp0SL.pfm").shape == (6, 9)
    assert (scene / "timeSL.txt").read_text().strip() == "1.25"
    assert (tmp_path / "m" / "extra" / "Adirondack.png").is_file()


def test_writer_failure_leaves_the_previous_files_intact(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    writer = DisparityWriter(str(tmp_path))
    writer.write_prediction(prediction(seed=1))
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}

    def broken_write_image(path: Path, array: np.ndarray) -> Path:
        Path(path).write_bytes(b"partial")  # a half-written file ...
        raise OSError("disk full")  # ... then the failure

    monkeypatch.setattr(writer_module, "write_image", broken_write_image)
    with pytest.raises(OSError, match="disk full"):
        writer.write_prediction(prediction(seed=2))
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert after == before  # the PFM written before the failure was not committed; no temporary file left


def test_writer_rejects_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not a safe file name"):
        DisparityWriter(str(tmp_path)).write_prediction(prediction("../escape"))
    with pytest.raises(ValueError, match="layout"):
        DisparityWriter(str(tmp_path), layout="eth3d")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="must be"):
        DisparityWriter(str(tmp_path)).write_prediction({"id": "x", "disp": torch.zeros(2, 3, 4)})


# ------------------------------------------------------------------------------------------------- data module
def write_pair(left: Path, right: Path, shape: tuple[int, int] = (8, 10), right_shape: tuple[int, int] | None = None):
    write_image(left, np.random.default_rng(0).random((*shape, 3)))
    write_image(right, np.random.default_rng(1).random((*(right_shape or shape), 3)))


def test_folder_layouts(tmp_path: Path) -> None:
    sub = tmp_path / "sub"
    write_pair(sub / "left" / "a.png", sub / "right" / "a.png")
    write_pair(sub / "left" / "b.png", sub / "right" / "b.png")
    assert [r.id for r in scan_pair_folder(sub)] == ["a", "b"]
    tagged = tmp_path / "tagged"
    write_pair(tagged / "x y_left.png", tagged / "x y_right.jpg")
    (rec,) = scan_pair_folder(tagged)
    assert rec.id == "x_y" and rec.right.suffix == ".jpg"
    scenes = tmp_path / "scenes"
    write_pair(scenes / "Art" / "im0.png", scenes / "Art" / "im1.png")
    (scenes / "Art" / "calib.txt").write_text("ndisp=40\nwidth=10\n")
    write_pair(scenes / "Bowl" / "im0.png", scenes / "Bowl" / "im1.png")
    records = scan_pair_folder(scenes)
    assert [(r.id, r.max_disp) for r in records] == [("Art", 40), ("Bowl", None)]
    (single,) = scan_pair_folder(scenes / "Art")
    assert single.id == "Art"
    data = StereoPairDataModule(folder=str(scenes), max_disp=16)
    data.setup("predict")
    batch = next(iter(data.predict_dataloader()))
    assert batch["left"].shape == (1, 3, 8, 10) and int(batch["max_disp"][0]) == 16


def test_data_module_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="exactly one source"):
        StereoPairDataModule()
    with pytest.raises(ValueError, match="exactly one source"):
        StereoPairDataModule(folder="a", manifest="b.json")
    with pytest.raises(ValueError, match="left and right go together"):
        StereoPairDataModule(left="a.png")
    with pytest.raises(FileNotFoundError, match="nowhere"):
        StereoPairDataModule(folder=str(tmp_path / "nowhere")).setup("predict")
    with pytest.raises(FileNotFoundError, match=r"missing\.png"):
        StereoPairDataModule(left=str(tmp_path / "missing.png"), right=str(tmp_path / "r.png"), max_disp=4).setup()
    write_pair(tmp_path / "l.png", tmp_path / "r.png", right_shape=(8, 12))
    with pytest.raises(ValueError, match=r"max_disp of pair 'l'.*unknown"):
        StereoPairDataModule(left=str(tmp_path / "l.png"), right=str(tmp_path / "r.png")).setup()
    data = StereoPairDataModule(left=str(tmp_path / "l.png"), right=str(tmp_path / "r.png"), max_disp=4)
    with pytest.raises(ValueError, match=r"l\.png is \(8, 10\) but right .*r\.png is \(8, 12\)"):
        data.pairs[0]
    (tmp_path / "bad.png").write_bytes(b"garbage")
    data = StereoPairDataModule(left=str(tmp_path / "bad.png"), right=str(tmp_path / "r.png"), max_disp=4)
    with pytest.raises(ValueError, match=r"bad\.png"):
        data.pairs[0]
    lonely = tmp_path / "lonely"
    write_image(lonely / "a_left.png", np.zeros((4, 4)))
    with pytest.raises(ValueError, match=r"a_left\.png has no partner"):
        scan_pair_folder(lonely)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match=r"no stereo pairs found in .*empty"):
        scan_pair_folder(empty)


def test_downscale_keeps_the_full_resolution_ground_truth(manifest: Path) -> None:
    data = StereoPairDataModule(manifest=str(manifest), include="pfm_b", downscale=2)
    sample = data.pairs[0]
    assert sample["left"].shape == (3, 8, 16) and sample["max_disp"] == fixtures.FIXTURE_MAX_DISP // 2
    assert sample["full_disp"].shape == (1, *fixtures.FIXTURE_SHAPE) and sample["disp"].shape == (1, 8, 16)
    full = sample["full_disp"][0].where(sample["full_valid"], torch.tensor(float("inf"))) / 2
    blocks = full.reshape(8, 2, 16, 2).permute(0, 2, 1, 3).reshape(8, 16, 4).sort(dim=-1).values[..., 1]
    expected = torch.where(torch.isfinite(blocks), blocks, torch.zeros(()))
    assert torch.equal(sample["disp"][0], expected) and torch.equal(sample["valid"], torch.isfinite(blocks))


# ------------------------------------------------------------------------------------------------- SGBM
def test_background_fill_takes_the_smaller_neighbour() -> None:
    disp = np.array([[np.nan, 3.0, np.nan, np.nan, 7.0, np.nan], [np.nan] * 6], dtype=np.float32)
    out = background_fill(disp)
    np.testing.assert_array_equal(out[0], [3, 3, 3, 3, 7, 7])
    assert np.isnan(out[1]).all()


def test_sgbm_on_a_synthetic_pair() -> None:
    scene = fixtures.fixture_scene(3, shape=(48, 96), max_disp=16)
    disp = sgbm_disparity(scene["left"], scene["right"], 16)
    assert disp.shape == (48, 96) and np.isfinite(disp).all()
    valid = scene["nonocc"].astype(bool) & (np.arange(96)[None] >= 16)
    assert np.mean(np.abs(disp - scene["disp"])[valid] > 2) < 0.2
    holes = sgbm_disparity(scene["left"], scene["right"], 16, fill=False)
    assert np.isnan(holes[:, :10]).all()  # OpenCV leaves the left border empty


def test_sgbm_tool_prints_the_table(manifest: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = sgbm(manifest=str(manifest), include=None, exclude="no GT", output_dir=str(tmp_path / "o"),
                json_out=str(tmp_path / "rows.json"))
    assert len(rows) == 4 and all(0 <= r["bad2_all"] <= 100 for r in rows)
    printed = capsys.readouterr().out
    assert "OpenCV SGBM: ALL pixels" in printed and "**mean**" in printed
    assert len(json.loads((tmp_path / "rows.json").read_text())) == 4
    assert read_pfm(tmp_path / "o" / f"{rows[0]['id']}.pfm").shape == fixtures.FIXTURE_SHAPE
    main(["sgbm", "--manifest", str(manifest), "--include", "kit_a"])
    assert "kit_a" in capsys.readouterr().out


def test_sgbm_on_a_real_pair(realdata: Path) -> None:
    """OpenCV SGBM on Middlebury 2001 'bull' (measured: 1.03 % bad-2 over all GT pixels)."""
    (row,) = sgbm(manifest=str(realdata / "scenes.json"), include="mb2001_bull")
    assert row["bad2_all"] < 3.0 and row["density_all"] == 100.0


def test_score_tool_matches_the_sgbm_table_and_checks_its_input(manifest: Path, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sgbm"
    rows = sgbm(manifest=str(manifest), include=None, exclude="no GT", output_dir=str(out))
    scored = score(str(out), manifest=str(manifest), exclude="no GT", json_out=str(tmp_path / "s.json"))
    assert [r["id"] for r in scored] == [r["id"] for r in rows]
    for a, b in zip(scored, rows, strict=True):
        assert a["bad2_all"] == pytest.approx(b["bad2_all"]) and a["epe_all"] == pytest.approx(b["epe_all"])
    assert "**mean**" in capsys.readouterr().out and len(json.loads((tmp_path / "s.json").read_text())) == 4
    # The ground truth itself scores zero error; an offset shifts the signed bias by exactly that much.
    gt_dir = tmp_path / "gt"
    gt_dir.mkdir()
    dataset = ManifestDataset(manifest, exclude="no GT")
    for i in range(len(dataset)):
        sample = dataset[i]
        disp = torch.where(sample["valid"], sample["disp"], torch.zeros_like(sample["disp"]))[0].numpy()
        write_pfm(gt_dir / f"{sample['id']}.pfm", disp)
    perfect = score(str(gt_dir), manifest=str(manifest), exclude="no GT", thresholds=[0.25])
    assert all(r["bad0_25_all"] == 0.0 and r["epe_all"] == 0.0 for r in perfect)
    shifted = score(str(gt_dir), manifest=str(manifest), exclude="no GT", thresholds=[0.25], offset=0.5)
    assert all(r["bias_all"] == pytest.approx(-0.5, abs=0.05) for r in shifted)
    # Missing predictions and wrong sizes name the file.
    (gt_dir / f"{rows[0]['id']}.pfm").unlink()
    with pytest.raises(FileNotFoundError, match=str(rows[0]["id"])):
        score(str(gt_dir), manifest=str(manifest), exclude="no GT")
    write_pfm(gt_dir / f"{rows[0]['id']}.pfm", np.zeros((3, 4), np.float32))
    with pytest.raises(ValueError, match="ground truth"):
        score(str(gt_dir), manifest=str(manifest), exclude="no GT")
    with pytest.raises(FileNotFoundError, match="not found"):
        score(str(tmp_path / "missing"), manifest=str(manifest))


def test_score_rejects_colour_pfms_and_flags_disparities_beyond_the_range(
        manifest: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    dataset = ManifestDataset(manifest, exclude="no GT")
    sample = dataset[0]
    height, width = sample["disp"].shape[-2:]
    folder = tmp_path / "pred"
    folder.mkdir()
    for i in range(len(dataset)):
        write_pfm(folder / f"{dataset[i]['id']}.pfm", dataset[i]["disp"][0].numpy())
    write_pfm(folder / f"{sample['id']}.pfm", np.zeros((height, width, 3), np.float32))
    with pytest.raises(ValueError, match=rf"{sample['id']}\.pfm is a 3-channel PFM"):
        score(str(folder), manifest=str(manifest), exclude="no GT")
    broken = sample["disp"][0].numpy().copy()
    broken[:2] = 1e30  # a writer that forgot to scale, or garbage
    write_pfm(folder / f"{sample['id']}.pfm", broken)
    with caplog.at_level("WARNING", logger="stereo_lightning.tools.score"):
        rows = score(str(folder), manifest=str(manifest), exclude="no GT")
    share = 100.0 * 2 * width / (height * width)
    assert rows[0]["beyond_max_disp"] == pytest.approx(share) and all(r["beyond_max_disp"] == 0 for r in rows[1:])
    assert f"{sample['id']}.pfm" in caplog.text and "exceed max_disp" in caplog.text


def test_print_config_shows_every_pipeline_value(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["test", "--config", str(ROOT / "configs" / "mb_mccnn_fast.yaml"), "--print_config"])
    assert exit_info.value.code in (0, None)
    printed = yaml.safe_load(capsys.readouterr().out)
    pipeline = printed["model"]["init_args"]["pipeline"]
    assert pipeline["class_path"] == "stereo_lightning.postprocess.StereoPipeline"
    args = pipeline["init_args"]
    for key, value in preset_parameters("middlebury_fast").items():
        assert args[key] == value, key
    # Every constructor argument is shown, not only those of the preset.
    for key in ("backend", "sgm_iterations", "p2_convention", "tau_consistency", "tau_confidence", "tau_margin",
                "tau_mismatch", "tau_comparison", "median_size", "disparity_offset"):
        assert key in args, key
    assert "pipeline_options" not in printed["model"]["init_args"]


def test_pipeline_values_override_from_the_command_line(manifest: Path, tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    from stereo_lightning.cli import StereoLightningCLI

    monkeypatch.chdir(tmp_path)
    config = write_config(tmp_path / "tiny.yaml")
    cli = StereoLightningCLI(args=["--config", str(config), "--data.manifest", str(manifest),
                                   "--model.pipeline.backend", "torch", "--model.pipeline.median", "false"],
                             run=False)
    assert cli.model.pipeline.backend == "torch" and cli.model.pipeline.median is None
    assert cli.model.pipeline.sgm.penalty_p2 == preset_parameters("kitti2015_fast")["sgm_penalty_p2"]


CONFIG_FILES = sorted((ROOT / "configs").glob("*.yaml")) + PIPELINE_CONFIGS


@pytest.mark.parametrize("config", CONFIG_FILES, ids=[c.stem for c in CONFIG_FILES])
def test_config_pipelines_match_their_preset(config: Path) -> None:
    """A config's pipeline values are those of the preset named in its comment (no drift from the table)."""
    text = config.read_text()
    spec = yaml.safe_load(text)
    pipeline = spec["model"]["init_args"].get("pipeline")
    if pipeline is None:
        return
    match = re.search(r"pipeline: +# StereoPipeline.preset\('(\w+)', variant='(\w+)'\)", text)
    assert match, f"{config.name}: name the preset of the pipeline in a comment"
    preset = preset_parameters(match.group(1), match.group(2))  # type: ignore[arg-type]
    values = dict(pipeline["init_args"])
    # Options outside the preset (e.g. the volume storage) may be spelled out at StereoPipeline's default.
    defaults = {k: p.default for k, p in inspect.signature(StereoPipeline.__init__).parameters.items()}
    extra = {k: values.pop(k) for k in set(values) - set(preset)}
    assert extra == {k: defaults[k] for k in extra}, f"{config.name}: {extra} are not StereoPipeline defaults"
    assert values == preset

