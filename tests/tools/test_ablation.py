"""experiments/ablation.py and configs/ablation: every row's configs run, the jobs, the report and its verdicts."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
import torch

from stereo_lightning.cli import main
from tests.data import fixtures

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs" / "ablation"


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("ablation_script", ROOT / "experiments" / "ablation.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their annotations through sys.modules
    spec.loader.exec_module(module)
    return module


ablation = _load()
MATCHING_ROWS = [row for row in ablation.ROWS if row.config]


def _manifest_args(tmp_path: Path) -> list[str]:
    manifest = tmp_path / "manifest" / "scenes.json"
    if not manifest.is_file():  # one fixture tree per test
        manifest = fixtures.make_manifest(tmp_path / "manifest")
    return [f"--data.root={manifest}", '--data.train_ids=["pfm_b", "png8_c", "npz_d"]', '--data.val_ids=["kit_a"]',
            "--data.num_workers=0", "--trainer.accelerator=cpu", "--trainer.enable_progress_bar=false"]


def test_every_row_has_its_config_and_a_scoring_config() -> None:
    files = {path.stem for path in CONFIGS.glob("*.yaml")}
    for row in MATCHING_ROWS:
        assert row.config in files, row.name
        assert row.test in ("test_fast", "test_acrt"), row.name
        assert (row.test == "test_acrt") == (row.table != "fast"), row.name  # decision networks: accurate chain
    assert {"base", "gdn", "test_fast", "test_acrt"} <= files
    assert len({row.name for row in ablation.ROWS}) == len(ablation.ROWS)


@pytest.mark.parametrize("row", MATCHING_ROWS, ids=[row.name for row in MATCHING_ROWS])
def test_row_config_trains(row: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    cli = main(["fit", "--config", str(CONFIGS / "base.yaml"), "--config", str(CONFIGS / f"{row.config}.yaml"),
                "--trainer.fast_dev_run=true", *_manifest_args(tmp_path)])
    assert cli.trainer.state.finished
    assert cli.model.hparams["weight_init"] == ("he" if row.name.endswith("_he") else "torch7")
    assert type(cli.model.optimizers().optimizer).__name__ == "Adam"  # the same optimizer for every row


def _fit_row(tmp_path: Path, configs: list[str], version: str, *extra: str) -> Path:
    """``fit`` the ablation configs for a few steps on the fixture manifest; returns the ``last.ckpt``."""
    args = ["fit"]
    for config in configs:
        args += ["--config", str(CONFIGS / f"{config}.yaml")]
    cli = main([*args, *_manifest_args(tmp_path), f"--trainer.logger.init_args.save_dir={tmp_path / 'logs'}",
                f"--trainer.logger.init_args.version={version}", *extra])
    path = Path(cli.trainer.logger.log_dir) / "checkpoints" / "last.ckpt"
    assert path.is_file()
    return path


def test_gdn_rows_chain_trains_and_scores(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """fit a matching row, fit the GDN on its cost patches, score WTA / GDN / GDN + CR: the job's commands."""
    monkeypatch.chdir(tmp_path)
    logs = [f"--trainer.logger.init_args.save_dir={tmp_path / 'logs'}"]
    matching = _fit_row(tmp_path, ["base", "resmatch_fast"], "m", "--trainer.max_steps=2")
    assert matching == tmp_path / "logs" / "ablation" / "m" / "checkpoints" / "last.ckpt"
    gdn = _fit_row(tmp_path, ["gdn"], "g", f"--data.matching={matching}", "--trainer.max_steps=2",
                   f"--data.cache_dir={tmp_path / 'cost'}")
    assert gdn == tmp_path / "logs" / "ablation_gdn" / "g" / "checkpoints" / "last.ckpt"
    manifest = tmp_path / "manifest" / "scenes.json"
    results = {}
    for name, extra in {"wta": [], "gdn": [f"--model.gdn_checkpoint={gdn}",
                                           "--model.pipeline.init_args.tau_confidence=2.0"],
                        "gdn_cr": [f"--model.gdn_checkpoint={gdn}"]}.items():
        out = tmp_path / f"{name}.json"
        main(["test", "--config", str(CONFIGS / "test_fast.yaml"), f"--model.checkpoint={matching}",
              f"--data.manifest={manifest}", "--data.include=^(kit_a|pfm_b)$", f"--model.results_file={out}",
              "--trainer.enable_progress_bar=false", *logs, *extra])
        results[name] = json.loads(out.read_text())
        assert [r["id"] for r in results[name]] == ["kit_a", "pfm_b"]
    assert results["wta"] != results["gdn"]  # the GDN replaced winner-takes-all


