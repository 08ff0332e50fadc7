r"""Short, equal-budget comparison of GDN options on the stored post-SGM volumes (docs/ablation.md, GDN section).

Trains one network on random tiles of the training cost-patch file for a fixed wall-clock budget (the loss over the
file's ground-truth samples inside each tile, :class:`~stereo_lightning.losses.ReflectiveLoss`; Adam with a cosine
decay over the budget), then scores it against winner-takes-all on the same pixels of the validation file: fixed
random ``tile`` × ``tile`` tiles of every validation scene (seed 0), their ground-truth samples, raw bad-2 (the
argmax of the network on the post-SGM volume, no refinement) and the ROC-AUC of the confidence (correct = error
<= 2 px). A tile is read with 4 pixels of context (zeros outside the image), so its scores equal the per-window
forwards (``border="extend"``).

    PYTHONPATH=src OMP_NUM_THREADS=1 python experiments/gdn3d_ablation.py run --variant eq --budget 360 \
        --train data/cost_patches/manifest_<fp>.h5 --val data/cost_patches/manifest_val_<fp>.h5 --out runs/eq.json
    python experiments/gdn3d_ablation.py report runs/*.json     # the Markdown table of docs/ablation.md
    python experiments/gdn3d_ablation.py calibrate --weights runs/eq.pt --variant eq --val <file> \
        --scenes mb2006t3_cloth1 mb2006t3_wood1                    # the confidence refinement sweep

``calibrate`` runs :class:`~stereo_lightning.callbacks.RefinementCalibration` on whole validation volumes, with
the left volume re-indexed to the right view (the callback's ``right_from_left`` proxy: the files hold left volumes
only), on the file's ground-truth samples.

Variants: ``gdn`` (the paper's network), ``eq`` (EquivariantGDN), ``eq_centred`` (+ the GT-centred target),
``eq_shift`` (+ the input shift), ``eq_residual`` (+ the residual-to-WTA start), ``eq_conf2`` (+ the confidence
label at 2 px), ``eq_all`` (shift + residual + centred + 2 px label).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import h5py
import numpy as np
import torch
import torch.nn.functional as F

from stereo_lightning.losses import ReflectiveLoss
from stereo_lightning.metrics.confidence import roc_auc
from stereo_lightning.models import EquivariantGDN, GlobalDisparityNetwork

HALO = 4
VARIANTS: dict[str, dict[str, Any]] = {
    "gdn": {},
    "eq": {},
    "eq_centred": {"target_weights": "centred"},
    "eq_shift": {"input_shift": True},
    "eq_residual": {"residual_scale": 1.0},
    "eq_conf2": {"label_threshold": 2.0},
    "eq_all": {"input_shift": True, "residual_scale": 1.0, "target_weights": "centred", "label_threshold": 2.0},
}
_NET_OPTIONS = ("input_shift", "residual_scale")


class Volumes:
    """The volumes and ground-truth samples of a cost-patch file, as zero-extended tiles."""

    def __init__(self, path: str, num_disp: int) -> None:
        self.file = h5py.File(path, "r")
        self.num_disp = num_disp
        self.ids = [x.decode() if isinstance(x, bytes) else str(x) for x in self.file["meta/ids"][()]]
        self.sizes = self.file["meta/sizes"][()]
        self.max_disp = self.file["meta/max_disp"][()]
        offsets = self.file["meta/offsets"][()]
        samples = np.asarray(self.file["samples"][()], dtype=np.float32)
        self.gt = []
        for k, (h, w) in enumerate(self.sizes):
            gt = np.full((h, w), np.nan, dtype=np.float32)
            rows = samples[offsets[k]:offsets[k + 1]]
            gt[rows[:, 1].astype(int), rows[:, 2].astype(int)] = rows[:, 3]
            self.gt.append(gt)
        self.counts = np.diff(offsets).astype(np.float64)

    def tile(self, k: int, r0: int, c0: int, size: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(D, size + 8, size + 8)`` input (zeros outside the image / beyond D_k) and ``(size, size)`` GT."""
        h, w = self.sizes[k]
        out = np.zeros((size + 2 * HALO, size + 2 * HALO, self.num_disp), dtype=np.float32)
        a, b = max(0, r0 - HALO), min(h, r0 + size + HALO)
        c, d = max(0, c0 - HALO), min(w, c0 + size + HALO)
        block = self.file[f"volumes/{k}"][a:b, c:d, :]
        out[a - (r0 - HALO):b - (r0 - HALO), c - (c0 - HALO):d - (c0 - HALO), :block.shape[2]] = block
        gt = np.full((size, size), np.nan, dtype=np.float32)
        rb, cb = min(h, r0 + size), min(w, c0 + size)
        gt[:rb - r0, :cb - c0] = self.gt[k][r0:rb, c0:cb]
        return torch.from_numpy(out).permute(2, 0, 1).contiguous(), torch.from_numpy(gt)

    def random_tile(self, rng: np.random.Generator, size: int) -> tuple[int, torch.Tensor, torch.Tensor]:
        """A tile of a random image (drawn by its number of samples) at a random place."""
        k = int(rng.choice(len(self.ids), p=self.counts / self.counts.sum()))
        h, w = self.sizes[k]
        r0, c0 = int(rng.integers(0, max(1, h - size + 1))), int(rng.integers(0, max(1, w - size + 1)))
        x, gt = self.tile(k, r0, c0, size)
        return k, x, gt


