"""Every YAML in configs/ runs, stacked as configs/README.md says, on a fixture tree in its dataset's exact layout.

Training configs run ``fit`` with ``fast_dev_run``; prediction configs (a ``PipelineTask`` model) run ``predict`` on
the fixture manifest with ``--output_dir``, exactly as documented in their header. A folder's ``base.yaml`` is a
fragment: it runs under each recipe stacked on it.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest
import yaml

from stereo_lightning.cli import main
from tests.data import fixtures

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
#: The base each folder's ``fit`` recipes are stacked on (configs/README.md); a folder not listed holds complete files.
BASES = {"matching": "matching/base.yaml", "gdn": "gdn/base.yaml", "quickstart": "gdn/base.yaml",
         "ablation": "ablation/base.yaml"}
#: Complete files in a folder with a base: they run alone.
COMPLETE = {"ablation/gdn.yaml", "ablation/test_fast.yaml", "ablation/test_acrt.yaml"}
#: Top-level files that repeat a folder's base, with the values where they deliberately differ from it.
REPEATS_BASE = {
    "kitti15_mcnn.yaml": ("matching/base.yaml", set()),
    "gdn.yaml": ("gdn/base.yaml", set()),
    # dense training with Adam and a budget schedule (docs/gdn.md), logged per step, all pixels at 2 px
    "gdn_realdata.yaml": ("gdn/base.yaml", {
        "model.init_args.optimizer.class_path", "model.init_args.optimizer.init_args.lr",
        "model.init_args.optimizer.init_args.momentum", "model.init_args.optimizer.init_args.nesterov",
        "model.init_args.optimizer.init_args.weight_decay", "model.init_args.lr_scheduler.class_path",
        "model.init_args.lr_scheduler.init_args.gamma", "model.init_args.lr_scheduler.init_args.milestones",
        "model.init_args.val_threshold", "model.init_args.val_mask", "trainer.callbacks", "trainer.log_every_n_steps",
        "trainer.max_epochs"}),
}
FRAGMENTS = sorted(CONFIG_DIR.rglob("base.yaml"))
ALL_CONFIGS = sorted(set(CONFIG_DIR.rglob("*.yaml")) - set(FRAGMENTS))
#: Configs run here end to end; configs/pipeline/ runs in tests/test_predict_cli.py, configs/ablation/ in
#: tests/tools/test_ablation.py (both also print here).
CONFIGS = [c for c in ALL_CONFIGS if c.parent.name not in ("pipeline", "ablation")]

TREES = {
    "kitti2012": fixtures.make_kitti2012_tree,
    "kitti2015": fixtures.make_kitti2015_tree,
    "middeval3": fixtures.make_middeval3_tree,
    "eth3d": fixtures.make_eth3d_tree,
    "manifest": fixtures.make_manifest,
    "middlebury": fixtures.make_middlebury_tree,
}


def relpath(config: Path) -> str:
    """The config's path under configs/ (``matching/mccnn_fast_kitti2015.yaml``)."""
    return config.relative_to(CONFIG_DIR).as_posix()


def stack(config: Path) -> list[Path]:
    """The ``--config`` files that run ``config``, in order: its base first where configs/README.md says so."""
    rel = relpath(config)
    folder = rel.split("/")[0] if "/" in rel else ""
    if folder in BASES and rel not in COMPLETE:
        return [CONFIG_DIR / BASES[folder], config]
    return [config]


def config_args(config: Path) -> list[str]:
    return [arg for path in stack(config) for arg in ("--config", str(path))]


