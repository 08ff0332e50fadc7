"""The Middlebury fast pipeline with winner-takes-all, with a GDN and with GDN + confidence refinement, beside SGBM.

On pairs with ground truth, one matching network's volumes go through :meth:`StereoPipeline.preset`
(``middlebury_fast``) three times: with winner-takes-all, with the GDN's disparity (the confidence clause of the
left-right check off) and with the GDN plus confidence refinement (the clause on, the paper's τ2 = 0.7 /
τ3 = 0.1), next to OpenCV StereoSGBM (:func:`~stereo_lightning.baselines.sgbm_disparity`). Used by
``stereo-lightning quickstart`` and ``experiments/eval_gdn.py``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from stereo_lightning.baselines import sgbm_disparity

__all__ = ["LABELS", "METHODS", "compare_pipelines", "format_table"]

#: The compared methods, in table order, and their column labels.
METHODS: tuple[str, ...] = ("sgbm", "wta", "gdn", "gdn_cr")
LABELS = {"sgbm": "OpenCV SGBM", "wta": "winner-takes-all", "gdn": "GDN", "gdn_cr": "GDN + conf. refinement"}


def compare_pipelines(matching: str, gdn: str, pairs: Any, output_dir: str,
                      threshold: float = 2.0) -> list[dict[str, Any]]:
    """Bad-N of SGBM and of the Middlebury fast pipeline with WTA, GDN and GDN + confidence refinement.

    Args:
        matching: the matching network's checkpoint (or a pretrained name such as ``mccnn_fast_mb``).
        gdn: the GDN's checkpoint.
        pairs: a dataset of pairs with ground truth.
        output_dir: folder of the per-pair pictures.
        threshold: bad-pixel threshold in pixels.

    Returns:
        One row per pair: ``id`` and the bad-N percentage of every method of :data:`METHODS`.
    """
    from stereo_lightning.io import write_image
    from stereo_lightning.metrics.functional import bad_pixel_rate
    from stereo_lightning.models.loading import load_gdn, load_matching_network
    from stereo_lightning.postprocess.gdn import GDNSelector
    from stereo_lightning.postprocess.pipeline import StereoPipeline
    from stereo_lightning.postprocess.runner import network_input
    from stereo_lightning.signals import check_stop

    network = load_matching_network(matching, owner="quickstart").eval()
    selector = GDNSelector.from_network(load_gdn(gdn))
    pipelines = {
        "wta": StereoPipeline.preset("middlebury_fast"),
        # tau_confidence above any sigmoid output: the confidence clause never fires (plain left-right check)
        "gdn": StereoPipeline.preset("middlebury_fast", selector=selector, tau_confidence=2.0),
        "gdn_cr": StereoPipeline.preset("middlebury_fast", selector=selector),
    }
    rows: list[dict[str, Any]] = []
    for index in range(len(pairs)):
        check_stop(f"after comparing {index} of {len(pairs)} pairs; the trained checkpoints "
                   f"({matching}, {gdn}) and the {index} pictures in {output_dir} are complete; rerun the same "
                   "command to train and compare again")
        sample = pairs[index]
        target, valid = sample["disp"][None], sample["valid"][None]
        max_disp = int(sample["max_disp"])
        start = time.perf_counter()
        disps = {"sgbm": torch.from_numpy(sgbm_disparity(sample["left"], sample["right"], max_disp))[None, None]}
        with torch.inference_mode():  # the network's volumes once; each pipeline post-processes its own copy
            left, right = (network_input(network, sample[view][None]) for view in ("left", "right"))
            cost_left, cost_right = network.cost_volume(left, right, max_disp)
            for name, pipeline in pipelines.items():
                disps[name] = pipeline(cost_left.clone(), cost_right.clone(), left, right, max_disp)["disp"].cpu()
        del cost_left, cost_right
        row: dict[str, Any] = {"id": sample["id"], "seconds": time.perf_counter() - start}
        for name, disp in disps.items():
            row[name] = 100.0 * float(bad_pixel_rate(disp, target, valid, threshold))
        rows.append(row)
        print(f"[{index + 1}/{len(pairs)}] {sample['id']}: " + ", ".join(
            f"{LABELS[m]} {row[m]:.2f} %" for m in METHODS) + f" ({row['seconds']:.1f} s)")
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
    """Markdown table: one row per pair, one column per method, the mean last."""
    head = f"**bad-{threshold:g} (% of ground-truth pixels off by more than {threshold:g} px)** on {where}"
    lines = [head, "", "| pair | " + " | ".join(LABELS[m] for m in METHODS) + " |",
             "|---|" + "---:|" * len(METHODS)]
    lines += ["| " + r["id"] + " | " + " | ".join(f"{r[m]:.2f}" for m in METHODS) + " |" for r in rows]
    lines.append("| **mean** | " + " | ".join(f"**{mean[m]:.2f}**" for m in METHODS) + " |")
    return "\n".join(lines)