def valid_forward(net: GlobalDisparityNetwork, x: torch.Tensor) -> dict[str, torch.Tensor]:
    """Scores of the interior pixels of ``(B, D, h, w)`` tiles, equal to the per-window forwards.

    ``log_prob`` ``(B, D, h - 8, w - 8)`` and ``confidence_logit`` ``(B, h - 8, w - 8)``, with gradients (the paper
    network's dense mode is inference-only; its valid-convolution scores include the residual start, if any).
    """
    if isinstance(net, EquivariantGDN):
        return net.forward_valid(x)
    scores = net._valid_scores(x)
    flat = scores.permute(0, 2, 3, 1)
    logit = net._confidence_logit(flat.reshape(-1, net.num_disp)).reshape(flat.shape[:3])
    return {"log_prob": F.log_softmax(scores, dim=1), "confidence_logit": logit}


def build(variant: str, num_disp: int) -> tuple[GlobalDisparityNetwork, ReflectiveLoss]:
    """The network and the loss of a variant."""
    opts = VARIANTS[variant]
    loss_opts = {k: v for k, v in opts.items() if k not in _NET_OPTIONS}
    net: GlobalDisparityNetwork
    if variant == "gdn":
        net = GlobalDisparityNetwork(num_disp, precision="fp32")
    else:
        net = EquivariantGDN(num_disp, precision="fp32", **{k: v for k, v in opts.items() if k in _NET_OPTIONS})
    return net, ReflectiveLoss(**loss_opts)


def train(net: GlobalDisparityNetwork, loss_fn: ReflectiveLoss, data: Volumes, budget: float, tile: int,
          batch: int, lr: float, seed: int) -> dict[str, float]:
    """Adam with a cosine decay over ``budget`` seconds on random tiles; the loss over their GT samples."""
    rng = np.random.default_rng(seed)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    start, steps, samples = time.time(), 0, 0
    net.train()
    while (elapsed := time.time() - start) < budget:
        for group in opt.param_groups:
            group["lr"] = lr * 0.5 * (1 + math.cos(math.pi * min(1.0, elapsed / budget)))
        tiles = [data.random_tile(rng, tile) for _ in range(batch)]
        x = torch.stack([t[1] for t in tiles])
        gt = torch.stack([t[2] for t in tiles])
        out = valid_forward(net, x)
        have = torch.isfinite(gt) & (gt >= 0)
        if not bool(have.any()):
            continue
        log_prob = out["log_prob"].permute(0, 2, 3, 1)[have]
        logit = out["confidence_logit"][have]
        terms = loss_fn({"log_prob": log_prob, "confidence_logit": logit}, gt[have])
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        steps += 1
        samples += int(have.sum())
    return {"steps": steps, "samples": samples, "seconds": time.time() - start}


