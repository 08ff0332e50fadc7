"""Existing outputs of ``predict`` and ``sgbm``: the run record, another run's folder, --overwrite and --resume."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import stereo_lightning.callbacks.writer as writer_module
from stereo_lightning.callbacks.run_record import RUN_RECORD, OutputDirError, plan_run, read_run_record
from stereo_lightning.cli import main
from stereo_lightning.errors import UsageError
from stereo_lightning.tools.sgbm import sgbm
from tests import test_predict_cli

REPO = Path(__file__).resolve().parents[1]
manifest = test_predict_cli.manifest  # the fixtures of the predict tests: a manifest of the fixture scenes
config = test_predict_cli.config  # and the tiny predict configuration, written in the working folder
IDS = ["kit_a", "nogt_e", "npz_d", "pfm_b", "png8_c"]
OTHER_NETWORK = ["--model.network.init_args.num_features", "4"]


def predict(config: Path, manifest: Path, out: Path, *args: str) -> Any:
    return main(["predict", "--config", str(config), "--data.manifest", str(manifest), "--output_dir", str(out),
                 "--seed_everything", "0", *args])


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folder`` with its inode and modification time."""
    return {str(p.relative_to(folder)): (p.stat().st_ino, p.stat().st_mtime_ns) for p in folder.rglob("*")
            if p.is_file()}


def test_the_run_record_describes_the_folder(manifest: Path, config: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    predict(config, manifest, out, "--data.include", "kit_a|pfm_b")
    record = read_run_record(out)
    assert record is not None and record["finished"] is not None and len(record["fingerprint"]) == 64
    assert record["scenes"] == {"kit_a": ["kit_a.pfm", "kit_a.png"], "pfm_b": ["pfm_b.pfm", "pfm_b.png"]}
    assert record["method"]["model"]["init_args"]["network"]["init_args"]["num_features"] == 8
    assert "include" not in record["method"]["data"]["init_args"]  # scene selection: not part of the method
    assert record["config"]["data"]["init_args"]["include"] == "kit_a|pfm_b"
    assert record["version"] and record["started"] <= record["finished"]
    # the same run again, on other scenes: allowed, and the record lists the scenes of both
    predict(config, manifest, out, "--data.include", "npz_d")
    assert sorted(read_run_record(out)["scenes"]) == ["kit_a", "npz_d", "pfm_b"]  # type: ignore[index]
    assert not list(out.glob(".*"))


def test_weights_are_fingerprinted_by_content(manifest: Path, config: Path, tmp_path: Path) -> None:
    import torch

    from stereo_lightning.models import MCCNNFast
    from tests.test_predict_cli import TINY_NETWORK, save_matching_checkpoint

    ckpt = tmp_path / "net.ckpt"
    torch.manual_seed(0)
    save_matching_checkpoint(ckpt, MCCNNFast(**TINY_NETWORK["init_args"]))
    out = tmp_path / "out"
    predict(config, manifest, out, "--data.include", "kit_a", "--model.checkpoint", str(ckpt))
    weights = read_run_record(out)["method"]["weights"]  # type: ignore[index]
    assert list(weights) == ["model.init_args.checkpoint"] and weights["model.init_args.checkpoint"].startswith(
        "net.ckpt sha256:")
    torch.manual_seed(1)
    save_matching_checkpoint(ckpt, MCCNNFast(**TINY_NETWORK["init_args"]))  # same path, new weights
    with pytest.raises(UsageError, match=r"differs in weights\.model\.init_args\.checkpoint"):
        predict(config, manifest, out, "--data.include", "pfm_b", "--model.checkpoint", str(ckpt))
    assert sorted(read_run_record(out)["scenes"]) == ["kit_a"]  # type: ignore[index]


def test_a_results_file_is_not_a_weight(tmp_path: Path) -> None:
    """A file the run writes (``results_file``) changes between runs; it must not make the same method another run."""
    from stereo_lightning.callbacks.run_record import weights_fingerprint

    ckpt, rows = tmp_path / "net.ckpt", tmp_path / "rows.json"
    ckpt.write_bytes(b"weights")
    rows.write_text("[]")
    config = {"init_args": {"checkpoint": str(ckpt), "results_file": str(rows)}}
    first = weights_fingerprint(config)
    rows.write_text('[{"id": "a"}]')  # the first run wrote its rows
    assert weights_fingerprint(config) == first and list(first) == ["model.init_args.checkpoint"]


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO / "src"), "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "stereo_lightning", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300, check=False)


