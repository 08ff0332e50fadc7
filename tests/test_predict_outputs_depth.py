"""``predict``'s extra outputs: depth, point clouds, confidence, left-right classes, semi-dense maps; ``score``'s
density-error curve."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from stereo_lightning.callbacks.run_record import read_run_record
from stereo_lightning.callbacks.writer import LABEL_COLORS, labels_picture, parse_output_format
from stereo_lightning.cli import main
from stereo_lightning.errors import InputError, UsageError
from stereo_lightning.io import read_gray8, read_image, read_kitti_disparity, read_pfm, write_image
from stereo_lightning.io._common import decode
from stereo_lightning.tools.score import score
from tests import test_predict_cli
from tests.data import fixtures
from tests.test_depth import MIDDLEBURY_CALIB

manifest = test_predict_cli.manifest  # the fixture scenes' manifest
config = test_predict_cli.config  # the tiny predict configuration, written in the working folder


def predict(config: Path, source: list[str], out: Path, *args: str) -> Path:
    main(["predict", "--config", str(config), *source, "--output_dir", str(out), *args])
    return out


def _middlebury_folder(root: Path) -> Path:
    """One Middlebury-style scene: im0.png, im1.png and calib.txt in the dataset's exact format."""
    scene = fixtures.fixture_scene(70)
    root.mkdir(parents=True)
    write_image(root / "im0.png", fixtures.quantize8(scene["left"]))
    write_image(root / "im1.png", fixtures.quantize8(scene["right"]))
    (root / "calib.txt").write_text(MIDDLEBURY_CALIB.replace("ndisp= 64", f"ndisp= {fixtures.FIXTURE_MAX_DISP}"))
    return root


def _ply_vertices(path: Path) -> np.ndarray:
    plyfile = pytest.importorskip("plyfile", reason="PLY point clouds need plyfile (the [depth] extra)")
    return plyfile.PlyData.read(str(path))["vertex"].data


# ------------------------------------------------------------------------------------------------ depth and points
def test_depth_and_points_from_the_calib_next_to_the_images(config: Path, tmp_path: Path) -> None:
    pytest.importorskip("plyfile", reason="PLY point clouds need plyfile (the [depth] extra)")
    folder = _middlebury_folder(tmp_path / "Art")
    out = predict(config, ["--data.folder", str(folder)], tmp_path / "out", "--output_format", "pfm,png16,depth,ply")
    names = sorted(p.name for p in out.iterdir())
    assert names == ["Art.pfm", "Art.ply", "Art_depth.pfm", "Art_depth.png", "Art_disp16.png", "run.json"]
    disp = read_pfm(out / "Art.pfm").astype(np.float64)
    finite = np.isfinite(disp)
    expected = 160.0 * 935.0 / (disp + 50.0) / 1000.0  # Middlebury: Z = baseline f / (d + doffs), mm -> m
    depth = read_pfm(out / "Art_depth.pfm")
    assert np.allclose(depth[finite], expected[finite], rtol=1e-6) and np.isinf(depth[~finite]).all()
    millimetres = decode(out / "Art_depth.png")
    assert millimetres.dtype == np.uint16
    assert np.array_equal(millimetres[finite], np.rint(expected[finite] * 1000).astype(np.uint16))
    kitti, valid = read_kitti_disparity(out / "Art_disp16.png")
    assert np.array_equal(valid, finite) and np.abs(kitti[finite] - disp[finite]).max() <= 1 / 256
    vertex = _ply_vertices(out / "Art.ply")
    rows, cols = np.nonzero(finite)
    assert len(vertex) == finite.sum()
    assert np.allclose(vertex["z"], expected[finite], rtol=1e-6)
    assert np.allclose(vertex["x"], (cols - 148.0) * expected[finite] / 935.0, rtol=1e-5, atol=1e-7)
    colours = np.rint(read_image(folder / "im0.png") * 255).astype(np.uint8)[rows, cols]
    assert np.array_equal(np.stack([vertex["red"], vertex["green"], vertex["blue"]], axis=1), colours)
    record = read_run_record(out)
    assert record is not None and record["method"]["writer"]["output_format"] == "pfm,png16,depth,ply"
    assert sorted(record["scenes"]["Art"]) == [n for n in names if n != "run.json"]


def test_a_middlebury_2014_pair_gives_a_ply_on_the_calibration_formula(config: Path, realdata: Path,
                                                                       tmp_path: Path) -> None:
    """mbe3q_artl of ../shared/realdata: its own calib.txt (doffs 50) is found next to im0.png."""
    pytest.importorskip("plyfile", reason="PLY point clouds need plyfile (the [depth] extra)")
    out = predict(config, ["--data.manifest", str(realdata / "scenes.json"), "--data.include", "^mbe3q_artl$"],
                  tmp_path / "out", "--output_format", "pfm,ply")
    disp = read_pfm(out / "mbe3q_artl.pfm").astype(np.float64)
    finite = np.isfinite(disp)
    vertex = _ply_vertices(out / "mbe3q_artl.ply")
    assert len(vertex) == finite.sum() > 0.5 * disp.size
    assert np.allclose(vertex["z"], 160.0 * 935.0 / (disp[finite] + 50.0) / 1000.0, rtol=1e-6)


