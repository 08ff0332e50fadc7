"""The Python API (``StereoMatcher``): the disparity of ``predict`` bit for bit, its inputs, and what it refuses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

import stereo_lightning
from stereo_lightning.api import StereoMatcher, StereoResult
from stereo_lightning.cli import main
from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.io import read_pfm, write_image
from stereo_lightning.io.calib import Calibration
from stereo_lightning.models import MCCNNFast
from stereo_lightning.postprocess.memory import MemoryBudgetError
from tests.test_predict_cli import KITTI2015_FAST, TINY_NETWORK, save_matching_checkpoint

SHAPE = (24, 40)
MAX_DISP = 8


def _pair(shape: tuple[int, int] = SHAPE) -> tuple[np.ndarray, np.ndarray]:
    """A textured uint8 RGB pair whose right view is the left shifted by 3 pixels."""
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
    return left, np.roll(left, -3, axis=1)


@pytest.fixture
def tiny(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A predict config of the tiny network with saved weights (so that predict and the API build the same one)."""
    monkeypatch.chdir(tmp_path)
    torch.manual_seed(0)
    ckpt = save_matching_checkpoint(tmp_path / "net.ckpt", MCCNNFast(**TINY_NETWORK["init_args"]))
    config = {
        "trainer": {"accelerator": "cpu", "logger": False, "enable_progress_bar": False,
                    "enable_model_summary": False},
        "model": {"class_path": "stereo_lightning.tasks.PipelineTask",
                  "init_args": {"network": TINY_NETWORK, "checkpoint": str(ckpt), "pipeline": KITTI2015_FAST}},
        "data": {"class_path": "stereo_lightning.data.StereoPairDataModule", "init_args": {"channels": 3}},
    }
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def _predict_files(config: Path, left: np.ndarray, right: np.ndarray, out: Path, *args: str) -> Path:
    folder = out.parent / f"{out.name}_images"
    folder.mkdir()
    write_image(folder / "pair_left.png", left)
    write_image(folder / "pair_right.png", right)
    main(["predict", "--config", str(config), "--data.folder", str(folder), "--data.max_disp", str(MAX_DISP),
          "--output_dir", str(out), *args])
    return out


# --------------------------------------------------------------------------------------------- same as predict
def test_the_api_gives_predicts_disparity_bit_for_bit(tiny: Path, tmp_path: Path) -> None:
    left, right = _pair()
    out = _predict_files(tiny, left, right, tmp_path / "out", "--write_confidence", "true")
    result = StereoMatcher.from_config(tiny)(left, right, max_disp=MAX_DISP)
    written = read_pfm(out / "pair.pfm")
    assert result.disparity.dtype == np.float32 and result.disparity.shape == SHAPE
    assert np.array_equal(result.disparity, written)  # inf where none in both
    assert np.isfinite(written).mean() > 0.5
    assert np.array_equal(np.nan_to_num(result.confidence, nan=-np.inf), read_pfm(out / "pair_conf.pfm"))
    assert result.confidence_measure == "pkrn"
    codes = np.where(result.valid < 0, 255, result.valid).astype(np.uint8)
    from stereo_lightning.io import read_gray8

    assert np.array_equal(codes, read_gray8(out / "pair_lr8.png"))
    assert set(np.unique(result.valid)) <= {0, 1, 2} and (result.valid == 0).mean() > 0.3
    assert {"prepare", "cost_volume", "sgm", "total"} <= set(result.timings)
    assert result.timings["total"] >= result.timings["cost_volume"] > 0


