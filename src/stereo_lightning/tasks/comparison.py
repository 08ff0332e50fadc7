"""The Middlebury fast pipeline with winner-takes-all, with a GDN and with GDN + confidence refinement, beside SGBM.

On pairs with ground truth, one matching network's volumes go through :meth:`StereoPipeline.preset`
(``middlebury_fast``) three times: with winner-takes-all, with the GDN's disparity (``confidence_refinement="off"``:
the plain left-right check) and with the GDN plus confidence refinement (``"auto"``: the τ2 / τ3 calibrated in the
GDN checkpoint where it has them, else the paper's 0.7 / 0.1), next to OpenCV StereoSGBM
(:func:`~stereo_lightning.baselines.sgbm_disparity`). With the pipeline's ``right_selector="auto"`` the GDN row takes
winner-takes-all on the right view and the GDN + CR row the GDN on the mirrored right volume (the clause needs its
right confidence).

The three share one chain: the network's two float32 volumes (``cost_volume``) through
:meth:`StereoPipeline.forward`. ``test`` / ``predict`` instead read a winner-takes-all pipeline's both views from
one float16 left volume (:mod:`~stereo_lightning.postprocess.one_volume`), which moved bad-2 by 0.01 pt on
``mb2005h_laundry`` (``docs/pipeline.md``); ``volume_storage: float32`` there gives this chain's numbers.

Every method is scored on ALL (every ground-truth pixel) and NOC (the non-occluded ones: the dataset's ``nonocc``,
exact for the synthetic pairs, from the ground-truth cross-check for the Middlebury 2005/2006 scenes,
:mod:`~stereo_lightning.data.occlusion`). Used by ``stereo-lightning quickstart`` and ``experiments/eval_gdn.py``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from stereo_lightning.baselines import sgbm_disparity
from stereo_lightning.models.gdn_input import Precision

__all__ = ["LABELS", "MASKS", "METHODS", "compare_pipelines", "format_table", "mean_scores", "score_key"]

#: The compared methods, in table order, and their column labels.
METHODS: tuple[str, ...] = ("sgbm", "wta", "gdn", "gdn_cr")
LABELS = {"sgbm": "OpenCV SGBM", "wta": "winner-takes-all", "gdn": "GDN", "gdn_cr": "GDN + conf. refinement"}
#: The scored masks: ALL (every ground-truth pixel) and NOC (the non-occluded ones).
MASKS: tuple[str, ...] = ("all", "noc")


def score_key(method: str, mask: str) -> str:
    """The row key of a method's bad-N on a mask: ``"wta"`` for ALL (the original key), ``"wta_noc"`` for NOC."""
    return method if mask == "all" else f"{method}_{mask}"


def mean_scores(rows: list[dict[str, Any]]) -> dict[str, float]:
    """The mean over ``rows`` of every method's ALL and NOC bad-N (keys of :func:`score_key`)."""
    keys = [score_key(m, mask) for m in METHODS for mask in MASKS]
    return {k: float(np.mean([r[k] for r in rows])) for k in keys if rows and all(k in r for r in rows)}