def evaluate(net: GlobalDisparityNetwork, data: Volumes, tiles: int, tile: int) -> dict[str, Any]:
    """Raw bad-1 / bad-2 of the network and of WTA and the confidence ROC-AUC on fixed tiles of every scene."""
    rng = np.random.default_rng(0)
    net.eval()
    per_scene: dict[str, dict[str, float]] = {}
    for k, scene in enumerate(data.ids):
        h, w = data.sizes[k]
        errs: dict[str, list[torch.Tensor]] = {"gdn": [], "wta": [], "conf": []}
        for _ in range(tiles):
            r0, c0 = int(rng.integers(0, h - tile + 1)), int(rng.integers(0, w - tile + 1))
            x, gt = data.tile(k, r0, c0, tile)
            have = torch.isfinite(gt)
            with torch.no_grad():
                out = valid_forward(net, x[None])
            limit = int(data.max_disp[k])
            disp = out["log_prob"][0, :limit].argmax(0).float()
            wta = x[:limit, HALO:-HALO, HALO:-HALO].argmax(0).float()
            errs["gdn"].append((disp - gt)[have].abs())
            errs["wta"].append((wta - gt)[have].abs())
            errs["conf"].append(out["confidence_logit"][0][have])
        gdn, wta, conf = (torch.cat(errs[key]) for key in ("gdn", "wta", "conf"))
        per_scene[scene] = {"gdn_bad2": 100 * float((gdn > 2).float().mean()),
                            "wta_bad2": 100 * float((wta > 2).float().mean()),
                            "gdn_bad1": 100 * float((gdn > 1).float().mean()),
                            "wta_bad1": 100 * float((wta > 1).float().mean()),
                            "conf_auc": float(roc_auc(conf, gdn <= 2, torch.ones_like(conf, dtype=torch.bool))),
                            "pixels": int(gdn.numel())}
    mean = {key: float(np.nanmean([s[key] for s in per_scene.values()]))  # AUC: NaN where a scene has no error
            for key in ("gdn_bad2", "wta_bad2", "gdn_bad1", "wta_bad1", "conf_auc")}
    return {"mean": mean, "scenes": per_scene}


LABELS = {
    "gdn": "paper GDN (D input channels), code target",
    "eq": "EquivariantGDN, code target",
    "eq_centred": "EquivariantGDN + centred target",
    "eq_shift": "EquivariantGDN + input shift",
    "eq_residual": "EquivariantGDN + residual-to-WTA start",
    "eq_conf2": "EquivariantGDN + confidence label at 2 px",
    "eq_all": "EquivariantGDN + shift + residual + centred + 2 px label",
}


