"""Inputs a method cannot run on are refused before the run starts, in one line naming the file, with exit status 2.

Checkpoint files of the wrong kind (``--model.checkpoint`` / ``--model.gdn_checkpoint``), images smaller than the
pipeline's windows (``predict``, ``test``, ``sgbm``), a Global Disparity Network narrower than a later pair's
``max_disp``, and the run-record refusals of ``sgbm``: nothing is computed or written in the output folder.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stereo_lightning.cli import main
from stereo_lightning.errors import InputError
from stereo_lightning.io import write_image, write_pfm
from stereo_lightning.tools.sgbm import sgbm
from tests import test_predict_cli
from tests.postprocess.gdn_checkpoint import save_gdn_checkpoint

REPO = Path(__file__).resolve().parents[1]
manifest = test_predict_cli.manifest  # the fixtures of the predict tests: a manifest of the fixture scenes
config = test_predict_cli.config  # and the tiny predict configuration, written in the working folder


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO / "src"), "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "stereo_lightning", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300, check=False)


def the_error(done: subprocess.CompletedProcess[str]) -> str:
    """The one error line of a refused command (exit status 2, no trace)."""
    errors = [line for line in done.stderr.splitlines() if line.startswith("stereo-lightning: error:")]
    assert done.returncode == 2 and len(errors) == 1 and "Traceback" not in done.stderr, done.stderr
    return errors[0]


def write_pair(folder: Path, shape: tuple[int, int]) -> tuple[Path, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    left, right = folder / "tiny_left.png", folder / "tiny_right.png"
    write_image(left, np.full((*shape, 3), 90, np.uint8))
    write_image(right, np.full((*shape, 3), 90, np.uint8))
    return left, right


# ------------------------------------------------------------------------------------- checkpoints (item 6)
def test_a_text_file_as_gdn_checkpoint_is_named_in_one_line(manifest: Path, config: Path, tmp_path: Path) -> None:
    text = tmp_path / "gdn.ckpt"
    text.write_text("garbage\n")  # parses as a pickle GET whose argument int() rejects
    out = tmp_path / "out"
    done = run_cli("predict", "--config", str(config), "--data.manifest", str(manifest), "--output_dir", str(out),
                   "--model.gdn_checkpoint", str(text), cwd=tmp_path)
    error = the_error(done)
    assert f"{text} is not a PyTorch checkpoint: it is a text file (starting 'garbage')" in error, error
    assert "expected the checkpoint of a GDNTask" in error and not out.exists()


def test_a_gdn_checkpoint_as_matching_checkpoint_is_named_in_one_line(manifest: Path, config: Path,
                                                                      tmp_path: Path) -> None:
    ckpt = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=10)
    out = tmp_path / "out"
    done = run_cli("predict", "--config", str(config), "--data.manifest", str(manifest), "--output_dir", str(out),
                   "--model.checkpoint", str(ckpt), cwd=tmp_path)
    error = the_error(done)
    assert (f"{ckpt} holds a GDNTask checkpoint (a GlobalDisparityNetwork of num_disp=10), not matching-cost "
            "weights: expected a MatchingCostTask checkpoint") in error, error
    assert "arbitrary code" not in done.stderr and not out.exists()


# --------------------------------------------------------------------------------- small images (item 7)
def test_predict_refuses_an_image_smaller_than_the_pipeline_windows(config: Path, tmp_path: Path) -> None:
    left, right = write_pair(tmp_path / "pair", (1, 1))
    out = tmp_path / "out"
    done = run_cli("predict", "--config", str(config), "--data.left", str(left), "--data.right", str(right),
                   "--data.max_disp", "8", "--output_dir", str(out), cwd=tmp_path)
    error = the_error(done)
    assert (f"PipelineTask: {left} (pair 'tiny_left') is 1x1 (H x W): this pipeline needs images at least 3 pixels "
            "wide, as the 5x5 patch of the matching network (MCCNNFast) leaves 2 border columns") in error
    assert "nothing was run" in error and not out.exists()  # no run.json either


def test_a_refused_predict_leaves_no_log_folder_either(tmp_path: Path) -> None:
    """The pairs are checked before the trainer exists: its TensorBoard logger writes no version folder."""
    pytest.importorskip("mc_cnn")
    left, right = write_pair(tmp_path / "pair", (1, 1))
    config = Path(__file__).resolve().parents[1] / "configs" / "mb_mccnn_fast.yaml"
    done = run_cli("predict", "--config", str(config), "--data.left", str(left), "--data.right", str(right),
                   "--data.max_disp", "8", "--output_dir", str(tmp_path / "out"), cwd=tmp_path)
    assert "nothing was run" in the_error(done)
    assert not (tmp_path / "out").exists() and not (tmp_path / "logs").exists()


def test_test_refuses_a_scene_smaller_than_the_pipeline_windows(config: Path, tmp_path: Path) -> None:
    """The first scene is fine, the second is 2 pixels wide: refused before the first scene is scored."""
    scenes = []
    for name, shape in (("a_fine", (16, 32)), ("b_narrow", (16, 2))):
        left, right = write_pair(tmp_path / name, shape)
        write_pfm(tmp_path / name / "disp.pfm", np.full(shape, 2.0, np.float32))
        scenes.append({"id": name, "left": str(left), "right": str(right), "max_disp": 8,
                       "disp": {"path": str(tmp_path / name / "disp.pfm"), "encoding": "pfm"}})
    manifest = tmp_path / "scenes.json"
    manifest.write_text(json.dumps({"scenes": scenes}))
    narrow = tmp_path / "b_narrow" / "tiny_left.png"
    with pytest.raises(InputError, match=rf"^PipelineTask: {narrow} \(pair 'b_narrow'\) is 16x2 \(H x W\): this "
                                         r"pipeline needs images at least 3 pixels wide, .*; nothing was run$"):
        main(["test", "--config", str(config), "--data.manifest", str(manifest), "--output_dir", str(tmp_path / "s")])
    assert not (tmp_path / "s").exists()


def test_sgbm_refuses_an_image_smaller_than_its_window_and_search(tmp_path: Path) -> None:
    left, right = write_pair(tmp_path / "pair", (1, 1))
    out = tmp_path / "out"
    done = run_cli("sgbm", "--left", str(left), "--right", str(right), "--max_disp", "8", "--output_dir", str(out),
                   cwd=tmp_path)
    error = the_error(done)
    assert error.startswith(f"stereo-lightning: error: sgbm: {left} (pair 'tiny_left') is 1x1 (H x W): OpenCV SGBM "
                            "needs images at least 19 pixels wide here (max_disp 8 searches 16 disparities"), error
    assert "error: error:" not in done.stderr and "OpenCV(" not in done.stderr and not out.exists()


def test_sgbm_disparity_checks_the_size_before_opencv() -> None:
    from stereo_lightning.baselines import sgbm_disparity, sgbm_minimum_size

    assert sgbm_minimum_size(64, 5) == (1, 67) and sgbm_minimum_size(65, 11) == (1, 86)
    image = np.zeros((20, 66, 3), np.uint8)
    with pytest.raises(InputError, match=r"images of 20x66 \(H x W\) are smaller than the 1x67 \(H x W\) OpenCV "
                                         r"StereoSGBM needs for max_disp 64 \(64 disparities\) and block_size 5"):
        sgbm_disparity(image, image, 64)
    for shape in ((1, 67), (20, 86)):  # the minimum itself runs
        assert sgbm_disparity(np.zeros((*shape, 3), np.uint8), np.zeros((*shape, 3), np.uint8), 64,
                              block_size=5 if shape[1] == 67 else 11).shape == shape


# --------------------------------------------------------------------------- a too narrow GDN (item 8)
def test_a_gdn_narrower_than_a_later_pair_is_refused_before_the_first(manifest: Path, config: Path,
                                                                      tmp_path: Path) -> None:
    """The fourth pair (pfm_b) needs 12 disparities, the network scores 10: nothing is computed or written."""
    spec = json.loads(manifest.read_text())
    for scene in spec["scenes"]:
        if scene["id"] == "pfm_b":
            scene["max_disp"] = 12
    wide = manifest.parent / "wide_b.json"
    wide.write_text(json.dumps(spec))
    ckpt = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=10)
    out = tmp_path / "out"
    with pytest.raises(InputError, match=r"^PipelineTask: pair 'pfm_b' has max_disp 12 but the Global Disparity "
                                         r"Network \(.*gdn\.ckpt\) scores num_disp=10: .*; nothing was run$"):
        main(["predict", "--config", str(config), "--data.manifest", str(wide), "--output_dir", str(out),
              "--model.gdn_checkpoint", str(ckpt)])
    assert not out.exists()


# ------------------------------------------------------------------------ sgbm's run-record refusals (item 9)
def test_sgbm_refusals_name_sgbm_and_exit_2(manifest: Path, tmp_path: Path) -> None:
    out = tmp_path / "sgbm"
    sgbm(manifest=str(manifest), include="kit_a", output_dir=str(out))
    done = run_cli("sgbm", "--manifest", str(manifest), "--include", "kit_a", "--output_dir", str(out),
                   "--block_size", "7", "--resume", "true", cwd=tmp_path)
    error = the_error(done)
    assert error.startswith(f"stereo-lightning: error: sgbm: --resume: {out} was written by another run"), error
    assert "predict:" not in error and "OutputDirError" not in error
    with pytest.raises(InputError, match=r"^sgbm: --overwrite and --resume exclude each other$"):
        sgbm(manifest=str(manifest), include="kit_a", output_dir=str(out), overwrite=True, resume=True)
    (out / "run.json").write_text("{")
    with pytest.raises(InputError, match=r"^sgbm: --output_dir .* but a run.json that is not a readable run record"):
        sgbm(manifest=str(manifest), include="kit_a", output_dir=str(out), block_size=7)
