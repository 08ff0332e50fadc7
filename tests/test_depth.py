"""Calibration readers (Middlebury / ETH3D calib.txt, KITTI), depth from disparity, the depth PNG and PLY writers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.io import read_pfm
from stereo_lightning.io._common import decode
from stereo_lightning.io.calib import (
    Calibration,
    find_calibration,
    kitti_cameras,
    read_calibration,
    read_kitti_calibration,
)
from stereo_lightning.io.depth import depth_from_disparity, points_from_disparity, write_depth_png16, write_ply

#: A MiddEval3 calib.txt exactly as the dataset writes it (spaces around values and inside the matrices).
MIDDLEBURY_CALIB = ("cam0=[ 935 0 148 ; 0 935 138 ; 0 0 1 ] \ncam1=[ 935 0 198 ; 0 935 138 ; 0 0 1 ]\n doffs= 50 \n"
                    "baseline= 160\n width= 347 \nheight= 277 \nndisp= 64\n isint= 0\n vmin= 16\n vmax= 58\n"
                    " dyavg= 0\n dymax= 0\n")
#: ETH3D's form: no vmin / vmax, doffs 0.
ETH3D_CALIB = ("cam0=[711.499 0 376.135; 0 711.499 227.447; 0 0 1]\n"
               "cam1=[711.499 0 376.135; 0 711.499 227.447; 0 0 1]\n"
               "doffs=0\nbaseline=59.9432\nwidth=713\nheight=434\nndisp=713\n")
#: A KITTI 2012 per-frame calibration (cameras 0-3) and a KITTI 2015 calib_cam_to_cam excerpt.
KITTI2012_CALIB = (
    "P0: 7.188560e+02 0 6.071928e+02 0 0 7.188560e+02 1.852157e+02 0 0 0 1 0\n"
    "P1: 7.188560e+02 0 6.071928e+02 -3.861448e+02 0 7.188560e+02 1.852157e+02 0 0 0 1 0\n"
    "P2: 7.188560e+02 0 6.071928e+02 4.538225e+01 0 7.188560e+02 1.852157e+02 -1.130887e-01 0 0 1 3.779761e-03\n"
    "P3: 7.188560e+02 0 6.071928e+02 -3.372877e+02 0 7.188560e+02 1.852157e+02 2.369057e+00 0 0 1 4.915215e-03\n")
KITTI2015_CALIB = (
    "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n"
    "S_rect_02: 1.242000e+03 3.750000e+02\n"
    "P_rect_02: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03\n"
    "P_rect_03: 7.215377e+02 0 6.095593e+02 -3.395242e+02 0 7.215377e+02 1.728540e+02 2.199936e+00 0 0 1 "
    "2.729905e-03\n")


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# ------------------------------------------------------------------------------------------------ readers
def test_middlebury_calib_in_the_datasets_format(tmp_path: Path) -> None:
    calib = read_calibration(_write(tmp_path / "calib.txt", MIDDLEBURY_CALIB))
    assert (calib.focal, calib.baseline, calib.doffs, calib.cx, calib.cy, calib.fy) == (935.0, 0.16, 50.0, 148.0,
                                                                                          138.0, 935.0)
    assert calib.source.endswith("calib.txt")


def test_the_real_middlebury_2014_calib_matches_the_fixture(realdata: Path, tmp_path: Path) -> None:
    path = realdata / "homay0118_ddl" / "MiddEval3" / "trainingQ" / "ArtL" / "calib.txt"
    assert read_calibration(path).focal == read_calibration(_write(tmp_path / "calib.txt", MIDDLEBURY_CALIB)).focal
    assert (read_calibration(path).baseline, read_calibration(path).doffs) == (0.16, 50.0)


def test_eth3d_calib_has_no_offset(tmp_path: Path) -> None:
    calib = read_calibration(_write(tmp_path / "calib.txt", ETH3D_CALIB))
    assert calib.doffs == 0.0 and calib.baseline == pytest.approx(0.0599432) and calib.focal == 711.499


@pytest.mark.parametrize(("text", "cameras", "focal", "cx"), [
    (KITTI2012_CALIB, (2, 3), 718.856, 607.1928),
    (KITTI2012_CALIB, (0, 1), 718.856, 607.1928),
    (KITTI2015_CALIB, (2, 3), 721.5377, 609.5593),
])
def test_kitti_calibration_files(tmp_path: Path, text: str, cameras: tuple[int, int], focal: float,
                                 cx: float) -> None:
    path = _write(tmp_path / "calib.txt", text)
    calib = read_kitti_calibration(path, cameras)
    matrices = {line.split(":")[0]: [float(v) for v in line.split(":")[1].split()] for line in text.splitlines()
                if line.startswith("P")}
    keys = [k for k in matrices if k.endswith(str(cameras[0]))], [k for k in matrices if k.endswith(str(cameras[1]))]
    left, right = matrices[keys[0][0]], matrices[keys[1][0]]
    assert calib.focal == focal and calib.cx == cx and calib.doffs == 0.0
    assert calib.baseline == pytest.approx((left[3] - right[3]) / focal)
    assert 0.5 < calib.baseline < 0.6  # KITTI's rig: 0.54 m
    assert read_calibration(path, cameras) == calib


def test_the_real_kitti_calibration(realdata: Path) -> None:
    image = realdata / "rob501_todavis" / "stereo" / "kitti" / "colored_0" / "000070_10.png"
    path = find_calibration(image)
    assert path is not None and path.name == "000070.txt"
    calib = read_calibration(path, kitti_cameras(image))
    assert calib.focal == pytest.approx(718.856) and calib.baseline == pytest.approx(0.5327, abs=1e-3)


def test_find_calibration_in_the_dataset_layouts(tmp_path: Path) -> None:
    mb = _write(tmp_path / "mb" / "Art" / "calib.txt", MIDDLEBURY_CALIB)
    assert find_calibration(tmp_path / "mb" / "Art" / "im0.png") == mb
    k12 = _write(tmp_path / "k12" / "calib" / "000003.txt", KITTI2012_CALIB)
    assert find_calibration(tmp_path / "k12" / "colored_0" / "000003_10.png") == k12
    k15 = _write(tmp_path / "k15" / "calib_cam_to_cam" / "000004.txt", KITTI2015_CALIB)
    assert find_calibration(tmp_path / "k15" / "image_2" / "000004_10.png") == k15
    assert find_calibration(tmp_path / "elsewhere" / "left.png") is None
    assert kitti_cameras(tmp_path / "image_0" / "a.png") == (0, 1)
    assert kitti_cameras(tmp_path / "image_2" / "a.png") == (2, 3)


def test_bad_calibration_files_are_input_errors(tmp_path: Path) -> None:
    with pytest.raises(MissingFileError):
        read_calibration(tmp_path / "none.txt")
    with pytest.raises(InputError, match=r"needs \['cam0'\]|lacks required key"):
        read_calibration(_write(tmp_path / "a.txt", "baseline=10\nndisp=4\n"))
    with pytest.raises(InputError, match=r"neither|not a Middlebury"):
        read_calibration(_write(tmp_path / "b.txt", "hello world\n"))
    with pytest.raises(InputError, match=r"no projection matrix of camera 3"):
        read_calibration(_write(tmp_path / "c.txt", KITTI2012_CALIB.split("P3")[0]))
    with pytest.raises(InputError, match=r"'P2' must have 12 numbers, got 3"):
        read_calibration(_write(tmp_path / "d.txt", "P2: 1 2 3\n"))
    with pytest.raises(InputError, match=r"focal must be a positive number"):
        Calibration(focal=0.0, baseline=1.0)
    with pytest.raises(InputError, match=r"baseline must be a positive number"):
        Calibration(focal=10.0, baseline=float("nan"))


# ------------------------------------------------------------------------------------------------ depth and points
def test_depth_follows_the_middlebury_formula(tmp_path: Path) -> None:
    calib = read_calibration(_write(tmp_path / "calib.txt", MIDDLEBURY_CALIB))
    rng = np.random.default_rng(0)
    disp = rng.uniform(0, 64, (20, 30)).astype(np.float32)
    disp[0, :5] = [np.nan, np.inf, -1.0, 0.0, 63.5]
    depth = depth_from_disparity(disp, calib)
    # Middlebury: Z = baseline * f / (d + doffs), in the unit of the baseline (mm)
    expected_mm = 160.0 * 935.0 / (disp.astype(np.float64) + 50.0)
    finite = np.isfinite(disp) & (disp >= 0)
    assert np.allclose(depth[finite] * 1000.0, expected_mm[finite], rtol=1e-6)
    assert np.isinf(depth[~finite]).all() and depth.dtype == np.float32
    assert depth[0, 3] == pytest.approx(160.0 * 935.0 / 50.0 / 1000.0)  # d = 0 still has a depth with doffs > 0
    no_offset = Calibration(focal=935.0, baseline=0.16)
    assert np.isinf(depth_from_disparity(np.zeros((1, 1)), no_offset)).all()  # d + doffs = 0: no depth


def test_points_project_through_the_principal_point() -> None:
    calib = Calibration(focal=100.0, baseline=0.5, cx=2.0, cy=1.0, fy=50.0)
    disp = np.full((3, 5), 10.0, np.float32)
    disp[2, 4] = np.nan
    colors = np.arange(3 * 5 * 3, dtype=np.uint8).reshape(3, 5, 3)
    points, rgb = points_from_disparity(disp, calib, colors)
    assert points.shape == (14, 3) and rgb is not None and rgb.shape == (14, 3)
    z = 0.5 * 100.0 / 10.0
    assert np.allclose(points[:, 2], z)
    rows, cols = np.nonzero(np.isfinite(disp))
    assert np.allclose(points[:, 0], (cols - 2.0) * z / 100.0) and np.allclose(points[:, 1], (rows - 1.0) * z / 50.0)
    assert np.array_equal(rgb, colors[rows, cols])
    gray_points, gray = points_from_disparity(disp, calib, np.full((3, 5), 0.5, np.float32))
    assert gray is not None and (gray == 128).all() and len(gray_points) == 14
    far, _ = points_from_disparity(disp, calib, max_depth=4.0)
    assert len(far) == 0
    with pytest.raises(InputError, match=r"colors must be"):
        points_from_disparity(disp, calib, np.zeros((2, 5, 3), np.uint8))


def test_depth_png16_is_in_millimetres(tmp_path: Path) -> None:
    depth = np.array([[1.2344, np.inf, 0.0], [70.0, 0.0004, 2.0]], np.float32)
    path = write_depth_png16(tmp_path / "depth.png", depth)
    raw = decode(path)
    assert raw.dtype == np.uint16
    assert raw.tolist() == [[1234, 0, 0], [65535, 1, 2000]]  # rounded mm; none = 0; clipped; > 0 stays > 0


def test_ply_is_binary_and_holds_the_points(tmp_path: Path) -> None:
    plyfile = pytest.importorskip("plyfile", reason="PLY point clouds need plyfile (the [depth] extra)")
    points = np.array([[0.0, 1.0, 2.0], [3.0, -4.0, 5.5]], np.float32)
    colors = np.array([[255, 0, 10], [1, 2, 3]], np.uint8)
    path = write_ply(tmp_path / "cloud.ply", points, colors)
    assert path.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    vertex = plyfile.PlyData.read(str(path))["vertex"]
    assert np.array_equal(np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1), points)
    assert np.array_equal(np.stack([vertex["red"], vertex["green"], vertex["blue"]], axis=1), colors)
    write_ply(tmp_path / "plain.ply", points)
    assert [p.name for p in plyfile.PlyData.read(str(tmp_path / "plain.ply"))["vertex"].properties] == ["x", "y", "z"]
    with pytest.raises(InputError, match=r"points must be \(N, 3\)"):
        write_ply(tmp_path / "bad.ply", np.zeros((2, 2)))
    assert not list(tmp_path.glob(".*"))


def test_ply_without_plyfile_names_the_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins

    real_import = builtins.__import__

    def no_plyfile(name: str, *args: object, **kwargs: object) -> object:
        if name == "plyfile":
            raise ModuleNotFoundError("No module named 'plyfile'", name="plyfile")
        return real_import(name, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(builtins, "__import__", no_plyfile)
    with pytest.raises(ModuleNotFoundError, match=r"needs plyfile: pip install plyfile"):
        write_ply(tmp_path / "cloud.ply", np.zeros((1, 3)))


def test_depth_pfm_of_a_pair_round_trips(tmp_path: Path) -> None:
    from stereo_lightning.io import write_pfm

    depth = depth_from_disparity(np.array([[10.0, np.nan]], np.float32), Calibration(focal=100.0, baseline=0.1))
    write_pfm(tmp_path / "d.pfm", depth)
    assert np.array_equal(read_pfm(tmp_path / "d.pfm"), depth)