def merge(into: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """Stack two YAML documents as jsonargparse does for these files: dicts merge, ``key+`` appends to a list."""
    out = dict(into)
    for key, value in update.items():
        if key.endswith("+"):
            out[key[:-1]] = [*out.get(key[:-1], []), *value]
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def load(config: Path) -> dict[str, Any]:
    """The YAML of ``config``'s whole stack (what the files say, without the classes' defaults)."""
    spec: dict[str, Any] = {}
    for path in stack(config):
        spec = merge(spec, yaml.safe_load(path.read_text()))
    return spec


def leaves(node: Any, where: str = "") -> dict[str, Any]:
    """Every scalar or list of a YAML document by dotted path (lists are values: a later file replaces them)."""
    if not isinstance(node, dict):
        return {where: node}
    return {k: v for key, value in node.items() for k, v in leaves(value, f"{where}.{key}".lstrip(".")).items()}


def test_every_config_is_listed() -> None:
    assert len(ALL_CONFIGS) >= 40
    names = {relpath(c) for c in ALL_CONFIGS}
    for required in ("kitti15_mcnn.yaml", "gdn.yaml", "gdn_realdata.yaml", "mb_mccnn_fast.yaml", "mb_mccnn_acrt.yaml",
                     "mb_mccnn_fast_gdn.yaml", "quickstart.yaml",  # the README's commands: their paths stay put
                     "matching/resmatch_hybrid_kitti2012.yaml", "matching/resmatch_hybrid_middlebury.yaml",
                     "matching/mccnn_fast_kitti2015.yaml", "matching/mccnn_acrt_kitti2015.yaml",
                     "matching/resmatch_fast_kitti2015.yaml", "matching/mccnn_acrt_kitti2012.yaml",
                     "matching/resmatch_fast_kitti2012.yaml", "matching/resmatch_fast_middlebury.yaml",
                     "matching/resmatch_acrt_kitti2015.yaml", "matching/resmatch_hybrid_middeval3.yaml",
                     "matching/mccnn_fast_realdata_finetune.yaml", "gdn/kitti2012.yaml", "gdn/middlebury.yaml",
                     "quickstart/gdn.yaml", "quickstart/gdn_synthetic.yaml", "pipeline/kitti2015_fast.yaml"):
        assert required in names
    assert {relpath(f) for f in FRAGMENTS} == {"matching/base.yaml", "gdn/base.yaml", "ablation/base.yaml"}


def header_commands(config: Path) -> list[list[str]]:
    """The ``--config`` lists of the ``stereo-lightning <verb>`` commands in a file's header comment."""
    lines = []
    for line in config.read_text().splitlines():
        if not line.startswith("#"):
            break
        lines.append(line[1:].strip())
    text = re.sub(r"\s*\\\s+", " ", "\n".join(lines))  # continuation lines
    return [re.findall(r"--config (\S+)", command)
            for command in re.findall(r"stereo-lightning (?:fit|test|predict)((?: --config \S+)+)", text)]


@pytest.mark.parametrize("config", ALL_CONFIGS, ids=relpath)
def test_header_shows_the_stack(config: Path) -> None:
    """Each file's header gives the command that runs it, with its base first where it has one."""
    if config.parent.name == "ablation" and relpath(config) not in COMPLETE:
        assert "configs/ablation/<row>.yaml" in str(header_commands(CONFIG_DIR / "ablation" / "base.yaml"))
        return
    expected = [f"configs/{relpath(path)}" for path in stack(config)]
    assert expected in header_commands(config), f"{relpath(config)}: document `--config {' --config '.join(expected)}`"


@pytest.mark.parametrize("fragment", FRAGMENTS, ids=relpath)
def test_fragments_hold_only_shared_values(fragment: Path) -> None:
    """A base is no whole config (it has no data), and its recipes repeat none of its values."""
    base = yaml.safe_load(fragment.read_text())
    assert "data" not in base or fragment.parent.name == "ablation"  # the ablation's rows share their data too
    recipes = [c for c in ALL_CONFIGS if stack(c)[0] == fragment and c != fragment]
    assert recipes, f"{relpath(fragment)} is stacked under no config"
    shared = leaves(base)
    for recipe in recipes:
        own = leaves(yaml.safe_load(recipe.read_text()))
        repeated = sorted(k for k, v in own.items() if k in shared and shared[k] == v)
        assert not repeated, f"{relpath(recipe)} repeats {repeated} of {relpath(fragment)}"


@pytest.mark.parametrize("config", sorted(REPEATS_BASE), ids=str)
def test_complete_files_agree_with_their_folder_base(config: str) -> None:
    """A top-level file written out in full keeps its folder base's values except the ones it names as its own."""
    base, own = REPEATS_BASE[config]
    full = leaves(yaml.safe_load((CONFIG_DIR / config).read_text()))
    shared = leaves(yaml.safe_load((CONFIG_DIR / base).read_text()))
    differ = set()
    for key, value in shared.items():
        if key == "trainer.callbacks":  # the base's callbacks come first
            if full.get(key, [])[: len(value)] != value:
                differ.add(key)
        elif key == "trainer.logger.init_args":  # the run's name is each file's
            if {**full.get(key, {}), "name": None} != {**value, "name": None}:
                differ.add(key)
        elif full.get(key) != value:
            differ.add(key)
    assert differ == own


@pytest.mark.parametrize("config", ALL_CONFIGS, ids=relpath)
def test_fit_configs_keep_last_ckpt_at_the_latest_step(config: Path) -> None:
    """Every fit config keeps ``last.ckpt`` with a LastCheckpoint; a monitored ModelCheckpoint keeps only the best.

    Lightning's ``ModelCheckpoint(monitor=..., save_last=True)`` rewrites ``last.ckpt`` only when the monitored value
    improves (docs/failure.md, the checkpoint rule).
    """
    callbacks = load(config).get("trainer", {}).get("callbacks", [])
    paths = [cb["class_path"] for cb in callbacks]
    monitored = [cb for cb in callbacks if cb["class_path"].endswith(".ModelCheckpoint")]
    for cb in monitored:
        assert cb.get("init_args", {}).get("monitor"), f"{relpath(config)}: a ModelCheckpoint without a monitor"
        assert not cb["init_args"].get("save_last"), f"{relpath(config)}: save_last on a monitored ModelCheckpoint"
    if monitored or load(config)["model"]["class_path"].rsplit(".", 1)[-1] in ("MatchingCostTask", "GDNTask"):
        assert paths.count("stereo_lightning.callbacks.LastCheckpoint") == 1, (relpath(config), paths)


@pytest.mark.parametrize("config", CONFIGS, ids=relpath)
def test_config_fast_dev_run(config: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # logs/, data/patches/ go to the temporary folder
    spec = load(config)
    if spec["model"]["class_path"].endswith("PipelineTask"):
        run_predict_config(config, spec, tmp_path)
        return
    args = ["fit", *config_args(config), "--trainer.fast_dev_run=true", "--trainer.accelerator=cpu",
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
    """The YAML that ``fit --config <base> --config <config> --print_config`` prints."""
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", *config_args(config), "--print_config"])
    assert exit_info.value.code in (0, None)
    return yaml.safe_load(capsys.readouterr().out)


def untyped_dicts(printed: dict, key: str) -> list[str]:
    """Where ``key`` is set (not null) in the data / model sections of a printed config (at any depth).

    A generic data module has a ``dataset_options`` escape hatch for datasets without a module of their own; a
    config that leaves it null chooses its dataset by name or class with the dataset's typed defaults.
    """
    found: list[str] = []

    def walk(node: object, where: str) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                if k == key and v is not None:
                    found.append(f"{where}.{k}")
                walk(v, f"{where}.{k}")
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, f"{where}[{i}]")

    walk({k: printed.get(k) for k in ("data", "model")}, "")
    return found


@pytest.mark.parametrize("config", ALL_CONFIGS, ids=relpath)
def test_print_config_shows_no_dataset_options(config: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Datasets are chosen by data module class with typed options: no ``dataset_options`` dict is left."""
    printed = printed_config(config, capsys)
    assert "class_path" in printed["data"] and "init_args" in printed["data"]
    assert untyped_dicts(printed, "dataset_options") == []


@pytest.mark.parametrize("config", ALL_CONFIGS, ids=relpath)
def test_print_config_shows_no_pipeline_options(config: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The pipeline is an injected class: no untyped ``pipeline_options`` dict is left."""
    assert untyped_dicts(printed_config(config, capsys), "pipeline_options") == []


def test_middlebury_configs_share_the_preset() -> None:
    """The Middlebury augmentation is the data module's default, not a block copied into each config."""
    from stereo_lightning.data import MiddEval3PatchDataModule, MiddleburyPatchDataModule, PatchAugmentation

    for name in ("resmatch_hybrid_middlebury.yaml", "mccnn_fast_middlebury.yaml", "mccnn_acrt_middlebury.yaml",
                 "resmatch_fast_middlebury.yaml", "resmatch_hybrid_middeval3.yaml"):
        data = load(CONFIG_DIR / "matching" / name)["data"]
        assert data["class_path"].endswith(("MiddleburyPatchDataModule", "MiddEval3PatchDataModule"))
        assert set(data["init_args"].get("augmentation", {})) <= {"neg_high"}
    assert MiddEval3PatchDataModule(root="x").augmentation == PatchAugmentation.middlebury()
    assert MiddleburyPatchDataModule(root="x").augmentation == PatchAugmentation.middlebury()


def test_middlebury_configs_train_on_every_year_in_colour_for_resmatch() -> None:
    """The paper's Middlebury recipe: 2001-2014 pairs, RGB input for λ-ResMatch; MiddEval3 alone stays available."""
    for name in ("resmatch_hybrid_middlebury.yaml", "mccnn_fast_middlebury.yaml", "mccnn_acrt_middlebury.yaml",
                 "resmatch_fast_middlebury.yaml"):
        spec = load(CONFIG_DIR / "matching" / name)
        assert spec["data"]["class_path"].endswith(".MiddleburyPatchDataModule")
        channels = 3 if "ResMatch" in spec["model"]["init_args"]["network"]["class_path"] else 1
        assert spec["data"]["init_args"]["channels"] == channels
        assert spec["model"]["init_args"]["network"]["init_args"]["in_channels"] == channels
    spec = load(CONFIG_DIR / "matching" / "resmatch_hybrid_middeval3.yaml")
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
    spec = load(CONFIG_DIR / "matching" / name)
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

    if str(spec["model"]["init_args"].get("pretrained") or "").startswith("mccnn_"):  # sl_*: shipped here
        pytest.importorskip("mc_cnn", reason="the pretrained weights come from `pip install --no-deps mccnn==1.4.1`")
    manifest = fixtures.make_manifest(tmp_path / "manifest")
    out = tmp_path / "predictions"
    extra = []
    if "gdn_checkpoint" in spec["model"]["init_args"]:  # a pipeline with a GDN: a tiny random one
        from tests.postprocess.gdn_checkpoint import save_gdn_checkpoint

        gdn = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=fixtures.FIXTURE_MAX_DISP)
        extra = ["--model.gdn_checkpoint", str(gdn)]
    cli = main(["predict", *config_args(config), "--data.manifest", str(manifest), "--output_dir", str(out),
                "--trainer.accelerator=cpu", "--trainer.enable_progress_bar=false", "--trainer.logger=false", *extra])
    assert cli.trainer.state.finished
    ids = cli.datamodule.pairs.ids
    assert ids
    for pair_id in ids:
        assert read_pfm(out / f"{pair_id}.pfm").shape == fixtures.FIXTURE_SHAPE
