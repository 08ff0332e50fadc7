"""Errors of the command line: every scene checked before the first pair, one-line messages and exit statuses,
parser-checked option values, a data source on the command line, ``predict`` without ``--config``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from stereo_lightning.argtypes import plain_value
from stereo_lightning.cli import StereoLightningCLI, main, with_predict_defaults
from stereo_lightning.cli_errors import (
    condense_parser_message,
    pop_traceback_flag,
    run_reporting_errors,
    unwrap_error,
)
from stereo_lightning.data import StereoPairDataModule
from stereo_lightning.data.datamodules.pairs import options_replaced_by
from stereo_lightning.data.datasets.manifest import ManifestDataset
from stereo_lightning.data.validation import validate_dataset
from stereo_lightning.errors import InputError, MissingFileError, UsageError
from stereo_lightning.io import read_pfm, write_image
from stereo_lightning.tools.sgbm import sgbm
from tests.data import fixtures
from tests.test_predict_cli import write_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def manifest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return fixtures.make_manifest(tmp_path_factory.mktemp("manifest"))


def edited_manifest(folder: Path, manifest: Path, edit) -> Path:
    spec = json.loads(manifest.read_text())
    for scene in spec["scenes"]:  # absolute paths: the copy lives elsewhere
        for key in ("left", "right"):
            scene[key] = str(manifest.parent / scene[key])
        for key in ("disp", "disp_right", "nonocc_mask"):
            if isinstance(scene.get(key), dict):
                scene[key]["path"] = str(manifest.parent / scene[key]["path"])
            elif isinstance(scene.get(key), str):
                scene[key] = str(manifest.parent / scene[key])
    edit(spec["scenes"], folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "scenes.json"
    path.write_text(json.dumps(spec))
    return path


def broken_inputs(scenes: list[dict], folder: Path) -> None:
    """Scene 2 misses its left image, scene 5's right image is smaller than its left."""
    scenes[1]["left"] = str(folder / "missing.png")
    write_image(folder / "small.png", np.zeros((7, 9, 3)))
    scenes[4]["right"] = str(folder / "small.png")


def broken_ground_truth(scenes: list[dict], folder: Path) -> None:
    """kit_a's ground truth is missing, png8_c's is not an image (the images are fine)."""
    scenes[0]["disp"]["path"] = str(folder / "gone.png")
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "garbage.png").write_bytes(b"not a png")
    scenes[2]["disp"]["path"] = str(folder / "garbage.png")


