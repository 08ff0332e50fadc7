"""Plain-loop reference implementations of the post-processing steps, written pixel by pixel from the rules.

They exist to check the vectorised kernels of ``stereo_lightning.postprocess.cbca``, ``.sgm`` and ``.disparity`` on
small inputs and are not used by the pipeline (they are far too slow for real images). Inputs and outputs are
numpy arrays with the same layouts as the kernels (``cost (B, D, H, W)``, ``image (B, H, W)``,
``disp (B, 1, H, W)``); label codes are those of ``stereo_lightning.postprocess.disparity`` (0 correct,
1 mismatch, 2 occlusion).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

__all__ = [
    "cbca_reference",
    "cross_arms_reference",
    "gated_gaussian_reference",
    "interpolate_mismatches_reference",
    "interpolate_occlusions_reference",
    "left_right_labels_reference",
    "median_reference",
    "sgm_reference",
    "subpixel_reference",
    "wta_reference",
]

CORRECT, MISMATCH, OCCLUSION = 0, 1, 2

MISMATCH_DIRECTIONS = (
    (0, 1), (-0.5, 1), (-1, 1), (-1, 0.5), (-1, 0), (-1, -0.5), (-1, -1), (-0.5, -1),
    (0, -1), (0.5, -1), (1, -1), (1, -0.5), (1, 0), (1, 0.5), (1, 1), (0.5, 1),
)


def _round_half_away(v: float) -> int:
    """C ``round``: halves go away from zero."""
    return math.floor(abs(v) + 0.5) * (1 if v >= 0 else -1)


def cross_arms_reference(image: np.ndarray, arm_length: int, tau: float) -> np.ndarray:
    """Cross arms ``(B, 4, H, W)`` = [left, right, up, down] exclusive stop coordinates."""
    batch, height, width = image.shape
    arms = np.zeros((batch, 4, height, width), dtype=np.int64)
    steps = ((-1, 0), (1, 0), (0, -1), (0, 1))
    for b, y, x in np.ndindex(batch, height, width):
        for k, (dx, dy) in enumerate(steps):
            xx, yy = x + dx, y + dy
            while 0 <= xx < width and 0 <= yy < height:
                dist = max(abs(xx - x), abs(yy - y))
                if dist > 1:
                    if abs(float(image[b, yy, xx]) - float(image[b, y, x])) >= tau:
                        break
                    if dist >= arm_length:
                        break
                xx += dx
                yy += dy
            arms[b, k, y, x] = xx if k < 2 else yy
    return arms


def cbca_reference(cost: np.ndarray, arms_ref: np.ndarray, arms_other: np.ndarray, direction: int) -> np.ndarray:
    """One CBCA pass: reference arms at ``p``, other arms at ``q = p + d·direction``."""
    batch, num_disp, height, width = cost.shape
    out = np.empty_like(cost)
    for b in range(batch):
        for d in range(num_disp):
            s = d * direction
            for y in range(height):
                for x in range(width):
                    xq = x + s
                    if xq < 0 or xq >= width:
                        out[b, d, y, x] = cost[b, d, y, x]
                        continue
                    y_s = max(arms_ref[b, 2, y, x], arms_other[b, 2, y, xq])
                    y_t = min(arms_ref[b, 3, y, x], arms_other[b, 3, y, xq])
                    total, count = 0.0, 0
                    for yy in range(y_s + 1, y_t):
                        x_s = max(arms_ref[b, 0, yy, x], arms_other[b, 0, yy, xq] - s)
                        x_t = min(arms_ref[b, 1, yy, x], arms_other[b, 1, yy, xq] - s)
                        for xx in range(x_s + 1, x_t):
                            total += float(cost[b, d, yy, xx])
                            count += 1
                    out[b, d, y, x] = total / count
    return out


def sgm_reference(cost: np.ndarray, image_ref: np.ndarray, image_other: np.ndarray, direction: int, p1: float,
                  p2: float, q1: float, q2: float, alpha1: float, tau_so: float) -> np.ndarray:
    """Four-path SGM with the kernel's rules (P2 absolute); ``image_ref`` gives D1, ``image_other`` D2."""
    batch, num_disp, height, width = cost.shape
    total = np.zeros(cost.shape, dtype=np.float64)
    # (dx, dy, name): name selects the vertical asymmetry.
    paths = ((1, 0, "lr"), (-1, 0, "rl"), (0, 1, "tb"), (0, -1, "bt"))
    for b in range(batch):
        for dx, dy, name in paths:
            agg = np.zeros((num_disp, height, width), dtype=np.float64)
            xs = range(width) if dx >= 0 else range(width - 1, -1, -1)
            ys = range(height) if dy >= 0 else range(height - 1, -1, -1)
            order = [(y, x) for y in ys for x in xs] if dx != 0 else [(y, x) for x in xs for y in ys]
            for y, x in order:
                px, py = x - dx, y - dy
                if not (0 <= px < width and 0 <= py < height):
                    agg[:, y, x] = cost[b, :, y, x]
                    continue
                prev = agg[:, py, px]
                low = prev.min()
                d1 = abs(float(image_ref[b, y, x]) - float(image_ref[b, py, px]))
                for d in range(num_disp):
                    xx = x + d * direction
                    if 0 <= xx < width and 0 <= xx - dx < width:
                        d2 = abs(float(image_other[b, y, xx]) - float(image_other[b, y - dy, xx - dx]))
                    else:
                        d2 = 10.0
                    if d1 < tau_so and d2 < tau_so:
                        pp1, pp2 = p1, p2
                    elif d1 > tau_so and d2 > tau_so:
                        pp1, pp2 = p1 / (q1 * q2), p2 / (q1 * q2)
                    else:
                        pp1, pp2 = p1 / q1, p2 / q1
                    best = min(prev[d], low + pp2)
                    if d - 1 >= 0:
                        best = min(best, prev[d - 1] + (pp1 / alpha1 if name == "tb" else pp1))
                    if d + 1 < num_disp:
                        best = min(best, prev[d + 1] + (pp1 / alpha1 if name == "bt" else pp1))
                    agg[d, y, x] = cost[b, d, y, x] + best - low
            total[b] += agg
    return (total / 4).astype(cost.dtype)


