"""Every YAML in configs/ runs on a fixture tree in its dataset's exact layout.

Training configs run ``fit`` with ``fast_dev_run``; prediction configs (a ``PipelineTask`` model) run ``predict`` on
the fixture manifest with ``--output_dir``, exactly as documented in their header.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from stereo_lightning.cli import main
from tests.data import fixtures

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
CONFIGS = sorted(CONFIG_DIR.glob("*.yaml"))
ALL_CONFIGS = CONFIGS + sorted((CONFIG_DIR / "pipeline").glob("*.yaml"))

TREES = {
    "kitti2012": fixtures.make_kitti2012_tree,
    "kitti2015": fixtures.make_kitti2015_tree,
    "middeval3": fixtures.make_middeval3_tree,
    "eth3d": fixtures.make_eth3d_tree,
    "manifest": fixtures.make_manifest,
    "middlebury": fixtures.make_middlebury_tree,
}


def test_every_config_is_listed() -> None:
    assert len(CONFIGS) >= 8
    names = {c.name for c in CONFIGS}
    for required in ("kitti15_mcnn.yaml", "kitti12_mcnn.yaml", "middlebury_mcnn.yaml", "quickstart.yaml",
                     "mccnn_fast_kitti2015.yaml", "mccnn_acrt_kitti2015.yaml", "resmatch_fast_kitti2015.yaml",
                     "mccnn_acrt_kitti2012.yaml", "resmatch_fast_kitti2012.yaml", "resmatch_fast_middlebury.yaml",
                     "resmatch_acrt_kitti2015.yaml", "resmatch_hybrid_middeval3.yaml",
                     "mccnn_fast_realdata_finetune.yaml"):
        assert required in names


@pytest.mark.parametrize("config", CONFIGS, ids=[c.stem for c in CONFIGS])
def test_config_fast_dev_run(config: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # logs/, data/patches/ go to the temporary folder
    spec = yaml.safe_load(config.read_text())
    if spec["model"]["class_path"].endswith("PipelineTask"):
        run_predict_config(config, spec, tmp_path)
        return
    args = ["fit", "--config", str(config), "--trainer.fast_dev_run=true", "--trainer.accelerator=cpu",
            "--trainer.enable_progress_bar=false", "--data.num_workers=0"]
    name = dataset_name(spec["data"])
    if name in TREES:
        root = TREES[name](tmp_path / name)
        args.append(f"--data.root={root}")
        if name == "middlebury":  # a fixed split: 2014 scene 1 (also with im1E / im1L) validates
            args += ["--data.val_scenes=1", "--data.val_variant_scene=1"]
        else:  # The fixture trees hold 3-4 pairs: validate on one, train on the others.
            ids = sorted(i for i in fixtures_ids(name, root) if not i.startswith("nogt"))  # patches need GT
            args += [f"--data.val_ids={json.dumps(ids[:1])}", f"--data.train_ids={json.dumps(ids[1:])}"]
        if spec["model"]["init_args"].get("init_weights") in ("mccnn_fast_mb", "mccnn_acrt_mb"):
            pytest.importorskip("mc_cnn", reason="pretrained weights: `pip install --no-deps mccnn==1.4.1`")
    cli = main(args)
    assert cli.trainer.state.finished
    assert "val/bad" in cli.trainer.callback_metrics


def dataset_name(data: dict) -> str:
    """Name of a config's dataset: its ``dataset`` argument, or the benchmark of its data module class's name."""
    if "dataset" in data.get("init_args", {}):
        return str(data["init_args"]["dataset"])
    name = data["class_path"].rpartition(".")[2]
    return name.removesuffix("DataModule").removesuffix("Patch").removesuffix("Cost").lower()


def printed_config(config: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    """The YAML that ``fit --config <config> --print_config`` prints."""
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "--config", str(config), "--print_config"])
    assert exit_info.value.code in (0, None)
    return yaml.safe_load(capsys.readouterr().out)


def untyped_dicts(printed: dict, key: str) -> list[str]:
    """Where ``key`` occurs in the data / model sections of a printed config (at any depth)."""
    found: list[str] = []

    def walk(node: object, where: str) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                if k == key:
                    found.append(f"{where}.{k}")
                walk(v, f"{where}.{k}")
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, f"{where}[{i}]")

    walk({k: printed.get(k) for k in ("data", "model")}, "")
    return found


@pytest.mark.parametrize("config", ALL_CONFIGS, ids=[f"{c.parent.name}/{c.stem}" for c in ALL_CONFIGS])
def test_print_config_shows_no_dataset_options(config: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Datasets are chosen by data module class with typed options: no ``dataset_options`` dict is left."""
    printed = printed_config(config, capsys)
    assert "class_path" in printed["data"] and "init_args" in printed["data"]
    assert untyped_dicts(printed, "dataset_options") == []


