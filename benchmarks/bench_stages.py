"""The fast chain per stage, per tower precision and thread count, interleaved in one process: wall and CPU seconds.

``StereoPipeline.run_network`` (the pipeline of ``--config``, default ``configs/mb_mccnn_fast.yaml``, and its
pretrained network) on one pair of ../shared/realdata (default ``kitti2012_000070``, 1242×375, D = 228), the way
``stereo-lightning predict`` runs it, for every combination of ``--precisions`` (``float32`` / ``bfloat16``: the
towers' dtype; ``int8``: ``STEREO_LIGHTNING_TOWER_PRECISION=int8``, the products and the rest float32) and
``--threads``; the combinations run once per round, ``--repeats`` rounds, and the table gives, per combination, the
run of least total wall time: each stage's wall seconds / process CPU seconds (CPU / threads estimates the wall time
on idle cores of a shared machine), with the load average of the run. Image decoding and writing are outside (see
``bench_predict.py`` for the command end to end).

Usage::

    python benchmarks/bench_stages.py [--precisions float32 bfloat16 int8] [--threads 2 1] [--repeats 2] \\
        [--pair kitti2012_000070] [--config configs/mb_mccnn_fast.yaml] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from stereo_lightning.io import read_image
from stereo_lightning.models.loading import load_matching_network
from stereo_lightning.models.quantized import PRECISION_ENV
from stereo_lightning.postprocess import STAGES, StereoPipeline

ROOT = Path(__file__).resolve().parents[1]

REALDATA = ROOT.parent / "shared" / "realdata" / "scenes.json"


def run_once(pipe: StereoPipeline, net: Any, images: list[torch.Tensor], max_disp: int, precision: str,
             threads: int) -> dict[str, Any]:
    """One pair: per-stage wall and CPU seconds, the totals and the load average at the end."""
    torch.set_num_threads(threads)
    if precision == "int8":
        os.environ[PRECISION_ENV] = "int8"
    else:
        os.environ.pop(PRECISION_ENV, None)
    dtype = torch.float32 if precision == "int8" else getattr(torch, precision)
    cpu: dict[str, float] = {}
    started: dict[str, float] = {}

    def callback(stage: str, seconds: float | None) -> None:
        if seconds is None:
            started[stage] = time.process_time()
        else:
            cpu[stage] = cpu.get(stage, 0.0) + time.process_time() - started[stage]

    c0 = time.process_time()
    try:
        out = pipe.run_network(net, images[0], images[1], max_disp, dtype=dtype, stage_callback=callback)
    finally:
        os.environ.pop(PRECISION_ENV, None)
    timings = out["timings"]
    return {"wall": {k: v for k, v in timings.items() if k != "total"}, "cpu": cpu, "total": timings["total"],
            "total_cpu": time.process_time() - c0, "load": os.getloadavg()[0]}


def main() -> None:
    """Parse the arguments, run the rounds and print the table."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "mb_mccnn_fast.yaml")
    parser.add_argument("--pair", default="kitti2012_000070")
    parser.add_argument("--precisions", nargs="+", choices=("float32", "bfloat16", "int8"),
                        default=["float32", "bfloat16", "int8"])
    parser.add_argument("--threads", type=int, nargs="+", default=[2, 1])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    if not REALDATA.is_file():
        raise SystemExit(f"bench_stages: {REALDATA} not found")
    init = yaml.safe_load(args.config.read_text())["model"]["init_args"]
    pipe = StereoPipeline(**init["pipeline"]["init_args"])
    net = load_matching_network(init["pretrained"]).eval()
    scene = next((s for s in json.loads(REALDATA.read_text())["scenes"] if s["id"] == args.pair), None)
    if scene is None:
        raise SystemExit(f"bench_stages: pair {args.pair!r} not in {REALDATA}")
    images = [torch.from_numpy(read_image(REALDATA.parent / scene[side])).permute(2, 0, 1)[None].contiguous()
              for side in ("left", "right")]
    max_disp = int(scene["max_disp"])
    combos = [(p, t) for t in args.threads for p in args.precisions]
    run_once(pipe, net, images, max_disp, combos[0][0], combos[0][1])  # warm-up: native kernels, int8 packing
    runs: dict[str, list[dict[str, Any]]] = {f"{p}, {t} thr": [] for p, t in combos}
    for _ in range(args.repeats):
        for p, t in combos:
            runs[f"{p}, {t} thr"].append(run_once(pipe, net, images, max_disp, p, t))
            r = runs[f"{p}, {t} thr"][-1]
            print(f"# {p}, {t} thr: {r['total']:.2f} s wall, {r['total_cpu']:.2f} s CPU, load {r['load']:.1f}",
                  file=sys.stderr, flush=True)
    best = {key: min(rs, key=lambda r: r["total"]) for key, rs in runs.items()}
    print(f"{args.pair}, {images[0].shape[-1]}x{images[0].shape[-2]}, D = {max_disp}, {args.config.name}, "
          f"best of {args.repeats} interleaved rounds; wall s / CPU s; torch {torch.__version__}, "
          f"cpu capability {torch.backends.cpu.get_cpu_capability()}")
    print("| stage | " + " | ".join(best) + " |")
    print("|---|" + "---:|" * len(best))
    names = [s for s in STAGES if any(s in b["wall"] for b in best.values())]
    for name in names:
        print(f"| {name} | " + " | ".join(f"{b['wall'].get(name, 0.0):.2f} / {b['cpu'].get(name, 0.0):.2f}"
                                           for b in best.values()) + " |")
    print("| **total** | " + " | ".join(f"**{b['total']:.2f}** / {b['total_cpu']:.2f}" for b in best.values()) + " |")
    print("| load average (1 min) | " + " | ".join(f"{b['load']:.1f}" for b in best.values()) + " |")
    if args.json is not None:
        args.json.write_text(json.dumps({"pair": args.pair, "runs": runs}, indent=1))


if __name__ == "__main__":
    main()