def wta_reference(cost: np.ndarray) -> np.ndarray:
    """Arg-min over disparities, first minimum on ties, as ``(B, 1, H, W)`` float."""
    batch, num_disp, height, width = cost.shape
    out = np.zeros((batch, 1, height, width), dtype=np.float32)
    for b, y, x in np.ndindex(batch, height, width):
        best = 0
        for d in range(1, num_disp):
            if cost[b, d, y, x] < cost[b, best, y, x]:
                best = d
        out[b, 0, y, x] = best
    return out


def left_right_labels_reference(disp_left: np.ndarray, disp_right: np.ndarray, max_disp: int,
                                conf_left: np.ndarray | None = None, conf_right: np.ndarray | None = None,
                                tau_consistency: float = 1.1, tau_confidence: float = 0.7,
                                tau_margin: float = 0.1, tau_mismatch: float = 1.1,
                                inclusive: bool = False) -> np.ndarray:
    """Outlier labels ``(B, H, W)``: 0 correct, 1 mismatch, 2 occlusion (``inclusive``: the paper's ``<=`` / ``>=``)."""

    def within(value: float, tau: float) -> bool:
        return value <= tau if inclusive else value < tau

    def above(value: float, tau: float) -> bool:
        return value >= tau if inclusive else value > tau

    batch, _, height, width = disp_left.shape
    labels = np.zeros((batch, height, width), dtype=np.int8)
    for b, y, x in np.ndindex(batch, height, width):
        d = float(disp_left[b, 0, y, x])
        di = int(d)
        if x - di < 0:
            labels[b, y, x] = OCCLUSION
            continue
        dr = float(disp_right[b, 0, y, x - di])
        confident = False
        if conf_left is not None and conf_right is not None:
            cl = float(conf_left[b, 0, y, x])
            confident = above(cl, tau_confidence) and above(cl - float(conf_right[b, 0, y, x - di]),
                                                            tau_margin)
        if within(abs(d - dr), tau_consistency) or confident:
            labels[b, y, x] = CORRECT
            continue
        labels[b, y, x] = OCCLUSION
        for dd in range(max_disp):
            if x - dd >= 0 and within(abs(dd - float(disp_right[b, 0, y, x - dd])), tau_mismatch):
                labels[b, y, x] = MISMATCH
                break
    return labels


