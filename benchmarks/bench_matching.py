"""Benchmark the matching-cost networks: patch training throughput and full-image cost volumes.

Prints a markdown table with, per architecture:

* training throughput in patch pairs per second: forward + backward + SGD step on a batch of ``--batch``
  pairs (half positive, half negative, sharing their left patches as in the reference batches);
* for a ``--height`` × ``--width`` pair and ``--max-disp`` disparities, per dtype: the descriptor time (both
  images), the cost-volume time (both views, from the descriptors) and the peak resident memory.

Every measurement runs in a fresh subprocess so that ``ru_maxrss`` is the peak of that measurement alone
(the interpreter and torch account for a few hundred MB of it; the idle baseline is printed too). Times are
the best of ``--repeats`` runs after a small warm-up; next to each wall time the process CPU time of that
run is given (about ``threads ×`` the wall time on an idle machine; a much smaller ratio means other processes
were competing for the cores, and CPU time / threads then estimates the idle-machine wall time).
Accurate/hybrid volumes at full size take minutes on a CPU: unless ``--accurate-full`` is given they are timed
on two small disparity ranges and extrapolated linearly in the number of pixel pairs (marked "extrapolated" in
the table).

Examples::

    python benchmarks/bench_matching.py                      # all architectures, KITTI size, fp32 + bf16
    python benchmarks/bench_matching.py --archs mccnn_fast --dtypes bf16
    python benchmarks/bench_matching.py --quick              # tiny smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from typing import Any

ARCHS = ("mccnn_fast", "mccnn_accurate", "resmatch_fast", "resmatch_accurate", "resmatch_hybrid")
DTYPES = {"fp32": "float32", "bf16": "bfloat16"}


def _build(arch: str, in_channels: int) -> Any:
    from stereo_lightning.models import MCCNNAccurate, MCCNNFast, ResMatchAccurate, ResMatchFast, ResMatchHybrid

    factories = {
        "mccnn_fast": lambda: MCCNNFast(in_channels, num_layers=4, num_features=64),  # KITTI
        "mccnn_accurate": lambda: MCCNNAccurate(in_channels, num_layers=4, num_features=112, fc_layers=4),  # KITTI
        "resmatch_fast": lambda: ResMatchFast(in_channels),
        "resmatch_accurate": lambda: ResMatchAccurate(in_channels),
        "resmatch_hybrid": lambda: ResMatchHybrid(in_channels),
    }
    return factories[arch]()


def _peak_rss_gb() -> float:
    # Linux reports ru_maxrss in KiB.
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9


# ---------------------------------------------------------------------------------------------- workers
TRAIN_VARIANTS = ("fp32", "fp32_cl", "bf16_cl")


def _worker_train(arch: str, in_channels: int, batch: int, steps: int, variant: str = "fp32") -> dict[str, Any]:
    """Training step throughput of one architecture in one variant (``fp32``, ``fp32_cl``, ``bf16_cl``).

    ``_cl``: channels-last weights and patches; ``bf16``: bfloat16 autocast (as ``MatchingCostTask(precision=
    "bf16")``). Also counts the step's floating-point operations (``torch.utils.flop_counter``) and measures the
    machine's rate on one large 3x3 convolution in the same variant, so the step's efficiency can be read against it.
    """
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from stereo_lightning.losses import BCELoss, HingeLoss, HybridLoss

    torch.manual_seed(0)
    channels_last, bf16 = variant.endswith("_cl"), variant.startswith("bf16")
    net = _build(arch, in_channels).train()
    if channels_last:
        net = net.to(memory_format=torch.channels_last)
    loss_fn = {"fast": HingeLoss(), "accurate": BCELoss(), "hybrid": HybridLoss()}[net.kind]
    opt = torch.optim.SGD(net.parameters(), lr=1e-3, momentum=0.9)
    p, half = net.patch_size, batch // 2
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    left, pos, neg = (torch.randn(half, in_channels, p, p).contiguous(memory_format=fmt) for _ in range(3))

    def step() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out_pos, out_neg = net.forward_triplet(left, pos, neg)
        loss = loss_fn({k: v.float() for k, v in out_pos.items()}, {k: v.float() for k, v in out_neg.items()})["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    with FlopCounterMode(display=False) as counter:
        step()
    step_flop = counter.get_total_flops()
    for _ in range(2):
        step()
    best, best_cpu = float("inf"), float("inf")
    for _ in range(3):  # best of three rounds: other processes on the machine only ever slow a round down
        start, cpu = time.perf_counter(), time.process_time()
        for _ in range(steps):
            step()
        best = min(best, time.perf_counter() - start)
        best_cpu = min(best_cpu, time.process_time() - cpu)
    # The machine's convolution rate: one 3x3 convolution, 112 -> 112 maps on 64 x 32 x 32 inputs, same variant.
    x = torch.randn(64, 112, 32, 32).contiguous(memory_format=fmt)
    w = torch.randn(112, 112, 3, 3).contiguous(memory_format=fmt)
    conv_flop = 2 * 64 * 30 * 30 * 112 * 112 * 9
    conv_best = float("inf")
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        torch.nn.functional.conv2d(x, w)
        for _ in range(3):
            start = time.perf_counter()
            torch.nn.functional.conv2d(x, w)
            conv_best = min(conv_best, time.perf_counter() - start)
    return {
        "pairs_per_s": 2 * half * steps / best,
        "pairs_per_cpu_s": 2 * half * steps / best_cpu,
        "step_gflop": step_flop / 1e9,
        "step_gflops": step_flop * steps / best / 1e9,
        "conv_gflops": conv_flop / conv_best / 1e9,
        "params": sum(q.numel() for q in net.parameters()),
        "patch": p,
    }


def _worker_volume(
    arch: str, in_channels: int, dtype_name: str, height: int, width: int, max_disp: int, repeats: int
) -> dict[str, Any]:
    import torch

    from stereo_lightning.postprocess.cost_volume import decision_cost_volume, dot_product_cost_volume

    torch.manual_seed(0)
    dtype = getattr(torch, dtype_name)
    net = _build(arch, in_channels).eval()
    left = torch.randn(1, in_channels, height, width)
    right = torch.randn(1, in_channels, height, width)

    def describe(x: Any) -> Any:
        return net.describe(x.to(dtype), same_padding=True)

    def volume(ul: Any, ur: Any, num_d: int) -> Any:
        if net.has_decision:
            return decision_cost_volume(net.decision, ul, ur, num_d, dtype=dtype)
        return dot_product_cost_volume(net.similarity_features(ul), net.similarity_features(ur), num_d, dtype=dtype)

    with torch.inference_mode():
        # warm-up on a small crop: kernel selection / JIT of the oneDNN primitives
        small = (left[..., :32, :64], right[..., :32, :64])
        volume(describe(small[0]), describe(small[1]), min(max_disp, 16))
        baseline = _peak_rss_gb()
        desc_times, vol_times, desc_cpu, vol_cpu = [], [], [], []
        ul = ur = None
        for _ in range(repeats):
            del ul, ur  # free the previous run's descriptors before the next
            start, cpu = time.perf_counter(), time.process_time()
            ul, ur = describe(left), describe(right)
            desc_times.append(time.perf_counter() - start)
            desc_cpu.append(time.process_time() - cpu)
            start, cpu = time.perf_counter(), time.process_time()
            volume(ul, ur, max_disp)  # the volume is freed on return; its peak is in ru_maxrss
            vol_times.append(time.perf_counter() - start)
            vol_cpu.append(time.process_time() - cpu)
    return {
        "desc_s": min(desc_times),
        "vol_s": min(vol_times),
        "desc_cpu_s": min(desc_cpu),
        "vol_cpu_s": min(vol_cpu),
        "peak_gb": _peak_rss_gb(),
        "baseline_gb": baseline,
        "pairs": height * sum(max(width - d, 0) for d in range(max_disp)),
    }


def _cpu_busy_fraction(interval: float = 1.0) -> float:
    """Fraction of the machine's CPU time spent busy over ``interval`` seconds (Linux ``/proc/stat``)."""

    def sample() -> tuple[int, int]:
        with open("/proc/stat") as f:
            values = [int(v) for v in f.readline().split()[1:]]
        idle = values[3] + (values[4] if len(values) > 4 else 0)
        return sum(values) - idle, sum(values)

    busy0, total0 = sample()
    time.sleep(interval)
    busy1, total1 = sample()
    return (busy1 - busy0) / max(total1 - total0, 1)