def report(paths: list[str]) -> str:
    """The Markdown table of the runs in ``paths`` (one row per variant, seeds averaged) and the per-scene table."""
    runs: dict[str, list[dict[str, Any]]] = {}
    for path in paths:
        with open(path, encoding="utf-8") as fh:
            run = json.load(fh)
        runs.setdefault(run["variant"], []).append(run)
    order = [v for v in VARIANTS if v in runs]
    lines = ["| variant | seeds | steps | GT samples trained | bad-2 (%) | WTA bad-2 (%) | bad-1 (%) | WTA bad-1 (%) "
             "| conf ROC-AUC |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for v in order:
        rs = runs[v]

        def mean(key: str, rs: list[dict[str, Any]] = rs) -> float:
            return float(np.mean([np.nanmean([sc[key] for sc in r["scenes"].values()]) for r in rs]))

        lines.append(f"| {LABELS[v]} | {len(rs)} | {np.mean([r['train']['steps'] for r in rs]):.0f} | "
                     f"{np.mean([r['train']['samples'] for r in rs]) / 1e6:.2f} M | {mean('gdn_bad2'):.2f} | "
                     f"{mean('wta_bad2'):.2f} | {mean('gdn_bad1'):.2f} | {mean('wta_bad1'):.2f} | "
                     f"{mean('conf_auc'):.3f} |")
    scenes = list(runs[order[0]][0]["scenes"]) if order else []
    lines += ["", "| variant (bad-2 %) | " + " | ".join(scenes) + " |", "|---|" + "---:|" * len(scenes)]
    first = runs[order[0]][0]["scenes"] if order else {}
    lines.append("| winner-takes-all | " + " | ".join(f"{first[s]['wta_bad2']:.2f}" for s in scenes) + " |")
    for v in order:
        cells = [float(np.mean([r["scenes"][s]["gdn_bad2"] for r in runs[v]])) for s in scenes]
        lines.append(f"| {LABELS[v]} | " + " | ".join(f"{c:.2f}" for c in cells) + " |")
    return "\n".join(lines)


def calibrate_main(argv: list[str]) -> None:
    """Sweep the confidence refinement of saved weights on whole validation volumes (right view: the proxy)."""
    from stereo_lightning.callbacks import RefinementCalibration
    from stereo_lightning.postprocess.refinement_calibration import format_refinement

    parser = argparse.ArgumentParser(description=calibrate_main.__doc__)
    parser.add_argument("--variant", choices=sorted(VARIANTS), required=True)
    parser.add_argument("--weights", required=True)
    parser.add_argument("--val", required=True)
    parser.add_argument("--scenes", nargs="+", required=True)
    parser.add_argument("--num_disp", type=int, default=128)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    net, _ = build(args.variant, args.num_disp)
    net.load_state_dict(torch.load(args.weights, weights_only=True))
    data = Volumes(args.val, args.num_disp)
    batches = []
    for scene in args.scenes:
        k = data.ids.index(scene)
        h, w = (int(v) for v in data.sizes[k])
        x, gt = data.tile(k, 0, 0, max(h, w))
        cost = x[:, HALO:HALO + h, HALO:HALO + w][None]
        batches.append({"cost": cost, "max_disp": torch.tensor([int(data.max_disp[k])]),
                        "disp": torch.nan_to_num(gt[:h, :w], nan=0.0)[None, None]})
    t0 = time.time()
    result = RefinementCalibration(right_from_left=True).calibrate(net, batches)
    print(json.dumps({"scene_ids": args.scenes, "seconds": time.time() - t0, **(result or {})}))
    if result is not None:
        print(format_refinement(result))


def main() -> None:
    """``run`` one variant or ``report`` the results."""
    if len(sys.argv) > 1 and sys.argv[1] == "report":
        print(report(sys.argv[2:]))
        return
    if len(sys.argv) > 1 and sys.argv[1] == "calibrate":
        calibrate_main(sys.argv[2:])
        return
    if len(sys.argv) > 1 and sys.argv[1] == "run":
        del sys.argv[1]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", choices=sorted(VARIANTS), required=True)
    parser.add_argument("--train", required=True)
    parser.add_argument("--val", required=True)
    parser.add_argument("--budget", type=float, default=360.0, help="training seconds")
    parser.add_argument("--tile", type=int, default=32)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--val_tiles", type=int, default=6)
    parser.add_argument("--num_disp", type=int, default=128)
    parser.add_argument("--out", required=True)
    parser.add_argument("--save", help="also save the trained weights (state dict) here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    net, loss_fn = build(args.variant, args.num_disp)
    trained = train(net, loss_fn, Volumes(args.train, args.num_disp), args.budget, args.tile, args.batch, args.lr,
                    args.seed)
    if args.save:
        torch.save(net.state_dict(), args.save)
    t0 = time.time()
    scores = evaluate(net, Volumes(args.val, args.num_disp), args.val_tiles, args.tile)
    result = {"variant": args.variant, "options": VARIANTS[args.variant], "args": vars(args), "train": trained,
              "eval_seconds": time.time() - t0, **scores}
    with open(args.out, "w", encoding="utf-8") as fh:
        json.dump(result, fh, indent=1)
    print(json.dumps({"variant": args.variant, **trained, **result["mean"]}))


if __name__ == "__main__":
    main()
