"""Writers of tiny dataset trees in the exact on-disk layouts (real file formats), for tests.

Every ``make_*`` function writes ~3 small stereo pairs under ``root`` and returns the path to
pass as the dataset's ``root``. The pixel content comes from :func:`fixture_scene` (procedural
pairs with exact geometry), so tests can compare what a dataset returns with what was written:

* images are stored as 8-bit, i.e. ``rint(x * 255) / 255`` of the scene's views;
* KITTI disparities are ``floor(d * 256) / 256`` on a sparse mask (:func:`kitti_valid`);
* PFM disparities are exact float32 (``inf`` where invalid);
* 8-bit Middlebury disparities are ``rint(d * scale) / scale``.
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np

from stereo_lightning.data.datasets.synthetic import render_synthetic_pair
from stereo_lightning.io import write_image, write_kitti_disparity, write_pfm

__all__ = [
    "FIXTURE_MAX_DISP",
    "FIXTURE_SHAPE",
    "fixture_scene",
    "kitti_valid",
    "make_eth3d_tree",
    "make_kitti2012_tree",
    "make_kitti2015_tree",
    "make_legacy_tree",
    "make_manifest",
    "make_middeval3_tree",
    "make_middlebury2014_tree",
    "quantize8",
    "quantize_gt8",
    "write_palette_png",
]

FIXTURE_SHAPE = (16, 32)
FIXTURE_MAX_DISP = 8
KITTI_FRAMES = ("000000", "000001", "000002")
MIDDEVAL3_SCENES = ("Adirondack", "Jadeplant", "Motorcycle")
MB2014_SCENES = ("Adirondack", "Backpack", "Bicycle1")
MB2014_SHAPE = (32, 64)
MB2014_NDISP = 16
ETH3D_SCENES = ("delivery_area_1l", "electro_1l", "terrace_2s")


def fixture_scene(index: int, shape: tuple[int, int] = FIXTURE_SHAPE, max_disp: int = FIXTURE_MAX_DISP) -> dict:
    """The noise-free procedural pair number ``index`` used by every fixture tree."""
    return render_synthetic_pair(shape[0], shape[1], max_disp, seed=7, index=index, noise_std=0.0, photometric=0.0)


def quantize8(image: np.ndarray) -> np.ndarray:
    """Float ``[0, 1]`` image -> the uint8 values written to disk."""
    return np.rint(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)


def kitti_valid(index: int, shape: tuple[int, int] = FIXTURE_SHAPE) -> np.ndarray:
    """Sparse ground-truth mask of KITTI fixture frame ``index`` (about 70 % of the pixels)."""
    return np.random.default_rng(100 + index).random(shape) < 0.7


def write_palette_png(path: Path, indices: np.ndarray, palette: np.ndarray) -> Path:
    """Write an 8-bit palette ('P' mode) PNG: ``indices`` (H, W) uint8, ``palette`` (N, 3) uint8."""
    h, w = indices.shape

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    raw = b"".join(b"\x00" + indices[r].astype(np.uint8).tobytes() for r in range(h))
    png = (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 3, 0, 0, 0))
        + chunk(b"PLTE", np.asarray(palette, dtype=np.uint8).tobytes())
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(png)
    return path


def _gray(image: np.ndarray) -> np.ndarray:
    # a gray view that differs from BT.601 luma, so tests can tell a native gray file from a conversion
    return image.mean(axis=2)


def _calib(ndisp: int, shape: tuple[int, int], extra: str = "") -> str:
    h, w = shape
    return (
        f"cam0=[100.5 0 {w / 2}; 0 100.5 {h / 2}; 0 0 1]\n"
        f"cam1=[100.5 0 {w / 2 + 1.5}; 0 100.5 {h / 2}; 0 0 1]\n"
        f"doffs=1.5\nbaseline=193.001\nwidth={w}\nheight={h}\nndisp={ndisp}\nisint=0\n"
        f"vmin=1\nvmax={ndisp - 1}\ndyavg=0.2\ndymax=0.5\n{extra}"
    )


# ------------------------------------------------------------------------------------- KITTI
def _write_kitti(base: Path, names: tuple[str, str], frames: tuple[str, ...], gt: tuple[str, str] | None,
                 gray: tuple[str, str] | None = None, obj_map: bool = False, offset: int = 0) -> None:
    for k, frame in enumerate(frames):
        scene = fixture_scene(offset + k)
        name = f"{frame}_10.png"
        write_image(base / names[0] / name, quantize8(scene["left"]))
        write_image(base / names[1] / name, quantize8(scene["right"]))
        # the second frame of the sequence exists in the real data and must be ignored
        write_image(base / names[0] / f"{frame}_11.png", quantize8(scene["right"]))
        write_image(base / names[1] / f"{frame}_11.png", quantize8(scene["left"]))
        if gray is not None:
            write_image(base / gray[0] / name, quantize8(_gray(scene["left"])))
            write_image(base / gray[1] / name, quantize8(_gray(scene["right"])))
        if gt is not None:
            valid = kitti_valid(offset + k)
            write_kitti_disparity(base / gt[0] / name, scene["disp"], valid)
            write_kitti_disparity(base / gt[1] / name, scene["disp"], valid & scene["nonocc"])
        if obj_map:
            write_image(base / "obj_map" / name, (scene["disp"] > FIXTURE_MAX_DISP / 2).astype(np.uint8))


def make_kitti2012_tree(root: str | Path) -> Path:
    """KITTI 2012: ``root/{training,testing}/{colored_0,colored_1,image_0,image_1[,disp_occ,disp_noc]}``.

    Training frames ``000000``-``000002`` use :func:`fixture_scene` ``0..2``; testing frames
    ``000000``-``000001`` use scenes ``10, 11``. Returns ``root``.
    """
    root = Path(root)
    _write_kitti(root / "training", ("colored_0", "colored_1"), KITTI_FRAMES, ("disp_occ", "disp_noc"),
                 gray=("image_0", "image_1"))
    _write_kitti(root / "testing", ("colored_0", "colored_1"), KITTI_FRAMES[:2], None,
                 gray=("image_0", "image_1"), offset=10)
    return root


def make_kitti2015_tree(root: str | Path) -> Path:
    """KITTI 2015: ``root/{training,testing}/{image_2,image_3[,disp_occ_0,disp_noc_0,obj_map]}``. Returns ``root``."""
    root = Path(root)
    _write_kitti(root / "training", ("image_2", "image_3"), KITTI_FRAMES, ("disp_occ_0", "disp_noc_0"), obj_map=True)
    _write_kitti(root / "testing", ("image_2", "image_3"), KITTI_FRAMES[:2], None, offset=10)
    return root


# ------------------------------------------------------------------------------- Middlebury
def _pfm_gt(disp: np.ndarray, valid: np.ndarray) -> np.ndarray:
    return np.where(valid, disp, np.inf).astype(np.float32)


def middeval3_valid(index: int, shape: tuple[int, int] = FIXTURE_SHAPE) -> np.ndarray:
    """Ground-truth mask of MiddEval3 / ETH3D fixture scene ``index`` (a dropped block of pixels)."""
    valid = np.ones(shape, dtype=bool)
    valid[2 + index: 5 + index, 3:7] = False
    return valid


def make_middeval3_tree(root: str | Path) -> Path:
    """MiddEval3: ``root/trainingH/<Scene>/{im0,im1,calib.txt,disp0GT.pfm,mask0nocc.png}`` and ``testH/``.

    Scene ``k`` of :data:`MIDDEVAL3_SCENES` is :func:`fixture_scene` ``k``; ``ndisp`` is ``8 + k``;
    only the first scene has ``disp1GT.pfm``. ``testH`` holds two scenes without ground truth.
    Returns ``root``.
    """
    root = Path(root)
    for k, name in enumerate(MIDDEVAL3_SCENES):
        scene = fixture_scene(k)
        folder = root / "trainingH" / name
        write_image(folder / "im0.png", quantize8(scene["left"]))
        write_image(folder / "im1.png", quantize8(scene["right"]))
        (folder / "calib.txt").write_text(_calib(FIXTURE_MAX_DISP + k, FIXTURE_SHAPE))
        valid = middeval3_valid(k)
        write_pfm(folder / "disp0GT.pfm", _pfm_gt(scene["disp"], valid))
        mask = np.where(valid, np.where(scene["nonocc"], 255, 128), 0).astype(np.uint8)
        write_image(folder / "mask0nocc.png", mask)
        if k == 0:
            write_pfm(folder / "disp1GT.pfm", scene["disp_right"])
    for k, name in enumerate(("Australia", "Bicycle2")):
        scene = fixture_scene(20 + k)
        folder = root / "testH" / name
        write_image(folder / "im0.png", quantize8(scene["left"]))
        write_image(folder / "im1.png", quantize8(scene["right"]))
        (folder / "calib.txt").write_text(_calib(FIXTURE_MAX_DISP, FIXTURE_SHAPE))
    return root


def mb2014_scene(index: int) -> dict:
    """Full-size (32x64, ndisp 16) source scene of Middlebury 2014 fixture scene ``index``."""
    return fixture_scene(30 + index, shape=MB2014_SHAPE, max_disp=MB2014_NDISP)


def mb2014_valid(index: int) -> np.ndarray:
    """Full-size ground-truth mask of Middlebury 2014 fixture scene ``index``."""
    valid = np.ones(MB2014_SHAPE, dtype=bool)
    valid[4:9, 10 + index: 20 + index] = False
    valid[20, 40] = False  # a lone invalid pixel: its 2x2 block keeps a valid 2nd-smallest value
    return valid


def make_middlebury2014_tree(root: str | Path) -> Path:
    """Middlebury 2014: ``root/<Scene>-imperfect/{im0,im1,im1E,im1L,disp0.pfm,disp1.pfm,calib.txt,ambient/}``.

    Three imperfect scenes (:data:`MB2014_SCENES`, full size 32x64, ``ndisp=16``) with ambient
    ``L1/e0``, ``L1/e1`` and ``L2/e0``; ``im1E``/``im1L`` are the right view darkened/tinted. The
    first scene also has a ``-perfect`` copy. Returns ``root``.
    """
    root = Path(root)
    for k, name in enumerate(MB2014_SCENES):
        scene = mb2014_scene(k)
        valid = mb2014_valid(k)
        for calibration in ("imperfect", "perfect") if k == 0 else ("imperfect",):
            folder = root / f"{name}-{calibration}"
            write_image(folder / "im0.png", quantize8(scene["left"]))
            write_image(folder / "im1.png", quantize8(scene["right"]))
            write_image(folder / "im1E.png", quantize8(scene["right"] * 0.6))
            write_image(folder / "im1L.png", quantize8(scene["right"] * np.array([1.0, 0.8, 0.6])))
            write_pfm(folder / "disp0.pfm", _pfm_gt(scene["disp"], valid))
            write_pfm(folder / "disp1.pfm", scene["disp_right"])
            (folder / "calib.txt").write_text(_calib(MB2014_NDISP, MB2014_SHAPE))
            for light, exposure, gain in ((1, 0, 0.5), (1, 1, 0.8), (2, 0, 0.7)):
                amb = folder / "ambient" / f"L{light}"
                write_image(amb / f"im0e{exposure}.png", quantize8(scene["left"] * gain))
                write_image(amb / f"im1e{exposure}.png", quantize8(scene["right"] * gain))
    return root


LEGACY_SCENES = {
    2001: (("sawtooth", 8.0), ("map", 8.0), ("tsukuba", 16.0)),
    2003: (("conesH", 2.0), ("teddyH", 2.0), ("teddy", 4.0)),
    2005: (("Art", 2.0), ("Books", 2.0), ("Dolls", 2.0)),
    2006: (("Aloe", 2.0), ("Baby1", 2.0), ("Cloth3", 2.0)),
}


def legacy_scene(year: int, index: int) -> dict:
    """Source scene of legacy fixture scene ``index`` of ``year`` (:data:`LEGACY_SCENES`)."""
    return fixture_scene(40 + 3 * (year - 2001) + index)


def legacy_valid(index: int) -> np.ndarray:
    """Ground-truth mask of the legacy fixture scenes (a few unknown pixels)."""
    valid = np.ones(FIXTURE_SHAPE, dtype=bool)
    valid[0, : 3 + index] = False
    return valid


def quantize_gt8(disp: np.ndarray, valid: np.ndarray, scale: float) -> np.ndarray:
    """8-bit legacy ground truth as written: ``rint(d * scale)`` in [1, 255] where valid, 0 elsewhere."""
    return np.where(valid, np.clip(np.rint(disp * scale), 1, 255), 0).astype(np.uint8)


def make_legacy_tree(root: str | Path, year: int) -> Path:
    """Middlebury ``year`` (2001, 2003, 2005, 2006) scenes with their official file names.

    * 2001: ``sawtooth`` (im2/im6.ppm, disp2/disp6.pgm, /8), ``map`` (gray im0/im1.pgm,
      disp0/disp1.pgm, /8), ``tsukuba`` (scene1.row3.col3/col4.ppm, truedisp.row3.col3.pgm /16,
      nonocc.png);
    * 2003: ``conesH``, ``teddyH`` (im2/im6.ppm, disp2/disp6.pgm, /2) and quarter ``teddy``
      (imL/imR/groundtruth.png /4, palette ``nonocc.png``);
    * 2005/2006: three scenes with view1/view5.png, disp1/disp5.png (/2) plus one scene without
      ground truth (skipped by the reader).

    Returns ``root``.
    """
    root = Path(root)
    if year not in LEGACY_SCENES:
        raise ValueError(f"make_legacy_tree: unsupported year {year}")
    for k, (name, scale) in enumerate(LEGACY_SCENES[year]):
        scene = legacy_scene(year, k)
        folder = root / name
        left, right = quantize8(scene["left"]), quantize8(scene["right"])
        valid = legacy_valid(k)
        gt = quantize_gt8(scene["disp"], valid, scale)
        gt_right = quantize_gt8(scene["disp_right"], np.ones_like(valid), scale)
        nonocc = np.where(scene["nonocc"] & valid, 255, 0).astype(np.uint8)
        if year == 2001 and name == "tsukuba":
            write_image(folder / "scene1.row3.col3.ppm", left)
            write_image(folder / "scene1.row3.col4.ppm", right)
            write_image(folder / "truedisp.row3.col3.pgm", gt)
            write_image(folder / "nonocc.png", nonocc)
        elif year == 2001 and name == "map":
            write_image(folder / "im0.pgm", quantize8(_gray(scene["left"])))
            write_image(folder / "im1.pgm", quantize8(_gray(scene["right"])))
            write_image(folder / "disp0.pgm", gt)
            write_image(folder / "disp1.pgm", gt_right)
        elif year in (2001, 2003) and name != "teddy":
            write_image(folder / "im2.ppm", left)
            write_image(folder / "im6.ppm", right)
            write_image(folder / "disp2.pgm", gt)
            write_image(folder / "disp6.pgm", gt_right)
        elif year == 2003:
            write_image(folder / "imL.png", left)
            write_image(folder / "imR.png", right)
            write_image(folder / "groundtruth.png", gt)
            black_white = np.array([[0, 0, 0], [255, 255, 255]])
            write_palette_png(folder / "nonocc.png", (nonocc > 0).astype(np.uint8), black_white)
        else:
            write_image(folder / "view1.png", left)
            write_image(folder / "view5.png", right)
            write_image(folder / "disp1.png", gt)
            write_image(folder / "disp5.png", gt_right)
    if year in (2005, 2006):
        scene = legacy_scene(year, 9)
        write_image(root / "Computer" / "view1.png", quantize8(scene["left"]))
        write_image(root / "Computer" / "view5.png", quantize8(scene["right"]))
    return root


# ------------------------------------------------------------------------------------ ETH3D
def make_eth3d_tree(root: str | Path) -> Path:
    """ETH3D two-view: ``root/<scene>/{im0,im1,calib.txt,disp0GT.pfm,mask0nocc.png}``.

    ``delivery_area_1l`` and ``electro_1l`` have calib ``ndisp = 8 + k`` and ``disp0GT.pfm`` +
    ``mask0nocc.png``; ``terrace_2s`` has ``disp0.pfm`` and no calib (``max_disp`` then comes
    from the GT). Returns ``root``.
    """
    root = Path(root)
    for k, name in enumerate(ETH3D_SCENES):
        scene = fixture_scene(50 + k)
        folder = root / name
        write_image(folder / "im0.png", quantize8(scene["left"]))
        write_image(folder / "im1.png", quantize8(scene["right"]))
        valid = middeval3_valid(k)
        if k < 2:
            (folder / "calib.txt").write_text(_calib(FIXTURE_MAX_DISP + k, FIXTURE_SHAPE).replace("isint=0\n", ""))
            write_pfm(folder / "disp0GT.pfm", _pfm_gt(scene["disp"], valid))
            write_image(folder / "mask0nocc.png", np.where(valid & scene["nonocc"], 255, 0).astype(np.uint8))
        else:
            write_pfm(folder / "disp0.pfm", _pfm_gt(scene["disp"], valid))
    return root


# --------------------------------------------------------------------------------- manifest
def make_manifest(root: str | Path) -> Path:
    """A ``scenes.json`` manifest over five scenes with every encoding; returns the manifest path.

    * ``kit_a`` (family "KITTI-like"): PNG images, png16 GT /256 (zero invalid) -> scene 60;
    * ``pfm_b`` (family "PFM pairs"): RGBA PNG images, pfm GT (inf invalid) + right pfm -> scene 61;
    * ``png8_c`` (family "Middlebury 2003"): png8 GT /4 + palette nonocc mask (valid_value 255) -> 62;
    * ``npz_d`` (family "PFM pairs"): npz GT (inf invalid), plain-path mask (nonzero) -> 63;
    * ``nogt_e`` (family "no GT"): images only, ``max_disp`` 8 -> scene 64.
    """
    root = Path(root)
    files = root / "files"
    scenes = []
    s = fixture_scene(60)
    write_image(files / "a_left.png", quantize8(s["left"]))
    write_image(files / "a_right.png", quantize8(s["right"]))
    write_kitti_disparity(files / "a_disp.png", s["disp"], kitti_valid(60))
    scenes.append({"id": "kit_a", "family": "KITTI-like", "left": "files/a_left.png", "right": "files/a_right.png",
                   "disp": {"path": "files/a_disp.png", "encoding": "png16", "scale": 256.0, "invalid": "zero"},
                   "max_disp": FIXTURE_MAX_DISP, "note": "ignored"})
    s = fixture_scene(61)
    alpha = np.full((*FIXTURE_SHAPE, 1), 255, dtype=np.uint8)
    write_image(files / "b_left.png", np.concatenate([quantize8(s["left"]), alpha], axis=2))
    write_image(files / "b_right.png", np.concatenate([quantize8(s["right"]), alpha], axis=2))
    write_pfm(files / "b_disp.pfm", _pfm_gt(s["disp"], middeval3_valid(1)))
    write_pfm(files / "b_disp_right.pfm", s["disp_right"])
    scenes.append({"id": "pfm_b", "family": "PFM pairs", "left": "files/b_left.png", "right": "files/b_right.png",
                   "disp": {"path": "files/b_disp.pfm", "encoding": "pfm", "scale": 1.0, "invalid": "inf"},
                   "disp_right": {"path": "files/b_disp_right.pfm", "encoding": "pfm", "scale": 1.0, "invalid": "none"},
                   "max_disp": FIXTURE_MAX_DISP})
    s = fixture_scene(62)
    write_image(files / "c_left.png", quantize8(s["left"]))
    write_image(files / "c_right.png", quantize8(s["right"]))
    write_image(files / "c_gt.png", quantize_gt8(s["disp"], legacy_valid(0), 4.0))
    write_palette_png(files / "c_nonocc.png", s["nonocc"].astype(np.uint8), np.array([[0, 0, 0], [255, 255, 255]]))
    scenes.append({"id": "png8_c", "family": "Middlebury 2003", "left": "files/c_left.png",
                   "right": "files/c_right.png",
                   "disp": {"path": "files/c_gt.png", "encoding": "png8", "scale": 4.0, "invalid": "zero"},
                   "max_disp": FIXTURE_MAX_DISP, "nonocc_mask": {"path": "files/c_nonocc.png", "valid_value": 255}})
    s = fixture_scene(63)
    write_image(files / "d_left.png", quantize8(s["left"]))
    write_image(files / "d_right.png", quantize8(s["right"]))
    np.savez(files / "d_disp.npz", _pfm_gt(s["disp"], middeval3_valid(2)))
    write_image(files / "d_mask.png", s["nonocc"].astype(np.uint8) * 7)
    scenes.append({"id": "npz_d", "family": "PFM pairs", "left": "files/d_left.png", "right": "files/d_right.png",
                   "disp": {"path": "files/d_disp.npz", "encoding": "npz", "scale": 1.0, "invalid": "inf"},
                   "nonocc_mask": "files/d_mask.png"})
    s = fixture_scene(64)
    write_image(files / "e_left.png", quantize8(s["left"]))
    write_image(files / "e_right.png", quantize8(s["right"]))
    scenes.append({"id": "nogt_e", "family": "no GT", "left": "files/e_left.png", "right": "files/e_right.png",
                   "max_disp": FIXTURE_MAX_DISP})
    manifest = root / "scenes.json"
    manifest.write_text(json.dumps({"about": "test manifest", "scenes": scenes}, indent=1))
    return manifest


# ------------------------------------------------------------------------------------ Middlebury 2001-2014
def make_middlebury_tree(root: str | Path, years: tuple[int, ...] = (2001, 2003, 2005, 2006, 2014)) -> Path:
    """Every Middlebury year in one folder: ``root/2014`` (:func:`make_middlebury2014_tree`) and ``root/<year>``
    (:func:`make_legacy_tree`), the layout of :class:`~stereo_lightning.data.MiddleburyPatchDataModule`.

    Returns ``root``.
    """
    root = Path(root)
    for year in years:
        if year == 2014:
            make_middlebury2014_tree(root / "2014")
        else:
            make_legacy_tree(root / str(year), year)
    return root
