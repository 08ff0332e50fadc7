"""Time and peak memory of every post-processing step on KITTI-size and Middlebury half-size volumes.

Sizes (``H x W``, ``D``):

* ``kitti``: 375 x 1242, D = 228, KITTI 2015 accurate parameters (CBCA L1 = 5, τ1 = 0.03; SGM π1 = 2.3,
  π2 = 24.25, q1 = 3, q2 = 2, α1 = 1.75, τ_so = 0.08; blur σ = 5.99, t = 5);
* ``middlebury``: 500 x 700, D = 128, a representative half-size Middlebury scene with the Middlebury accurate
  parameters (L1 = 14, τ1 = 0.02; π1 = 1.3, π2 = 13.9, q1 = 4.5, q2 = 2, α1 = 2.75, τ_so = 0.13; σ = 1.67, t = 2);
* ``--quick``: 64 x 160, D = 32 with the KITTI parameters, one repeat (a smoke run).

Inputs are synthetic: a smooth disparity field with sharp cost minima, plus blocks of flat noisy costs, gives WTA
maps with blobs of outliers for the left-right check and the interpolation steps (the label fractions are
printed). Times are the minimum (and median) over ``--repeats`` runs of a single call, with the process CPU time
next to them (on a shared machine the CPU time of a ``--threads 1`` run is the stable figure); peak memory is the
extra resident memory of the call on CPU (``VmHWM`` after resetting it through ``/proc/self/clear_refs``) or the
extra allocated memory on CUDA. On CPU every call also pays the page faults of its freshly allocated outputs;
``THP_MEM_ALLOC_ENABLE=1`` (PyTorch's transparent huge page allocation) makes them much cheaper.

Usage::

    python benchmarks/bench_postprocess.py [--quick] [--device cpu|cuda] [--sizes kitti middlebury]
        [--dtypes fp32 bf16] [--repeats 3] [--threads N] [--steps sgm cbca ...] [--json results.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from stereo_lightning import postprocess as pp

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}
STEPS = ("cross", "cbca", "cbca_torch", "sgm", "sgm_torch", "wta", "lr_check", "occlusion", "mismatch", "subpixel",
         "median", "median_torch", "bilateral", "bilateral_torch")
LOW_PRECISION_STEPS = ("cbca", "cbca_torch", "sgm", "sgm_torch")


@dataclass(frozen=True)
class Setting:
    """One benchmark size with its post-processing parameters."""

    name: str
    height: int
    width: int
    num_disp: int
    arm_length: int
    tau: float
    sgm: tuple[float, float, float, float, float, float]  # pi1, pi2, q1, q2, alpha1, tau_so
    blur_sigma: float
    blur_t: float


SETTINGS = {
    "kitti": Setting("kitti", 375, 1242, 228, 5, 0.03, (2.3, 24.25, 3.0, 2.0, 1.75, 0.08), 5.99, 5.0),
    "middlebury": Setting("middlebury", 500, 700, 128, 14, 0.02, (1.3, 13.9, 4.5, 2.0, 2.75, 0.13), 1.67, 2.0),
    "quick": Setting("quick", 64, 160, 32, 5, 0.03, (2.3, 24.25, 3.0, 2.0, 1.75, 0.08), 5.99, 5.0),
}


@dataclass
class Result:
    """One timed step."""

    size: str
    step: str
    dtype: str
    shape: str
    time_min_s: float
    time_median_s: float
    cpu_min_s: float
    peak_mem_mb: float


def _rss_peak_reset() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _status_kb(key: str) -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return float(line.split()[1])
    return float("nan")


def measure(fn: Callable[[], object], device: torch.device, repeats: int) -> tuple[float, float, float, float]:
    """Minimum and median wall time of ``fn``, its minimum process CPU time and its peak extra memory in MB.

    On a shared machine the CPU time of a single-threaded run is the more stable figure.
    """
    times = []
    cpu_times = []
    peak = 0.0
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
            torch.cuda.reset_peak_memory_stats(device)
            base = torch.cuda.memory_allocated(device)
        else:
            can_reset = _rss_peak_reset()
            base = _status_kb("VmRSS")
        start, cpu_start = time.perf_counter(), time.process_time()
        out = fn()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - cpu_start)
        if device.type == "cuda":
            peak = max(peak, (torch.cuda.max_memory_allocated(device) - base) / 2**20)
        elif can_reset:
            peak = max(peak, (_status_kb("VmHWM") - base) / 1024)
        else:
            peak = float("nan")
        del out
    return min(times), statistics.median(times), min(cpu_times), peak


def synthetic_inputs(setting: Setting, device: torch.device, seed: int = 0) -> dict[str, torch.Tensor]:
    """Normalised images, left/right cost volumes and their WTA maps for one setting."""
    g = torch.Generator().manual_seed(seed)
    h, w, nd = setting.height, setting.width, setting.num_disp
    ys = torch.arange(h, dtype=torch.float32).view(h, 1)
    xs = torch.arange(w, dtype=torch.float32).view(1, w)
    # (H, W) inside [0, D); nearly constant along x so that the left and right maps agree up to < 1 px
    true_disp = nd * (0.15 + 0.6 * ys / h) + 0.4 * torch.sin(xs / 40)
    image_l = torch.nn.functional.avg_pool2d(torch.rand(1, 1, h, w, generator=g), 3, 1, 1)[0]
    image_r = torch.nn.functional.avg_pool2d(torch.rand(1, 1, h, w, generator=g), 3, 1, 1)[0]
    image_l = (image_l - image_l.mean()) / image_l.std()
    image_r = (image_r - image_r.mean()) / image_r.std()

    def volume() -> torch.Tensor:
        # Clear minima near the true disparity, except in ~15% of the image (8x8 blocks) where the cost is flat
        # noise, so the WTA map has blobs of outliers like weakly textured regions.
        blocks = torch.rand(1, 1, (h + 7) // 8, (w + 7) // 8, generator=g) < 0.15
        flat = torch.nn.functional.interpolate(blocks.float(), scale_factor=8.0)[0, 0, :h, :w] > 0
        cost = torch.empty(1, nd, h, w)
        for d in range(nd):
            sharp = ((d - true_disp).abs() / 4).clamp(max=1) + 0.1 * torch.rand(h, w, generator=g)
            cost[0, d] = torch.where(flat, 0.3 + 0.6 * torch.rand(h, w, generator=g), sharp)
        return cost

    cost_l, cost_r = volume(), volume()
    disp_l, disp_r = pp.winner_takes_all(cost_l), pp.winner_takes_all(cost_r)
    out = {"image_l": image_l, "image_r": image_r, "cost_l": cost_l, "cost_r": cost_r,
           "disp_l": disp_l, "disp_r": disp_r}
    return {k: v.to(device) for k, v in out.items()}


def run_setting(setting: Setting, device: torch.device, dtypes: list[str], steps: list[str],
                repeats: int) -> list[Result]:
    data = synthetic_inputs(setting, device)
    h, w, nd = setting.height, setting.width, setting.num_disp
    shape = f"{h}x{w} D={nd}"
    arms_l = pp.cross_arms(data["image_l"], setting.arm_length, setting.tau)
    arms_r = pp.cross_arms(data["image_r"], setting.arm_length, setting.tau)
    labels = pp.left_right_labels(data["disp_l"], data["disp_r"], max_disp=nd)
    filled = pp.interpolate_occlusions(data["disp_l"], labels)
    fractions = [float((labels == k).float().mean()) for k in range(3)]
    print(f"# {setting.name}: labels correct/mismatch/occlusion = "
          + "/".join(f"{100 * f:.1f}%" for f in fractions), flush=True)
    pi1, pi2, q1, q2, alpha1, tau_so = setting.sgm
    results = []
    for dtype_name in dtypes:
        dtype = DTYPES[dtype_name]
        cost = data["cost_l"].to(dtype)
        calls: dict[str, Callable[[], object]] = {
            "cross": lambda: (pp.cross_arms(data["image_l"], setting.arm_length, setting.tau),
                              pp.cross_arms(data["image_r"], setting.arm_length, setting.tau)),
            # "cbca" / "sgm": the default backend (native kernels for float32 CPU volumes); "*_torch": tensor code.
            "cbca": lambda cost=cost: pp.cross_based_aggregation(cost, arms_l, arms_r, -1, iterations=1),
            "cbca_torch": lambda cost=cost: pp.cross_based_aggregation(cost, arms_l, arms_r, -1, iterations=1,
                                                                  backend="torch"),
            "sgm": lambda cost=cost: pp.semi_global_matching(cost, data["image_l"], data["image_r"], -1, pi1, pi2,
                                                          q1, q2, alpha1, tau_so),
            "sgm_torch": lambda cost=cost: pp.semi_global_matching(cost, data["image_l"], data["image_r"], -1, pi1,
                                                                pi2, q1, q2, alpha1, tau_so, backend="torch"),
            "wta": lambda cost=cost: pp.winner_takes_all(cost),
            "lr_check": lambda: pp.left_right_labels(data["disp_l"], data["disp_r"], max_disp=nd),
            "occlusion": lambda: pp.interpolate_occlusions(data["disp_l"], labels),
            "mismatch": lambda: pp.interpolate_mismatches(filled, labels),
            "subpixel": lambda cost=cost: pp.subpixel_refinement(data["disp_l"], cost),
            # "median" / "bilateral": the default backend (native kernels for float32 CPU maps); "*_torch": tensor code.
            "median": lambda: pp.median_filter(data["disp_l"], 5),
            "median_torch": lambda: pp.median_filter(data["disp_l"], 5, backend="torch"),
            "bilateral": lambda: pp.gated_gaussian_filter(data["disp_l"], setting.blur_sigma, setting.blur_t),
            "bilateral_torch": lambda: pp.gated_gaussian_filter(data["disp_l"], setting.blur_sigma, setting.blur_t,
                                                                backend="torch"),
        }
        for step in steps:
            if dtype != torch.float32 and step not in LOW_PRECISION_STEPS:
                continue
            t_min, t_med, cpu, peak = measure(calls[step], device, repeats)
            results.append(Result(setting.name, step, dtype_name, shape, t_min, t_med, cpu, peak))
            print(f"  {step:10s} {dtype_name:5s} {t_min:8.3f} s (median {t_med:.3f}, cpu {cpu:.3f})  "
                  f"peak +{peak:8.1f} MB", flush=True)
        del cost
    return results


def table(results: list[Result]) -> str:
    lines = ["| size | step | dtype | time min (s) | time median (s) | CPU time min (s) | peak extra memory (MB) |",
             "|---|---|---|---:|---:|---:|---:|"]
    for r in results:
        lines.append(f"| {r.size} ({r.shape}) | {r.step} | {r.dtype} | {r.time_min_s:.3f} | "
                     f"{r.time_median_s:.3f} | {r.cpu_min_s:.3f} | {r.peak_mem_mb:.0f} |")
    return "\n".join(lines)


def write_json_atomic(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(payload, f, indent=1)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny volume, one repeat (smoke run)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda[:i]")
    parser.add_argument("--sizes", nargs="+", default=["kitti", "middlebury"], choices=["kitti", "middlebury"])
    parser.add_argument("--dtypes", nargs="+", default=["fp32", "bf16"], choices=sorted(DTYPES))
    parser.add_argument("--steps", nargs="+", default=list(STEPS), choices=STEPS)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (CPU)")
    parser.add_argument("--json", type=Path, default=None, help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda requested but CUDA is not available")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    sizes = ["quick"] if args.quick else args.sizes
    repeats = 1 if args.quick else args.repeats
    device_name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "cpu"
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    print(f"# torch {torch.__version__}, device {device} ({device_name}), threads {torch.get_num_threads()}, "
          f"THP_MEM_ALLOC_ENABLE={os.environ.get('THP_MEM_ALLOC_ENABLE', '0')}, load average {load[0]:.2f}",
          flush=True)
    results: list[Result] = []
    for size in sizes:
        results += run_setting(SETTINGS[size], device, args.dtypes, args.steps, repeats)
    print()
    print(table(results))
    end_load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    print(f"\n# load average at the end: {end_load:.2f}")
    if args.json is not None:
        write_json_atomic(args.json, {"torch": torch.__version__, "device": str(device), "device_name": device_name,
                                      "threads": torch.get_num_threads(), "load_start": load[0],
                                      "load_end": end_load, "results": [asdict(r) for r in results]})
    return 0


if __name__ == "__main__":
    sys.exit(main())
