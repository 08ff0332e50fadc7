"""Procedural stereo pairs with exact ground truth (the embedded data of the quickstart and tests).

A scene is a background plane plus a few slanted planar surfaces, each with a bounded
"superellipse" outline and its own band-limited colour texture. Everything is defined in
**disparity space** over left-image coordinates: surface ``s`` has the disparity plane
``d_s(x, y) = a_s + b_s x + c_s y`` and a texture ``T_s(x, y)`` that is a continuous function of
the left coordinates (smooth value noise over several octaves plus anti-aliased discs).

* Left view: at each pixel the covering surface with the largest disparity (the nearest) wins.
* Right view: right pixel ``x_r`` sees surface ``s`` at the left coordinate solving
  ``x_r = x - d_s(x, y)``, i.e. ``x = (x_r + a_s + c_s y) / (1 - b_s)``; among the surfaces whose
  outline covers that point the nearest wins, and the pixel takes ``T_s`` there. This is a
  z-ordered render of the same geometry, so occlusions are exact and both views sample the same
  continuous textures.
* ``disp`` / ``disp_right`` are the exact (sub-pixel) disparities of the winning surfaces.
* ``nonocc``: a left pixel is visible in the right view when ``x - d >= 0`` and no surface is
  nearer than its own at the right-view point ``x - d``.

Each pair is drawn from ``numpy.random.default_rng([seed, index])``, so pair ``i`` is the same
whatever the reading order. Small Gaussian noise and a gain/bias change of the right view add a
photometric difference.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np

from stereo_lightning.data.datasets.base import (
    DatasetOptions,
    SceneRecord,
    StereoDataset,
    Unpack,
    gt_fields,
    image_to_tensor,
)
from stereo_lightning.errors import InputError
from stereo_lightning.types import StereoSample

__all__ = ["SyntheticStereoDataset", "render_synthetic_pair"]

_OCTAVES = (2.0, 4.0, 8.0, 16.0, 32.0)
_OCTAVE_WEIGHTS = np.array([1.0, 1.2, 1.3, 1.1, 0.9])
#: Superellipse exponents of the outlines (diamond-like to rounded-rectangle-like).
_POWERS = (1.0, 1.5, 2.0, 3.0, 4.0)


@dataclass
class _Texture:
    """Texture of one surface: a gray lattice (``lattice[j, i]`` at ``(x0 + i, y0 + j)``) and a colour ramp."""

    x0: float
    y0: float
    lattice: np.ndarray  # (gh, gw) float32 gray values in [0, 1]
    low: np.ndarray  # (3,) colour of gray 0
    high: np.ndarray  # (3,) colour of gray 1


class _TextureAtlas:
    """All surface lattices packed together, sampled for every pixel in one vectorised pass.

    Between lattice points the gray value is interpolated with smoothstep weights, which makes
    each surface texture a C1-continuous function of left-image coordinates that both views
    sample exactly (the left view at integer points, the right view at the warped sub-pixel
    points). The colour ramp is linear, so it commutes with the interpolation.
    """

    def __init__(self, textures: Sequence[_Texture]) -> None:
        self.flat = np.concatenate([t.lattice.ravel() for t in textures])
        sizes = [t.lattice.size for t in textures]
        self.offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self.x0 = np.array([t.x0 for t in textures])
        self.y0 = np.array([t.y0 for t in textures])
        self.gw = np.array([t.lattice.shape[1] for t in textures], dtype=np.int64)
        self.gh = np.array([t.lattice.shape[0] for t in textures], dtype=np.int64)
        self.low = np.stack([t.low for t in textures]).astype(np.float32)
        self.span = np.stack([t.high - t.low for t in textures]).astype(np.float32)

    def __call__(self, surface: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Colour of ``surface`` (int array) at points ``(x, y)`` (same shape) -> ``shape + (3,)``."""
        gw = self.gw[surface]
        u = x - self.x0[surface]
        v = y - self.y0[surface]
        iu = np.clip(np.floor(u).astype(np.int64), 0, gw - 2)
        iv = np.clip(np.floor(v).astype(np.int64), 0, self.gh[surface] - 2)
        fu = np.clip(u - iu, 0.0, 1.0).astype(np.float32)
        fv = np.clip(v - iv, 0.0, 1.0).astype(np.float32)
        fu = fu * fu * (3.0 - 2.0 * fu)
        fv = fv * fv * (3.0 - 2.0 * fv)
        base = self.offset[surface] + iv * gw + iu
        flat = self.flat
        top = flat[base] * (1.0 - fu) + flat[base + 1] * fu
        bottom = flat[base + gw] * (1.0 - fu) + flat[base + gw + 1] * fu
        gray = top * (1.0 - fv) + bottom * fv
        return self.low[surface] + self.span[surface] * gray[..., None]