def _wait_idle(max_wait: float) -> None:
    """Wait (up to ``max_wait`` s) until other processes leave the CPUs mostly idle, for stabler timings."""
    if max_wait <= 0 or not os.path.exists("/proc/stat"):
        return
    deadline = time.monotonic() + max_wait
    while time.monotonic() < deadline:
        if _cpu_busy_fraction() < 0.2:
            return
    print(f"<!-- machine still busy after {max_wait:.0f} s of waiting; timings may be inflated -->", flush=True)


WAIT_IDLE = 0.0
THREADS = 0


def _run_worker(kind: str, params: dict[str, Any], env: dict[str, str]) -> dict[str, Any]:
    _wait_idle(WAIT_IDLE)
    job = {"kind": kind, "threads": THREADS, **params}
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", json.dumps(job)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark worker {kind} {params} failed:\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------------------------- driver
def _volume_row(args: argparse.Namespace, arch: str, dtype: str, env: dict[str, str]) -> dict[str, Any]:
    common = {"arch": arch, "in_channels": args.in_channels, "dtype_name": DTYPES[dtype]}
    size = {"height": args.height, "width": args.width, "repeats": args.repeats}
    accurate = arch in ("mccnn_accurate", "resmatch_accurate", "resmatch_hybrid")
    if not accurate or args.accurate_full or args.quick:
        res = _run_worker("volume", {**common, **size, "max_disp": args.max_disp}, env)
        res["note"] = "measured"
        return res
    # Two short disparity ranges; the volume time is affine in the number of scored pairs
    # (a fixed part: the per-image first layer and the fills; a part proportional to the pairs).
    d1, d2 = args.subset_disp // 4, args.subset_disp
    r1 = _run_worker("volume", {**common, **size, "repeats": 1, "max_disp": d1}, env)
    r2 = _run_worker("volume", {**common, **size, "repeats": 1, "max_disp": d2}, env)
    full_pairs = args.height * sum(max(args.width - d, 0) for d in range(args.max_disp))
    slope = max(r2["vol_s"] - r1["vol_s"], 0.0) / max(r2["pairs"] - r1["pairs"], 1)
    fixed = max(r1["vol_s"] - slope * r1["pairs"], 0.0)
    extra_volume_gb = 2 * (args.max_disp - d2) * args.height * args.width * 4 / 1e9
    cpu_slope = max(r2["vol_cpu_s"] - r1["vol_cpu_s"], 0.0) / max(r2["pairs"] - r1["pairs"], 1)
    cpu_fixed = max(r1["vol_cpu_s"] - cpu_slope * r1["pairs"], 0.0)
    return {
        "desc_s": min(r1["desc_s"], r2["desc_s"]),
        "vol_s": fixed + slope * full_pairs,
        "desc_cpu_s": min(r1["desc_cpu_s"], r2["desc_cpu_s"]),
        "vol_cpu_s": cpu_fixed + cpu_slope * full_pairs,
        "peak_gb": r2["peak_gb"] + extra_volume_gb,
        "baseline_gb": r2["baseline_gb"],
        "note": f"extrapolated from D={d1},{d2} (volume time and peak)",
    }