def test_focal_and_baseline_by_hand(config: Path, manifest: Path, tmp_path: Path) -> None:
    out = predict(config, ["--data.manifest", str(manifest), "--data.include", "kit_a"], tmp_path / "out",
                  "--output_format", "depth", "--focal", "100", "--baseline", "0.5", "--doffs", "1")
    assert sorted(p.name for p in out.iterdir()) == ["kit_a_depth.pfm", "kit_a_depth.png", "run.json"]
    depth = read_pfm(out / "kit_a_depth.pfm")
    finite = np.isfinite(depth)
    assert finite.mean() > 0.5 and (depth[finite] <= 0.5 * 100 / 1 + 1e-4).all()


def test_a_pair_without_calibration_is_refused_before_anything_is_written(config: Path, manifest: Path,
                                                                         tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(InputError, match=r"pair 'kit_a' has no calibration \(no calib\.txt .*a_left\.png\): depth "
                                         r"and point clouds need --calib <file> or --focal"):
        predict(config, ["--data.manifest", str(manifest)], out, "--output_format", "pfm,depth")
    assert not list(out.glob("*.pfm")) and not list(out.glob("*.png"))
    with pytest.raises(InputError, match=r"pair 'kit_a' has no calibration"):  # a focal length alone is not enough
        predict(config, ["--data.manifest", str(manifest)], out, "--output_format", "ply", "--focal", "10")


def test_a_calib_file_for_every_pair(config: Path, manifest: Path, tmp_path: Path) -> None:
    calib = tmp_path / "calib.txt"
    calib.write_text(MIDDLEBURY_CALIB)
    out = predict(config, ["--data.manifest", str(manifest), "--data.include", "kit_a|pfm_b"], tmp_path / "out",
                  "--output_format", "depth", "--calib", str(calib), "--baseline", "0.32")
    disp_files = predict(config, ["--data.manifest", str(manifest), "--data.include", "kit_a"], tmp_path / "disp",
                         "--output_format", "pfm")
    disp = read_pfm(disp_files / "kit_a.pfm").astype(np.float64)
    finite = np.isfinite(disp)
    assert np.allclose(read_pfm(out / "kit_a_depth.pfm")[finite], 0.32 * 935.0 / (disp[finite] + 50.0), rtol=1e-6)
    assert (out / "pfm_b_depth.pfm").is_file()


@pytest.mark.parametrize(("args", "message"), [
    (["--output_format", "pfm,jpeg"], r"--output_format: expected a comma-separated list of pfm, png, png16"),
    (["--confidence_measure", "best"], r"--confidence_measure: expected one of auto, gdn, pkrn, lrd"),
    (["--density", "1.5"], r"--density: the share of pixels to keep must be in \(0, 1\], got 1\.5"),
    (["--focal", "-3", "--output_format", "depth"], r"--focal: must be positive, got -3"),
])
def test_bad_output_options_fail_before_the_network_is_built(config: Path, manifest: Path, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch, args: list[str],
                                                             message: str) -> None:
    import stereo_lightning.tasks.pipeline as pipeline_module

    def no_build(*a: object, **k: object) -> None:
        raise AssertionError("the network was built")

    monkeypatch.setattr(pipeline_module, "build_network", no_build)
    with pytest.raises(InputError, match=message):
        predict(config, ["--data.manifest", str(manifest)], tmp_path / "out", *args)
    assert not (tmp_path / "out").exists()


def test_output_options_are_predicts_only(config: Path, manifest: Path) -> None:
    with pytest.raises(UsageError, match=r"--write_confidence: predict options, not test's"):
        main(["test", "--config", str(config), "--data.manifest", str(manifest), "--write_confidence", "true"])


def test_parse_output_format() -> None:
    assert parse_output_format(" PFM,png16 ,pfm") == ("pfm", "png16")
    assert parse_output_format(["ply"]) == ("ply",)
    assert parse_output_format(None) is None
    with pytest.raises(InputError):
        parse_output_format(",")


# ------------------------------------------------------------------------------------------------ confidence
def test_confidence_and_left_right_classes(config: Path, manifest: Path, tmp_path: Path) -> None:
    out = predict(config, ["--data.manifest", str(manifest), "--data.include", "kit_a"], tmp_path / "out",
                  "--write_confidence", "true")
    names = sorted(p.name for p in out.iterdir())
    assert names == ["kit_a.pfm", "kit_a.png", "kit_a_conf.pfm", "kit_a_conf.png", "kit_a_lr.png", "kit_a_lr8.png",
                     "run.json"]
    disp = read_pfm(out / "kit_a.pfm")
    conf = read_pfm(out / "kit_a_conf.pfm")
    assert conf.shape == disp.shape and np.isfinite(conf[np.isfinite(disp)]).all()
    # PKRN on positively shifted costs: positive; at or above 1 where the final disparity is the volume's minimum
    assert conf[np.isfinite(disp)].min() > 0 and np.unique(conf[np.isfinite(disp)]).size > 5
    codes = read_gray8(out / "kit_a_lr8.png")
    assert set(np.unique(codes)) <= {0, 1, 2} and (codes == 0).any() and (codes != 0).any()
    picture = read_image(out / "kit_a_lr.png")
    assert picture.shape[0] > disp.shape[0] and picture.shape[1] == disp.shape[1]  # the legend below the classes
    colour = np.rint(picture[: disp.shape[0]] * 255).astype(np.uint8)
    for code, (rgb, _) in LABEL_COLORS.items():
        assert (colour[codes == code] == rgb).all()
    gray = decode(out / "kit_a_conf.png")
    assert gray.dtype == np.uint8 and gray.max() == 255
    record = read_run_record(out)
    assert record is not None and record["method"]["writer"]["write_confidence"] is True


def test_the_classes_picture_has_a_legend() -> None:
    codes = np.array([[0, 1], [2, 255]], np.uint8)
    picture = labels_picture(np.tile(codes, (20, 100)))
    assert picture.shape[0] > 40 and (picture[-10:] < 255).any()  # text and boxes in the legend rows
    assert (picture[1, 0] == LABEL_COLORS[2][0]).all() and (picture[1, 1] == 0).all()


def test_a_classic_measure_by_name(config: Path, manifest: Path, tmp_path: Path) -> None:
    """LRD from the command line (every measure against its reference: tests/metrics/test_prediction.py)."""
    out = predict(config, ["--data.manifest", str(manifest), "--data.include", "kit_a"], tmp_path / "out",
                  "--write_confidence", "true", "--confidence_measure", "lrd", "--output_format", "pfm")
    conf = read_pfm(out / "kit_a_conf.pfm")
    finite = np.isfinite(read_pfm(out / "kit_a.pfm"))
    assert np.isfinite(conf[finite]).all() and np.unique(conf[finite]).size > 5


def test_gdn_confidence_without_a_gdn_is_refused(config: Path, manifest: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"pair 'kit_a' has no confidence: the selector gives none"):
        predict(config, ["--data.manifest", str(manifest), "--data.include", "kit_a"], tmp_path / "out",
                "--write_confidence", "true", "--confidence_measure", "gdn")
    assert not list((tmp_path / "out").glob("*.pfm"))


def test_semi_dense_keeps_the_most_confident_pixels(config: Path, manifest: Path, tmp_path: Path) -> None:
    out = predict(config, ["--data.manifest", str(manifest), "--data.include", "kit_a"], tmp_path / "out",
                  "--density", "0.4", "--write_confidence", "true", "--output_format", "pfm")
    disp, semi = read_pfm(out / "kit_a.pfm"), read_pfm(out / "kit_a_semi.pfm")
    conf = read_pfm(out / "kit_a_conf.pfm")
    predicted, kept = np.isfinite(disp), np.isfinite(semi)
    assert kept.sum() == round(0.4 * predicted.sum())
    assert np.array_equal(semi[kept], disp[kept])
    assert conf[kept].min() >= conf[predicted & ~kept].max()
    sixteen, valid = read_kitti_disparity(out / "kit_a_semi_disp16.png")
    assert np.array_equal(valid, kept) and (sixteen[~kept] == 0).all()


# ------------------------------------------------------------------------------------------------ score
def test_score_draws_the_density_error_curve(config: Path, manifest: Path, tmp_path: Path) -> None:
    out = predict(config, ["--data.manifest", str(manifest)], tmp_path / "out", "--write_confidence", "true")
    rows = score(str(out), str(manifest), json_out=str(tmp_path / "rows.json"))
    picture = read_image(out / "density_error.png")
    assert picture.shape == (420, 560, 3) and picture.std() > 0
    assert all(len(row["density_curve"]) == 20 for row in rows)
    from stereo_lightning.data.datasets.manifest import ManifestDataset

    dataset = ManifestDataset(manifest)
    samples = {dataset[i]["id"]: dataset[i] for i in range(len(dataset))}
    for row in rows:  # at 100 % density the curve is the bad-2 rate of the predicted ground-truth pixels
        disp = read_pfm(out / f"{row['id']}.pfm")
        sample = samples[row["id"]]
        target = sample["disp"].numpy().reshape(disp.shape)
        evaluated = sample["valid"].numpy().reshape(disp.shape) & np.isfinite(disp)
        curve = np.asarray(row["density_curve"])
        assert 0.0 <= row["density_auc"] <= 1.0 and np.all(np.isfinite(curve))
        assert curve[-1] == pytest.approx(float((np.abs(disp - target)[evaluated] > 2.0).mean()))
        assert curve.min() <= curve[-1]  # the most confident pixels are not worse than all of them, here
    assert json.loads((tmp_path / "rows.json").read_text())[0]["density_curve"]
    # without confidence maps nothing is drawn
    plain = predict(config, ["--data.manifest", str(manifest)], tmp_path / "plain")
    assert "density_curve" not in score(str(plain), str(manifest))[0]
    assert not (plain / "density_error.png").exists()
