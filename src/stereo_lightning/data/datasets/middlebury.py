"""Middlebury stereo: MiddEval3 (v3 benchmark), the 2014 full datasets and the 2001-2006 scenes."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from stereo_lightning.data.datasets.base import (
    DatasetOptions,
    SceneRecord,
    StereoDataset,
    Unpack,
    gt_fields,
    image_to_tensor,
    read_nonocc_mask,
    read_pfm_ground_truth,
)
from stereo_lightning.data.occlusion import cross_check_visibility
from stereo_lightning.data.transforms import half_disparity, half_image_array, half_nonocc
from stereo_lightning.errors import InputError
from stereo_lightning.io import read_disparity, read_gray8, read_image, read_middlebury_calib
from stereo_lightning.types import StereoSample

__all__ = [
    "MiddEval3Dataset",
    "Middlebury2014Dataset",
    "MiddleburyLegacyDataset",
    "downsample_disparity_half",
    "downsample_image_half",
    "left_right_consistency",
]

Split = Literal["all", "train", "val"]


# --------------------------------------------------------------------------------------------
# functional helpers
# --------------------------------------------------------------------------------------------
#: The ground-truth cross-check (:func:`~stereo_lightning.data.occlusion.cross_check_visibility`), by its old name.
left_right_consistency = cross_check_visibility


def downsample_image_half(image: np.ndarray) -> np.ndarray:
    """Halve an ``(H, W, C)`` image with area averaging (:func:`~stereo_lightning.data.transforms.half_image_array`)."""
    return half_image_array(image)


def downsample_disparity_half(disp: np.ndarray, valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Halve a full-size ground truth as the reference preprocessing does.

    The disparity is divided by 2, then every 2x2 block takes its **2nd-smallest** value (invalid
    pixels count as ``+inf``, so a block needs at least two valid pixels). An odd last row/column
    is dropped. The numpy form of :func:`~stereo_lightning.data.transforms.half_disparity`.

    Args:
        disp: ``(H, W)`` disparity.
        valid: optional ``(H, W)`` bool; default: the finite pixels.

    Returns:
        ``(disp, valid)`` at ``(H // 2, W // 2)``, disp 0 where invalid.
    """
    d = torch.from_numpy(np.ascontiguousarray(disp, dtype=np.float32))
    v = torch.isfinite(d) if valid is None else torch.from_numpy(np.ascontiguousarray(valid, dtype=bool))
    half, half_valid = half_disparity(d, v)
    return half.numpy(), half_valid.numpy()


def _first_existing(folder: Path, names: Sequence[str]) -> Path | None:
    for name in names:
        p = folder / name
        if p.is_file():
            return p
    return None


