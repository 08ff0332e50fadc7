r"""The Middlebury accurate chain under other post-processing values and candidate counts, on cached volumes.

For each pair, the full symmetric accurate volumes (both input orders, every disparity scored) are computed once and
cached as in ``stage_errors.py``. A candidate count ``K`` is simulated exactly on them: the entries outside the
``candidate_mask`` of the network's own descriptor cosine (``models/candidate_volume.py``) are set to 1, as
``decision_candidates=K`` does before the chain. Every ``--variant NAME:KEY=VALUE,KEY=VALUE`` is the
``middlebury_accurate`` preset (``ours``) with those values; each is run on each ``K`` of ``--candidates`` (0 = all)
and scored (bad-2 ALL / NOC, the signed error within 1 px). ``--volume-candidates K0`` caches the volumes of
``decision_candidates=K0`` instead (much cheaper; every simulated ``K`` must be at most ``K0``, whose mask it is
a subset of). The pseudo-option ``keep_mismatches=true`` fills the occlusions only (the mismatch interpolation
is skipped)::

    PYTHONPATH=src OMP_NUM_THREADS=1 python experiments/accurate_tuning.py --ids mb2003_teddy,mbe3q_artl \\
        --candidates 0,8,16 --variant preset: --variant post4:cbca_iterations_post=4 --out /tmp/tuning.json
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from stage_errors import _DTYPES, _options, scores, volumes
from torch import Tensor

from stereo_lightning.data.datasets.manifest import ManifestDataset
from stereo_lightning.models.candidate_volume import candidate_mask
from stereo_lightning.models.cost_volume import dot_product_cost_volume, fill_invalid, fix_border
from stereo_lightning.models.layers import l2_normalize
from stereo_lightning.models.pretrained import load_mccnn_pretrained
from stereo_lightning.postprocess import StereoPipeline
from stereo_lightning.postprocess import pipeline as pipeline_module
from stereo_lightning.postprocess.runner import network_input


def cosine_proxy(net: Any, left: Tensor, right: Tensor, max_disp: int, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """The cosine volumes the candidate pass ranks (``-<û_L, û_R>`` of the network's descriptors)."""
    with torch.inference_mode():
        ul, ur = net._full_image_descriptors(left, right, dtype)
        return dot_product_cost_volume(l2_normalize(ul.float()), l2_normalize(ur.float()), max_disp, dtype=dtype)


def restrict(cost_l: Tensor, cost_r: Tensor, mask: Tensor, border: int) -> tuple[Tensor, Tensor]:
    """The volumes ``decision_candidates`` gives: the unscored pairs at 1, then the fills of ``cost_volume``."""
    out_l = torch.where(mask, cost_l, torch.ones_like(cost_l))
    out_r = torch.ones_like(cost_r)
    width = cost_l.shape[-1]
    for d in range(min(cost_l.shape[1], width)):
        keep = mask[:, d, :, d:]
        out_r[:, d, :, : width - d] = torch.where(keep, cost_r[:, d, :, : width - d], out_r[:, d, :, : width - d])
    fill_invalid(out_l, out_r, 1.0)
    fix_border(out_l, out_r, border)
    return out_l, out_r


@contextlib.contextmanager
def _mismatches_kept(keep: bool) -> Iterator[None]:
    """With ``keep``, the chain's interpolation fills the occlusions only (mismatched pixels keep their value)."""
    saved = pipeline_module.interpolate_mismatches
    if keep:
        pipeline_module.interpolate_mismatches = lambda disp, labels, backend="auto": disp
    try:
        yield
    finally:
        pipeline_module.interpolate_mismatches = saved


def main() -> None:
    """Command line entry point (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--manifest", default="../shared/realdata/scenes.json")
    parser.add_argument("--ids", required=True, help="comma-separated scene ids")
    parser.add_argument("--dtype", choices=tuple(_DTYPES), default="bfloat16")
    parser.add_argument("--cache", default="/tmp/stage_errors_cache")
    parser.add_argument("--candidates", default="0", help="comma-separated K values (0 = every disparity)")
    parser.add_argument("--volume-candidates", type=int, default=0,
                        help="compute the cached volumes with this K (0 = all); --candidates must not exceed it")
    parser.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...")
    parser.add_argument("--out", default=None, help="JSON file of the rows")
    args = parser.parse_args()
    variants = {name: _options([p for p in spec.split(",") if p])
                for name, _, spec in (v.partition(":") for v in (args.variant or ["preset:"]))}
    ks = [int(k) for k in args.candidates.split(",")]
    data = ManifestDataset(args.manifest, ids=args.ids.split(","), channels=1)
    net = load_mccnn_pretrained("accurate")
    dtype = _DTYPES[args.dtype]
    results: list[dict[str, Any]] = []
    for i in range(len(data)):
        sample = dict(data[i])
        max_disp = int(sample["max_disp"])
        left, right = network_input(net, sample["left"][None]), network_input(net, sample["right"][None])
        vol_opts: dict[str, Any] = {"symmetric": True}
        if args.volume_candidates:
            vol_opts["candidates"] = args.volume_candidates
        tag = hashlib.sha1(json.dumps(vol_opts, sort_keys=True).encode()).hexdigest()[:8]  # stage_errors.py's key
        cost_l, cost_r, seconds = volumes(net, left, right, max_disp, dtype, Path(args.cache),
                                          f"{sample['id']}_accurate_{args.dtype}_{tag}", vol_opts)
        proxy_l, proxy_r = cosine_proxy(net, left, right, max_disp, dtype)
        for k in ks:
            if k:
                vol_l, vol_r = restrict(cost_l, cost_r, candidate_mask(proxy_l, proxy_r, k), net.border_width)
            else:
                vol_l, vol_r = cost_l, cost_r
            for name, opts in variants.items():
                opts = dict(opts)
                keep_mismatches = bool(opts.pop("keep_mismatches", False))
                pipe = StereoPipeline.preset("middlebury_accurate", **opts)
                with torch.inference_mode(), _mismatches_kept(keep_mismatches):
                    disp = pipe(vol_l.clone(), vol_r.clone(), left, right, max_disp)["disp"]
                row = {"id": sample["id"], "k": k, "variant": name,
                       **scores(disp, sample["disp"], sample["valid"], sample["nonocc"])}
                results.append(row)
                print(f"{sample['id']:22s} K {k:3d} {name:14s} bad2 {row['bad2_all']:6.2f} / {row['bad2_noc']:6.2f}"
                      f"  bad1 {row['bad1_all']:6.2f}  bias1 {row['bias1']:+.3f}", flush=True)
        print(f"{sample['id']:22s} volume {seconds:.1f} s", flush=True)
        if args.out:
            Path(args.out).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