def test_predict_command_refuses_another_runs_folder_before_any_work(manifest: Path, config: Path,
                                                                     tmp_path: Path) -> None:
    out = tmp_path / "out"
    predict(config, manifest, out)
    before = snapshot(out)
    # another network, and a checkpoint that does not exist: the folder is refused before the network is built
    refused = _cli("predict", "--config", str(config), "--data.manifest", str(manifest), "--output_dir", str(out),
                   "--data.include", "kit_a", "--model.checkpoint", str(tmp_path / "missing.ckpt"), *OTHER_NETWORK,
                   cwd=tmp_path)
    assert refused.returncode != 0
    assert f"--output_dir {out} was written by another run: 5 scenes by stereo_lightning.tasks.PipelineTask" in (
        refused.stderr)
    assert "differs in model.init_args.checkpoint, model.init_args.network.init_args.num_features" in refused.stderr
    assert "Use --overwrite" in refused.stderr and "--resume" in refused.stderr
    assert "missing.ckpt" not in refused.stderr.replace(f"--model.checkpoint {tmp_path / 'missing.ckpt'}", "")
    assert snapshot(out) == before
    # prediction files without a record: refused too
    (out / RUN_RECORD).unlink()
    with pytest.raises(UsageError, match=r"holds 10 prediction files \(kit_a\.pfm, kit_a\.png, nogt_e\.pfm, \.\.\.\) "
                                         "but no run.json"):
        predict(config, manifest, out, "--data.include", "kit_a")
    assert snapshot(out) == {k: v for k, v in before.items() if k != RUN_RECORD}


def test_overwrite_replaces_the_old_run_and_its_stale_files(manifest: Path, config: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    predict(config, manifest, out)
    (out / "notes.txt").write_text("mine")
    predict(config, manifest, out, "--data.include", "kit_a", "--overwrite", *OTHER_NETWORK)
    assert sorted(p.name for p in out.iterdir()) == ["kit_a.pfm", "kit_a.png", "notes.txt", RUN_RECORD]
    record = read_run_record(out)
    assert record is not None and list(record["scenes"]) == ["kit_a"]
    assert record["method"]["model"]["init_args"]["network"]["init_args"]["num_features"] == 4
    with pytest.raises(UsageError, match="exclude each other"):
        predict(config, manifest, out, "--overwrite", "true", "--resume")
    with pytest.raises(UsageError, match="--overwrite / --resume are predict options"):
        main(["test", "--config", str(config), "--data.manifest", str(manifest), "--resume"])


def test_resume_skips_the_complete_scenes_of_the_same_run(manifest: Path, config: Path, tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "out"
    real_commit, calls = writer_module.commit_files, []

    def failing_commit(files: Any) -> Any:
        calls.append(files)
        if len(calls) == 3:
            raise OSError("disk full")
        return real_commit(files)

    monkeypatch.setattr(writer_module, "commit_files", failing_commit)
    with pytest.raises(OSError, match="disk full"):
        predict(config, manifest, out)
    monkeypatch.setattr(writer_module, "commit_files", real_commit)
    record = read_run_record(out)
    assert record is not None and record["finished"] is None and sorted(record["scenes"]) == ["kit_a", "pfm_b"]
    done = snapshot(out)
    cli = predict(config, manifest, out, "--resume")
    after = snapshot(out)
    for name in ("kit_a.pfm", "kit_a.png", "pfm_b.pfm", "pfm_b.png"):
        assert after[name] == done[name]  # not written again
    assert sorted(read_run_record(out)["scenes"]) == IDS  # type: ignore[index]
    writer = next(cb for cb in cli.trainer.callbacks if isinstance(cb, writer_module.DisparityWriter))
    assert sorted({p.stem for p in writer.written}) == ["nogt_e", "npz_d", "png8_c"]  # only the missing scenes ran
    # a run with other weights or options is not resumed there
    with pytest.raises(UsageError, match=r"--resume: .* was written by another run"):
        predict(config, manifest, out, "--resume", *OTHER_NETWORK)


def test_plan_run_deletes_only_files_inside_the_folder(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    outside = tmp_path / "keep.pfm"
    outside.write_text("x")
    (out / "a.pfm").write_text("a")
    (out / RUN_RECORD).write_text(json.dumps({"fingerprint": "f" * 64, "scenes": {"a": ["a.pfm", "../keep.pfm"]}}))
    with pytest.raises(OutputDirError, match="was written by another run: 1 scenes"):
        plan_run(out, {"model": 1})
    plan = plan_run(out, {"model": 1}, overwrite=True)
    assert plan.remove == [out / "a.pfm"]
    plan.begin()
    assert outside.exists() and not (out / "a.pfm").exists() and read_run_record(out)["scenes"] == {}  # type: ignore[index]


def test_sgbm_follows_the_same_rule(manifest: Path, tmp_path: Path) -> None:
    out = tmp_path / "sgbm"
    sgbm(manifest=str(manifest), include="kit_a", output_dir=str(out))
    assert sorted(read_run_record(out)["scenes"]) == ["kit_a"]  # type: ignore[index]
    before = snapshot(out)
    with pytest.raises(OutputDirError, match=r"differs in model\.init_args\.block_size"):
        sgbm(manifest=str(manifest), include="kit_a|pfm_b", output_dir=str(out), block_size=7)
    assert snapshot(out) == before
    rows = sgbm(manifest=str(manifest), include="kit_a|pfm_b", output_dir=str(out), resume=True)
    assert [r["id"] for r in rows] == ["pfm_b"] and sorted(read_run_record(out)["scenes"]) == ["kit_a", "pfm_b"]  # type: ignore[index]
    sgbm(manifest=str(manifest), include="pfm_b", output_dir=str(out), block_size=7, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["pfm_b.pfm", "pfm_b.png", RUN_RECORD]
