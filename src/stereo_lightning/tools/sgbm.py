"""``stereo-lightning sgbm``: the OpenCV semi-global block matching baseline, scored like :class:`PipelineTask`.

Settings: ``StereoSGBM`` in full-scale 8-path mode (``MODE_HH``), 5×5 blocks, ``P1 = 8·3·5²`` and
``P2 = 32·3·5²`` (the OpenCV recommendation for 3-channel images), ``numDisparities`` = ``max_disp`` rounded up to
a multiple of 16, and OpenCV's ``stereo_match`` sample values for the rest (pre-filter cap 63, uniqueness 10 %,
speckle window 100 / range 32, left-right tolerance 1 px). Pixels without a disparity (failed uniqueness or
left-right check, speckles, the left border) are background-filled: each takes the smaller of the disparities of
its nearest valid neighbours on the same row, i.e. the farther surface, as occluded pixels usually belong to it.
"""

from __future__ import annotations

import math
import time
from typing import Any, Literal

import cv2
import numpy as np
import torch

from stereo_lightning.argtypes import NonNegativeInt, PositiveInt

__all__ = ["background_fill", "sgbm", "sgbm_disparity"]

_MODES = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "hh": cv2.STEREO_SGBM_MODE_HH, "sgbm3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
          "hh4": cv2.STEREO_SGBM_MODE_HH4}


