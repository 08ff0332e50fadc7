"""Sampling offsets and augmentation ranges of MC-CNN / λ-ResMatch patch training, and their random draws.

:class:`PatchAugmentation` holds the ranges (Žbontar & LeCun, JMLR 2016; presets :meth:`PatchAugmentation.kitti` and
:meth:`PatchAugmentation.middlebury`); :func:`sample_warp_params` draws the :class:`WarpParams` of one left patch and
of its two right patches. The warps themselves are in :mod:`stereo_lightning.data.warps`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

__all__ = ["PatchAugmentation", "WarpParams", "sample_warp_params"]

_NUM_DRAWS = 16


@dataclass
class PatchAugmentation:
    """Sampling offsets and augmentation ranges of MC-CNN / λ-ResMatch (Žbontar & LeCun, JMLR 2016).

    The defaults are the KITTI values. Angles are in degrees.

    Attributes:
        pos: positive offset range, ``o_pos ~ U(-pos, pos)`` (``dataset_pos`` / ``true1``).
        neg_low: smallest negative offset magnitude (``dataset_neg_low`` / ``false1``).
        neg_high: largest negative offset magnitude (``dataset_neg_high`` / ``false2``).
        rotate: left rotation range, ``phi ~ U(-rotate, rotate)`` degrees.
        scale: left scale, ``s ~ U(scale, 1)``.
        hscale: extra horizontal scale of the left patch, ``sx = s * U(hscale, 1)``, ``sy = s``.
        trans: left translation range, ``tx, ty ~ U(-trans, trans)``.
        hshear: left horizontal shear range, ``U(-hshear, hshear)``.
        brightness: left brightness range, ``U(-brightness, brightness)``.
        contrast: left contrast range, ``U(1/contrast, contrast)`` (>= 1).
        d_vtrans: right vertical translation, ``ty + U(-d_vtrans, d_vtrans)``.
        d_rotate: right rotation, ``phi + U(-d_rotate, d_rotate)`` degrees.
        d_hscale: right horizontal scale, ``sx * U(d_hscale, 1)``.
        d_hshear: right shear, ``shear + U(-d_hshear, d_hshear)``.
        d_brightness: right brightness, ``brightness + U(-d_brightness, d_brightness)``.
        d_contrast: right contrast, ``contrast * U(1/d_contrast, d_contrast)`` (>= 1).
        hflip: mirror the left patch horizontally with probability 0.5 (off in every reference recipe).
        vflip: mirror it vertically with probability 0.5 (off in every reference recipe).
        d_exp: for images stored with other lightings / exposures (Middlebury 2014 ambient images): probability
            that the right patches come from another random exposure of the left patch's lighting.
        d_light: probability that they come from the previous lighting, ``max(first, l - 1)`` (the exposure
            index is clamped to that lighting's count). The left lighting and exposure are drawn uniformly.
        enabled: ``False`` cuts plain (translated) patches: no warp and no photometric change; the ``pos`` /
            ``neg_*`` offsets still apply.
    """

    pos: float = 1.0
    neg_low: float = 4.0
    neg_high: float = 10.0
    rotate: float = 7.0
    scale: float = 1.0
    hscale: float = 0.9
    trans: float = 0.0
    hshear: float = 0.1
    brightness: float = 0.7
    contrast: float = 1.3
    d_vtrans: float = 0.0
    d_rotate: float = 0.0
    d_hscale: float = 1.0
    d_hshear: float = 0.0
    d_brightness: float = 0.3
    d_contrast: float = 1.0
    hflip: bool = False
    vflip: bool = False
    d_exp: float = 0.0
    d_light: float = 0.0
    enabled: bool = True

    def __post_init__(self) -> None:
        """Check the ranges (the reference code asserts the same bounds)."""
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("hflip", "vflip", "enabled"):
                if not isinstance(value, (bool, np.bool_)):
                    raise TypeError(f"PatchAugmentation.{f.name}: expected a bool, got {value!r}")
                continue
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"PatchAugmentation.{f.name}: expected a finite number, got {value!r}")
            if value < 0:
                raise ValueError(f"PatchAugmentation.{f.name}: expected a value >= 0, got {value}")
        if self.neg_low > self.neg_high:
            raise ValueError(f"PatchAugmentation: neg_low ({self.neg_low}) must not exceed neg_high ({self.neg_high})")
        for name in ("scale", "hscale", "d_hscale"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"PatchAugmentation.{name}: expected a value in (0, 1], got {getattr(self, name)}")
        for name in ("contrast", "d_contrast"):
            if getattr(self, name) < 1:
                raise ValueError(f"PatchAugmentation.{name}: expected a value >= 1, got {getattr(self, name)}")
        for name in ("d_exp", "d_light"):
            if getattr(self, name) > 1:
                raise ValueError(
                    f"PatchAugmentation.{name}: expected a probability in [0, 1], got {getattr(self, name)}")

    @classmethod
    def kitti(cls) -> PatchAugmentation:
        """KITTI 2012 / 2015 values (the authors' values, as MC-CNN's)."""
        return cls()

    @classmethod
    def middlebury(cls, neg_high: float = 6.0) -> PatchAugmentation:
        """Middlebury values (the authors' values).

        Args:
            neg_high: 6 for λ-ResMatch in every mode and for MC-CNN fast; MC-CNN accurate uses 18.
        """
        return cls(pos=0.5, neg_low=1.5, neg_high=neg_high, rotate=28.0, scale=0.8, hscale=0.8, trans=0.0,
                   hshear=0.1, brightness=1.3, contrast=1.1, d_vtrans=1.0, d_rotate=3.0, d_hscale=0.9,
                   d_hshear=0.3, d_brightness=0.7, d_contrast=1.1, d_exp=0.2, d_light=0.2)

    @classmethod
    def none(cls) -> PatchAugmentation:
        """No geometric or photometric augmentation; the KITTI offsets (for tests and ablations)."""
        return cls(rotate=0.0, scale=1.0, hscale=1.0, trans=0.0, hshear=0.0, brightness=0.0, contrast=1.0,
                   d_vtrans=0.0, d_rotate=0.0, d_hscale=1.0, d_hshear=0.0, d_brightness=0.0, d_contrast=1.0)


@dataclass(frozen=True)
class WarpParams:
    """Parameters of one patch warp.

    Attributes:
        sx: horizontal scale (negative: mirrored).
        sy: vertical scale (negative: mirrored).
        shear: horizontal shear, ``x' = x + shear * y``.
        phi: rotation in radians.
        tx: horizontal translation in source pixels (applied before scaling).
        ty: vertical translation.
        brightness: added after the warp.
        contrast: multiplied after the warp.
    """

    sx: float = 1.0
    sy: float = 1.0
    shear: float = 0.0
    phi: float = 0.0
    tx: float = 0.0
    ty: float = 0.0
    brightness: float = 0.0
    contrast: float = 1.0

    def as_dict(self, prefix: str = "") -> dict[str, float]:
        """The fields as ``{prefix + name: value}``."""
        return {prefix + key: float(value) for key, value in asdict(self).items()}


def sample_warp_params(aug: PatchAugmentation, rng: np.random.Generator) -> tuple[WarpParams, WarpParams]:
    """Draw the left and the (shared) right warp parameters, as the reference ``obfuscationParams``.

    Left: ``s ~ U(scale, 1)``, ``sx = s * U(hscale, 1)``, ``sy = s``, ``phi ~ U(±rotate°)``,
    ``shear ~ U(±hshear)``, ``tx, ty ~ U(±trans)``, ``brightness ~ U(±brightness)``,
    ``contrast ~ U(1/contrast, contrast)``. Right: ``sx * U(d_hscale, 1)``, ``shear + U(±d_hshear)``,
    ``ty + U(±d_vtrans)``, ``phi + U(±d_rotate°)``, ``brightness + U(±d_brightness)``,
    ``contrast * U(1/d_contrast, d_contrast)``; ``sy`` and ``tx`` are the left values.

    Args:
        aug: the ranges.
        rng: the generator (always advanced by the same 16 uniform draws, whatever the ranges).

    Returns:
        ``(left, right)`` parameters.
    """
    r = rng.random(_NUM_DRAWS)  # one call: the per-call overhead of Generator.uniform dominates otherwise

    def u(k: int, lo: float, hi: float) -> float:
        return lo + (hi - lo) * float(r[k])

    s = u(0, aug.scale, 1.0)
    sx = s * u(1, aug.hscale, 1.0)
    sy = s
    if aug.hflip and r[2] < 0.5:
        sx = -sx
    if aug.vflip and r[3] < 0.5:
        sy = -sy
    shear = u(4, -aug.hshear, aug.hshear)
    tx = u(5, -aug.trans, aug.trans)
    ty = u(6, -aug.trans, aug.trans)
    rot = math.radians(aug.rotate)
    phi = u(7, -rot, rot)
    brightness = u(8, -aug.brightness, aug.brightness)
    contrast = u(9, 1.0 / aug.contrast, aug.contrast)
    left = WarpParams(sx=sx, sy=sy, shear=shear, phi=phi, tx=tx, ty=ty, brightness=brightness, contrast=contrast)
    d_rot = math.radians(aug.d_rotate)
    right = WarpParams(
        sx=sx * u(10, aug.d_hscale, 1.0),
        sy=sy,
        shear=shear + u(11, -aug.d_hshear, aug.d_hshear),
        phi=phi + u(12, -d_rot, d_rot),
        tx=tx,
        ty=ty + u(13, -aug.d_vtrans, aug.d_vtrans),
        brightness=brightness + u(14, -aug.d_brightness, aug.d_brightness),
        contrast=contrast * u(15, 1.0 / aug.d_contrast, aug.d_contrast),
    )
    return left, right