def run_cli(args: list[str], cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    environment = {key: value for key, value in os.environ.items() if key != "STEREO_LIGHTNING_TRACEBACK"}
    environment.update({"PYTHONPATH": str(ROOT / "src"), "OMP_NUM_THREADS": "1", **(env or {})})
    return subprocess.run([sys.executable, "-m", "stereo_lightning", *args], cwd=cwd, env=environment,
                          capture_output=True, text=True, timeout=300, check=False)


# ------------------------------------------------------------------------------ every scene before the first pair
def test_every_bad_scene_is_listed_in_one_error_before_any_pair(manifest: Path, tmp_path: Path) -> None:
    bad = edited_manifest(tmp_path / "bad", manifest, broken_inputs)
    data = StereoPairDataModule(manifest=str(bad))
    with pytest.raises(InputError) as info:
        data.setup("predict")
    message = str(info.value)
    assert "2 of 5 scenes" in message and "nothing was run" in message
    assert "scene 'pfm_b': left" in message and "missing.png: not found" in message
    assert "scene 'nogt_e': right" in message and "is 7x9 but left" in message and "16x32" in message


def test_predict_neither_reads_nor_checks_the_ground_truth(manifest: Path, tmp_path: Path) -> None:
    bad = edited_manifest(tmp_path / "gt", manifest, broken_ground_truth)
    data = StereoPairDataModule(manifest=str(bad))
    data.setup("predict")
    for index in range(len(data.pairs)):
        sample = data.pairs[index]
        assert "disp" not in sample and "valid" not in sample and sample["max_disp"] > 0
    with pytest.raises(InputError) as info:  # test / validate need it: both scenes named at once
        data.setup("test")
    assert "scene 'kit_a': disp" in str(info.value) and "gone.png: not found" in str(info.value)
    assert "scene 'png8_c': disp" in str(info.value) and "garbage.png" in str(info.value)


def test_a_scene_whose_max_disp_comes_from_its_ground_truth_still_needs_it_for_predict(
        manifest: Path, tmp_path: Path) -> None:
    def break_npz(scenes: list[dict], folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "broken.npz").write_bytes(b"PK not a zip")
        scenes[3]["disp"]["path"] = str(folder / "broken.npz")  # npz_d has no max_disp

    bad = edited_manifest(tmp_path / "npz", manifest, break_npz)
    with pytest.raises(InputError, match=r"scene 'npz_d': disp .*broken\.npz"):
        StereoPairDataModule(manifest=str(bad)).setup("predict")
    StereoPairDataModule(manifest=str(bad), max_disp=8).setup("predict")  # a given bound: the file is not read


def test_the_list_is_capped(tmp_path: Path) -> None:
    scenes = [{"id": f"s{i}", "left": f"l{i}.png", "right": f"r{i}.png", "max_disp": 4} for i in range(14)]
    (tmp_path / "scenes.json").write_text(json.dumps({"scenes": scenes}))
    dataset = ManifestDataset(tmp_path / "scenes.json")
    with pytest.raises(MissingFileError) as info:
        validate_dataset(dataset, ground_truth=True, where="here", limit=10)
    lines = str(info.value).splitlines()
    assert lines[0] == "here: 14 of 14 scenes have bad input files (nothing was run):"
    assert len(lines) == 12 and lines[-1].strip() == "... and 18 more"


def test_sgbm_checks_every_pair_before_matching_any(manifest: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    bad = edited_manifest(tmp_path / "bad", manifest, broken_inputs)
    with pytest.raises(InputError, match="2 of 5 scenes"):
        sgbm(manifest=str(bad), include=None, output_dir=str(tmp_path / "out"))
    assert not (tmp_path / "out").exists() and "OpenCV SGBM" not in capsys.readouterr().out


# ------------------------------------------------------------------------------ one line, exit status
def test_an_input_error_is_one_line_with_exit_status_2(manifest: Path, tmp_path: Path) -> None:
    bad = edited_manifest(tmp_path / "bad", manifest, broken_inputs)
    config = write_config(tmp_path / "tiny.yaml")
    result = run_cli(["predict", "--config", str(config), "--data.manifest", str(bad), "--output_dir",
                      str(tmp_path / "out")], tmp_path)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr and "Union subtypes" not in result.stderr
    assert "stereo-lightning: error: StereoPairDataModule (manifest=" in result.stderr
    assert "scene 'pfm_b'" in result.stderr and "scene 'nogt_e'" in result.stderr
    assert not (tmp_path / "out").exists()


def test_a_bad_value_is_rejected_by_the_parser_in_one_line(manifest: Path, tmp_path: Path) -> None:
    config = write_config(tmp_path / "tiny.yaml")
    result = run_cli(["predict", "--config", str(config), "--data.manifest", str(manifest), "--data.max_disp", "0",
                      "--traceback"], tmp_path)
    assert result.returncode == 2
    assert "stereo-lightning: error: --data.max_disp: must be > 0, got 0 (see `stereo-lightning predict --help`)" \
        in result.stderr.splitlines()
    assert "usage:" not in result.stderr


def test_traceback_on_request(manifest: Path, tmp_path: Path) -> None:
    result = run_cli(["sgbm", "--manifest", str(tmp_path / "nowhere.json")], tmp_path,
                     env={"STEREO_LIGHTNING_TRACEBACK": "1"})
    assert result.returncode == 2 and "Traceback" in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith("stereo-lightning: error: StereoPairDataModule: manifest")


def test_run_reporting_errors(capsys: pytest.CaptureFixture[str]) -> None:
    def internal() -> None:
        raise RuntimeError("the kernel failed\nsecond line")

    with pytest.raises(SystemExit) as info:
        run_reporting_errors(internal)
    assert info.value.code == 1
    err = capsys.readouterr().err
    assert err.startswith("stereo-lightning: error: RuntimeError: the kernel failed\n  second line")
    assert "run with --traceback for details" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as info:
        run_reporting_errors(internal, show_traceback=True)
    assert info.value.code == 1 and "Traceback (most recent call last)" in capsys.readouterr().err

    def user() -> None:
        raise MissingFileError("x.png: no such file")

    with pytest.raises(SystemExit) as info:
        run_reporting_errors(user)
    assert info.value.code == 2 and capsys.readouterr().err == "stereo-lightning: error: x.png: no such file\n"
    assert run_reporting_errors(lambda: 7) == 7

    def stop() -> None:
        raise SystemExit("stereo-lightning: error: --output_dir x is a file, not a folder")

    with pytest.raises(SystemExit) as info:
        run_reporting_errors(stop)
    assert info.value.code == 2 and capsys.readouterr().err == "stereo-lightning: error: --output_dir x is a file, " \
        "not a folder\n"


def test_traceback_flag_and_unwrapping(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("STEREO_LIGHTNING_TRACEBACK", raising=False)
    argv = ["predict", "--traceback", "--config", "x.yaml"]
    assert pop_traceback_flag(argv) and argv == ["predict", "--config", "x.yaml"]
    assert not pop_traceback_flag(argv)
    monkeypatch.setenv("STEREO_LIGHTNING_TRACEBACK", "1")
    assert pop_traceback_flag(argv)
    inner = InputError("StereoPairDataModule: max_disp must be a positive int, got 0")
    try:
        try:
            raise inner
        except InputError as err:
            raise ValueError("Does not validate against any of the Union subtypes\nSubtypes: [...]") from err
    except ValueError as wrapped:
        assert unwrap_error(wrapped) is inner
    plain = ValueError("something else")
    assert unwrap_error(plain) is plain


def test_parser_messages_are_condensed() -> None:
    nested = """Parser key "model":
  Does not validate against any of the Union subtypes
  Subtypes: [<class 'lightning.pytorch.core.module.LightningModule'>, <class 'NoneType'>]
  Errors:
    - Problem with given class_path 'stereo_lightning.tasks.PipelineTask':
        Parser key "pipeline":
          Does not validate against any of the Union subtypes
          Errors:
            - Problem with given class_path 'stereo_lightning.postprocess.StereoPipeline':
                Parser key "median_size":
                  Not of type PositiveInt: 0 does not conform to restriction v>0
            - Expected a <class 'NoneType'>
          Given value type: <class 'jsonargparse._util.NestedArg'>
          Given value: NestedArg(key='median_size', val='0')
    - Expected a <class 'NoneType'>
  Given value type: <class 'jsonargparse._util.NestedArg'>
  Given value: NestedArg(key='pipeline.median_size', val='0')"""
    assert condense_parser_message(nested) == "--model.pipeline.median_size: must be > 0, got 0"
    unknown = """Parser key "data":
  Does not validate against any of the Union subtypes
  Errors:
    - Problem with given class_path 'stereo_lightning.data.StereoPairDataModule':
        Option 'maxdisp' is not accepted
    - Expected a <class 'NoneType'>"""
    assert condense_parser_message(unknown) == (
        "--data: Option 'maxdisp' is not accepted by stereo_lightning.data.StereoPairDataModule")
    assert condense_parser_message("unrecognized arguments: --foo") == "unrecognized arguments: --foo"


@pytest.mark.parametrize(("option", "value", "message"), [
    ("--data.num_workers", "-1", "--data.num_workers: must be >= 0, got -1"),
    ("--data.max_disp", "abc", "--data.max_disp: expected a PositiveInt, got 'abc'"),
    ("--data.crop_bottom", "0", "--data.crop_bottom: must be > 0, got 0"),
    ("--model.pipeline.cbca_arm_length", "-2", "--model.pipeline.cbca_arm_length: must be >= 0, got -2"),
])
def test_option_values_are_checked_by_the_parser(manifest: Path, tmp_path: Path, option: str, value: str,
                                                 message: str) -> None:
    config = write_config(tmp_path / "tiny.yaml")
    with pytest.raises(UsageError) as info:
        main(["predict", "--config", str(config), "--data.manifest", str(manifest), option, value])
    assert str(info.value) == f"{message} (see `stereo-lightning predict --help`)"


def test_patch_batch_size_is_checked_and_saved_as_a_plain_int(tmp_path: Path) -> None:
    from stereo_lightning.data.datamodules.patch import PatchDataModule

    config = tmp_path / "fit.yaml"
    config.write_text(yaml.safe_dump({
        "trainer": {"accelerator": "cpu", "logger": False},
        "model": {"class_path": "stereo_lightning.tasks.PipelineTask",
                  "init_args": {"network": {"class_path": "stereo_lightning.models.MCCNNFast",
                                            "init_args": {"in_channels": 1, "num_layers": 2, "num_features": 8}}}},
        "data": {"class_path": "stereo_lightning.data.SyntheticPatchDataModule", "init_args": {}},
    }))
    with pytest.raises(UsageError, match=r"--data.batch_size: must be > 0, got -3"):
        main(["fit", "--config", str(config), "--data.batch_size", "-3"])
    cli = StereoLightningCLI(args=["--config", str(config), "--data.batch_size", "5", "--model.num_logged_images", "3",
                                   "--model.pipeline", "stereo_lightning.postprocess.StereoPipeline",
                                   "--model.pipeline.median_size", "3"], run=False)
    assert isinstance(cli.datamodule, PatchDataModule)
    for hparams in (cli.datamodule.hparams, cli.datamodule.hparams_initial):  # checkpointed, logged
        assert type(hparams["batch_size"]) is int
    for hparams in (cli.model.hparams, cli.model.hparams_initial):
        assert type(hparams["num_logged_images"]) is int
        pipeline = hparams.get("pipeline")
        if isinstance(pipeline, dict):
            assert type(pipeline["init_args"]["median_size"]) is int
    assert plain_value({"a": [cli.datamodule.hparams["batch_size"]], "b": True}) == {"a": [5], "b": True}


# ------------------------------------------------------------------------------ one pair from the command line
def test_a_source_on_the_command_line_replaces_the_configs(manifest: Path, tmp_path: Path) -> None:
    assert options_replaced_by({"left", "right", "max_disp"}) == ["folder", "manifest", "include", "exclude",
                                                                   "dataset", "root", "subset"]
    assert options_replaced_by({"manifest", "include"}) == ["left", "right", "folder", "dataset", "root", "subset"]
    assert options_replaced_by({"max_disp"}) == [] and options_replaced_by({"left", "folder"}) == []
    config = write_config(tmp_path / "tiny.yaml")
    spec = yaml.safe_load(config.read_text())
    spec["data"]["init_args"].update(manifest=str(manifest), include="kit_a")
    config.write_text(yaml.safe_dump(spec))
    left, right = manifest.parent / "files" / "a_left.png", manifest.parent / "files" / "a_right.png"
    cli = StereoLightningCLI(args=["--config", str(config), "--data.left", str(left), "--data.right", str(right),
                                   "--data.max_disp", "8"], run=False)
    assert cli.datamodule.source == "left/right" and cli.datamodule.manifest is None
    assert cli.datamodule.include is None
    cli = StereoLightningCLI(args=["--config", str(config)], run=False)  # the config's source otherwise
    assert cli.datamodule.source == "manifest" and cli.datamodule.include == "kit_a"


def test_the_documented_single_pair_form(manifest: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("mc_cnn", reason="the pretrained weights come from `pip install --no-deps mccnn==1.4.1`")
    monkeypatch.chdir(tmp_path)
    files = manifest.parent / "files"
    out = tmp_path / "out"
    main(["predict", "--config", str(ROOT / "configs" / "mb_mccnn_fast.yaml"), "--data.left",
          str(files / "a_left.png"), "--data.right", str(files / "a_right.png"), "--data.max_disp", "8",
          "--output_dir", str(out), "--trainer.logger", "false", "--trainer.callbacks", "[]",
          "--trainer.enable_progress_bar", "false"])
    assert read_pfm(out / "a_left.pfm").shape == fixtures.FIXTURE_SHAPE


def test_predict_without_a_config(manifest: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # the default's weights (sl_fast_mb) ship in the package: no mccnn needed
    files = manifest.parent / "files"
    args = ["predict", "--data.left", str(files / "a_left.png"), "--data.right", str(files / "a_right.png"),
            "--output_dir", str(tmp_path / "out"), "--trainer.enable_progress_bar", "false"]
    with pytest.raises(InputError, match=r"max_disp of pair 'a_left' .*--data\.max_disp"):
        main(args)
    result = run_cli([*args, "--data.max_disp", "8"], tmp_path)
    assert result.returncode == 0, result.stderr
    assert read_pfm(tmp_path / "out" / "a_left.pfm").shape == fixtures.FIXTURE_SHAPE
    assert not (tmp_path / "config.yaml").exists()


def test_predict_without_a_config_needs_no_mccnn_package(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib.util
    import json

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "mc_cnn" else real(name, *a))
    argv = with_predict_defaults(["predict", "--data.left", "l.png", "--data.right", "r.png"])
    assert argv[:2] == ["predict", "--config"] and argv[3:] == ["--data.left", "l.png", "--data.right", "r.png"]
    assert json.loads(argv[2])["model"]["init_args"]["pretrained"] == "sl_fast_mb"  # shipped in the package
    assert with_predict_defaults(["predict", "--config", "c.yaml"]) == ["predict", "--config", "c.yaml"]
    assert with_predict_defaults(["test", "--data.left", "l.png"]) == ["test", "--data.left", "l.png"]


# ------------------------------------------------------------------ bad input of the Lightning verbs: one line, exit 2
def test_a_missing_or_folder_config_is_named() -> None:
    message = condense_parser_message("Parser key \"config\": File does not exist: '/x/nonexist.yaml'")
    assert message == "--config: /x/nonexist.yaml: file not found"
    message = condense_parser_message("Parser key \"config\": Path is not a file: '/x/configs'")
    assert message == "--config: /x/configs: not a file (a folder?)"


@pytest.mark.parametrize("verb", ["predict", "fit", "test"])
def test_predict_config_that_does_not_exist(verb: str, tmp_path: Path) -> None:
    missing = tmp_path / "nonexist.yaml"
    with pytest.raises(UsageError) as info:
        main([verb, "--config", str(missing)])
    assert str(info.value) == f"--config: {missing}: file not found (see `stereo-lightning {verb} --help`)"


def fit_args(tmp_path: Path) -> list[str]:
    from tests.tasks.test_last_checkpoint import GDN, QUIET

    return ["fit", *GDN, *QUIET, "--trainer.max_steps=2", f"--trainer.default_root_dir={tmp_path}"]


@pytest.mark.parametrize(("extra", "message"), [
    (["--ckpt_path", "missing.ckpt"], "--ckpt_path missing.ckpt: file not found"),
    (["--ckpt_path", "."], "--ckpt_path .: a folder, not a checkpoint file"),
    (["--trainer.max_time", "abc"], "--trainer: `Timer(duration='abc')` is not a valid duration"),
    (["--trainer.devices", "0"], "--trainer: `Trainer(devices='0')` value is not a valid input"),
    (["--trainer.val_check_interval", "1000"], "--trainer: `val_check_interval` (1000) must be less than or equal"),
])
def test_lightnings_refusals_of_a_bad_value_are_input_errors(extra: list[str], message: str, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError) as info:
        main([*fit_args(tmp_path), *extra])
    assert str(info.value).startswith(message)


def test_a_missing_checkpoint_is_refused_before_the_data_is_built(manifest: Path, tmp_path: Path) -> None:
    config = write_config(tmp_path / "tiny.yaml")
    result = run_cli(["predict", "--config", str(config), "--data.manifest", str(manifest), "--ckpt_path",
                      "missing.ckpt", "--output_dir", str(tmp_path / "out")], tmp_path)
    assert result.returncode == 2
    assert result.stderr.splitlines() == ["stereo-lightning: error: --ckpt_path missing.ckpt: file not found"]
    assert not (tmp_path / "out").exists()
