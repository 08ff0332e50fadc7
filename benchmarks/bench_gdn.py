"""Benchmark the Global Disparity Network: patch training throughput and dense inference on both views.

Prints markdown tables:

* **training**: samples per second of forward + backward + SGD step (Nesterov, batch ``--batch``) on random
  ``(B, D, 9, 9)`` patches with the reflective loss, per ``D`` and precision, and the achieved GFLOP/s. FLOPs are
  counted as ``2·k²·c_in·c_out·out_h·out_w`` per convolution (and ``2·c_in·c_out`` per FC layer), times 3 for
  forward + backward (the backward of the first convolution needs no input gradient, so this slightly
  over-counts: the convention of the usual "3 × forward" estimate);
* **dense training**: the same for the tile mode (``forward_tiles``: valid convolutions over ``--tiles`` tiles of
  ``--tile``² output pixels, the loss over every pixel, i.e. a sample density of 1; the real files' tiles hold
  fewer samples, so divide by the density) next to the patch mode, and the speed-up;
* **inference**: seconds for both views (two :class:`~stereo_lightning.postprocess.gdn.GDNSelector` calls on
  random post-aggregation volumes, including the ``1 - tanh`` transform and the per-pixel reductions) at
  Middlebury half size and KITTI size, with the achieved GFLOP/s beside the bf16 (or fp32) rate of a single
  channels-last 3×3 convolution at ``2D -> 2D`` channels measured on the same machine (the ceiling the network
  can approach), and the ratio of the two.

Times are the best of ``--repeats`` runs after a warm-up. The CPU/wall column is the process CPU time of that run
over its wall time: about the thread count on an idle machine; a smaller value means other processes competed for
the cores (CPU time / threads then estimates the idle-machine time). On a shared machine, run it twice: the spread
of the two runs is the noise.

Examples::

    OMP_NUM_THREADS=2 python benchmarks/bench_gdn.py
    OMP_NUM_THREADS=2 python benchmarks/bench_gdn.py --quick      # tiny smoke run
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

from stereo_lightning.losses.gdn import ReflectiveLoss
from stereo_lightning.models.gdn import GlobalDisparityNetwork, native_bf16
from stereo_lightning.postprocess.gdn import GDNSelector

PRECISIONS = {"fp32": "fp32", "bf16": "bf16"}


def _best(fn: Callable[[], object], repeats: int, warmup: Callable[[], object] | None = None) -> tuple[float, float]:
    """``(wall, cpu)`` seconds of the fastest of ``repeats`` runs of ``fn`` after one ``warmup`` (default ``fn``)."""
    (warmup or fn)()
    best = (float("inf"), float("inf"))
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        best = min(best, (time.perf_counter() - t0, time.process_time() - c0))
    return best


def train_row(num_disp: int, precision: str, batch: int, steps: int, repeats: int,
              tile: int | None = None) -> dict[str, float]:
    """Samples/s and GFLOP/s of ``steps`` training steps (best of ``repeats``).

    ``tile``: dense mode, ``batch`` tiles of ``tile``² output pixels (every pixel a sample); ``None``: 9×9 patches.
    """
    torch.manual_seed(0)
    net = GlobalDisparityNetwork(num_disp, precision=precision).train()  # type: ignore[arg-type]
    loss_fn = ReflectiveLoss()
    opt = torch.optim.SGD(net.parameters(), lr=2e-3, momentum=0.9, nesterov=True, weight_decay=1e-4)
    side = 9 if tile is None else tile + 8
    x = torch.rand(batch, num_disp, side, side)
    samples = batch if tile is None else batch * tile * tile
    y = torch.rand(samples) * (num_disp - 1)

    def forward() -> dict[str, torch.Tensor]:
        return net(x) if tile is None else net.forward_tiles(x)

    def run() -> None:
        for _ in range(steps):
            loss = loss_fn(forward(), y)["loss"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

    wall, cpu = _best(run, repeats)
    rate = samples * steps / wall
    flops = net.flops_per_sample() if tile is None else _tile_flops_per_pixel(net, tile)
    return {"samples_s": rate, "gflops": 3 * flops * rate / 1e9, "cpu_ratio": cpu / wall}


def _tile_flops_per_pixel(net: GlobalDisparityNetwork, tile: int) -> float:
    """Forward FLOPs per output pixel of a ``tile``² tile: the four valid 3×3 convolutions (outputs ``tile + 6`` ...
    ``tile``) over ``tile``² pixels plus the per-pixel FC layers and heads."""
    d = net.num_disp
    convs = sum(2 * 9 * a * b * d * d * (tile + 2 * (3 - i)) ** 2
                for i, (a, b) in enumerate(((1, 1), (1, 2), (2, 2), (2, 1))))
    return convs / tile**2 + (net.flops_per_pixel() - sum(2 * 9 * m * d * d for m in (1, 2, 4, 2)))


def conv_rate(channels: int, width: int, dtype: torch.dtype, rows: int = 64, repeats: int = 3) -> float:
    """GFLOP/s of one channels-last 3×3 convolution ``channels -> channels`` on a ``rows × width`` band."""
    x = torch.rand(1, channels, rows + 2, width + 2, dtype=dtype).contiguous(memory_format=torch.channels_last)
    w = (torch.randn(channels, channels, 3, 3) * 0.02).to(dtype).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        seconds, _ = _best(lambda: F.conv2d(x, w), repeats)
    return 2 * 9 * channels * channels * rows * width / seconds / 1e9


def infer_row(num_disp: int, height: int, width: int, precision: str, repeats: int) -> dict[str, float]:
    """Seconds for both views and GFLOP/s of the dense GDN through :class:`GDNSelector`."""
    torch.manual_seed(0)
    net = GlobalDisparityNetwork(num_disp, precision=precision)  # type: ignore[arg-type]
    selector = GDNSelector(net)
    views = [torch.randn(1, num_disp, height, width) for _ in range(2)]

    def run() -> None:
        for cost in views:
            selector(cost)

    seconds, cpu = _best(run, repeats, warmup=lambda: selector(views[0][:, :, :16]))
    flops = 2 * net.flops_per_pixel() * height * width
    return {
        "seconds": seconds,
        "gflops": flops / seconds / 1e9,
        "tflop_per_view": flops / 2e12,
        "cpu_ratio": cpu / seconds,
        "tile_rows": float(min(height, net.auto_tile_rows(1, width, net.compute_dtype("cpu")))),
    }


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--disps", type=int, nargs="+", default=[128, 228], help="training D values")
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=sorted(PRECISIONS))
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--steps", type=int, default=5, help="training steps per timed run")
    parser.add_argument("--tile", type=int, default=64, help="output side of the dense-training tiles")
    parser.add_argument("--tiles", type=int, default=2, help="tiles per dense-training batch")
    parser.add_argument("--train-only", action="store_true", help="skip the inference table")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument(
        "--mb", type=int, nargs=3, default=[375, 450, 128], metavar=("H", "W", "D"), help="Middlebury half-size volume"
    )
    parser.add_argument("--kitti", type=int, nargs=3, default=[375, 1242, 228], metavar=("H", "W", "D"))
    parser.add_argument("--kitti-fp32", action="store_true", help="also time KITTI in fp32 (about a minute)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.disps, args.batch, args.steps, args.repeats, args.tile, args.tiles = [16], 16, 1, 1, 8, 1
        args.mb, args.kitti = [24, 30, 16], [20, 40, 24]

    print(
        f"# GDN benchmark: torch {torch.__version__}, {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} threads (OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}), "
        f"native bf16: {native_bf16('cpu')}"
    )
    print(f"\n## Training (forward + backward + SGD step, batch {args.batch}, 9x9xD patches)\n")
    print("| D | precision | samples/s | GFLOP/s (3 x fwd) | MFLOP/sample (fwd+bwd) | CPU/wall |")
    print("|---|---|---|---|---|---|")
    for d in args.disps:
        for prec in args.precisions:
            row = train_row(d, prec, args.batch, args.steps, args.repeats)
            mflop = 3 * GlobalDisparityNetwork(d).flops_per_sample() / 1e6
            print(
                f"| {d} | {prec} | {row['samples_s']:.0f} | {row['gflops']:.0f} | {mflop:.1f} | "
                f"{row['cpu_ratio']:.2f} |",
                flush=True,
            )

    print(f"\n## Dense training ({args.tiles} tiles of {args.tile}x{args.tile} output pixels, every pixel a sample) "
          "vs patches\n")
    print("| D | precision | patch samples/s | dense samples/s | speed-up | dense GFLOP/s | CPU/wall |")
    print("|---|---|---|---|---|---|---|")
    for d in args.disps:
        for prec in args.precisions:
            patch = train_row(d, prec, args.batch, args.steps, args.repeats)
            dense = train_row(d, prec, args.tiles, max(1, args.steps // 2), args.repeats, tile=args.tile)
            print(f"| {d} | {prec} | {patch['samples_s']:.0f} | {dense['samples_s']:.0f} | "
                  f"{dense['samples_s'] / patch['samples_s']:.1f}x | {dense['gflops']:.0f} | "
                  f"{dense['cpu_ratio']:.2f} |",
                  flush=True)
    if args.train_only:
        return

    print("\n## Inference, both views (fully convolutional, tiled over rows)\n")
    print(
        "| volume | D | precision | s (both views) | TFLOP/view | GFLOP/s | 3x3 conv 2D->2D GFLOP/s | ratio | "
        "CPU/wall | band rows |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    cases = [("Middlebury half", *args.mb, p) for p in args.precisions]
    cases += [("KITTI", *args.kitti, "bf16")] + ([("KITTI", *args.kitti, "fp32")] if args.kitti_fp32 else [])
    for name, h, w, d, prec in cases:
        row = infer_row(d, h, w, prec, args.repeats)
        dtype = (
            torch.bfloat16
            if GlobalDisparityNetwork(d, precision=prec).compute_dtype("cpu") == torch.bfloat16
            else torch.float32
        )
        peak = conv_rate(2 * d, w, dtype)
        print(
            f"| {name} {w}x{h} | {d} | {prec} | {row['seconds']:.2f} | {row['tflop_per_view']:.2f} | "
            f"{row['gflops']:.0f} | {peak:.0f} | {row['gflops'] / peak:.0%} | {row['cpu_ratio']:.2f} | "
            f"{row['tile_rows']:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