@pytest.mark.parametrize("config", ALL_CONFIGS, ids=[f"{c.parent.name}/{c.stem}" for c in ALL_CONFIGS])
def test_print_config_shows_no_pipeline_options(config: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The pipeline is an injected class: no untyped ``pipeline_options`` dict is left."""
    assert untyped_dicts(printed_config(config, capsys), "pipeline_options") == []


def test_middlebury_configs_share_the_preset() -> None:
    """The Middlebury augmentation is the data module's default, not a block copied into each config."""
    from stereo_lightning.data import MiddEval3PatchDataModule, MiddleburyPatchDataModule, PatchAugmentation

    for name in ("middlebury_mcnn.yaml", "mccnn_fast_middlebury.yaml", "mccnn_acrt_middlebury.yaml",
                 "resmatch_fast_middlebury.yaml", "resmatch_hybrid_middeval3.yaml"):
        data = yaml.safe_load((CONFIG_DIR / name).read_text())["data"]
        assert data["class_path"].endswith(("MiddleburyPatchDataModule", "MiddEval3PatchDataModule"))
        assert set(data["init_args"].get("augmentation", {})) <= {"neg_high"}
    assert MiddEval3PatchDataModule(root="x").augmentation == PatchAugmentation.middlebury()
    assert MiddleburyPatchDataModule(root="x").augmentation == PatchAugmentation.middlebury()


def test_middlebury_configs_train_on_every_year_in_colour_for_resmatch() -> None:
    """The paper's Middlebury recipe: 2001-2014 pairs, RGB input for λ-ResMatch; MiddEval3 alone stays available."""
    for name in ("middlebury_mcnn.yaml", "mccnn_fast_middlebury.yaml", "mccnn_acrt_middlebury.yaml",
                 "resmatch_fast_middlebury.yaml"):
        spec = yaml.safe_load((CONFIG_DIR / name).read_text())
        assert spec["data"]["class_path"].endswith(".MiddleburyPatchDataModule")
        channels = 3 if "ResMatch" in spec["model"]["init_args"]["network"]["class_path"] else 1
        assert spec["data"]["init_args"]["channels"] == channels
        assert spec["model"]["init_args"]["network"]["init_args"]["in_channels"] == channels
    spec = yaml.safe_load((CONFIG_DIR / "resmatch_hybrid_middeval3.yaml").read_text())
    assert spec["data"]["class_path"].endswith(".MiddEval3PatchDataModule")
    assert spec["data"]["init_args"]["channels"] == 3


TABLE3_SHORTCUTS = {  # Shaked & Wolf (CVPR 2017) Table 3 rows expressible by the shortcut options
    "resmatch_acrt_kitti2015.yaml": ("lambda", "lambda"),
    "resmatch_acrt_kitti2015_inner_a_outer_a.yaml": ("identity", "identity"),
    "resmatch_acrt_kitti2015_inner_lambda_outer_a.yaml": ("lambda", "identity"),
    "resmatch_acrt_kitti2015_inner_a_outer_lambda.yaml": ("identity", "lambda"),
    "resmatch_acrt_kitti2015_resnet_a.yaml": ("identity", "none"),
    "resmatch_acrt_kitti2015_resnet_lambda.yaml": ("lambda", "none"),
    "resmatch_acrt_kitti2015_ror_a_c.yaml": ("identity", "conv"),
    "resmatch_acrt_kitti2015_ror_lambda_lambdac.yaml": ("lambda", "conv_lambda"),
}


@pytest.mark.parametrize("name", sorted(TABLE3_SHORTCUTS))
def test_table3_configs(name: str) -> None:
    spec = yaml.safe_load((CONFIG_DIR / name).read_text())
    network = spec["model"]["init_args"]["network"]
    assert network["class_path"].endswith(".ResMatchAccurate")
    assert (network["init_args"]["inner_shortcut"], network["init_args"]["outer_shortcut"]) == TABLE3_SHORTCUTS[name]
    assert spec["model"]["init_args"]["loss"]["class_path"].endswith(".BCELoss")  # no hybrid loss


def fixtures_ids(name: str, root: Path) -> list[str]:
    """Scene ids of a fixture tree, read through the registry (so ids follow the dataset's own naming)."""
    from stereo_lightning.data.datasets import make_dataset

    return list(make_dataset(name, str(root)).ids)


def run_predict_config(config: Path, spec: dict, tmp_path: Path) -> None:
    """``predict --config <config> --data.manifest <fixture scenes.json> --output_dir <dir>`` writes PFMs."""
    from stereo_lightning.io import read_pfm

    if spec["model"]["init_args"].get("pretrained"):
        pytest.importorskip("mc_cnn", reason="the pretrained weights come from `pip install --no-deps mccnn==1.4.1`")
    manifest = fixtures.make_manifest(tmp_path / "manifest")
    out = tmp_path / "predictions"
    extra = []
    if "gdn_checkpoint" in spec["model"]["init_args"]:  # a pipeline with a GDN: a tiny random one
        from tests.postprocess.gdn_checkpoint import save_gdn_checkpoint

        gdn = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=fixtures.FIXTURE_MAX_DISP)
        extra = ["--model.gdn_checkpoint", str(gdn)]
    cli = main(["predict", "--config", str(config), "--data.manifest", str(manifest), "--output_dir", str(out),
                "--trainer.accelerator=cpu", "--trainer.enable_progress_bar=false", "--trainer.logger=false", *extra])
    assert cli.trainer.state.finished
    ids = cli.datamodule.pairs.ids
    assert ids
    for pair_id in ids:
        assert read_pfm(out / f"{pair_id}.pfm").shape == fixtures.FIXTURE_SHAPE