def _labelled(labels: np.ndarray, code: int) -> Iterator[tuple[int, int, int]]:
    """``(b, y, x)`` of every pixel labelled ``code``, in raster order."""
    for b, y, x in zip(*np.nonzero(labels == code), strict=True):
        yield int(b), int(y), int(x)


def interpolate_occlusions_reference(disp: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Occluded pixels take the nearest correct pixel to the left, else to the right, else keep their value."""
    out = disp.copy()
    width = disp.shape[-1]
    for b, y, x in _labelled(labels, OCCLUSION):
        xx = x
        while xx >= 0 and labels[b, y, xx] != CORRECT:
            xx -= 1
        if xx < 0:
            xx = x
            while xx < width and labels[b, y, xx] != CORRECT:
                xx += 1
        if xx < width:
            out[b, 0, y, x] = disp[b, 0, y, xx]
    return out


def interpolate_mismatches_reference(disp: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Mismatched pixels take the median of the first non-mismatch pixel found along 16 directions."""
    out = disp.copy()
    height, width = disp.shape[-2:]
    for b, y, x in _labelled(labels, MISMATCH):
        vals = []
        for dx, dy in MISMATCH_DIRECTIONS:
            fx, fy = float(x), float(y)
            xi, yi = _round_half_away(fx), _round_half_away(fy)
            while 0 <= yi < height and 0 <= xi < width and labels[b, yi, xi] == MISMATCH:
                fx += dx
                fy += dy
                xi, yi = _round_half_away(fx), _round_half_away(fy)
            if 0 <= yi < height and 0 <= xi < width:
                vals.append(float(disp[b, 0, yi, xi]))
        if vals:
            vals.sort()
            out[b, 0, y, x] = vals[len(vals) // 2]
    return out


def subpixel_reference(disp: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """Parabola fit through the costs at ``d - 1, d, d + 1`` (``d`` truncated to an integer)."""
    out = np.zeros_like(disp)
    batch, num_disp, height, width = cost.shape
    for b, y, x in np.ndindex(batch, height, width):
        d = int(disp[b, 0, y, x])
        out[b, 0, y, x] = d
        if 1 <= d < num_disp - 1:
            cn = float(cost[b, d - 1, y, x])
            cz = float(cost[b, d, y, x])
            cp = float(cost[b, d + 1, y, x])
            denom = 2 * (cp + cn - 2 * cz)
            if denom > 1e-5:
                out[b, 0, y, x] = d - min(1.0, max(-1.0, (cp - cn) / denom))
    return out


def median_reference(disp: np.ndarray, size: int = 5) -> np.ndarray:
    """``size x size`` median over the in-image samples, ``sorted[n // 2]``."""
    radius = size // 2
    out = np.empty_like(disp)
    batch, _, height, width = disp.shape
    for b, y, x in np.ndindex(batch, height, width):
        vals = sorted(
            float(disp[b, 0, yy, xx])
            for yy in range(y - radius, y + radius + 1)
            for xx in range(x - radius, x + radius + 1)
            if 0 <= yy < height and 0 <= xx < width
        )
        out[b, 0, y, x] = vals[len(vals) // 2]
    return out


def gated_gaussian_reference(disp: np.ndarray, sigma: float, threshold: float) -> np.ndarray:
    """Gaussian mean over a ``(2⌈3σ⌉+1)²`` window of the in-image pixels with ``|D(q) - D(p)| < threshold``."""
    radius = math.ceil(3 * sigma)
    out = np.empty_like(disp)
    batch, _, height, width = disp.shape
    for b, y, x in np.ndindex(batch, height, width):
        center = float(disp[b, 0, y, x])
        total, weight = 0.0, 0.0
        for yy in range(y - radius, y + radius + 1):
            for xx in range(x - radius, x + radius + 1):
                if 0 <= yy < height and 0 <= xx < width:
                    v = float(disp[b, 0, yy, xx])
                    if abs(v - center) < threshold:
                        w = math.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma * sigma))
                        total += w * v
                        weight += w
        out[b, 0, y, x] = total / weight
    return out