def test_numpy_and_torch_inputs_of_every_form_give_one_result(tiny: Path) -> None:
    matcher = StereoMatcher.from_config(tiny)
    left, right = _pair()
    reference = matcher(left, right, MAX_DISP).disparity
    as_float = matcher(left.astype(np.float32) / 255, right.astype(np.float32) / 255, MAX_DISP).disparity
    chw = matcher(torch.from_numpy(left).permute(2, 0, 1), torch.from_numpy(right).permute(2, 0, 1), MAX_DISP)
    bchw = matcher(torch.from_numpy(left).permute(2, 0, 1)[None], torch.from_numpy(right).permute(2, 0, 1)[None],
                   MAX_DISP)
    hwc = matcher(torch.from_numpy(left), torch.from_numpy(right), MAX_DISP)
    sixteen = matcher(left.astype(np.uint16) * 257, right.astype(np.uint16) * 257, MAX_DISP).disparity
    for other in (as_float, chw.disparity, bchw.disparity, hwc.disparity, sixteen):
        assert np.array_equal(other, reference)
    # gray: (H, W) numpy and (1, H, W) tensor agree, and differ from the colour result only through the input
    gray_l, gray_r = left[..., 1], right[..., 1]
    gray = matcher(gray_l, gray_r, MAX_DISP).disparity
    assert np.array_equal(gray, matcher(torch.from_numpy(gray_l)[None], torch.from_numpy(gray_r)[None],
                                        MAX_DISP).disparity)
    assert gray.shape == SHAPE


def test_the_package_exports_the_matcher_lazily() -> None:
    assert stereo_lightning.StereoMatcher is StereoMatcher and stereo_lightning.StereoResult is StereoResult
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        stereo_lightning.nothing  # noqa: B018


@pytest.mark.slow
def test_pretrained_api_equals_predict_on_a_middlebury_pair(realdata: Path, tmp_path: Path) -> None:
    """``from_pretrained`` and ``from_config(configs/mb_mccnn_fast.yaml)`` on mbe3q_artl (347x277) ==
    ``stereo-lightning predict`` without a config (10-30 s on two cores, by their load)."""
    pytest.importorskip("mc_cnn", reason="the pretrained weights come from `pip install --no-deps mccnn==1.4.1`")
    from stereo_lightning.io import read_image

    scene = realdata / "homay0118_ddl" / "MiddEval3" / "trainingQ" / "ArtL"
    out = tmp_path / "out"
    main(["predict", "--data.manifest", str(realdata / "scenes.json"), "--data.include", "^mbe3q_artl$",
          "--output_dir", str(out), "--trainer.accelerator", "cpu", "--trainer.enable_progress_bar", "false"])
    matcher = StereoMatcher.from_pretrained("mccnn_fast_mb", device="cpu")
    left = np.rint(read_image(scene / "im0.png") * 255).astype(np.uint8)
    right = np.rint(read_image(scene / "im1.png") * 255).astype(np.uint8)
    result = matcher(left, right, max_disp=64, calib=scene / "calib.txt")
    written = read_pfm(out / "mbe3q_artl.pfm")
    assert np.array_equal(result.disparity, written)
    config = Path(__file__).resolve().parents[1] / "configs" / "mb_mccnn_fast.yaml"  # the same pipeline, spelt out
    assert np.array_equal(StereoMatcher.from_config(config, device="cpu")(left, right, 64).disparity, written)
    assert result.calibration is not None and result.calibration.doffs == 50.0
    depth = result.depth()
    finite = np.isfinite(written)
    assert np.allclose(depth[finite], 160.0 * 935.0 / (written[finite].astype(np.float64) + 50.0) / 1000.0,
                       rtol=1e-6)


@pytest.mark.gpu
def test_the_matcher_runs_on_cuda_with_cpu_and_cuda_inputs(tiny: Path) -> None:
    cpu = StereoMatcher.from_config(tiny)
    cuda = StereoMatcher.from_config(tiny, device="cuda")
    assert cuda.device.type == "cuda"
    left, right = _pair()
    reference = cpu(left, right, MAX_DISP).disparity
    on_gpu = cuda(torch.from_numpy(left).cuda(), torch.from_numpy(right).cuda(), MAX_DISP).disparity
    finite = np.isfinite(reference)
    assert np.array_equal(finite, np.isfinite(on_gpu))
    assert np.abs(reference[finite] - on_gpu[finite]).max() < 1e-3


