r"""Winner-takes-all error of pretrained matching networks on every Middlebury pair of a ``scenes.json`` manifest.

For each pair and network: the raw left cost volume (no post-processing, float32), its ``argmin``, and per pair
bad-2 on ALL and on NOC (the dataset's ``nonocc``: the MiddEval3 masks, the ground-truth cross-check for the
Middlebury 2005/2006 scenes) and the mean signed error over the pixels within 2 px (``bias``, positive = too far).
Prints one markdown table (the one in ``docs/pretrained.md``)::

    PYTHONPATH=src OMP_NUM_THREADS=1 python experiments/wta_table.py --nets mccnn_fast_mb sl_fast_mb
"""

from __future__ import annotations

import argparse

import torch

from stereo_lightning.data.datasets.manifest import ManifestDataset
from stereo_lightning.data.splits import REALDATA_VAL_IDS
from stereo_lightning.models.loading import load_matching_network
from stereo_lightning.postprocess.disparity import winner_takes_all
from stereo_lightning.postprocess.runner import network_input


def main() -> None:
    """Command line entry point (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--manifest", default="../shared/realdata/scenes.json")
    parser.add_argument("--include", default="Middlebury")
    parser.add_argument("--nets", nargs="+", default=["mccnn_fast_mb", "sl_fast_mb"])
    args = parser.parse_args()
    data = ManifestDataset(args.manifest, include=args.include, channels=1)
    nets = {name: load_matching_network(name).eval() for name in args.nets}
    header = "| pair | " + " | ".join(f"{n} bad-2 ALL | NOC | bias" for n in nets) + " |"
    print(header)
    print("|---|" + "---:|---:|---:|" * len(nets))
    sums = {n: [0.0, 0.0, 0.0] for n in nets}
    for i in range(len(data)):
        sample = dict(data[i])
        max_disp = int(sample["max_disp"])
        target, valid, nonocc = sample["disp"][0], sample["valid"], sample["nonocc"]
        cells = []
        for name, net in nets.items():
            with torch.inference_mode():
                left = network_input(net, sample["left"][None])
                right = network_input(net, sample["right"][None])
                cost_l, _ = net.cost_volume(left, right, max_disp, dtype=torch.float32)
                err = (winner_takes_all(cost_l)[0, 0] - target).float()
            bad_all = 100.0 * float((err[valid].abs() > 2).float().mean())
            bad_noc = 100.0 * float((err[nonocc].abs() > 2).float().mean())
            near = err[valid][err[valid].abs() <= 2]
            bias = float(near.mean())
            for k, v in enumerate((bad_all, bad_noc, bias)):
                sums[name][k] += v
            cells.append(f"{bad_all:.2f} | {bad_noc:.2f} | {bias:+.2f}")
        mark = " †" if sample["id"] in REALDATA_VAL_IDS else ""
        print(f"| {sample['id']}{mark} | " + " | ".join(cells) + " |", flush=True)
    n = len(data)
    print("| **mean** | " + " | ".join(f"**{s[0] / n:.2f}** | **{s[1] / n:.2f}** | {s[2] / n:+.2f}"
                                      for s in sums.values()) + " |")


if __name__ == "__main__":
    main()