def compare_pipelines(matching: str, gdn: str, pairs: Any, output_dir: str,
                      threshold: float = 2.0, gdn_precision: Precision = "auto") -> list[dict[str, Any]]:
    """Bad-N of SGBM and of the Middlebury fast pipeline with WTA, GDN and GDN + confidence refinement.

    Args:
        matching: the matching network's checkpoint (or a pretrained name such as ``mccnn_fast_mb``).
        gdn: the GDN's checkpoint.
        pairs: a dataset of pairs with ground truth.
        output_dir: folder of the per-pair pictures.
        threshold: bad-pixel threshold in pixels.
        gdn_precision: the GDN's compute precision, as ``PipelineTask(gdn_precision=...)`` (``"auto"``: bfloat16
            where the device runs it natively, whatever the checkpoint trained in).

    Returns:
        One row per pair: ``id``, ``seconds`` and the bad-N percentage of every method of :data:`METHODS` on ALL
        (key ``"wta"``...) and on NOC (key ``"wta_noc"``..., :func:`score_key`).
    """
    from stereo_lightning.io import write_image
    from stereo_lightning.metrics.functional import bad_pixel_rate
    from stereo_lightning.models.loading import load_gdn, load_matching_network
    from stereo_lightning.postprocess.gdn import GDNSelector, read_refinement
    from stereo_lightning.postprocess.pipeline import StereoPipeline
    from stereo_lightning.postprocess.runner import network_input
    from stereo_lightning.signals import check_stop

    network = load_matching_network(matching, owner="quickstart").eval()
    # the checkpoint's calibrated confidence refinement (RefinementCalibration) goes with it: "auto" below applies it
    selector = GDNSelector.from_network(load_gdn(gdn, precision=gdn_precision), refinement=read_refinement(gdn))
    pipelines = {  # run through forward on the same two float32 volumes: one chain for all three
        "wta": StereoPipeline.preset("middlebury_fast"),
        "gdn": StereoPipeline.preset("middlebury_fast", selector=selector, confidence_refinement="off"),
        "gdn_cr": StereoPipeline.preset("middlebury_fast", selector=selector, confidence_refinement="auto"),
    }
    # with the clause off (an uncalibrated or disabled refinement) GDN + CR is the GDN chain exactly: run it once
    same_as_gdn = pipelines["gdn_cr"].clause_thresholds() is None
    if same_as_gdn:
        del pipelines["gdn_cr"]
    rows: list[dict[str, Any]] = []
    for index in range(len(pairs)):
        check_stop(f"after comparing {index} of {len(pairs)} pairs; the trained checkpoints "
                   f"({matching}, {gdn}) and the {index} pictures in {output_dir} are complete; rerun the same "
                   "command to train and compare again")
        sample = pairs[index]
        target = sample["disp"][None]
        masks = {"all": sample["valid"][None], "noc": sample.get("nonocc", sample["valid"])[None]}
        max_disp = int(sample["max_disp"])
        start = time.perf_counter()
        disps = {"sgbm": torch.from_numpy(sgbm_disparity(sample["left"], sample["right"], max_disp))[None, None]}
        with torch.inference_mode():  # the network's volumes once; each pipeline post-processes its own copy
            left, right = (network_input(network, sample[view][None]) for view in ("left", "right"))
            cost_left, cost_right = network.cost_volume(left, right, max_disp)
            for name, pipeline in pipelines.items():
                disps[name] = pipeline(cost_left.clone(), cost_right.clone(), left, right, max_disp)["disp"].cpu()
        if same_as_gdn:
            disps["gdn_cr"] = disps["gdn"]
        del cost_left, cost_right
        row: dict[str, Any] = {"id": sample["id"], "seconds": time.perf_counter() - start}
        for name, disp in disps.items():
            for mask, valid in masks.items():
                row[score_key(name, mask)] = 100.0 * float(bad_pixel_rate(disp, target, valid, threshold))
        rows.append(row)
        print(f"[{index + 1}/{len(pairs)}] {sample['id']} (bad-{threshold:g} ALL / NOC): " + ", ".join(
            f"{LABELS[m]} {row[m]:.2f} / {row[score_key(m, 'noc')]:.2f} %" for m in METHODS)
            + f" ({row['seconds']:.1f} s)")
        write_image(Path(output_dir) / f"{sample['id']}.png", _picture(sample, disps, threshold, row))
    return rows


def _picture(sample: dict[str, Any], disps: dict[str, torch.Tensor], threshold: float,
             rates: dict[str, float] | None = None) -> np.ndarray:
    """Left | GT | SGBM | WTA | GDN + CR (titled, with their bad-N), their error maps, a colour bar and a legend."""
    from stereo_lightning.viz import disparity_comparison

    maps = {LABELS[name]: disps[name][0, 0].numpy() for name in ("sgbm", "wta", "gdn_cr")}
    shown = None if rates is None else {LABELS[name]: rates[name] for name in ("sgbm", "wta", "gdn_cr")}
    return disparity_comparison(maps, sample["disp"][0].numpy(), sample["valid"].numpy(), sample["left"][:3],
                                max_disp=float(sample["max_disp"]), threshold=threshold, rates=shown)


def format_table(rows: list[dict[str, Any]], mean: dict[str, float], threshold: float, where: str) -> str:
    """Markdown table: one row per pair, an ALL and a NOC column per method side by side, the mean last.

    ``mean`` holds the means by :func:`score_key` (:func:`mean_scores`); a mean it lacks is taken over ``rows``.
    """
    mean = {**mean_scores(rows), **mean}
    keys = [score_key(m, mask) for m in METHODS for mask in MASKS]
    head = (f"**bad-{threshold:g} (% of ground-truth pixels off by more than {threshold:g} px)** on {where}; "
            "ALL: every ground-truth pixel, NOC: the non-occluded ones")
    lines = [head, "", "| pair | " + " | ".join(f"{LABELS[m]} {mask.upper()}" for m in METHODS for mask in MASKS)
             + " |", "|---|" + "---:|" * len(keys)]
    lines += ["| " + r["id"] + " | " + " | ".join(f"{r[k]:.2f}" for k in keys) + " |" for r in rows]
    lines.append("| **mean** | " + " | ".join(f"**{mean[k]:.2f}**" for k in keys) + " |")
    return "\n".join(lines)
