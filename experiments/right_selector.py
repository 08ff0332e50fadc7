r"""The right view of a GDN chain: ``right_selector`` and the confidence clause, bad-2 ALL / NOC per pair.

Each pair's two float32 volumes and post-SGM volumes are computed once (Middlebury fast preset); the GDN selects the
left view once and the right view three ways (``wta``, ``gdn``, ``gdn_mirrored``), then the refinement runs with the
confidence clause off, at τ2 / τ3 = 0.7 / 0.1 and at 0.7 / 0.4 (the table of ``docs/pipeline.md``)::

    PYTHONPATH=src OMP_NUM_THREADS=1 python experiments/right_selector.py --matching <ckpt> --gdn <ckpt> \
        --ids mb2005h_laundry,mb2005h_moebius,mb2005h_reindeer --out /tmp/right_selector.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from stereo_lightning.data.datasets import ManifestDataset
from stereo_lightning.metrics.functional import bad_pixel_rate
from stereo_lightning.models.loading import load_gdn, load_matching_network
from stereo_lightning.postprocess.gdn import GDNSelector
from stereo_lightning.postprocess.pipeline import StereoPipeline
from stereo_lightning.postprocess.right_view import select_right
from stereo_lightning.postprocess.runner import network_input

#: (name, pipeline options) of the confidence clause settings.
CLAUSES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("clause off", {"confidence_refinement": "off"}),
    ("clause 0.7 / 0.1", {"confidence_refinement": "on"}),
    ("clause 0.7 / 0.4", {"confidence_refinement": "on", "tau_margin": 0.4}),
)


def pair_rows(network: Any, gdn: GDNSelector, sample: dict[str, Any]) -> dict[str, Any]:
    """bad-2 ALL / NOC (%) of WTA and of every right view × clause setting on one pair."""
    max_disp = int(sample["max_disp"])
    target = sample["disp"][None]
    masks = {"all": sample["valid"][None], "noc": sample["nonocc"][None]}
    row: dict[str, Any] = {"id": sample["id"]}

    def score(name: str, disp: Tensor) -> None:
        row[name] = {m: round(100.0 * float(bad_pixel_rate(disp, target, v, 2.0)), 2) for m, v in masks.items()}

    with torch.inference_mode():
        left, right = (network_input(network, sample[view][None]) for view in ("left", "right"))
        cost_left, cost_right = network.cost_volume(left, right, max_disp)
        wta = StereoPipeline.preset("middlebury_fast")
        score("WTA", wta(cost_left.clone(), cost_right.clone(), left, right, max_disp)["disp"])
        post_right = wta.select(cost_right, 1, left, right)[0]
        post_left = wta.select(cost_left, -1, left, right)[0]
        del cost_left, cost_right
        disp, conf = gdn(post_left)
        for mode in ("wta", "gdn", "gdn_mirrored"):
            disp_right, conf_right = select_right(gdn, post_right, mode)  # type: ignore[arg-type]
            for clause, options in CLAUSES if mode != "wta" else CLAUSES[:1]:
                pipe = StereoPipeline.preset("middlebury_fast", selector=gdn, right_selector=mode, **options)
                score(f"GDN left, {mode} right, {clause}",
                      pipe.refine(disp.clone(), post_left, max_disp, disp_right, conf, conf_right)[0])
    return row


def main() -> None:
    """Command line entry point (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--manifest", default="../shared/realdata/scenes.json")
    parser.add_argument("--matching", required=True, help="matching checkpoint or pretrained name")
    parser.add_argument("--gdn", required=True, help="GDNTask checkpoint")
    parser.add_argument("--ids", required=True, help="comma-separated scene ids")
    parser.add_argument("--out", default=None, help="JSON file of the rows")
    args = parser.parse_args()
    network = load_matching_network(args.matching, owner="right_selector").eval()
    gdn = GDNSelector.from_network(load_gdn(args.gdn))
    pairs = ManifestDataset(args.manifest, ids=args.ids.split(","), channels=3)
    rows = []
    for index in range(len(pairs)):
        start = time.perf_counter()
        row = pair_rows(network, gdn, dict(pairs[index]))
        row["seconds"] = round(time.perf_counter() - start, 1)
        rows.append(row)
        for name, value in row.items():
            if isinstance(value, dict):
                print(f"{row['id']:20s} {name:40s} ALL {value['all']:6.2f}  NOC {value['noc']:6.2f}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