def _make_texture(rng: np.random.Generator, box: tuple[float, float, float, float], disc_scale: float) -> _Texture:
    """Multi-octave value noise (2 to 32 px, cubic-upsampled lattices) plus anti-aliased discs over ``box``."""
    x0, x1, y0, y1 = box
    gw = int(np.ceil(x1 - x0)) + 2
    gh = int(np.ceil(y1 - y0)) + 2
    total = np.zeros((gh, gw), dtype=np.float32)
    for cell, weight in zip(_OCTAVES, _OCTAVE_WEIGHTS, strict=True):
        coarse = rng.random((int(np.ceil(gh / cell)) + 2, int(np.ceil(gw / cell)) + 2), dtype=np.float32)
        # cubic upsampling of the coarse lattice, so the octave is band-limited at ``cell`` px
        up = cv2.resize(coarse, None, fx=cell, fy=cell, interpolation=cv2.INTER_CUBIC)
        total += np.float32(weight) * up[:gh, :gw]
    total /= np.float32(_OCTAVE_WEIGHTS.sum())
    lattice = np.clip(0.5 + (total - 0.5) * np.float32(rng.uniform(2.5, 3.5)), 0.0, 1.0)
    for _ in range(int(rng.integers(0, 7))):
        cx, cy = rng.uniform(0, gw - 1), rng.uniform(0, gh - 1)
        radius = rng.uniform(1.5, max(2.0, disc_scale))
        level = np.float32(rng.uniform(0.0, 1.0))
        r0, r1 = max(0, int(cy - radius - 2)), min(gh, int(cy + radius + 3))
        c0, c1 = max(0, int(cx - radius - 2)), min(gw, int(cx + radius + 3))
        yy, xx = np.mgrid[r0:r1, c0:c1]
        alpha = np.clip(radius - np.hypot(xx - cx, yy - cy) + 0.5, 0.0, 1.0).astype(np.float32)  # anti-aliased edge
        lattice[r0:r1, c0:c1] = lattice[r0:r1, c0:c1] * (1.0 - alpha) + level * alpha
    low = rng.uniform(0.0, 0.4, 3)
    high = rng.uniform(0.55, 1.0, 3)
    return _Texture(x0, y0, lattice, low, high)


def _fit_plane(
    centre: tuple[float, float],
    d_centre: float,
    grad_x: float,
    grad_y: float,
    box: tuple[float, float, float, float],
    lo: float,
    hi: float,
) -> tuple[float, float, float]:
    """Plane ``d = a + b x + c y`` through ``d_centre`` at ``centre``.

    The gradients are shrunk so that ``d`` stays in ``[lo, hi]`` on ``box = (x0, x1, y0, y1)``.
    """
    cx, cy = centre
    x0, x1, y0, y1 = box
    spread = abs(grad_x) * max(abs(x0 - cx), abs(x1 - cx)) + abs(grad_y) * max(abs(y0 - cy), abs(y1 - cy))
    room = min(d_centre - lo, hi - d_centre)
    if spread > room:
        scale = max(room, 0.0) / spread
        grad_x, grad_y = grad_x * scale, grad_y * scale
    return d_centre - grad_x * cx - grad_y * cy, grad_x, grad_y


