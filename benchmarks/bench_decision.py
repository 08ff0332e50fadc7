"""Rate of the accurate cost volume (the decision network over every pixel and disparity) against a plain GEMM.

For each accurate architecture and dtype the script measures, interleaved in one process (so that other load on
the machine slows every measurement alike):

* the microbenchmark: ``torch.mm`` of the decision layers' shapes, ``(N, 384) x (384, 384)`` (the hidden layers)
  and ``(N, 2F) x (2F, 384)`` (the first layer on a concatenation), ``N = --gemm-rows``, with the thread count
  of the pipeline (torch's default unless ``--threads``);
* the cost volume of both views from the descriptors of a crop of ``--rows`` full-width rows of the pair
  (:func:`~stereo_lightning.postprocess.cost_volume.decision_cost_volume`, the code path of
  :meth:`MatchingNetwork.cost_volume`), and its time extrapolated to the whole pair (the work is proportional
  to the rows: every step covers whole rows).

GFLOP are counted as ``2 x`` the multiply-adds of the decision layers that run per pixel and disparity: the
hidden ``384 -> 384`` layers and the ``384 -> 1`` output layer. The first layer (``2F -> 384`` on
``concat(u_L, u_R)``) runs once per pixel, not per pair (its weight is split into a left and a right half), so
it is not in that count; the "effective" column also counts it per pair, as a straightforward evaluation would
run it. Times are the best of ``--repeats`` rounds; the CPU column is the process CPU time divided by the
threads (≈ the wall time on an idle machine; much smaller means other processes held the cores, and it then
estimates the idle-machine time, an optimistic one since waiting threads may spin).
``--breakdown`` adds the share of each tensor operation in one crop volume (``torch.profiler``).

Examples::

    python benchmarks/bench_decision.py                       # MC-CNN accurate (Middlebury), fp32 + bf16
    python benchmarks/bench_decision.py --archs mccnn_accurate resmatch_hybrid --dtypes fp32 --breakdown
    python benchmarks/bench_decision.py --quick               # smoke run (synthetic 4 x 96 crop, D = 16)
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from stereo_lightning.models import MCCNNAccurate, ResMatchAccurate, ResMatchHybrid
from stereo_lightning.models.matching.base import MatchingNetwork
from stereo_lightning.postprocess.cost_volume import decision_cost_volume
from stereo_lightning.postprocess.runner import network_input

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "scenes.json"
DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}
ARCHS: dict[str, Callable[[], MatchingNetwork]] = {
    # the CNES Middlebury MC-CNN accurate architecture: 5 conv x 112, 3 FC x 384
    "mccnn_accurate": lambda: MCCNNAccurate(1, num_layers=5, num_features=112, fc_layers=3),
    "mccnn_accurate_kitti": lambda: MCCNNAccurate(1, num_layers=4, num_features=112, fc_layers=4),
    "resmatch_accurate": lambda: ResMatchAccurate(1),  # 4 FC x 384
    "resmatch_hybrid": lambda: ResMatchHybrid(1),  # 5 FC x 384 (its dot-product head is not in the volume)
}


def load_pair(pair: str, quick: bool) -> tuple[torch.Tensor, torch.Tensor, int, str]:
    """``(left, right, max_disp, name)``: the real pair in ``[0, 1]`` when available, else random images."""
    if not quick and REALDATA.is_file():
        from stereo_lightning.data.datasets import make_dataset

        sample = make_dataset("manifest", str(REALDATA), ids=[pair])[0]
        return sample["left"][None], sample["right"][None], int(sample["max_disp"]), pair
    g = torch.Generator().manual_seed(0)
    size = (8, 96) if quick else (555, 695)
    return (torch.rand(1, 1, *size, generator=g), torch.rand(1, 1, *size, generator=g), 16 if quick else 128,
            f"random {size[0]}x{size[1]}")


def decision_macs(net: MatchingNetwork) -> tuple[int, int]:
    """Multiply-adds per pair: ``(per-pair layers, per-pair layers + the first layer)``."""
    assert net.decision is not None
    layers = list(net.decision.layers)
    rest = sum(layer.in_features * layer.out_features for layer in layers[1:])
    return rest, rest + layers[0].in_features * layers[0].out_features


def best_of(fns: dict[str, Callable[[], Any]], repeats: int) -> dict[str, tuple[float, float]]:
    """Best wall and CPU time of each function, the functions interleaved round after round."""
    best = {k: (float("inf"), float("inf")) for k in fns}
    for _ in range(repeats):
        for key, fn in fns.items():
            wall, cpu = time.perf_counter(), time.process_time()
            fn()
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            best[key] = (min(best[key][0], wall), min(best[key][1], cpu))
    return best


def gemm(rows: int, k: int, dtype: torch.dtype, flop: float) -> tuple[Callable[[], None], float]:
    """A ``(rows, k) x (k, 384)`` product repeated to about ``flop`` FLOP; returns it and its FLOP."""
    a = torch.randn(rows, k).to(dtype)
    w = torch.randn(384, k).to(dtype).t()
    out = torch.empty(rows, 384, dtype=dtype)
    reps = max(1, round(flop / (2 * rows * k * 384)))

    def run() -> None:
        for _ in range(reps):
            torch.mm(a, w, out=out)

    return run, reps * 2.0 * rows * k * 384


def main(argv: list[str] | None = None) -> None:
    """Parse the options, measure and print the markdown table."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--archs", nargs="+", default=["mccnn_accurate"], choices=sorted(ARCHS))
    parser.add_argument("--dtypes", nargs="+", default=["fp32", "bf16"], choices=sorted(DTYPES))
    parser.add_argument("--pair", default="mb2005h_art", help="scene id of ../shared/realdata/scenes.json")
    parser.add_argument("--rows", type=int, default=4, help="rows of the crop (fp32)")
    parser.add_argument("--bf16-rows", type=int, default=1, help="rows of the crop in bf16 (slow without bf16 units)")
    parser.add_argument("--gemm-rows", type=int, default=16384, help="N of the GEMM microbenchmark")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default, as the pipeline)")
    parser.add_argument("--breakdown", action="store_true", help="profile one crop volume per row")
    parser.add_argument("--quick", action="store_true", help="smoke run on a small random crop")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    threads = torch.get_num_threads()
    left, right, max_disp, name = load_pair(args.pair, args.quick)
    height, width = left.shape[-2:]
    if args.quick:
        args.rows, args.bf16_rows, args.gemm_rows, args.repeats = 4, 2, 1024, 1

    cpu = platform.processor() or platform.machine()
    print(f"# decision-network cost volume vs GEMM: {cpu}, torch {torch.__version__}, CPU capability "
          f"{torch.backends.cpu.get_cpu_capability()}, {threads} threads, pair {name} {width}x{height}, "
          f"D={max_disp}, load average at start {os.getloadavg()[0]:.2f}\n")
    print("| arch | dtype | MACs/pair (per-pair layers) | GEMM N×384·384 (GFLOP/s) | GEMM N×2F·384 (GFLOP/s) "
          "| crop | crop volume wall / CPU (s) | achieved (GFLOP/s) | % of GEMM | effective incl. 1st layer "
          "(GFLOP/s) | whole pair (s, extrapolated): wall / CPU |")
    print("|---|---|---:|---:|---:|---|---:|---:|---:|---:|---:|")
    breakdowns = []
    for arch in args.archs:
        torch.manual_seed(0)
        net = ARCHS[arch]()
        if arch == "mccnn_accurate" and not args.quick:
            try:
                from stereo_lightning.models.pretrained import load_mccnn_pretrained

                net = load_mccnn_pretrained("accurate")
            except (ImportError, OSError, ValueError):
                pass  # random weights: the rate does not depend on them
        net.eval()
        macs, macs_first = decision_macs(net)
        assert net.decision is not None
        for dname in args.dtypes:
            dtype = DTYPES[dname]
            rows = min(height, args.rows if dname == "fp32" else args.bf16_rows)
            y0 = (height - rows) // 2
            with torch.inference_mode():
                crop_l, crop_r = (network_input(net, x[..., y0 : y0 + rows, :]).to(dtype) for x in (left, right))
                ul, ur = (net.describe(x.contiguous(memory_format=torch.channels_last), True) for x in (crop_l, crop_r))
                pairs = rows * sum(max(width - d, 0) for d in range(max_disp))
                flop = 2.0 * macs * pairs

                def volume(
                    mlp: torch.nn.Module = net.decision, ul: torch.Tensor = ul, ur: torch.Tensor = ur,
                    dtype: torch.dtype = dtype,
                ) -> None:
                    decision_cost_volume(mlp, ul, ur, max_disp, dtype=dtype)

                mm_hidden, flop_hidden = gemm(args.gemm_rows, 384, dtype, flop)
                mm_first, flop_first = gemm(args.gemm_rows, 2 * net.num_features, dtype, flop)
                volume()  # warm-up (kernel selection, first touch)
                best = best_of({"hidden": mm_hidden, "first": mm_first, "volume": volume}, args.repeats)
                if args.breakdown:
                    from torch.profiler import ProfilerActivity, profile

                    with profile(activities=[ProfilerActivity.CPU]) as prof:
                        volume()
                    breakdowns.append((f"{arch} {dname}", prof.key_averages().table(
                        sort_by="self_cpu_time_total", row_limit=10)))
            rate_hidden = flop_hidden / best["hidden"][0] / 1e9
            rate_first = flop_first / best["first"][0] / 1e9
            wall, cpu_s = best["volume"]
            achieved = flop / wall / 1e9
            effective = 2.0 * macs_first * pairs / wall / 1e9
            print(f"| {arch} | {dname} | {macs / 1e3:.1f} k | {rate_hidden:.1f} | {rate_first:.1f} | {rows}×{width} "
                  f"| {wall:.2f} / {cpu_s / threads:.2f} | {achieved:.1f} | {100 * achieved / rate_hidden:.0f} % "
                  f"| {effective:.1f} | ≈ {wall * height / rows:.0f} / {cpu_s / threads * height / rows:.0f} |",
                  flush=True)
    print(f"\nload average at end {os.getloadavg()[0]:.2f} (other processes on the machine inflate the times)")
    for title, table in breakdowns:
        print(f"\n## {title}: operations of one crop volume\n\n```\n{table}\n```")


if __name__ == "__main__":
    main()
