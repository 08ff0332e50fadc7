"""Held-out evaluation of a Global Disparity Network: the pipeline with WTA / GDN / GDN + CR, and the confidences.

On pairs the GDN did not train or validate on (default: the eleven reported scenes of ``configs/gdn_realdata.yaml``,
:data:`~stereo_lightning.data.splits.REALDATA_VAL_IDS`, of ``../shared/realdata``) this prints

1. bad-2 of OpenCV SGBM and of the Middlebury fast pipeline with winner-takes-all, with the GDN (confidence clause
   off) and with the GDN plus confidence refinement (the τ2 / τ3 calibrated in the checkpoint, or off where the
   calibration switched it off), on ALL and NOC pixels, per pair and mean;
2. the confidence table of ``stereo-lightning confidence``: per-image ROC-AUC and sparsification AUC of Ref (the
   GDN's reflective confidence), PROB and the classic measures, averaged.

    python experiments/eval_gdn.py --gdn logs/gdn_realdata/version_0/checkpoints/selected.ckpt

``--raw <validation volume file>`` instead scores the selection alone on the stored post-SGM volumes (the
``manifest_val_*.h5`` file that ``configs/gdn_realdata.yaml`` builds next to its training file): winner-takes-all
and every ``--gdn`` checkpoint, bad-2 on all ground-truth pixels and on the non-occluded ones, per scene and mean
(no refinement, no right view; seconds per checkpoint instead of minutes):

    python experiments/eval_gdn.py --raw data/cost_patches/manifest_val_<fp>.h5 --gdn a.ckpt b.ckpt
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from stereo_lightning.data.cost_patches import CostVolumeDataset
from stereo_lightning.data.datasets import ManifestDataset
from stereo_lightning.data.splits import REALDATA_VAL_IDS
from stereo_lightning.models.loading import load_gdn
from stereo_lightning.tasks.comparison import compare_pipelines, format_table, mean_scores
from stereo_lightning.tools.confidence import confidence

ROOT = Path(__file__).resolve().parents[1]


def raw_scores(volumes: str, checkpoints: list[str], manifest: str, ids: list[str], threshold: float = 2.0,
               num_disp: int = 128) -> dict[str, dict[str, dict[str, float]]]:
    """Bad-``threshold`` % of WTA and of each GDN on the stored volumes: ``{method: {scene: {"all", "noc"}}}``."""
    data = CostVolumeDataset(volumes, ManifestDataset(manifest, ids=ids, channels=3), num_disp)
    networks = {Path(c).name if len(checkpoints) == 1 else c: load_gdn(c) for c in checkpoints}
    out: dict[str, dict[str, dict[str, float]]] = {"WTA": {}, **{name: {} for name in networks}}
    for k in range(len(data)):
        item = data[k]
        cost, max_disp = item["cost"][None], int(item["max_disp"])
        target = item["disp"][0].float()
        masks = {"all": item["valid"].bool() & (target > 0)}
        masks["noc"] = masks["all"] & item["nonocc"].bool() if "nonocc" in item else masks["all"]
        preds = {"WTA": cost[0, :max_disp].argmax(dim=0).float()}
        with torch.no_grad():
            for name, net in networks.items():
                preds[name] = net.select(cost, max_disp=max_disp)["disp"][0, 0]
        for name, pred in preds.items():
            wrong = (pred - target).abs() > threshold
            out[name][item["id"]] = {m: 100.0 * float(wrong[mask].float().mean()) for m, mask in masks.items()}
        print(item["id"], {n: round(v[item["id"]]["all"], 2) for n, v in out.items()}, flush=True)
    return out


def format_raw(scores: dict[str, dict[str, dict[str, float]]], threshold: float) -> str:
    """Markdown table: one row per scene (and the mean), ALL / NOC bad-``threshold`` % per method."""
    methods = list(scores)
    scenes = list(scores[methods[0]])
    lines = [f"| scene (bad-{threshold:g} %, ALL / NOC) | " + " | ".join(methods) + " |",
             "|---" + "|---:" * len(methods) + "|"]
    for scene in scenes:
        lines.append(f"| {scene} | " + " | ".join(f"{scores[m][scene]['all']:.2f} / {scores[m][scene]['noc']:.2f}"
                                                  for m in methods) + " |")
    means = [(float(np.mean([scores[m][s]["all"] for s in scenes])), float(np.mean([scores[m][s]["noc"]
                                                                                      for s in scenes])))
             for m in methods]
    lines.append("| **mean** | " + " | ".join(f"**{a:.2f} / {n:.2f}**" for a, n in means) + " |")
    return "\n".join(lines)


def main() -> None:
    """Parse the arguments, run both evaluations, print the tables (and write them as JSON)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--gdn", required=True, nargs="+", help="GDNTask checkpoint(s) (several with --raw only)")
    parser.add_argument("--raw", default=None, help="score the selection on this validation volume file instead")
    parser.add_argument("--matching", default="mccnn_fast_mb", help="matching checkpoint or pretrained name")
    parser.add_argument("--manifest", default=str(ROOT.parent / "shared" / "realdata" / "scenes.json"))
    parser.add_argument("--ids", nargs="*", default=None, help="held-out scene ids (default: REALDATA_VAL_IDS)")
    parser.add_argument("--threshold", type=float, default=2.0, help="bad-N threshold of the pipeline table")
    parser.add_argument("--conf_threshold", type=float, default=2.0, help="correctness threshold of the AUCs")
    parser.add_argument("--confidence_ids", nargs="*", default=None,
                        help="scenes of the confidence table (default: --ids; none: skip it)")
    parser.add_argument("--output_dir", default="outputs/eval_gdn")
    parser.add_argument("--gdn_precision", choices=("auto", "bf16", "fp32"), default="auto",
                        help="the GDN's compute precision (auto: bfloat16 where native, as predict / test)")
    args = parser.parse_args()
    ids = list(REALDATA_VAL_IDS) if args.ids is None else args.ids
    if args.raw is not None:
        scores = raw_scores(args.raw, args.gdn, args.manifest, ids, args.threshold)
        print(format_raw(scores, args.threshold))
        Path(args.output_dir).mkdir(parents=True, exist_ok=True)
        (Path(args.output_dir) / "eval_gdn_raw.json").write_text(json.dumps(scores, indent=1))
        return
    if len(args.gdn) != 1:
        parser.error("--gdn takes one checkpoint without --raw")
    gdn = args.gdn[0]
    pairs = ManifestDataset(args.manifest, ids=ids, channels=3)
    rows = compare_pipelines(args.matching, gdn, pairs, args.output_dir, args.threshold, args.gdn_precision)
    mean = mean_scores(rows)
    print(format_table(rows, mean, args.threshold, f"{len(rows)} held-out pairs ({', '.join(ids)})"))
    print()
    confidence_ids = ids if args.confidence_ids is None else args.confidence_ids
    out = Path(args.output_dir) / "eval_gdn.json"
    if not confidence_ids:
        out.write_text(json.dumps({"pipeline": {"pairs": rows, "mean": mean}}, indent=1, default=float))
        print(f"\nwrote {out}")
        return
    include = "^(" + "|".join(confidence_ids) + ")$"
    pretrained = args.matching if not Path(args.matching).is_file() else None
    result = confidence(manifest=args.manifest, include=include, pretrained=pretrained,  # type: ignore[arg-type]
                        checkpoint=None if pretrained else args.matching, gdn_checkpoint=gdn,
                        threshold=args.conf_threshold, output_dir=str(Path(args.output_dir) / "confidence"))
    out.write_text(json.dumps({"pipeline": {"pairs": rows, "mean": mean},
                               "confidence": result["summary"]}, indent=1, default=float))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
