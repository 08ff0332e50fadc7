"""``stereo-lightning sgbm``: the OpenCV semi-global block matching baseline, scored like :class:`PipelineTask`.

The matcher and its settings are :func:`stereo_lightning.baselines.sgbm_disparity`; this module is the command: it
reads the pairs, runs the matcher on each, prints the table and writes the predictions.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any, Literal

import torch

from stereo_lightning.argtypes import NonNegativeInt, PositiveInt
from stereo_lightning.baselines import SGBMMode, check_sgbm_settings, sgbm_disparity, sgbm_minimum_size
from stereo_lightning.errors import InputError

if TYPE_CHECKING:
    from stereo_lightning.tasks.scene_sizes import SceneSize

__all__ = ["sgbm"]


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
    mode: SGBMMode = "hh",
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
    from stereo_lightning.tasks.scene_sizes import check_scenes, scene_sizes

    check_sgbm_settings(block_size, mode, "sgbm")  # before any pair is read
    if left is not None or right is not None:
        source: dict[str, Any] = {"left": left, "right": right}
    elif dataset is not None:
        source = {"dataset": dataset, "root": root, "split": split}
    else:
        source = {"manifest": manifest, "include": include, "exclude": exclude}
    data = StereoPairDataModule(**source, max_disp=max_disp, channels=3)
    if overwrite and resume:
        raise InputError("sgbm: --overwrite and --resume exclude each other")
    data.setup("test")  # every pair's files, before the first is matched
    pairs = data.pairs
    scenes = scene_sizes(pairs)
    if scenes is not None:  # every pair's size against the matcher's, before anything is matched or written
        check_scenes(scenes, lambda scene: _too_small(scene, block_size), "sgbm")
    ts = [float(t) for t in (thresholds or (1.0, 2.0, 3.0, 4.0))]
    writer = DisparityWriter(output_dir, overwrite=overwrite, resume=resume) if output_dir is not None else None
    settings: dict[str, Any] = {"block_size": block_size, "mode": mode, "uniqueness_ratio": uniqueness_ratio,
                                "speckle_window": speckle_window, "speckle_range": speckle_range,
                                "disp12_max_diff": disp12_max_diff, "fill": fill}
    skip: set[str] = set()
    if writer is not None:
        # the method's name in the run record, as earlier versions wrote it (their folders resume)
        method = {"model": {"class_path": "stereo_lightning.tools.sgbm.sgbm_disparity", "init_args": settings},
                  "data": {**{k: v for k, v in source.items() if k not in SCENE_SELECTION_KEYS}, "max_disp": max_disp},
                  "weights": {}}
        skip = writer.begin_run(method, config={**method, "output_dir": output_dir}, command="sgbm").skip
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
        disp = sgbm_disparity(sample["left"], sample["right"], int(sample["max_disp"]), **settings)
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


def _too_small(scene: SceneSize, block_size: int) -> str | None:
    """What is wrong with a pair too small for OpenCV SGBM; a bound known only from the ground truth counts as 1."""
    max_disp = scene.max_disp if scene.max_disp is not None else 1
    height, width = sgbm_minimum_size(max_disp, block_size)
    if scene.size[0] >= height and scene.size[1] >= width:
        return None
    search = f"max_disp {scene.max_disp}" if scene.max_disp is not None else "the smallest max_disp"
    return (f"{scene.describe()}: OpenCV SGBM needs images at least {width} pixels wide here ({search} searches "
            f"{width - block_size // 2 - 1} disparities, a multiple of 16, and block_size {block_size} adds half a "
            "block)")