# --------------------------------------------------------------------------------------------
# MiddEval3
# --------------------------------------------------------------------------------------------
class MiddEval3Dataset(StereoDataset):
    """Middlebury stereo evaluation v3 (MiddEval3), training or test set at one resolution.

    ``max_disp`` is the calib ``ndisp`` (already at that resolution), ``valid`` the finite pixels
    of ``disp0GT.pfm``, ``nonocc`` where ``mask0nocc.png == 255`` (``valid`` when the mask is
    absent); ``disp1GT.pfm``, when present, becomes ``disp_right``. ``root`` may be the
    ``MiddEval3`` folder or the ``training<R>`` / ``test<R>`` folder itself.

    Args:
        root: dataset root (see the layout).
        split, ids, channels, val_fraction, split_seed, num_val, transform: see :class:`StereoDataset`.
        resolution: ``"Q"`` (quarter), ``"H"`` (half, the reference code's choice) or ``"F"`` (full).
        subset: ``"training"`` (with ground truth) or ``"test"``.

    Layout::

        root/                         (MiddEval3/)
          trainingH/                  (also trainingQ/, trainingF/)
            Adirondack/
              im0.png im1.png         left / right
              calib.txt               ndisp at this resolution
              disp0GT.pfm             left GT, inf = none (training only)
              mask0nocc.png           255 = non-occluded, 128 = occluded (training only)
              disp1GT.pfm             optional right GT
          testH/
            Australia/ im0.png im1.png calib.txt
    """

    name = "middeval3"


    def __init__(
        self,
        root: str | Path,
        *,
        resolution: Literal["Q", "H", "F"] = "H",
        subset: Literal["training", "test"] = "training",
        **kwargs: Unpack[DatasetOptions],
    ) -> None:
        if resolution not in ("Q", "H", "F"):
            raise InputError(f"MiddEval3Dataset: resolution must be 'Q', 'H' or 'F', got {resolution!r}")
        if subset not in ("training", "test"):
            raise InputError(f"MiddEval3Dataset: subset must be 'training' or 'test', got {subset!r}")
        self.resolution = resolution
        self.subset = subset
        super().__init__(root, **kwargs)

    def _options(self) -> dict[str, Any]:
        return {**super()._options(), "resolution": self.resolution, "subset": self.subset}

    def _scan(self) -> list[SceneRecord]:
        assert self.root is not None
        folder = f"{self.subset}{self.resolution}"
        base = self.root / folder if (self.root / folder).is_dir() else self.root
        scenes = sorted(p for p in base.iterdir() if p.is_dir() and (p / "im0.png").is_file()) if base.is_dir() else []
        if not scenes:
            raise self._layout_error(f"no scene folders with im0.png in {self.root / folder} or {self.root}")
        records = []
        for scene in scenes:
            files = {"left": scene / "im0.png", "right": scene / "im1.png", "calib": scene / "calib.txt"}
            for role in ("right", "calib"):
                if not files[role].is_file():
                    raise self._layout_error(f"missing {files[role]}")
            for role, name in (("disp", "disp0GT.pfm"), ("mask", "mask0nocc.png"), ("disp_right", "disp1GT.pfm")):
                if (scene / name).is_file():
                    files[role] = scene / name
            if self.subset == "training" and "disp" not in files:
                raise self._layout_error(f"training scene {scene.name} has no {scene / 'disp0GT.pfm'}")
            ndisp = read_middlebury_calib(files["calib"])["ndisp"]
            records.append(SceneRecord(id=scene.name, files=files, max_disp=int(ndisp)))
        return records

    def _read_disparity(self, record: SceneRecord) -> dict[str, Tensor]:
        return read_pfm_ground_truth(record.files)


# --------------------------------------------------------------------------------------------
# Middlebury 2014
# --------------------------------------------------------------------------------------------
_AMBIENT = re.compile(r"^ambient:L(\d+)e(\d+)$")


