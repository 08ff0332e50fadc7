r"""Stage-by-stage errors of the Middlebury MC-CNN chains (accurate vs fast) on the pairs of a ``scenes.json`` manifest.

For each pair and network, the raw volumes are computed once and cached (``--cache``, float32 ``.pt`` files), then
every stage of the chain is scored on its own: winner-takes-all on the raw volume, after CBCA (pre), after SGM,
after CBCA (post), after the sub-pixel step, after the 5×5 median and after the gated Gaussian; then the whole chain
with the left-right check and the interpolation (the ``ours`` variant). Per stage: bad-1 / bad-2 on ALL and NOC,
the end-point error and the mean signed error (``bias``) over the pixels within 1 and within 2 px of the ground
truth (positive = the prediction is too large)::

    PYTHONPATH=src OMP_NUM_THREADS=2 python experiments/stage_errors.py --ids mbe3q_artl,mbe3q_piano \\
        --nets accurate,fast --dtype bfloat16 --out /tmp/stage_errors.json

``--volume-option KEY=VALUE`` passes options to the network's ``cost_volume`` (e.g. ``symmetric=true``) and
``--pipeline-option KEY=VALUE`` overrides a preset value; both enter the cache key only where they change the
volumes. ``--gdn CKPT`` adds the whole chain with that Global Disparity Network as the selector, with the confidence
clause off (``GDN``) and on (``GDN + CR``, ``confidence_refinement="auto"``), on the same two float32 volumes as the
winner-takes-all chain above it (one chain for both; NOC is the dataset's ``nonocc``, from the ground-truth
cross-check for the Middlebury 2005/2006 scenes).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from stereo_lightning.checks import channel0
from stereo_lightning.data.datasets.manifest import ManifestDataset
from stereo_lightning.models.pretrained import load_mccnn_pretrained
from stereo_lightning.postprocess import StereoPipeline
from stereo_lightning.postprocess.disparity import subpixel_refinement, winner_takes_all
from stereo_lightning.postprocess.gdn import GDNSelector
from stereo_lightning.postprocess.runner import network_input

_DTYPES = {"bfloat16": torch.bfloat16, "float32": torch.float32}
_PRESETS = {"accurate": "middlebury_accurate", "fast": "middlebury_fast"}


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _options(pairs: list[str]) -> dict[str, Any]:
    return {k: _value(v) for k, _, v in (p.partition("=") for p in pairs)}


def scores(disp: Tensor, target: Tensor, valid: Tensor, nonocc: Tensor) -> dict[str, float]:
    """bad-1 / bad-2 (ALL, NOC, %), EPE (ALL) and the signed error within 1 and 2 px (ALL)."""
    err = (disp[0, 0] - target[0]).float()
    out: dict[str, float] = {}
    for name, mask in (("all", valid), ("noc", nonocc)):
        e = err[mask].abs()
        out[f"bad1_{name}"] = 100.0 * float((e > 1).float().mean())
        out[f"bad2_{name}"] = 100.0 * float((e > 2).float().mean())
    ev = err[valid]
    out["epe"] = float(ev.abs().mean())
    for t in (1, 2):
        near = ev[ev.abs() <= t]
        out[f"bias{t}"] = float(near.mean()) if near.numel() else float("nan")
    return out


def volumes(net: torch.nn.Module, left: Tensor, right: Tensor, max_disp: int, dtype: torch.dtype,
            cache: Path | None, key: str, options: dict[str, Any]) -> tuple[Tensor, Tensor, float]:
    """The raw left and right volumes (cached as float32 under ``cache``) and the seconds they took."""
    path = cache / f"{key}.pt" if cache is not None else None
    if path is not None and path.is_file():
        data = torch.load(path)
        return data["left"], data["right"], float(data["seconds"])
    start = time.perf_counter()
    with torch.inference_mode():
        cost_l, cost_r = net.cost_volume(left, right, max_disp, dtype=dtype, **options)  # type: ignore[operator]
    seconds = time.perf_counter() - start
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"left": cost_l, "right": cost_r, "seconds": seconds}, path)
    return cost_l, cost_r, seconds


def run_stages(pipe: StereoPipeline, cost_l: Tensor, cost_r: Tensor, left: Tensor, right: Tensor, max_disp: int,
               sample: dict[str, Any],
               gdn_pipes: dict[str, StereoPipeline] | None = None) -> dict[str, dict[str, float]]:
    """The scores of every stage of ``pipe`` on one pair's raw volumes (then of each chain of ``gdn_pipes``)."""
    target, valid, nonocc = sample["disp"], sample["valid"], sample["nonocc"]
    left0, right0 = channel0(left, "left", "stages").float(), channel0(right, "right", "stages").float()
    arms = pipe._arms(left0, right0)
    rows: dict[str, dict[str, float]] = {}

    def score(name: str, disp: Tensor) -> None:
        rows[name] = scores(disp, target, valid, nonocc)

    with torch.inference_mode():
        score("raw_wta", winner_takes_all(cost_l))
        score("raw_subpixel", subpixel_refinement(winner_takes_all(cost_l), cost_l))
        cost = cost_l
        if pipe.cbca_iterations_pre:
            cost = pipe._aggregate(cost, arms, pipe.cbca_iterations_pre, -1)
            score("cbca_pre_wta", winner_takes_all(cost))
        assert pipe.sgm is not None
        cost = pipe.sgm(cost, left0, right0, -1)
        score("sgm_wta", winner_takes_all(cost))
        score("sgm_subpixel", subpixel_refinement(winner_takes_all(cost), cost))
        if pipe.cbca_iterations_post:
            cost = pipe._aggregate(cost, arms, pipe.cbca_iterations_post, -1)
            score("cbca_post_wta", winner_takes_all(cost))
        disp = subpixel_refinement(winner_takes_all(cost), cost)
        score("subpixel", disp - pipe.disparity_offset)
        assert pipe.median is not None and pipe.bilateral is not None
        disp = pipe.median((disp - pipe.disparity_offset).clamp_min(0))
        score("median", disp)
        score("bilateral (parity)", pipe.bilateral(disp))
        score("left-right chain (ours)", pipe(cost_l.clone(), cost_r.clone(), left, right, max_disp)["disp"])
        for name, gdn_pipe in (gdn_pipes or {}).items():
            score(f"left-right chain, {name}", gdn_pipe(cost_l.clone(), cost_r.clone(), left, right, max_disp)["disp"])
    return rows