def main(argv: list[str] | None = None) -> None:
    """Parse the options, run the workers and print the markdown table."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--archs", default=",".join(ARCHS), help=f"comma-separated subset of {','.join(ARCHS)}")
    parser.add_argument("--height", type=int, default=375)
    parser.add_argument("--width", type=int, default=1242)
    parser.add_argument("--max-disp", type=int, default=228)
    parser.add_argument("--dtypes", default="fp32,bf16", help="comma-separated subset of fp32,bf16")
    parser.add_argument("--in-channels", type=int, default=1)
    parser.add_argument("--batch", type=int, default=128, help="patch pairs per training step (half positive)")
    parser.add_argument("--train-steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=2, help="full-image repetitions (best time is kept)")
    parser.add_argument("--subset-disp", type=int, default=16, help="disparities timed for extrapolation")
    parser.add_argument("--accurate-full", action="store_true", help="time accurate/hybrid volumes in full")
    parser.add_argument("--no-train", action="store_true", help="skip the training throughput")
    parser.add_argument("--train-variants", default="fp32,fp32_cl",
                        help=f"comma-separated subset of {','.join(TRAIN_VARIANTS)} for the training table "
                             "(_cl: channels-last; bf16: bfloat16 autocast, fast only on CPUs with AVX-512-BF16 / AMX)")
    parser.add_argument("--no-volume", action="store_true", help="skip the full-image measurements")
    parser.add_argument("--quick", action="store_true", help="tiny smoke run (64x128, D=16, few steps)")
    parser.add_argument(
        "--wait-idle", type=float, default=0.0, help="wait up to this many s for idle CPUs before each measurement"
    )
    parser.add_argument("--threads", type=int, default=0, help="torch threads in the workers (0: torch's default)")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.worker:
        params = json.loads(args.worker)
        kind = params.pop("kind")
        threads = params.pop("threads", 0)
        if threads:
            import torch

            torch.set_num_threads(threads)
        result = _worker_train(**params) if kind == "train" else _worker_volume(**params)
        print(json.dumps(result))
        return

    if args.quick:
        args.height, args.width, args.max_disp = 64, 128, 16
        args.train_steps, args.repeats, args.batch = 2, 1, 16
    archs = [a.strip() for a in args.archs.split(",") if a.strip()]
    dtypes = [d.strip() for d in args.dtypes.split(",") if d.strip()]
    for a in archs:
        if a not in ARCHS:
            parser.error(f"--archs: unknown architecture {a!r} (choose from {', '.join(ARCHS)})")
    for d in dtypes:
        if d not in DTYPES:
            parser.error(f"--dtypes: unknown dtype {d!r} (choose from fp32, bf16)")
    env = dict(os.environ)
    global WAIT_IDLE, THREADS
    WAIT_IDLE, THREADS = args.wait_idle, args.threads

    import torch

    print(
        f"# matching-cost benchmark: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{args.threads or torch.get_num_threads()} threads, image {args.height}x{args.width}, D={args.max_disp}, "
        f"train batch {args.batch} pairs, load average at start {os.getloadavg()[0]:.2f}\n"
    )
    print("| arch | params | patch | train pairs/s (fp32) | dtype | descriptors, 2 images: wall / CPU (s) "
          "| cost volume, 2 views: wall / CPU (s) | peak RSS (GB) | idle RSS (GB) | note |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    variants = [v.strip() for v in args.train_variants.split(",") if v.strip()]
    for v in variants:
        if v not in TRAIN_VARIANTS:
            parser.error(f"--train-variants: unknown variant {v!r} (choose from {', '.join(TRAIN_VARIANTS)})")
    trains: dict[str, dict[str, dict[str, Any]]] = {}
    for arch in archs:
        train = None
        if not args.no_train:
            trains[arch] = {v: _run_worker("train", {"arch": arch, "in_channels": args.in_channels,
                                                     "batch": args.batch, "steps": args.train_steps,
                                                     "variant": v}, env) for v in variants}
            train = trains[arch][variants[0]] if variants else None
        rows = [] if args.no_volume else [(d, _volume_row(args, arch, d, env)) for d in dtypes]
        head = (
            f"| {arch} | {train['params'] / 1e6:.2f} M | {train['patch']} | {train['pairs_per_s']:.0f} "
            if train
            else f"| {arch} | | | "
        )
        if not rows:
            print(head + "| | | | | | |")
        for i, (dtype, r) in enumerate(rows):
            prefix = head if i == 0 else "| | | | "
            print(
                prefix + f"| {dtype} | {r['desc_s']:.3f} / {r['desc_cpu_s']:.3f} | {r['vol_s']:.3f} / "
                f"{r['vol_cpu_s']:.3f} | {r['peak_gb']:.2f} "
                f"| {r['baseline_gb']:.2f} | {r['note']} |",
                flush=True,
            )
    if trains:
        print("\nTraining step (forward + backward + SGD, batch of pairs) against the machine's convolution rate "
              "(one 3x3 convolution 112 -> 112 maps, 64 x 32 x 32, same variant):\n")
        print("| arch | variant | pairs/s | pairs per CPU-s | GFLOP / step | step GFLOP/s | conv GFLOP/s "
              "| step / conv |")
        print("|---|---|---:|---:|---:|---:|---:|---:|")
        for arch, by_variant in trains.items():
            for v, t in by_variant.items():
                ratio = t["step_gflops"] / t["conv_gflops"]
                print(f"| {arch} | {v} | {t['pairs_per_s']:.0f} | {t['pairs_per_cpu_s']:.0f} | {t['step_gflop']:.2f} "
                      f"| {t['step_gflops']:.1f} | {t['conv_gflops']:.1f} | {ratio:.2f} |")
    print(f"\nload average at end {os.getloadavg()[0]:.2f} (other processes on the machine inflate the times)")


if __name__ == "__main__":
    main()