class Middlebury2014Dataset(StereoDataset):
    """Middlebury 2014 full datasets (23 training scenes with GT, each with lighting variants).

    With ``half_size=True`` (default) the reference preprocessing is reproduced: images are
    halved with area averaging (``cv2.INTER_AREA``; the reference used ImageMagick's 50 % resize),
    the ground truth is halved and 2x2-downsampled taking the 2nd-smallest value of each block
    (:func:`downsample_disparity_half`), and ``max_disp = ceil(ndisp / 2)``. An odd last row or
    column is dropped. ``nonocc`` comes from ``mask0nocc.png`` (255) when the scene folder has one,
    otherwise from a left-right consistency check of ``disp0.pfm`` and ``disp1.pfm``
    (:func:`~stereo_lightning.data.occlusion.cross_check_visibility`: ``|d0(x) - d1(x - d0)| <= 1`` is visible)
    done at the output resolution; without ``disp1.pfm`` it equals ``valid``. ``disp_right`` is ``disp1.pfm``.

    ``variant`` picks the right image: ``"default"`` (``im1.png``), ``"E"`` (``im1E.png``, other
    exposure), ``"L"`` (``im1L.png``, other lighting), ``"ambient:L<k>e<j>"``
    (``ambient/L<k>/im0e<j>.png`` and ``im1e<j>.png``), ``"all"`` (every variant found becomes
    its own sample) or ``"lightings"`` (one sample per scene, ``im0``/``im1`` as ``left``/``right``,
    plus ``lightings``: for every ambient lighting ``L<k>`` in order, the list of its ``(im0e<j>,
    im1e<j>)`` pairs by exposure; patch files keep them and the patch sampler draws a lighting and
    an exposure per example, with the ``d_exp`` / ``d_light`` changes of the right view of the
    reference training, see :class:`~stereo_lightning.data.PatchAugmentation`). Sample ids are the
    scene name plus a suffix for non-default variants (``Adirondack``, ``Adirondack_E``,
    ``Adirondack_L``, ``Adirondack_L1e0``); the split is done over scenes, so all variants of a scene
    are on the same side. Explicit ``ids`` may name scenes.

    Args:
        root: folder holding the ``<Scene>-<calibration>`` folders.
        split, ids, channels, val_fraction, split_seed, num_val, transform: see :class:`StereoDataset`.
        calibration: ``"imperfect"`` (the reference's choice) or ``"perfect"`` rectification.
        half_size: reproduce the reference's half-resolution preprocessing.
        variant: see above.

    Layout::

        root/
          Adirondack-imperfect/            (and/or Adirondack-perfect/)
            im0.png im1.png                left / right
            im1E.png im1L.png              right view, other exposure / other lighting
            disp0.pfm disp1.pfm            left / right GT (full size, inf = none)
            calib.txt                      ndisp at full size
            mask0nocc.png                  optional non-occlusion mask (255)
            ambient/L1/im0e0.png im1e0.png ambient lighting L<k>, exposure e<j>
    """

    name = "middlebury2014"


    def __init__(
        self,
        root: str | Path,
        *,
        calibration: Literal["imperfect", "perfect"] = "imperfect",
        half_size: bool = True,
        variant: str = "default",
        **kwargs: Unpack[DatasetOptions],
    ) -> None:
        if calibration not in ("imperfect", "perfect"):
            raise InputError(
                f"Middlebury2014Dataset: calibration must be 'imperfect' or 'perfect', got {calibration!r}"
            )
        if variant not in ("default", "E", "L", "all", "lightings") and not _AMBIENT.match(variant):
            raise InputError(
                "Middlebury2014Dataset: variant must be 'default', 'E', 'L', 'ambient:L<k>e<j>', 'all' or "
                f"'lightings', got {variant!r}"
            )
        self.calibration = calibration
        self.half_size = bool(half_size)
        self.variant = variant
        #: With ``variant="lightings"``: read the ambient pairs into ``sample["lightings"]`` (validation turns it off).
        self.with_lightings = True
        super().__init__(root, **kwargs)

    def _options(self) -> dict[str, Any]:
        return {
            **super()._options(),
            "calibration": self.calibration,
            "half_size": self.half_size,
            "variant": self.variant,
        }

    @staticmethod
    def _variants(folder: Path) -> list[tuple[str, str, Path, Path]]:
        """Every ``(suffix, name, left, right)`` variant present in a scene folder."""
        out = [("", "default", folder / "im0.png", folder / "im1.png")]
        for v in ("E", "L"):
            if (folder / f"im1{v}.png").is_file():
                out.append((f"_{v}", v, folder / "im0.png", folder / f"im1{v}.png"))
        ambient = folder / "ambient"
        if ambient.is_dir():
            found = []
            for left in ambient.glob("L*/im0e*.png"):
                m = re.match(r"^L(\d+)$", left.parent.name)
                e = re.match(r"^im0e(\d+)\.png$", left.name)
                right = left.parent / left.name.replace("im0e", "im1e", 1)
                if m and e and right.is_file():
                    k, j = int(m.group(1)), int(e.group(1))
                    found.append((k, j, f"_L{k}e{j}", f"ambient:L{k}e{j}", left, right))
            out.extend(item[2:] for item in sorted(found))
        return out

    def _scan(self) -> list[SceneRecord]:
        assert self.root is not None
        suffix = f"-{self.calibration}"
        entries = list(self.root.iterdir()) if self.root.is_dir() else []
        scenes = sorted(p for p in entries if p.is_dir() and p.name.endswith(suffix))
        if not scenes:
            raise self._layout_error(f"no '<Scene>{suffix}' folders in {self.root}")
        records = []
        for folder in scenes:
            scene = folder.name[: -len(suffix)]
            common = {"calib": folder / "calib.txt", "disp": folder / "disp0.pfm"}
            for p in (folder / "im0.png", folder / "im1.png", *common.values()):
                if not p.is_file():
                    raise self._layout_error(f"missing {p}")
            for role, name in (("disp_right", "disp1.pfm"), ("mask", "mask0nocc.png")):
                if (folder / name).is_file():
                    common[role] = folder / name
            ndisp = int(read_middlebury_calib(common["calib"])["ndisp"])
            max_disp = math.ceil(ndisp / 2) if self.half_size else ndisp
            variants = self._variants(folder)
            if self.variant == "lightings":
                records.append(self._lightings_record(scene, folder, variants, common, max_disp))
                continue
            if self.variant != "all":
                chosen = [v for v in variants if v[1] == self.variant]
                if not chosen:
                    m = _AMBIENT.match(self.variant)
                    if m:
                        light = folder / "ambient" / f"L{m.group(1)}"
                        want = [light / f"im0e{m.group(2)}.png", light / f"im1e{m.group(2)}.png"]
                    else:
                        want = [folder / f"im1{self.variant}.png"]
                    raise self._layout_error(f"variant {self.variant!r} of scene {scene}: missing {want}")
                variants = chosen
            for sfx, name, left, right in variants:
                files = {"left": left, "right": right, **common}
                records.append(
                    SceneRecord(id=f"{scene}{sfx}", files=files, group=scene, max_disp=max_disp, meta={"variant": name})
                )
        return records

    def _lightings_record(self, scene: str, folder: Path, variants: list[tuple[str, str, Path, Path]],
                          common: dict[str, Path], max_disp: int) -> SceneRecord:
        """One record per scene whose ``meta["lightings"]`` lists the ambient pairs by lighting, then exposure."""
        by_light: dict[int, list[tuple[int, Path, Path]]] = {}
        files = {"left": folder / "im0.png", "right": folder / "im1.png", **common}
        for _, name, left, right in variants:
            m = _AMBIENT.match(name)
            if m:
                by_light.setdefault(int(m.group(1)), []).append((int(m.group(2)), left, right))
                files[f"{name}:left"], files[f"{name}:right"] = left, right
        lightings = [[(lp, rp) for _, lp, rp in sorted(by_light[k])] for k in sorted(by_light)]
        return SceneRecord(id=scene, files=files, group=scene, max_disp=max_disp,
                           meta={"variant": "lightings", "lightings": lightings})

    def _load(self, record: SceneRecord) -> StereoSample:
        sample = super()._load(record)
        lightings = record.meta.get("lightings")
        if lightings and self.with_lightings:
            sample["lightings"] = [[(self._read_view(lp), self._read_view(rp)) for lp, rp in exposures]
                                   for exposures in lightings]
        return sample

    def _check_sample(self, sample: Mapping[str, Any], record: SceneRecord) -> None:
        super()._check_sample(sample, record)
        shape = tuple(sample["left"].shape)
        for li, exposures in enumerate(sample.get("lightings", [])):
            for ei, pair in enumerate(exposures):
                for side, image in zip(("left", "right"), pair, strict=True):
                    if tuple(image.shape) != shape:
                        path = record.meta["lightings"][li][ei][0 if side == "left" else 1]
                        raise InputError(f"Middlebury2014Dataset sample {record.id!r}: {path} is "
                                         f"{tuple(image.shape)}, but im0.png is {shape}")

    def _read_view(self, path: Path) -> Tensor:
        image = read_image(path)
        if self.half_size:
            image = downsample_image_half(image)
        return image_to_tensor(image, self.channels, what=str(path))

    def _read_gt(self, path: Path) -> tuple[np.ndarray, np.ndarray]:
        disp, valid = read_disparity(path, "pfm", invalid="inf")
        if self.half_size:
            disp, valid = downsample_disparity_half(disp, valid)
        return disp, valid

    def _read_disparity(self, record: SceneRecord) -> dict[str, Tensor]:
        files = record.files
        disp, valid = self._read_gt(files["disp"])
        disp_right = None
        nonocc = None
        if "disp_right" in files:
            disp_right, valid_right = self._read_gt(files["disp_right"])
            if disp_right.shape != disp.shape:
                raise InputError(f"{files['disp_right']}: shape {disp_right.shape} differs from {files['disp']}")
        if "mask" in files:
            nonocc = read_gray8(files["mask"]) == 255
            if self.half_size:  # the one rule of data.transforms: all four full-size pixels non-occluded
                nonocc = half_nonocc(torch.from_numpy(nonocc)).numpy()
            if nonocc.shape != disp.shape:
                raise InputError(f"{files['mask']}: mask shape {nonocc.shape} differs from the disparity {disp.shape}")
        elif disp_right is not None:
            nonocc = cross_check_visibility(disp, valid, disp_right, valid_right)
        return gt_fields(disp, valid, nonocc, disp_right)