def _power(t: np.ndarray, p: float) -> np.ndarray:
    """``t ** p`` for the outline exponents, with cheap products instead of ``np.power``."""
    if p == 1.0:
        return t
    if p == 1.5:
        return t * np.sqrt(t)
    sq = t * t
    if p == 2.0:
        return sq
    return sq * t if p == 3.0 else sq * sq


def _cover(params: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Outline test of every surface at points ``(x[s], y)``.

    The outline of a blob is the superellipse ``|u / rx|^p + |v / ry|^p <= 1`` in coordinates
    rotated by ``theta`` around its centre; it lies within ``|y - cy| <= half_h``.

    Args:
        params: ``(S, 8)`` rows ``is_blob, cx, cy, rx, ry, theta, p, half_h``; non-blobs (the
            background) cover everything.
        x: ``(S, H or 1, W)`` left-image x per surface.
        y: ``(1, H, 1)`` row coordinates (increasing).

    Returns:
        ``(S, H, W)`` bool.
    """
    rows = y[0, :, 0]
    shape = (len(params), rows.shape[0], x.shape[2])
    out = np.ones(shape, dtype=bool)
    for s in np.flatnonzero(params[:, 0] > 0):
        _, cx, cy, rx, ry, theta, p, half_h = params[s]
        out[s] = False
        r0, r1 = np.searchsorted(rows, [cy - half_h - 1.0, cy + half_h + 1.0])
        if r0 >= r1:
            continue
        xs = x[s] if x.shape[1] == 1 else x[s, r0:r1]
        dx = (xs - cx).astype(np.float32)
        dy = (y[0, r0:r1] - cy).astype(np.float32)
        u = np.abs(dx * np.float32(np.cos(theta) / rx) + dy * np.float32(np.sin(theta) / rx))
        v = np.abs(dy * np.float32(np.cos(theta) / ry) - dx * np.float32(np.sin(theta) / ry))
        out[s, r0:r1] = _power(u, p) + _power(v, p) <= 1.0
    return out


def render_synthetic_pair(
    height: int = 96,
    width: int = 160,
    max_disp: int = 32,
    seed: int = 0,
    index: int = 0,
    noise_std: float = 0.01,
    photometric: float = 0.05,
) -> dict[str, np.ndarray]:
    """Render one procedural stereo pair (see the module docstring).

    Args:
        height: image height.
        width: image width.
        max_disp: exclusive disparity bound; every disparity lies in ``[0, max_disp - 1]``.
        seed: dataset seed.
        index: pair index; ``(seed, index)`` fully determines the pair.
        noise_std: standard deviation of the Gaussian noise added to both views.
        photometric: largest relative gain change (and half of it as bias) of the right view.

    Returns:
        ``left``/``right`` ``(H, W, 3)`` float32 in ``[0, 1]``, ``disp``/``disp_right`` ``(H, W)``
        float32 and ``nonocc`` ``(H, W)`` bool.
    """
    if height < 8 or width < 8:
        raise InputError(f"render_synthetic_pair: height and width must be >= 8, got {height}x{width}")
    if not 2 <= max_disp < width:
        raise InputError(f"render_synthetic_pair: max_disp must be in [2, width), got {max_disp} for width {width}")
    if noise_std < 0 or photometric < 0:
        raise InputError(
            f"render_synthetic_pair: noise_std and photometric must be >= 0, got {noise_std}, {photometric}"
        )
    if seed < 0 or index < 0:
        raise InputError(f"render_synthetic_pair: seed and index must be >= 0, got {seed}, {index}")
    rng = np.random.default_rng([int(seed), int(index)])
    hi = float(max_disp - 1) - 1e-3
    h, w = float(height), float(width)
    # Left-image coordinates that either view can show: x in [0, W - 1 + max_disp), y in [0, H - 1].
    view_box = (-2.0, w + hi + 2.0, -2.0, h + 2.0)

    # --- geometry: background plane (covers every point a right pixel can see) + foreground blobs
    planes = [
        _fit_plane(
            (w / 2, h / 2), float(rng.uniform(0.05, 0.25)) * hi,
            float(rng.uniform(-0.03, 0.03)), float(rng.uniform(-0.05, 0.12)) * hi / h,
            (0.0, w - 1.0 + hi, 0.0, h - 1.0), 0.02 * hi, 0.35 * hi,
        )
    ]
    outlines = [np.array([0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 2.0, 0.0])]
    textures = [_make_texture(rng, view_box, disc_scale=0.06 * min(h, w))]
    n_fg = int(rng.integers(3, 6))
    depths = np.sort(rng.uniform(0.3, 1.0, n_fg)) * hi
    for k in range(n_fg):
        cx, cy = float(rng.uniform(0.05, 0.95) * w), float(rng.uniform(0.05, 0.95) * h)
        rx, ry = float(rng.uniform(0.08, 0.3) * w), float(rng.uniform(0.12, 0.45) * h)
        theta, p = float(rng.uniform(0, np.pi)), float(rng.choice(_POWERS))
        # the outline lies inside the rotated rectangle |u| <= rx, |v| <= ry
        half_w = abs(rx * np.cos(theta)) + abs(ry * np.sin(theta))
        half_h = abs(rx * np.sin(theta)) + abs(ry * np.cos(theta))
        box = (cx - half_w, cx + half_w, cy - half_h, cy + half_h)
        planes.append(
            _fit_plane(
                (cx, cy), float(depths[k]), float(rng.uniform(-0.12, 0.12)), float(rng.uniform(-0.12, 0.12)),
                box, max(0.5, 0.25 * hi), hi,
            )
        )
        outlines.append(np.array([1.0, cx, cy, rx, ry, theta, p, half_h]))
        tex_box = (
            max(box[0] - 2, view_box[0]), min(box[1] + 2, view_box[1]),
            max(box[2] - 2, view_box[2]), min(box[3] + 2, view_box[3]),
        )
        textures.append(_make_texture(rng, tex_box, disc_scale=0.3 * min(rx, ry) + 2))
    plane = np.array(planes)  # (S, 3): a, b, c
    outline = np.stack(outlines)
    a, b, c = (plane[:, i].reshape(-1, 1, 1) for i in range(3))
    s_count = len(planes)
    xs = np.arange(width, dtype=np.float64)[None, None, :]
    ys = np.arange(height, dtype=np.float64)[None, :, None]

    # left view: the covering surface with the largest disparity wins
    cover = _cover(outline, np.broadcast_to(xs, (s_count, 1, width)), ys)
    masked = np.where(cover, a + b * xs + c * ys, -np.inf)
    win_left = masked.argmax(axis=0)
    disp = np.take_along_axis(masked, win_left[None], axis=0)[0]

    # right view: each surface warped by its own disparity (x_r = x - d_s(x, y)), the nearest wins
    x_of_right = (xs + a + c * ys) / (1.0 - b)
    cover = _cover(outline, x_of_right, ys)
    masked = np.where(cover, x_of_right - xs, -np.inf)
    win_right = masked.argmax(axis=0)
    disp_right = np.take_along_axis(masked, win_right[None], axis=0)[0]
    x_src_right = np.take_along_axis(x_of_right, win_right[None], axis=0)[0]

    # occlusion: is any surface nearer than the pixel's own one at the right-view point x - d?
    xr = xs[0] - disp
    x_at = (xr[None] + a + c * ys) / (1.0 - b)
    nearer = _cover(outline, x_at, ys) & ((x_at - xr[None]) > disp[None] + 1e-6)
    nonocc = (xr >= 0.0) & ~nearer.any(axis=0)

    # shading: every pixel samples the texture of the surface it sees
    atlas = _TextureAtlas(textures)
    y_grid = np.broadcast_to(ys[0], (height, width))
    left = atlas(win_left, np.broadcast_to(xs[0], (height, width)), y_grid)
    right = atlas(win_right, x_src_right, y_grid)

    gain = np.float32(1.0 + rng.uniform(-photometric, photometric))
    bias = np.float32(rng.uniform(-photometric, photometric) / 2)
    if noise_std > 0:
        left += np.float32(noise_std) * rng.standard_normal(left.shape, dtype=np.float32)
        right += np.float32(noise_std) * rng.standard_normal(right.shape, dtype=np.float32)
    right = right * gain + bias
    return {
        "left": np.clip(left, 0.0, 1.0),
        "right": np.clip(right, 0.0, 1.0),
        "disp": disp.astype(np.float32),
        "disp_right": disp_right.astype(np.float32),
        "nonocc": nonocc,
    }


class SyntheticStereoDataset(StereoDataset):
    """Procedurally generated stereo pairs with exact dense ground truth (no files needed).

    See :mod:`stereo_lightning.data.datasets.synthetic` for the scene model. ``valid`` is all
    True, ``nonocc`` is exact from the geometry, ``disp_right`` is the right-view ground truth.
    Sample ids are ``synthetic_<seed>_<index>``; pair ``i`` depends only on ``(seed, i)``.

    Args:
        root: unused (accepted so that every dataset takes a ``root``); must be None.
        num_pairs: number of pairs.
        height: image height.
        width: image width.
        max_disp: exclusive disparity bound.
        seed: generator seed.
        split, ids, channels, val_fraction, split_seed, num_val, transform: see :class:`StereoDataset`.
        noise_std: Gaussian noise standard deviation of both views.
        photometric: largest relative gain change of the right view (bias up to half of it).

    Layout::

        (none: pairs are generated in memory)
    """

    requires_root = False
    name = "synthetic"
    augmentation_preset = "kitti"

    def __init__(
        self,
        root: str | Path | None = None,
        num_pairs: int = 16,
        height: int = 96,
        width: int = 160,
        max_disp: int = 32,
        seed: int = 0,
        *,
        noise_std: float = 0.01,
        photometric: float = 0.05,
        **kwargs: Unpack[DatasetOptions],
    ) -> None:
        if root is not None:
            raise InputError(f"SyntheticStereoDataset: root must be None (pairs are generated), got {root!r}")
        if num_pairs <= 0:
            raise InputError(f"SyntheticStereoDataset: num_pairs must be positive, got {num_pairs}")
        # validate the rendering options once, up front
        if height < 8 or width < 8 or not 2 <= max_disp < width or noise_std < 0 or photometric < 0 or seed < 0:
            render_synthetic_pair(height, width, max_disp, seed, 0, noise_std, photometric)
        self.num_pairs = int(num_pairs)
        self.height = int(height)
        self.width = int(width)
        self.max_disp = int(max_disp)
        self.seed = int(seed)
        self.noise_std = float(noise_std)
        self.photometric = float(photometric)
        super().__init__(None, **kwargs)

    def _options(self) -> dict[str, Any]:
        return {
            **super()._options(),
            "num_pairs": self.num_pairs,
            "height": self.height,
            "width": self.width,
            "max_disp": self.max_disp,
            "seed": self.seed,
            "noise_std": self.noise_std,
            "photometric": self.photometric,
        }

    def _scan(self) -> list[SceneRecord]:
        return [
            SceneRecord(id=f"synthetic_{self.seed}_{i:05d}", files={}, max_disp=self.max_disp, meta={"index": i})
            for i in range(self.num_pairs)
        ]

    def _load(self, record: SceneRecord) -> StereoSample:
        pair = render_synthetic_pair(
            self.height, self.width, self.max_disp, self.seed, int(record.meta["index"]),
            noise_std=self.noise_std, photometric=self.photometric,
        )
        sample: dict[str, Any] = {
            "id": record.id,
            "left": image_to_tensor(pair["left"], self.channels, what=record.id),
            "right": image_to_tensor(pair["right"], self.channels, what=record.id),
        }
        dense = np.ones(pair["disp"].shape, dtype=bool)
        sample.update(gt_fields(pair["disp"], dense, pair["nonocc"], pair["disp_right"]))
        sample["max_disp"] = self.max_disp
        return cast(StereoSample, sample)

