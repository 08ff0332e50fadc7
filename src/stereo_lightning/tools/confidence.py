r"""``stereo-lightning confidence``: how well each confidence measure separates correct from wrong disparities.

For every pair with ground truth the matching network's volumes of both views go through the preset's CBCA + SGM
+ CBCA (Shaked & Wolf, CVPR 2017, §6.2: the classic measures read the post-SGM volume). Each measure scores the
disparity map it belongs to: the classic ones (MSM, CUR, PKRN, NEM, LRD) the winner-takes-all map of that volume,
the GDN's (Ref = its sigmoid confidence, PROB = its peak soft-max probability) the GDN's argmax. A pixel is correct
when its error is at most ``threshold`` pixels. Per image and measure the tool reports

* the ROC-AUC of "confidence separates correct from wrong pixels" (the scale of the paper's confidence table:
  higher is better, 0.5 is chance),
* the sparsification AUC (Hu & Mordohai 2012; lower is better) and its optimum
  :math:`\varepsilon + (1 - \varepsilon)\ln(1 - \varepsilon)` for the map's error rate ε,

then the means over the images in the shape of the paper's table, the mean sparsification curves as a PNG, and the
same curves and tables in TensorBoard. By default (``mask="both"``) every score is given on ALL pixels (every
ground-truth pixel) and on NOC pixels (the non-occluded ones, the dataset's ``nonocc``: the shipped mask, or the
ground-truth cross-check of :mod:`~stereo_lightning.data.occlusion`) side by side; the curves are the ALL ones.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from stereo_lightning.metrics.confidence import (
    confidence_measure,
    default_fractions,
    roc_auc,
    sparsification_auc_optimal,
    sparsification_curve,
)
from stereo_lightning.models.loading import PretrainedName
from stereo_lightning.postprocess.runner import network_input
from stereo_lightning.signals import check_stop

log = logging.getLogger(__name__)

#: Classic measures computed from the post-SGM cost volume, in the order of the paper's table.
CLASSIC_MEASURES: tuple[str, ...] = ("msm", "cur", "pkrn", "nem", "lrd")
#: Measures given by a Global Disparity Network.
GDN_MEASURES: tuple[str, ...] = ("ref", "prob")
#: Column labels of the table.
LABELS: dict[str, str] = {"ref": "Ref", "prob": "PROB", "msm": "MSM", "cur": "CUR", "pkrn": "PKRN", "nem": "NEM",
                          "lrd": "LRD"}


def confidence_maps(
    cost_left: Tensor,
    cost_right: Tensor | None,
    measures: Sequence[str] = CLASSIC_MEASURES,
) -> tuple[Tensor, dict[str, Tensor]]:
    """Winner-takes-all disparity of a post-SGM volume and the classic confidence maps of that disparity.

    Args:
        cost_left: ``(B, D, H, W)`` left volume after aggregation, lower is better.
        cost_right: the right volume (needed by ``"lrd"`` only).
        measures: subset of :data:`CLASSIC_MEASURES`.

    Returns:
        ``(disp, maps)``: ``disp`` ``(B, 1, H, W)`` float32 and one ``(B, 1, H, W)`` map per measure (higher = more
        confident).
    """
    disp = cost_left.argmin(dim=1, keepdim=True).float()
    maps: dict[str, Tensor] = {}
    for name in measures:
        if name not in CLASSIC_MEASURES:
            raise ValueError(f"confidence_maps: unknown measure {name!r}; expected one of {list(CLASSIC_MEASURES)}")
        if name == "lrd" and cost_right is None:
            continue
        maps[name] = confidence_measure(name, cost_left, cost_right, disp)  # type: ignore[arg-type]
    return disp, maps


def score_confidence(
    confidence: Tensor,
    disp: Tensor,
    target: Tensor,
    valid: Tensor,
    threshold: float = 3.0,
    fractions: Tensor | None = None,
) -> dict[str, Any]:
    """Score one confidence map of one disparity map.

    Args:
        confidence: ``(..., H, W)`` confidence, higher = more confident.
        disp: predicted disparity, same shape.
        target: ground truth, same shape.
        valid: bool mask of the evaluated pixels (ground truth present), same shape.
        threshold: a pixel is correct when ``|disp - target| <= threshold``.
        fractions: retained fractions of the sparsification curve (default 5 %, 10 %, ..., 100 %).

    Returns:
        ``roc_auc``, ``sparsification_auc``, ``optimal_auc``, ``error_rate`` (floats, NaN where undefined) and
        ``curve`` (the error rate per retained fraction, a list).
    """
    shape = confidence.shape
    if disp.shape != shape or target.shape != shape or valid.shape != shape:
        raise ValueError(
            f"score_confidence: confidence {tuple(shape)}, disp {tuple(disp.shape)}, target {tuple(target.shape)} "
            f"and valid {tuple(valid.shape)} must have one shape"
        )
    conf = confidence.double()
    wrong = (disp.double() - target.double()).abs() > threshold
    evaluated = valid.bool() & torch.isfinite(conf)
    count = int(evaluated.sum())
    error_rate = float(wrong[evaluated].double().mean()) if count else float("nan")
    frac, curve = sparsification_curve(conf, wrong, fractions, evaluated)
    area = float(curve[0] * frac[0] + torch.trapezoid(curve, frac)) if count else float("nan")
    return {
        "roc_auc": float(roc_auc(conf, ~wrong, evaluated)),
        "sparsification_auc": area,
        "optimal_auc": float(sparsification_auc_optimal(error_rate)) if count else float("nan"),
        "error_rate": error_rate,
        "curve": [float(v) for v in curve],
    }


def _nanmean(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else float("nan")


def summarize(rows: Sequence[Mapping[str, Any]], measures: Sequence[str],
              key: str = "measures") -> dict[str, dict[str, Any]]:
    """Mean of every score over the images, per measure (NaN images are left out of each mean).

    ``key``: the rows' field of the scores, ``"measures"`` or (NOC pixels, ``mask="both"``) ``"measures_noc"``.
    """
    summary: dict[str, dict[str, Any]] = {}
    for name in measures:
        scored = [row[key][name] for row in rows if name in row.get(key, {})]
        if not scored:
            continue
        entry: dict[str, Any] = {key: _nanmean([s[key] for s in scored])
                                 for key in ("roc_auc", "sparsification_auc", "optimal_auc", "error_rate")}
        curves = np.array([s["curve"] for s in scored], dtype=np.float64)
        entry["curve"] = [float(v) for v in np.nanmean(curves, axis=0)] if len(curves) else []
        entry["images"] = len(scored)
        summary[name] = entry
    return summary


def format_confidence_table(summary: Mapping[str, Mapping[str, Any]], title: str = "",
                            noc: Mapping[str, Mapping[str, Any]] | None = None) -> str:
    """Markdown table: mean ROC-AUC per measure (the paper's layout), then every mean score per measure.

    With ``noc`` (the summary on NOC pixels) every score has an ALL line and a NOC line, one under the other.
    """
    names = list(summary)
    lines = [title, ""] if title else []
    lines += ["| | " + " | ".join(LABELS.get(n, n) for n in names) + " |", "|---|" + "---:|" * len(names)]
    scores = (("ROC-AUC", " (↑)", "roc_auc", "{:.3f}", 1.0), ("sparsification AUC", " (↓)", "sparsification_auc",
              "{:.4f}", 1.0), ("optimal AUC", "", "optimal_auc", "{:.4f}", 1.0),
              ("error rate of the scored map", "", "error_rate", "{:.2f} %", 100.0))
    tables = [("", summary)] if noc is None else [(" ALL", summary), (" NOC", noc)]
    for label, arrow, key, spec, scale in scores:
        for mask, table in tables:
            cells = [spec.format(scale * table[n][key]) if n in table else "-" for n in names]
            lines.append(f"| {label}{mask}{arrow} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def curves_picture(summary: Mapping[str, Mapping[str, Any]], fractions: Tensor, title: str) -> np.ndarray:
    """The mean sparsification curve of every measure in one RGB picture (error rate in % over the retained %)."""
    from stereo_lightning.viz import plot_curve

    names = [n for n in summary if summary[n]["curve"]]
    xs = 100.0 * fractions.numpy()
    ys = [100.0 * np.asarray(summary[n]["curve"]) for n in names]
    return plot_curve(xs, ys, labels=[LABELS.get(n, n) for n in names], title=title,
                      x_label="retained pixels (%)", y_label="error rate (%)", size=(420, 560))


def _log_tensorboard(folder: str | Path, summary: Mapping[str, Mapping[str, Any]], fractions: Tensor,
                     table: str, picture: np.ndarray) -> None:
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(folder))
    try:
        for name, entry in summary.items():
            label = LABELS.get(name, name)
            for step, rate in enumerate(entry["curve"]):
                writer.add_scalar(f"sparsification/{label}", rate, global_step=round(100 * float(fractions[step])))
            writer.add_scalar(f"roc_auc/{label}", entry["roc_auc"], 0)
            writer.add_scalar(f"sparsification_auc/{label}", entry["sparsification_auc"], 0)
        writer.add_text("confidence/table", table, 0)
        writer.add_image("confidence/sparsification", picture, 0, dataformats="HWC")
    finally:
        writer.close()


def evaluate_pair(
    network: Any,
    pipeline: Any,
    sample: Mapping[str, Any],
    gdn: Any | None = None,
    threshold: float = 3.0,
    mask: Literal["all", "noc", "both"] = "all",
    fractions: Tensor | None = None,
) -> dict[str, Any]:
    """Confidence scores of one pair with ground truth (see the module docstring).

    Args:
        network: a matching-cost network (:class:`~stereo_lightning.models.matching.base.MatchingNetwork`).
        pipeline: the :class:`~stereo_lightning.postprocess.pipeline.StereoPipeline` whose CBCA / SGM settings
            aggregate the volumes (its refinement steps are not used).
        sample: a :class:`~stereo_lightning.types.StereoSample` with ``disp``, ``valid`` and ``nonocc``.
        gdn: optional GDN selector (:class:`~stereo_lightning.postprocess.gdn.GDNSelector`) for Ref and PROB.
        threshold: correctness threshold in pixels.
        mask: evaluate all ground-truth pixels (``"all"``), the non-occluded ones (``"noc"``) or both.
        fractions: retained fractions of the sparsification curves.

    Returns:
        ``id``, ``seconds`` and ``measures``: ``{name: score_confidence(...)}`` (on ALL pixels for ``"both"``, which
        adds ``measures_noc``).
    """
    if "disp" not in sample:
        raise ValueError(f"confidence: pair {sample.get('id', '?')!r} has no ground truth")
    start = time.perf_counter()
    max_disp = int(sample["max_disp"])
    with torch.inference_mode():
        left = network_input(network, sample["left"][None])
        right = network_input(network, sample["right"][None])
        cost_left, cost_right = network.cost_volume(left, right, max_disp)
        arms = pipeline.arms(left, right)
        post_right = pipeline.select(cost_right, 1, left, right, arms)[0]
        del cost_right
        post_left = pipeline.select(cost_left, -1, left, right, arms)[0]
        del cost_left
        disp, maps = confidence_maps(post_left, post_right)
        target = sample["disp"].reshape(disp.shape).to(disp.device)
        outputs = gdn.forward_all(post_left) if gdn is not None else None
        fields = {"measures": "valid", "measures_noc": "nonocc"} if mask == "both" else {
            "measures": "valid" if mask == "all" else "nonocc"}
        row: dict[str, Any] = {"id": str(sample["id"])}
        for field, mask_key in fields.items():
            valid = sample[mask_key].reshape(disp.shape).to(disp.device)
            measures = {name: score_confidence(conf, disp, target, valid, threshold, fractions)
                        for name, conf in maps.items()}
            if outputs is not None:
                for name, key in (("ref", "confidence"), ("prob", "prob")):
                    measures[name] = score_confidence(outputs[key].float(), outputs["disp"].float(), target, valid,
                                                      threshold, fractions)
            row[field] = {name: measures[name] for name in (*GDN_MEASURES, *CLASSIC_MEASURES) if name in measures}
    return {**row, "seconds": time.perf_counter() - start}


def confidence(
    manifest: str | None = "../shared/realdata/scenes.json",
    include: str | None = "Middlebury",
    exclude: str | None = None,
    pretrained: PretrainedName | None = "mccnn_fast_mb",
    checkpoint: str | None = None,
    preset: str = "middlebury_fast",
    gdn_checkpoint: str | None = None,
    threshold: float = 3.0,
    mask: Literal["all", "noc", "both"] = "both",
    max_pairs: int | None = None,
    output_dir: str | None = "outputs/confidence",
    tensorboard: bool = True,
) -> dict[str, Any]:
    """Evaluate the confidence measures on the pairs of a manifest and print the mean table.

    Args:
        manifest: ``scenes.json`` of the pairs (with ground truth).
        include: regex on scene id / family of the manifest.
        exclude: regex of scenes to leave out (e.g. the GDN's training scenes).
        pretrained: matching network by pretrained name (``mccnn_fast_mb``, ``mccnn_acrt_mb``).
        checkpoint: or a ``MatchingCostTask`` checkpoint (then ``pretrained`` must be ``None``).
        preset: the post-processing preset whose CBCA / SGM settings aggregate the volumes.
        gdn_checkpoint: a Global Disparity Network checkpoint; adds the Ref and PROB measures.
        threshold: a pixel is correct when its error is at most this many pixels (the paper's "correct" threshold
            is unstated, probably 3 px).
        mask: evaluate all ground-truth pixels (``all``), the non-occluded ones (``noc``) or both side by side
            (``both``, the default).
        max_pairs: evaluate at most this many pairs (in manifest order).
        output_dir: where ``confidence.json``, ``confidence.md`` and ``sparsification.png`` go (``None``: nowhere).
        tensorboard: also log the curves and the table to TensorBoard under ``output_dir/tensorboard``.

    Returns:
        ``{"pairs": per-pair rows, "summary": per-measure means}`` (on ALL pixels for ``both``, which adds
        ``"summary_noc"``).
    """
    from tqdm import tqdm

    from stereo_lightning.data import StereoPairDataModule
    from stereo_lightning.io import write_image
    from stereo_lightning.models.loading import build_network
    from stereo_lightning.postprocess.pipeline import StereoPipeline
    from stereo_lightning.reporting import write_rows_json, write_text

    if pretrained is not None and checkpoint is not None:
        pretrained = None
    network = build_network(None, checkpoint, pretrained, None, owner="confidence").eval()
    pipeline = StereoPipeline.preset(preset)
    gdn = None
    if gdn_checkpoint is not None:
        from stereo_lightning.postprocess.gdn import GDNSelector

        gdn = GDNSelector.from_checkpoint(gdn_checkpoint)
    data = StereoPairDataModule(manifest=manifest, include=include, exclude=exclude, channels=3)
    data.setup("test")  # every pair's files, before the first is matched
    pairs = data.pairs
    count = len(pairs) if max_pairs is None else min(len(pairs), max_pairs)
    fractions = default_fractions()
    rows: list[dict[str, Any]] = []
    for index in tqdm(range(count), desc="confidence", unit="pair"):
        check_stop(f"after {index} of {count} pairs; nothing was written (the table and the files of "
                   "--output_dir come at the end); rerun the same command")
        sample = pairs[index]
        if "disp" not in sample:
            log.warning("confidence: %s has no ground truth; skipped", sample["id"])
            continue
        rows.append(evaluate_pair(network, pipeline, sample, gdn, threshold, mask, fractions))
    if not rows:
        raise ValueError(f"confidence: no pair with ground truth in {manifest!r} (include={include!r})")
    names = [n for n in (*GDN_MEASURES, *CLASSIC_MEASURES) if any(n in r["measures"] for r in rows)]
    summary = summarize(rows, names)
    noc = summarize(rows, names, "measures_noc") if mask == "both" else None
    pixels = "ALL and NOC" if mask == "both" else mask.upper()
    title = (f"**Confidence measures**, mean over {len(rows)} pairs (correct: error ≤ {threshold:g} px, "
             f"{pixels} pixels)")
    table = format_confidence_table(summary, title, noc)
    print(table)
    if output_dir is not None:
        folder = Path(output_dir)
        write_rows_json(folder / "confidence.json", {"pairs": rows, "summary": summary,
                                                     **({} if noc is None else {"summary_noc": noc})})
        write_text(folder / "confidence.md", table + "\n")
        picture = curves_picture(summary, fractions, f"sparsification, {len(rows)} pairs")
        write_image(folder / "sparsification.png", picture)
        if tensorboard:
            _log_tensorboard(folder / "tensorboard", summary, fractions, table, picture)
        print(f"\nwrote {folder / 'confidence.json'}, {folder / 'confidence.md'}, {folder / 'sparsification.png'}")
    return {"pairs": rows, "summary": summary, **({} if noc is None else {"summary_noc": noc})}
