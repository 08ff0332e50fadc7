r"""Does a training objective move a residual-start GDN away from winner-takes-all in the right direction?

Trains one GDN on random tiles of the training cost-patch file from the residual-to-WTA start (the untrained
network *is* winner-takes-all) and, every ``--eval_every`` steps, scores the raw selection (argmax on the post-SGM
volume, no refinement) against winner-takes-all on the same pixels: fixed random 48 × 48 tiles of every scene of
the validation file (``--val_tiles`` per scene, seed 0) and of the training file (3 per scene, seed 1), bad-2 on
their ground-truth samples, mean over the scenes. One JSON line per evaluation (``val`` / ``val_wta``, ``train`` /
``train_wta``, and the per-scene differences GDN - WTA on the validation scenes). docs/gdn.md and docs/ablation.md
quote these runs.

    PYTHONPATH=src OMP_NUM_THREADS=1 python experiments/gdn_objective.py --net gdn --residual 5 --loss code \
        --lr 1e-4 --train data/cost_patches/manifest_<fp>.h5 --val <11 validation scenes' volumes .h5>
    ... --net eq --residual 1 --loss window --lr 1e-3 --tile 32      # the recipe of configs/gdn3d_realdata.yaml

``--loss code``: :class:`~stereo_lightning.losses.ReflectiveLoss` as configured in the reference code (0.85 NLL
with the {1, 4, 10, 10, 4, 1}/30 target + 0.15 BCE at 1 px); ``--loss window``: the window NLL within 2 px
(``target_weights="window"``) + the BCE at 2 px. ``--opt sgd``: SGD with momentum 0.9 instead of Adam. The rate
follows a cosine over ``--steps``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
import torch
from gdn3d_ablation import HALO, Volumes, valid_forward

from stereo_lightning.losses import ReflectiveLoss
from stereo_lightning.models import EquivariantGDN, GlobalDisparityNetwork


def tile_scores(net: GlobalDisparityNetwork, data: Volumes, tiles: int, seed: int, size: int = 48
                ) -> dict[str, tuple[float, float]]:
    """``{scene: (GDN bad-2 %, WTA bad-2 %)}`` on ``tiles`` fixed random tiles of every scene."""
    rng = np.random.default_rng(seed)
    out: dict[str, tuple[float, float]] = {}
    net.eval()
    for k, scene in enumerate(data.ids):
        h, w = data.sizes[k]
        gdn, wta = [], []
        for _ in range(tiles):
            r0, c0 = int(rng.integers(0, h - size + 1)), int(rng.integers(0, w - size + 1))
            x, gt = data.tile(k, r0, c0, size)
            have = torch.isfinite(gt)
            with torch.no_grad():
                log_prob = valid_forward(net, x[None])["log_prob"][0]
            limit = int(data.max_disp[k])
            gdn.append((log_prob[:limit].argmax(0).float() - gt)[have].abs())
            wta.append((x[:limit, HALO:-HALO, HALO:-HALO].argmax(0).float() - gt)[have].abs())
        out[scene] = (100 * float((torch.cat(gdn) > 2).float().mean()),
                      100 * float((torch.cat(wta) > 2).float().mean()))
    net.train()
    return out


def main() -> None:
    """Train and print one JSON line per evaluation."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--net", choices=("gdn", "eq"), default="gdn")
    parser.add_argument("--residual", type=float, default=5.0, help="residual_scale of the WTA start")
    parser.add_argument("--loss", choices=("code", "window"), default="code")
    parser.add_argument("--opt", choices=("adam", "sgd"), default="adam")
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--eval_every", type=int, default=50)
    parser.add_argument("--tile", type=int, default=48)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--val_tiles", type=int, default=8)
    parser.add_argument("--num_disp", type=int, default=128)
    parser.add_argument("--train", required=True)
    parser.add_argument("--val", required=True)
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    train, val = Volumes(args.train, args.num_disp), Volumes(args.val, args.num_disp)
    net: GlobalDisparityNetwork
    if args.net == "gdn":
        net = GlobalDisparityNetwork(args.num_disp, precision="fp32", residual_scale=args.residual)
    else:
        net = EquivariantGDN(args.num_disp, precision="fp32", residual_scale=args.residual)
    loss_fn = (ReflectiveLoss() if args.loss == "code" else
               ReflectiveLoss(target_weights="window", window_radius=2.0, label_threshold=2.0))
    opt = (torch.optim.Adam(net.parameters(), lr=args.lr) if args.opt == "adam" else
           torch.optim.SGD(net.parameters(), lr=args.lr, momentum=0.9))
    rng, start = np.random.default_rng(args.seed), time.time()

    def report(step: int) -> None:
        v, t = tile_scores(net, val, args.val_tiles, 0), tile_scores(net, train, 3, 1)
        row = {"step": step, "val": np.mean([g for g, _ in v.values()]), "val_wta": np.mean([w for _, w in v.values()]),
               "train": np.mean([g for g, _ in t.values()]), "train_wta": np.mean([w for _, w in t.values()]),
               "seconds": round(time.time() - start), "val_scenes": {s: round(g - w, 2) for s, (g, w) in v.items()}}
        print(json.dumps({k: round(x, 3) if isinstance(x, float) else x for k, x in row.items()}), flush=True)

    report(0)
    for step in range(1, args.steps + 1):
        for group in opt.param_groups:
            group["lr"] = args.lr * 0.5 * (1 + math.cos(math.pi * step / args.steps))
        tiles = [train.random_tile(rng, args.tile) for _ in range(args.batch)]
        x, gt = torch.stack([t[1] for t in tiles]), torch.stack([t[2] for t in tiles])
        have = torch.isfinite(gt) & (gt >= 0)
        if not bool(have.any()):
            continue
        out = valid_forward(net, x)
        terms = loss_fn({"log_prob": out["log_prob"].permute(0, 2, 3, 1)[have],
                         "confidence_logit": out["confidence_logit"][have]}, gt[have])
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        if step % args.eval_every == 0:
            report(step)


if __name__ == "__main__":
    main()