def main() -> None:
    """Command line entry point (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--manifest", default="../shared/realdata/scenes.json")
    parser.add_argument("--ids", required=True, help="comma-separated scene ids")
    parser.add_argument("--nets", default="accurate,fast")
    parser.add_argument("--dtype", choices=tuple(_DTYPES), default="bfloat16")
    parser.add_argument("--cache", default="/tmp/stage_errors_cache")
    parser.add_argument("--volume-option", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--pipeline-option", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--gdn", default=None, help="GDNTask checkpoint: adds the chain with the GDN (and + CR)")
    parser.add_argument("--out", default=None, help="JSON file of the rows")
    args = parser.parse_args()
    vol_opts = _options(args.volume_option)
    pipe_opts = _options(args.pipeline_option)
    ids = args.ids.split(",")
    data = ManifestDataset(args.manifest, ids=ids, channels=1)
    results: list[dict[str, Any]] = []
    for kind in args.nets.split(","):
        net = load_mccnn_pretrained(kind)  # type: ignore[arg-type]
        pipe = StereoPipeline.preset(_PRESETS[kind], **pipe_opts)
        gdn_pipes = None
        if args.gdn is not None:
            selector = GDNSelector.from_checkpoint(args.gdn)
            gdn_pipes = {name: StereoPipeline.preset(_PRESETS[kind], **{**pipe_opts, "selector": selector,
                                                                          "confidence_refinement": mode})
                         for name, mode in (("GDN", "off"), ("GDN + CR", "auto"))}
        for i in range(len(data)):
            sample = dict(data[i])
            max_disp = int(sample["max_disp"])
            left = network_input(net, sample["left"][None])
            right = network_input(net, sample["right"][None])
            tag = hashlib.sha1(json.dumps(vol_opts, sort_keys=True).encode()).hexdigest()[:8]
            key = f"{sample['id']}_{kind}_{args.dtype}_{tag}"
            cost_l, cost_r, seconds = volumes(net, left, right, max_disp, _DTYPES[args.dtype], Path(args.cache), key,
                                              vol_opts)
            rows = run_stages(pipe, cost_l, cost_r, left, right, max_disp, sample, gdn_pipes)
            for stage, row in rows.items():
                results.append({"id": sample["id"], "net": kind, "stage": stage, **row})
                print(f"{sample['id']:22s} {kind:8s} {stage:26s} " + " ".join(f"{k} {v:6.2f}" for k, v in row.items()),
                      flush=True)
            print(f"{sample['id']:22s} {kind:8s} volume {seconds:.1f} s", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