def test_accurate_scoring_halves_the_pairs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    logs = [f"--trainer.logger.init_args.save_dir={tmp_path / 'logs'}"]
    checkpoint = _fit_row(tmp_path, ["base", "mccnn_acrt_he"], "a", "--trainer.max_steps=1")
    out = tmp_path / "acrt.json"
    main(["test", "--config", str(CONFIGS / "test_acrt.yaml"), f"--model.checkpoint={checkpoint}",
          f"--data.manifest={tmp_path / 'manifest' / 'scenes.json'}", "--data.include=^kit_a$",
          f"--model.results_file={out}", "--trainer.enable_progress_bar=false", *logs])
    (row,) = json.loads(out.read_text())
    assert (row["height"], row["width"]) == fixtures.FIXTURE_SHAPE  # scored on the full-size ground truth
    assert row["max_disp"] == fixtures.FIXTURE_MAX_DISP // 2  # the range the network searched, halved


def test_plan_orders_the_gdn_after_its_matching_network_and_passes_the_budgets(tmp_path: Path) -> None:
    names = [row.name for row in ablation.ROWS]
    jobs = ablation.plan(tmp_path, names, [1, 2], steps=5, gdn_steps=7)
    keys = [job.key for job in jobs]
    matching_rows = [row.name for row in MATCHING_ROWS]
    assert len(jobs) == 2 * (len(matching_rows) + 1)
    for seed in (1, 2):
        gdn = jobs[keys.index(f"gdn_seed{seed}")]
        assert gdn.after == [f"resmatch_fast_seed{seed}"]
        assert keys.index(f"resmatch_fast_seed{seed}") < keys.index(f"gdn_seed{seed}")
        assert [p.name for p in gdn.outputs] == [f"gdn_wta_seed{seed}.json", f"gdn_seed{seed}.json",
                                                 f"gdn_cr_seed{seed}.json"]
        assert "--trainer.max_steps=7" in gdn.commands[0]
        assert any("tau_confidence=2.0" in arg for arg in gdn.commands[2])
        assert not any("gdn_checkpoint" in arg for arg in gdn.commands[1])  # WTA: no GDN
        fit, test = jobs[keys.index(f"mccnn_acrt_seed{seed}")].commands
        assert "--trainer.max_steps=5" in fit and "--seed_everything" in fit and str(seed) in fit
        assert str(CONFIGS.relative_to(ROOT) / "test_acrt.yaml") in test
    assert ablation.plan(tmp_path, ["gdn"], [3], None, None)[0].after == ["resmatch_fast_seed3"]


def _fake_job(tmp_path: Path, key: str, code: int = 0, after: list[str] | None = None) -> Any:
    out = tmp_path / "results" / f"{key}.json"
    write = f"import pathlib, sys; pathlib.Path({str(out)!r}).write_text('[]'); sys.exit({code})"
    return ablation.Job(key, [[sys.executable, "-c", write]], [out], after or [])