# --------------------------------------------------------------------------------------------
# Middlebury 2001-2006
# --------------------------------------------------------------------------------------------
_SUFFIX_SCALE_2003 = {"F": 1.0, "H": 2.0, "Q": 4.0}


class MiddleburyLegacyDataset(StereoDataset):
    """Middlebury 2001, 2003, 2005 and 2006 scenes (8-bit ground truth, ``value / scale``, 0 = none).

    Per-year file names and ground-truth scales (``disp_scale`` overrides the scale):

    * **2001**: ``<scene>/im2.ppm, im6.ppm, disp2.pgm, disp6.pgm`` with GT / 8; ``map`` uses
      ``im0.pgm, im1.pgm, disp0.pgm, disp1.pgm`` (/ 8); ``tsukuba`` uses ``scene1.row3.col3.ppm``,
      ``scene1.row3.col4.ppm``, ``truedisp.row3.col3.pgm`` with GT / 16 and an optional
      ``nonocc.png``.
    * **2003**: ``<scene>/im2.{ppm,png}, im6, disp2.{pgm,png}, disp6``; the scale follows the
      folder suffix: ``conesH``/``teddyH`` half size / 2, ``...Q`` quarter / 4, ``...F`` full / 1,
      no suffix / 4 (quarter, as the v2 evaluation files); or the quarter-size
      ``imL.png, imR.png, groundtruth.png`` (+ ``nonocc.png``) naming with GT / 4.
    * **2005 / 2006** half size: ``<Scene>/view1.png, view5.png, disp1.png, disp5.png`` with GT / 2
      (scenes without ``disp1.png`` are skipped, as in the reference).

    ``nonocc`` is ``nonocc.png == 255`` when the scene has one, otherwise the left-right consistency
    of the left and right GT (:func:`~stereo_lightning.data.occlusion.cross_check_visibility`, when the right GT
    exists), otherwise ``valid``. ``max_disp`` defaults to ``ceil(256 / scale)``, which bounds every 8-bit value.
    Copies of these scenes under other file names are read through a ``scenes.json`` manifest
    (:class:`~stereo_lightning.data.datasets.ManifestDataset`).

    Args:
        root: folder holding the scene folders of one year.
        year: 2001, 2003, 2005 or 2006.
        split, ids, channels, val_fraction, split_seed, num_val, transform: see :class:`StereoDataset`.
        disp_scale: ground-truth divisor for every scene (None: the per-year rule above).
        max_disp: exclusive disparity bound for every scene (None: ``ceil(256 / scale)``).
        lr_check: derive ``nonocc`` from the left-right consistency when there is no mask file.

    Layout::

        root/
          <scene>/                  2001: im2.ppm im6.ppm disp2.pgm disp6.pgm (GT/8; tsukuba: GT/16)
          <scene>H/ (or Q/F/none)   2003: im2.ppm im6.ppm disp2.pgm disp6.pgm (H: GT/2, Q: GT/4)
          <scene>/                  2003 quarter: imL.png imR.png groundtruth.png [nonocc.png] (GT/4)
          <Scene>/                  2005/2006 half: view1.png view5.png disp1.png disp5.png (GT/2)
    """

    name = "middlebury_legacy"


    def __init__(
        self,
        root: str | Path,
        year: Literal[2001, 2003, 2005, 2006],
        *,
        disp_scale: float | None = None,
        max_disp: int | None = None,
        lr_check: bool = True,
        **kwargs: Unpack[DatasetOptions],
    ) -> None:
        if int(year) not in (2001, 2003, 2005, 2006):
            raise InputError(f"MiddleburyLegacyDataset: year must be 2001, 2003, 2005 or 2006, got {year!r}")
        if disp_scale is not None and not disp_scale > 0:
            raise InputError(f"MiddleburyLegacyDataset: disp_scale must be positive, got {disp_scale}")
        if max_disp is not None and max_disp <= 0:
            raise InputError(f"MiddleburyLegacyDataset: max_disp must be positive, got {max_disp}")
        self.year = int(year)
        self.disp_scale = None if disp_scale is None else float(disp_scale)
        self.max_disp_override = None if max_disp is None else int(max_disp)
        self.lr_check = bool(lr_check)
        super().__init__(root, **kwargs)

    def _options(self) -> dict[str, Any]:
        return {
            **super()._options(),
            "year": self.year,
            "disp_scale": self.disp_scale,
            "max_disp": self.max_disp_override,
            "lr_check": self.lr_check,
        }

    def _scene_files(self, folder: Path) -> tuple[dict[str, Path], float] | None:
        """Files and GT scale of one scene folder, or None when the folder holds no scene of this year."""
        name = folder.name
        candidates: list[tuple[list[str], list[str], list[str], list[str], list[str], float]] = []
        # (left names, right names, disp names, right-disp names, mask names, scale)
        if self.year == 2001:
            candidates = [
                (["scene1.row3.col3.ppm"], ["scene1.row3.col4.ppm"], ["truedisp.row3.col3.pgm"], [],
                 ["nonocc.png"], 16.0),
                (["im0.pgm", "im0.ppm"], ["im1.pgm", "im1.ppm"], ["disp0.pgm"], ["disp1.pgm"], ["nonocc.png"], 8.0),
                (["im2.ppm", "im2.png"], ["im6.ppm", "im6.png"], ["disp2.pgm", "disp2.png"], ["disp6.pgm", "disp6.png"],
                 ["nonocc.png"], 8.0),
            ]
        elif self.year == 2003:
            scale = _SUFFIX_SCALE_2003.get(name[-1], 4.0) if len(name) > 1 and name[-2].islower() else 4.0
            candidates = [
                (["im2.ppm", "im2.png"], ["im6.ppm", "im6.png"], ["disp2.pgm", "disp2.png"], ["disp6.pgm", "disp6.png"],
                 ["nonocc.png"], scale),
                (["imL.png", "imL.ppm"], ["imR.png", "imR.ppm"], ["groundtruth.png", "groundtruth.pgm"], [],
                 ["nonocc.png"], 4.0),
            ]
        else:
            candidates = [(["view1.png"], ["view5.png"], ["disp1.png"], ["disp5.png"], ["nonocc.png"], 2.0)]
        for lefts, rights, disps, disps_r, masks, scale in candidates:
            left = _first_existing(folder, lefts)
            if left is None:
                continue
            right = _first_existing(folder, rights)
            if right is None:
                raise self._layout_error(f"scene {name}: left image {left} has no right image {rights}")
            disp = _first_existing(folder, disps)
            if disp is None:
                return None  # scene without ground truth (e.g. 2005 Computer): skipped as in the reference
            files = {"left": left, "right": right, "disp": disp}
            for role, options in (("disp_right", disps_r), ("mask", masks)):
                p = _first_existing(folder, options)
                if p is not None:
                    files[role] = p
            return files, scale
        return None

    def _scan(self) -> list[SceneRecord]:
        assert self.root is not None
        folders = sorted(p for p in self.root.iterdir() if p.is_dir()) if self.root.is_dir() else []
        records = []
        for folder in folders:
            found = self._scene_files(folder)
            if found is None:
                continue
            files, scale = found
            if self.disp_scale is not None:
                scale = self.disp_scale
            max_disp = self.max_disp_override or math.ceil(256.0 / scale)
            records.append(SceneRecord(id=folder.name, files=files, max_disp=max_disp, meta={"scale": scale}))
        if not records:
            raise self._layout_error(f"no Middlebury {self.year} scene folders found in {self.root}")
        return records

    def _read_disparity(self, record: SceneRecord) -> dict[str, Tensor]:
        files, scale = record.files, float(record.meta["scale"])
        disp, valid = read_disparity(files["disp"], "png8", scale=scale, invalid="zero")
        disp_right = None
        nonocc = None
        if "disp_right" in files:
            disp_right, valid_right = read_disparity(files["disp_right"], "png8", scale=scale, invalid="zero")
            if disp_right.shape != disp.shape:
                raise InputError(f"{files['disp_right']}: shape {disp_right.shape} differs from {files['disp']}")
        if "mask" in files:
            nonocc = read_nonocc_mask(files["mask"], disp.shape)
        elif disp_right is not None and self.lr_check:
            nonocc = cross_check_visibility(disp, valid, disp_right, valid_right)
        return gt_fields(disp, valid, nonocc, disp_right)
