"""Held-out evaluation of a Global Disparity Network: the pipeline with WTA / GDN / GDN + CR, and the confidences.

On pairs the GDN did not train on (default: the validation split of ``configs/gdn_realdata.yaml``, five
Middlebury 2005/2006 pairs of ``../shared/realdata``) this prints

1. bad-2 of OpenCV SGBM and of the Middlebury fast pipeline with winner-takes-all, with the GDN (confidence clause
   off) and with the GDN plus confidence refinement (τ2 = 0.7, τ3 = 0.1), per pair and mean;
2. the confidence table of ``stereo-lightning confidence``: per-image ROC-AUC and sparsification AUC of Ref (the
   GDN's reflective confidence), PROB and the classic measures, averaged.

    python experiments/eval_gdn.py --gdn logs/gdn_realdata/version_0/checkpoints/last.ckpt
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import yaml

from stereo_lightning.data.datasets import ManifestDataset
from stereo_lightning.tasks.comparison import METHODS, compare_pipelines, format_table
from stereo_lightning.tools.confidence import confidence

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    """Parse the arguments, run both evaluations, print the tables (and write them as JSON)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--gdn", required=True, help="GDNTask checkpoint")
    parser.add_argument("--matching", default="mccnn_fast_mb", help="matching checkpoint or pretrained name")
    parser.add_argument("--manifest", default=str(ROOT.parent / "shared" / "realdata" / "scenes.json"))
    parser.add_argument("--ids", nargs="*", default=None, help="held-out scene ids (default: gdn_realdata's val_ids)")
    parser.add_argument("--threshold", type=float, default=2.0, help="bad-N threshold of the pipeline table")
    parser.add_argument("--conf_threshold", type=float, default=2.0, help="correctness threshold of the AUCs")
    parser.add_argument("--output_dir", default="outputs/eval_gdn")
    args = parser.parse_args()
    ids = args.ids
    if ids is None:
        spec = yaml.safe_load((ROOT / "configs" / "gdn_realdata.yaml").read_text())
        ids = list(spec["data"]["init_args"]["val_ids"])
    pairs = ManifestDataset(args.manifest, ids=ids, channels=3)
    rows = compare_pipelines(args.matching, args.gdn, pairs, args.output_dir, args.threshold)
    mean = {m: float(np.mean([r[m] for r in rows])) for m in METHODS}
    print(format_table(rows, mean, args.threshold, f"{len(rows)} held-out pairs ({', '.join(ids)})"))
    print()
    include = "^(" + "|".join(ids) + ")$"
    pretrained = args.matching if not Path(args.matching).is_file() else None
    result = confidence(manifest=args.manifest, include=include, pretrained=pretrained,  # type: ignore[arg-type]
                        checkpoint=None if pretrained else args.matching, gdn_checkpoint=args.gdn,
                        threshold=args.conf_threshold, output_dir=str(Path(args.output_dir) / "confidence"))
    out = Path(args.output_dir) / "eval_gdn.json"
    out.write_text(json.dumps({"pipeline": {"pairs": rows, "mean": mean},
                               "confidence": result["summary"]}, indent=1, default=float))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
