"""The fast chain's two heavy kernels on a KITTI-size volume, A/B interleaved: the dot-product volume and the SGM.

* dot-product left volume (``dot_product_left_volume``): ``backend="torch"`` (tiled batched matrix products) against
  ``"native"`` (``postprocess/native/dot_volume.c``), from random unit-norm 64-channel channels-last descriptors, in
  float16 and float32 storage;
* one-volume SGM + winner-takes-all of one view (``native.sgm4_one_volume``) in float32 and int16 arithmetic
  (``sgm_int16.c``) on a float16 raw volume with the Middlebury fast penalties, with the write-back.

Every variant runs once per round, the rounds repeat ``--repeats`` times, and the table gives the minimum wall time
and the process CPU time of that run (CPU seconds / threads estimates the time on idle cores of a shared machine).

Usage::

    python benchmarks/bench_kernels.py [--threads 2] [--repeats 3] [--size 375 1242] [--max-disp 228]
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
from stereo_lightning.postprocess import native


def main() -> None:
    """Parse the arguments, run the rounds and print the table."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", type=int, nargs=2, default=(375, 1242), metavar=("H", "W"))
    parser.add_argument("--max-disp", type=int, default=228)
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

    variants: dict[str, Callable[[], object]] = {
        "dot-product volume, float16 storage, torch": volume("torch", torch.float16),
        "dot-product volume, float16 storage, native": volume("native", torch.float16),
        "dot-product volume, float32 storage, torch": volume("torch", torch.float32),
        "dot-product volume, float32 storage, native": volume("native", torch.float32),
        "SGM + WTA one view, float32 arithmetic": sgm("float32"),
        "SGM + WTA one view, int16 arithmetic": sgm("int16"),
    }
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


if __name__ == "__main__":
    main()