def test_run_skips_done_jobs_waits_for_dependencies_and_reports_failures(tmp_path: Path,
                                                                           capsys: pytest.CaptureFixture[str]) -> None:
    first, second = _fake_job(tmp_path, "a"), _fake_job(tmp_path, "b", after=["a"])
    ablation.run(tmp_path, [first, second], parallel=2)
    assert first.done() and second.done()
    assert json.loads((tmp_path / "results" / "b.meta.json").read_text())["threads"] >= 1
    ablation.run(tmp_path, [first, second], parallel=1)
    assert "0 of 2 jobs to run (2 done)" in capsys.readouterr().out
    alone = _fake_job(tmp_path, "e", after=["not_in_this_run"])  # e.g. the GDN rows without their network's row
    ablation.run(tmp_path, [alone], parallel=1)
    assert alone.done()
    broken, child = _fake_job(tmp_path, "c", code=3), _fake_job(tmp_path, "d", after=["c"])
    with pytest.raises(SystemExit, match="2 job"):
        ablation.run(tmp_path, [broken, child], parallel=1)
    printed = capsys.readouterr().out
    assert "exited with 3" in printed and "skip d" in printed
    assert not (tmp_path / "results" / "d.json").exists()


def _write_results(workdir: Path, name: str, seed: int, bad2: list[float]) -> None:
    rows = [{"id": pid, "bad2_all": value, "epe_all": value / 10} for pid, value in zip(ablation.HELD_OUT, bad2,
                                                                                            strict=True)]
    (workdir / "results").mkdir(parents=True, exist_ok=True)
    (workdir / "results" / f"{name}_seed{seed}.json").write_text(json.dumps(rows))


def test_report_means_spreads_and_verdicts(tmp_path: Path) -> None:
    for seed, offset in ((1, 0.0), (2, 2.0)):
        _write_results(tmp_path, "mccnn_fast", seed, [10.0 + offset] * 5)  # per seed 10 / 12: mean 11, std 1.41
        _write_results(tmp_path, "resmatch_fast", seed, [9.0 + 2 * offset, 9, 9, 9, 9])  # 9 / 9.8: beats both
        _write_results(tmp_path, "gdn_wta", seed, [5.0] * 5)
        _write_results(tmp_path, "gdn", seed, [6.0 - offset] * 5)  # 6 / 4: better in one seed only, mean equal
    out = tmp_path / "docs" / "ablation.md"
    text = ablation.report(tmp_path, out)
    assert out.read_text() == text
    assert "| MC-CNN fast | 11.00 ± 1.41 | 10.00 / 12.00 | 1.100 |" in text
    assert "| λ-ResMatch fast | 9.40 ± 0.57 | 9.00 / 9.80 |" in text
    assert "*λ-ResMatch fast beats MC-CNN fast*: **holds** here (9.40 vs 11.00 % mean bad-2; better in 2 of 2" in text
    assert "*the GDN beats winner-takes-all*: **not resolved** here (5.00 vs 5.00" in text
    assert "*the hybrid loss improves λ-ResMatch accurate*: not measured" in text
    assert "| MC-CNN accurate | not run |" in text
    assert "| λ-ResMatch fast | 11.00 | 9.00 | 9.00 | 9.00 | 9.00 |" in text  # per pair, mean over seeds
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["mccnn_fast"]["n"] == 2


def test_report_refuses_results_of_other_pairs(tmp_path: Path) -> None:
    _write_results(tmp_path, "mccnn_fast", 1, [1.0] * 5)
    path = tmp_path / "results" / "mccnn_fast_seed1.json"
    rows = json.loads(path.read_text())
    rows[0]["id"] = "kitti2012_000070"
    path.write_text(json.dumps(rows))
    with pytest.raises(ValueError, match=r"mccnn_fast_seed1\.json: scores pairs"):
        ablation.report(tmp_path, tmp_path / "out.md")


def test_summary_of_one_seed_has_no_spread() -> None:
    summary = ablation.summarize({4: [{"bad2_all": 2.0}, {"bad2_all": 4.0}]})
    assert summary["mean"] == 3.0 and summary["n"] == 1 and torch.isnan(torch.tensor(summary["std"]))
    assert ablation._cell(summary) == "3.00"