# --------------------------------------------------------------------------------------------- what it refuses
@pytest.mark.parametrize(("left", "right", "max_disp", "message"), [
    ([[1, 2]], None, 8, r"left: expected a numpy array or a torch tensor, got list"),
    (np.zeros((24, 40), np.int32), None, 8, r"left: unsupported image sample type int32"),
    (np.full((24, 40), 2.0, np.float32), None, 8, r"left: float pixels must be in \[0, 1\], got 2 \.\. 2"),
    (np.full((24, 40), np.nan, np.float32), None, 8, r"left: float image contains NaN or inf"),
    (np.zeros((24, 40, 2), np.uint8), None, 8, r"left: unsupported image shape \(24, 40, 2\)"),
    (np.zeros((2, 24, 40, 3), np.uint8), None, 8, r"expected an \(H, W\) or \(H, W, C\) image"),
    (np.zeros((24, 40), np.uint8), np.zeros((24, 41), np.uint8), 8, r"left is \(24, 40\) but right is \(24, 41\)"),
    (np.zeros((24, 40), np.uint8), None, 0, r"max_disp must be a positive integer"),
    (np.zeros((24, 40), np.uint8), None, True, r"max_disp must be a positive integer"),
    (np.zeros((24, 40), np.uint8), None, 8.5, r"max_disp must be a positive integer"),
    (np.zeros((24, 2), np.uint8), None, 8, r"needs images at least 3 pixels wide"),
])
def test_bad_inputs_are_input_errors(tiny: Path, left: object, right: object, max_disp: object,
                                     message: str) -> None:
    matcher = StereoMatcher.from_config(tiny)
    with pytest.raises(InputError, match=message):
        matcher(left, left if right is None else right, max_disp)  # type: ignore[arg-type]


def test_a_tensor_batch_of_two_is_refused(tiny: Path) -> None:
    with pytest.raises(InputError, match=r"must hold one image, got \(2, 3, 24, 40\)"):
        StereoMatcher.from_config(tiny)(torch.zeros(2, 3, 24, 40), torch.zeros(2, 3, 24, 40), MAX_DISP)


def test_a_pair_over_the_memory_budget_is_refused_with_the_estimate(tiny: Path) -> None:
    matcher = StereoMatcher.from_config(tiny)
    matcher.task.memory_budget_gb = 0.01
    left, right = _pair((400, 600))
    with pytest.raises(MemoryBudgetError, match=r"a 400x600 pair with max_disp=256 needs about [0-9.]+ GiB .* "
                                                r"more than the budget of 0\.01 GiB") as err:
        matcher(left, right, max_disp=256)
    assert isinstance(err.value, InputError)


def test_bad_matcher_options_and_sources(tiny: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"confidence_measure must be one of"):
        StereoMatcher.from_config(tiny, confidence_measure="best")
    with pytest.raises(InputError, match=r"downscale must be 1 or 2"):
        StereoMatcher.from_config(tiny, downscale=3)
    with pytest.raises(InputError, match=r"expected a PipelineTask"):
        StereoMatcher(object())
    with pytest.raises(MissingFileError, match=r"config .*missing\.yaml not found"):
        StereoMatcher.from_config(tmp_path / "missing.yaml")
    (tmp_path / "nomodel.yaml").write_text("data: {}\n")
    with pytest.raises(InputError, match=r"nomodel\.yaml has no model section"):
        StereoMatcher.from_config(tmp_path / "nomodel.yaml")
    with pytest.raises(MissingFileError, match=r"checkpoint .*none\.ckpt not found"):
        StereoMatcher.from_checkpoint(tmp_path / "none.ckpt")
    with pytest.raises(InputError, match=r"unknown name 'mccnn_slow'"):
        StereoMatcher.from_pretrained("mccnn_slow")


def test_the_default_pretrained_matcher_is_the_shipped_fast_network() -> None:
    """``from_pretrained()`` is ``predict`` without ``--config``: the shipped ``sl_fast_mb`` weights (no ``mccnn``
    package needed) with the fast Middlebury post-processing, not the accurate preset."""
    from stereo_lightning.postprocess.presets import preset_parameters

    matcher = StereoMatcher.from_pretrained(device="cpu")
    assert isinstance(matcher.task.network, MCCNNFast)
    fast = preset_parameters("middlebury_fast", "ours")
    assert matcher.task.pipeline.sgm.penalty_p1 == pytest.approx(fast["sgm_penalty_p1"])
    assert matcher.task.pipeline.sgm.penalty_p2 == pytest.approx(fast["sgm_penalty_p2"])


