"""The fast chain's heavy kernels at KITTI size, A/B interleaved: the towers, the dot-product volume and the SGM.

* towers (``--network``, default the CNES MC-CNN fast Middlebury weights, else the shipped ``sl_fast_mb``): the
  same-padded description tower on both images (random normalised 1242×375 gray images, channels-last) in float32,
  bfloat16 and int8 (``models/quantized.py``, the shipped calibration);
* dot-product left volume (``dot_product_left_volume``): ``backend="torch"`` (tiled batched matrix products) against
  ``"native"`` (``postprocess/native/dot_volume.c``), from random unit-norm 64-channel channels-last descriptors, in
  float16 and float32 storage;
* one-volume SGM + winner-takes-all of one view (``native.sgm4_one_volume``) in float32 and int16 arithmetic
  (``sgm_int16.c``) on a float16 raw volume with the Middlebury fast penalties, with the write-back.

Every variant runs once per round, the rounds repeat ``--repeats`` times, and the table gives the minimum wall time
and the process CPU time of that run (CPU seconds / threads estimates the time on idle cores of a shared machine).

Usage::

    python benchmarks/bench_kernels.py [--threads 2] [--repeats 3] [--size 375 1242] [--max-disp 228] \\
        [--kernels towers volume sgm] [--tower-precisions float32 bfloat16 int8] [--network mccnn_fast_mb]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from stereo_lightning.models.cost_volume import dot_product_left_volume
from stereo_lightning.models.layers import l2_normalize
from stereo_lightning.models.loading import load_matching_network
from stereo_lightning.models.quantized import SHIPPED_CALIBRATIONS, build_int8_tower, weights_digest
from stereo_lightning.postprocess import native


def main() -> None:
    """Parse the arguments, run the rounds and print the table."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", type=int, nargs=2, default=(375, 1242), metavar=("H", "W"))
    parser.add_argument("--max-disp", type=int, default=228)
    parser.add_argument("--kernels", nargs="+", choices=("towers", "volume", "sgm"),
                        default=["towers", "volume", "sgm"])
    parser.add_argument("--tower-precisions", nargs="+", choices=("float32", "bfloat16", "int8"),
                        default=["float32", "bfloat16", "int8"])
    parser.add_argument("--network", default=None, help="pretrained name of the towers (default mccnn_fast_mb, "
                        "sl_fast_mb without the mc_cnn package)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    height, width = args.size
    num_d = args.max_disp
    g = torch.Generator().manual_seed(0)
    feats = [l2_normalize(torch.randn(1, 64, height, width, generator=g), dim=1)
             .contiguous(memory_format=torch.channels_last) for _ in range(2)]
    raw = dot_product_left_volume(feats[0], feats[1], num_d, storage=torch.float16)
    ref, other = torch.rand(1, height, width, generator=g), torch.rand(1, height, width, generator=g)
    work = torch.empty_like(raw)
    p2, ratio = 24.3, 2.3 / 24.3

    def sgm(precision: str) -> Callable[[], object]:
        return lambda: native.sgm4_one_volume(raw, work, ref, other, -1, 4, 1.0, p2, ratio, 4.0, 2.0, 1.5, 0.08,
                                              normalize=True, write_back=True, precision=precision)

    def volume(backend: str, storage: torch.dtype) -> Callable[[], object]:
        return lambda: dot_product_left_volume(feats[0], feats[1], num_d, storage=storage, backend=backend)

    variants: dict[str, Callable[[], object]] = {}
    if "towers" in args.kernels:
        variants.update(towers(args.network, height, width, g, args.tower_precisions))
    if "volume" in args.kernels:
        variants.update({
            "dot-product volume, float16 storage, torch": volume("torch", torch.float16),
            "dot-product volume, float16 storage, native": volume("native", torch.float16),
            "dot-product volume, float32 storage, torch": volume("torch", torch.float32),
            "dot-product volume, float32 storage, native": volume("native", torch.float32),
        })
    if "sgm" in args.kernels:
        variants.update({
            "SGM + WTA one view, float32 arithmetic": sgm("float32"),
            "SGM + WTA one view, int16 arithmetic": sgm("int16"),
        })
    best: dict[str, tuple[float, float]] = {}
    for _ in range(args.repeats):
        for name, fn in variants.items():
            wall, cpu = time.perf_counter(), time.process_time()
            fn()
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            if name not in best or wall < best[name][0]:
                best[name] = (wall, cpu)
    print(f"{width}x{height}, D = {num_d}, {args.threads} threads, min of {args.repeats} interleaved rounds, "
          f"load average {os.getloadavg()[0]:.1f}")
    print("| kernel | wall s | CPU s |")
    print("|---|---:|---:|")
    for name, (wall, cpu) in best.items():
        print(f"| {name} | {wall:.3f} | {cpu:.3f} |")


def towers(name: str | None, height: int, width: int, g: torch.Generator,
           precisions: list[str]) -> dict[str, Callable[[], object]]:
    """The tower of both images in ``precisions`` (float32, bfloat16, int8), as ``MatchingNetwork`` runs them."""
    import importlib.util

    name = name or ("mccnn_fast_mb" if importlib.util.find_spec("mc_cnn") is not None else "sl_fast_mb")
    net = load_matching_network(name).eval()
    images = [torch.randn(1, net.in_channels, height, width, generator=g) for _ in range(2)]
    int8 = build_int8_tower(net, SHIPPED_CALIBRATIONS[weights_digest(net)])

    def float_towers(dtype: torch.dtype) -> Callable[[], object]:
        def run() -> object:
            with torch.inference_mode():
                return [net.describe(x.to(dtype).contiguous(memory_format=torch.channels_last), same_padding=True)
                        for x in images]
        return run

    def int8_towers() -> object:
        with torch.inference_mode():
            return [int8(x) for x in images]

    runs = {"float32": float_towers(torch.float32), "bfloat16": float_towers(torch.bfloat16), "int8": int8_towers}
    return {f"{name} towers, both images, {p}": runs[p] for p in precisions}


if __name__ == "__main__":
    main()