def background_fill(disp: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Fill each invalid pixel with the smaller of its nearest valid left and right neighbours on its row.

    Args:
        disp: ``(H, W)`` disparities.
        valid: ``(H, W)`` bool; default: finite and non-negative ``disp``.

    Returns:
        A float32 copy; rows without any valid pixel stay NaN.
    """
    d = np.asarray(disp, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"background_fill: disp must be (H, W), got shape {d.shape}")
    ok = np.isfinite(d) & (d >= 0) if valid is None else np.asarray(valid, dtype=bool) & np.isfinite(d)
    if ok.shape != d.shape:
        raise ValueError(f"background_fill: valid has shape {ok.shape}, disp {d.shape}")
    width = d.shape[1]
    cols = np.broadcast_to(np.arange(width), d.shape)
    before = np.maximum.accumulate(np.where(ok, cols, -1), axis=1)
    after = np.minimum.accumulate(np.where(ok, cols, width)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(d.shape[0])[:, None]
    left = np.where(before >= 0, d[rows, np.clip(before, 0, width - 1)], np.inf)
    right = np.where(after < width, d[rows, np.clip(after, 0, width - 1)], np.inf)
    filled = np.minimum(left, right)
    out = np.where(ok, d, filled)
    return np.where(np.isinf(out), np.nan, out).astype(np.float32)


def _to_u8(image: Any) -> np.ndarray:
    """``(C, H, W)`` tensor or ``(H, W, C)`` array in ``[0, 1]`` -> ``(H, W, 3)`` uint8 BGR for OpenCV."""
    a = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    if a.ndim == 3 and a.shape[0] in (1, 3) and a.shape[-1] not in (1, 3):
        a = a.transpose(1, 2, 0)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.dtype != np.uint8:
        a = np.rint(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8)
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    return np.ascontiguousarray(a[:, :, ::-1])


def sgbm_disparity(
    left: Any,
    right: Any,
    max_disp: int,
    *,
    block_size: int = 5,
    mode: Literal["sgbm", "hh", "sgbm3way", "hh4"] = "hh",
    uniqueness_ratio: int = 10,
    speckle_window: int = 100,
    speckle_range: int = 32,
    disp12_max_diff: int = 1,
    pre_filter_cap: int = 63,
    fill: bool = True,
) -> np.ndarray:
    """OpenCV ``StereoSGBM`` disparity of one pair (module docstring for the settings).

    Args:
        left: left image, ``(C, H, W)`` tensor or ``(H, W, C)`` array in ``[0, 1]`` (or uint8), RGB or gray.
        right: right image.
        max_disp: exclusive disparity bound (rounded up to a multiple of 16 for OpenCV).
        block_size: odd matching block side.
        mode: ``hh`` (8 paths, full DP), ``sgbm`` (5 paths), ``sgbm3way``, ``hh4``.
        uniqueness_ratio: OpenCV ``uniquenessRatio`` (percent).
        speckle_window: ``speckleWindowSize`` (0 disables the speckle filter).
        speckle_range: ``speckleRange``.
        disp12_max_diff: left-right tolerance (negative disables the check).
        pre_filter_cap: ``preFilterCap``.
        fill: background-fill the invalid pixels (:func:`background_fill`); otherwise they are NaN.

    Returns:
        ``(H, W)`` float32 disparities (NaN = none).
    """
    if mode not in _MODES:
        raise ValueError(f"sgbm_disparity: mode must be one of {sorted(_MODES)}, got {mode!r}")
    if block_size < 1 or block_size % 2 == 0:
        raise ValueError(f"sgbm_disparity: block_size must be odd and positive, got {block_size}")
    if isinstance(max_disp, bool) or int(max_disp) < 1:
        raise ValueError(f"sgbm_disparity: max_disp must be a positive int, got {max_disp!r}")
    left_u8, right_u8 = _to_u8(left), _to_u8(right)
    if left_u8.shape != right_u8.shape:
        raise ValueError(f"sgbm_disparity: left {left_u8.shape[:2]} and right {right_u8.shape[:2]} sizes differ")
    num_disp = 16 * math.ceil(int(max_disp) / 16)
    channels = 3
    matcher = cv2.StereoSGBM.create(
        minDisparity=0,
        numDisparities=num_disp,
        blockSize=block_size,
        P1=8 * channels * block_size**2,
        P2=32 * channels * block_size**2,
        disp12MaxDiff=disp12_max_diff,
        preFilterCap=pre_filter_cap,
        uniquenessRatio=uniqueness_ratio,
        speckleWindowSize=speckle_window,
        speckleRange=speckle_range,
        mode=_MODES[mode],
    )
    raw = matcher.compute(left_u8, right_u8).astype(np.float32) / 16.0
    valid = raw >= 0
    if fill:
        return background_fill(raw, valid)
    return np.where(valid, raw, np.nan).astype(np.float32)


def sgbm(
    manifest: str | None = "../shared/realdata/scenes.json",
    include: str | None = "Middlebury",
    exclude: str | None = None,
    dataset: str | None = None,
    root: str | None = None,
    split: Literal["all", "train", "val"] = "all",
    left: str | None = None,
    right: str | None = None,
    max_disp: PositiveInt | None = None,
    block_size: PositiveInt = 5,
    mode: Literal["sgbm", "hh", "sgbm3way", "hh4"] = "hh",
    uniqueness_ratio: NonNegativeInt = 10,
    speckle_window: NonNegativeInt = 100,
    speckle_range: NonNegativeInt = 32,
    disp12_max_diff: int = 1,
    fill: bool = True,
    thresholds: list[float] | None = None,
    output_dir: str | None = None,
    json_out: str | None = None,
    overwrite: bool = False,
    resume: bool = False,
) -> list[dict[str, Any]]:
    """Run OpenCV SGBM on stereo pairs with ground truth and print the per-pair table (ALL and NOC masks).

    The source is a manifest (default: the Middlebury pairs of ``../shared/realdata/scenes.json``), a registered
    ``dataset`` + ``root``, or one ``left`` + ``right`` pair (scored only when it has ground truth, i.e. never:
    use it with ``output_dir`` to look at the result).

    Args:
        manifest: ``scenes.json`` path (ignored when ``dataset`` or ``left`` is given).
        include: regex on scene id / family (manifest).
        exclude: regex on scene id / family (manifest).
        dataset: a registered dataset name (with ``root``).
        root: its root.
        split: its split.
        left: left image of a single pair.
        right: right image of a single pair.
        max_disp: disparity bound overriding the pairs' (required for a single pair).
        block_size: SGBM block side (5).
        mode: SGBM mode (``hh`` = ``MODE_HH``).
        uniqueness_ratio: OpenCV ``uniquenessRatio``.
        speckle_window: ``speckleWindowSize``.
        speckle_range: ``speckleRange``.
        disp12_max_diff: left-right tolerance (-1 disables).
        fill: background-fill invalid pixels (else they are holes, counted wrong).
        thresholds: bad-pixel thresholds (default 1, 2, 3, 4).
        output_dir: write ``<id>.pfm`` and ``<id>.png`` (colourised) there, with the run record ``run.json``
            (:mod:`~stereo_lightning.callbacks.run_record`); a folder holding predictions of another run is refused
            before any pair runs.
        json_out: write the rows as JSON there.
        overwrite: replace the predictions of another run in ``output_dir`` (they are deleted first).
        resume: skip the pairs already complete in ``output_dir`` from a run with the same settings (their rows
            are then missing from the table).

    Returns:
        One row per pair: ``id``, ``seconds`` and the :func:`~stereo_lightning.reporting.pair_metrics` keys.
    """
    from stereo_lightning.callbacks.run_record import SCENE_SELECTION_KEYS
    from stereo_lightning.callbacks.writer import DisparityWriter
    from stereo_lightning.data import StereoPairDataModule
    from stereo_lightning.reporting import format_metrics_table, pair_metrics, threshold_key, write_rows_json
    from stereo_lightning.signals import check_stop

    if left is not None or right is not None:
        source: dict[str, Any] = {"left": left, "right": right}
    elif dataset is not None:
        source = {"dataset": dataset, "root": root, "split": split}
    else:
        source = {"manifest": manifest, "include": include, "exclude": exclude}
    data = StereoPairDataModule(**source, max_disp=max_disp, channels=3)
    data.setup("test")  # every pair's files, before the first is matched
    pairs = data.pairs
    ts = [float(t) for t in (thresholds or (1.0, 2.0, 3.0, 4.0))]
    writer = DisparityWriter(output_dir, overwrite=overwrite, resume=resume) if output_dir is not None else None
    skip: set[str] = set()
    if writer is not None:
        settings = {"block_size": block_size, "mode": mode, "uniqueness_ratio": uniqueness_ratio,
                    "speckle_window": speckle_window, "speckle_range": speckle_range,
                    "disp12_max_diff": disp12_max_diff, "fill": fill}
        method = {"model": {"class_path": "stereo_lightning.tools.sgbm.sgbm_disparity", "init_args": settings},
                  "data": {**{k: v for k, v in source.items() if k not in SCENE_SELECTION_KEYS}, "max_disp": max_disp},
                  "weights": {}}
        skip = writer.begin_run(method, config={**method, "output_dir": output_dir}).skip
    rows: list[dict[str, Any]] = []
    for index, pair_id in enumerate(pairs.ids):
        check_stop(f"after {index} of {len(pairs)} pairs; " + (
            f"the {len(writer.written)} files written to {output_dir} are complete; rerun the same command with "
            "--resume true to go on" if writer is not None
            else "nothing was written (the table and --json_out come at the end); rerun the same command"))
        if pair_id in skip:
            continue
        sample = pairs[index]
        start = time.perf_counter()
        disp = sgbm_disparity(sample["left"], sample["right"], int(sample["max_disp"]), block_size=block_size,
                              mode=mode, uniqueness_ratio=uniqueness_ratio, speckle_window=speckle_window,
                              speckle_range=speckle_range, disp12_max_diff=disp12_max_diff, fill=fill)
        seconds = time.perf_counter() - start
        row: dict[str, Any] = {"id": sample["id"], "seconds": seconds}
        pred = torch.from_numpy(disp)[None]
        if "disp" in sample:
            row.update(pair_metrics(pred, sample["disp"], sample["valid"][None], sample["nonocc"][None], ts))
        rows.append(row)
        if writer is not None:
            writer.write_prediction({"id": sample["id"], "disp": pred, "max_disp": int(sample["max_disp"]),
                                     "seconds": seconds})
    if writer is not None:
        writer.end_run()
        if skip:
            print(f"{len(skip)} pairs already complete in {output_dir} were skipped")
    scored = [r for r in rows if f"{threshold_key(ts[0])}_all" in r]
    if scored:
        for mask in ("all", "noc"):
            print(format_metrics_table(scored, ts, mask, title=f"**OpenCV SGBM: {mask.upper()} pixels** (rates in %)"))
            print()
    else:
        print("\n".join(f"{r['id']}: {r['seconds']:.2f} s (no ground truth)" for r in rows))
    if json_out is not None:
        write_rows_json(json_out, rows)
    return rows