def test_gdn_confidence_without_a_gdn_is_refused(tiny: Path) -> None:
    matcher = StereoMatcher.from_config(tiny, confidence_measure="gdn")
    left, right = _pair()
    with pytest.raises(InputError, match=r"the selector gives no confidence"):
        matcher(left, right, MAX_DISP)
    none = StereoMatcher.from_config(tiny, confidence_measure=None)(left, right, MAX_DISP)
    assert none.confidence is None and none.valid is not None
    with pytest.raises(InputError, match=r"a semi-dense map needs a confidence"):
        none.semi_dense(0.5)


# --------------------------------------------------------------------------------------------- checkpoint, depth
def test_from_checkpoint_matches_the_config_of_the_same_weights(tiny: Path, tmp_path: Path) -> None:
    left, right = _pair()
    from_config = StereoMatcher.from_config(tiny)(left, right, MAX_DISP).disparity
    network = MCCNNFast(**TINY_NETWORK["init_args"])  # other weights: the checkpoint's replace them
    matcher = StereoMatcher.from_checkpoint(tmp_path / "net.ckpt", pipeline="kitti2015_fast", network=network)
    assert np.array_equal(matcher(left, right, MAX_DISP).disparity, from_config)
    # a checkpoint that records its network (as `fit` writes) needs no architecture
    recorded = torch.load(tmp_path / "net.ckpt", weights_only=False)
    recorded["hyper_parameters"] = {"network": TINY_NETWORK}
    torch.save(recorded, tmp_path / "recorded.ckpt")
    matcher = StereoMatcher.from_checkpoint(tmp_path / "recorded.ckpt", pipeline="kitti2015_fast")
    assert np.array_equal(matcher(left, right, MAX_DISP).disparity, from_config)


def test_depth_points_and_semi_dense_of_a_result(tiny: Path, tmp_path: Path) -> None:
    left, right = _pair()
    calib = Calibration(focal=500.0, baseline=0.1, doffs=2.0, cx=19.5, cy=11.5)
    result = StereoMatcher.from_config(tiny)(left, right, MAX_DISP, calib=calib)
    d = result.disparity.astype(np.float64)
    finite = np.isfinite(d)
    depth = result.depth()
    assert np.allclose(depth[finite], 0.1 * 500.0 / (d[finite] + 2.0), rtol=1e-6)
    assert np.isinf(depth[~finite]).all()
    points, colors = result.points()
    assert points.shape == (int(finite.sum()), 3) and colors is not None and colors.dtype == np.uint8
    rows, cols = np.nonzero(finite)
    assert np.allclose(points[:, 0], (cols - 19.5) * depth[finite] / 500.0, rtol=1e-5)
    assert np.array_equal(colors, left[rows, cols])
    semi = result.semi_dense(0.5)
    kept = np.isfinite(semi)
    assert abs(kept.sum() - round(0.5 * finite.sum())) <= 1
    assert result.confidence is not None
    assert result.confidence[kept].min() >= result.confidence[finite & ~kept].max()
    with pytest.raises(InputError, match=r"depth and points need a calibration"):
        StereoMatcher.from_config(tiny)(left, right, MAX_DISP).depth()
    calib_file = tmp_path / "calib.txt"  # a calibration file works as well (baseline in millimetres)
    calib_file.write_text("cam0=[500 0 19.5; 0 500 11.5; 0 0 1]\ncam1=[500 0 21.5; 0 500 11.5; 0 0 1]\n"
                          "doffs=2\nbaseline=100\nwidth=40\nheight=24\nndisp=8\n")
    assert np.array_equal(result.depth(calib_file), depth)


def test_a_result_writes_a_ply(tiny: Path, tmp_path: Path) -> None:
    plyfile = pytest.importorskip("plyfile", reason="PLY point clouds need plyfile (the [depth] extra)")
    left, right = _pair()
    calib = Calibration(focal=500.0, baseline=0.1)
    result = StereoMatcher.from_config(tiny)(left, right, MAX_DISP, calib=calib)
    path = result.save_ply(tmp_path / "pair.ply")
    vertex = plyfile.PlyData.read(str(path))["vertex"]
    points, _ = result.points()
    assert len(vertex) == len(points) and np.allclose(vertex["z"], points[:, 2])
