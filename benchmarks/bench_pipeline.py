"""Per-stage time and peak memory of the full pipeline (network + post-processing), side by side with OpenCV SGBM.

Cases (``--cases``):

* ``kitti_fast``: a KITTI-size pair (1242 x 375, D = 228) with MC-CNN fast and the KITTI 2015 fast preset;
* ``mb_fast``: a half-size Middlebury pair (695 x 555, D = 128) with MC-CNN fast and the Middlebury fast preset;
* ``mb_acrt``: the same pair with MC-CNN accurate (bfloat16 decision network) and the Middlebury accurate preset
  (CBCA 2 + 16 passes); ``kitti_acrt``: the KITTI pair with MC-CNN accurate and the KITTI 2015 accurate preset.
  The accurate cases take minutes on a 2-core CPU (the decision network), so they are not in the default set there.
* ``mb_full``: a MiddEval3-full / Middlebury 2014 size pair (2900 x 2000, D = 400): ``mb2005h_art`` upscaled
  (bilinear, disparities scaled) with MC-CNN fast and the Middlebury fast preset; about 10 GiB and minutes on a
  2-core CPU, so not in the default set (no SGBM row: its full-size buffers alone take about 5 GiB).

Pairs: ``kitti2012_000070`` and ``mb2005h_art`` of ``../shared/realdata/scenes.json`` when present, otherwise
synthetic pairs of the same size. Networks: the pretrained CNES Middlebury MC-CNN weights when ``mccnn`` is
installed (the weights change the outlier counts, hence the interpolation time, not the other stages), otherwise
randomly initialised networks of the same architecture. Presets use the variant ``ours`` (both views, left-right
check, interpolation).

Time: wall clock of each stage, synchronised on CUDA. Memory: peak resident memory of the process during each stage
above the resident memory before the pair (``VmHWM`` reset through ``/proc/self/clear_refs``; Linux) on CPU, or
peak allocated memory above the allocation before the pair on CUDA. The table also shows
:func:`~stereo_lightning.postprocess.estimate_pipeline_memory`, the estimate behind the memory-budget check.

Usage::

    python benchmarks/bench_pipeline.py [--cases kitti_fast mb_fast mb_acrt kitti_acrt] [--device cpu|cuda] \
        [--threads N]
        [--quick] [--bf16] [--storage float16|float32] [--json results.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from stereo_lightning.baselines import sgbm_disparity
from stereo_lightning.data.datasets.synthetic import render_synthetic_pair
from stereo_lightning.metrics.functional import bad_pixel_rate
from stereo_lightning.models import MCCNNAccurate, MCCNNFast
from stereo_lightning.postprocess import STAGES, StereoPipeline

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "scenes.json"
CASES = {
    "kitti_fast": {"pair": "kitti2012_000070", "size": (375, 1242), "max_disp": 228, "network": "fast",
                   "preset": "kitti2015_fast", "bad": 3.0},
    "mb_fast": {"pair": "mb2005h_art", "size": (555, 695), "max_disp": 128, "network": "fast",
                "preset": "middlebury_fast", "bad": 2.0},
    "mb_acrt": {"pair": "mb2005h_art", "size": (555, 695), "max_disp": 128, "network": "accurate",
                "preset": "middlebury_accurate", "bad": 2.0},
    "kitti_acrt": {"pair": "kitti2012_000070", "size": (375, 1242), "max_disp": 228, "network": "accurate",
                   "preset": "kitti2015_accurate", "bad": 3.0},
    "mb_full": {"pair": "mb2005h_art", "size": (2000, 2900), "max_disp": 400, "network": "fast",
                "preset": "middlebury_fast", "bad": 2.0, "upscale": True, "sgbm": False},
}
MIB = 2**20


# ----------------------------------------------------------------------------------------------- memory probes
class MemoryProbe:
    """Peak memory above a baseline, per stage: ``VmHWM`` on CPU (Linux), the CUDA caching allocator otherwise."""

    def __init__(self, device: torch.device) -> None:
        self.cuda = device.type == "cuda"
        self.baseline = 0
        self.available = self.cuda or Path("/proc/self/clear_refs").exists()

    @staticmethod
    def _status(key: str) -> int:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith(key):
                    return int(line.split()[1]) * 1024
        return 0

    def _reset(self) -> None:
        if self.cuda:
            torch.cuda.reset_peak_memory_stats()
        elif self.available:
            try:
                with open("/proc/self/clear_refs", "w", encoding="ascii") as fh:
                    fh.write("5")  # resets VmHWM to the current RSS
            except OSError:
                self.available = False

    def start_pair(self) -> None:
        """Record the baseline before a pair."""
        self._reset()
        self.baseline = torch.cuda.memory_allocated() if self.cuda else self._status("VmRSS:")

    def begin(self) -> None:
        """Start a stage."""
        self._reset()

    def peak(self) -> float | None:
        """MiB above the baseline since :meth:`begin`."""
        if not self.available:
            return None
        top = torch.cuda.max_memory_allocated() if self.cuda else self._status("VmHWM:")
        return max(0, top - self.baseline) / MIB


# ----------------------------------------------------------------------------------------------- inputs
def load_pair(case: dict[str, Any], quick: bool) -> dict[str, Any]:
    """The real pair of the case when available, else a synthetic pair of its size."""
    if not quick and REALDATA.is_file():
        from stereo_lightning.data.datasets import make_dataset

        dataset = make_dataset("manifest", str(REALDATA), ids=[case["pair"]])
        sample = dataset[0]
        pair = {"id": case["pair"], "left": sample["left"], "right": sample["right"], "max_disp": case["max_disp"],
                "disp": sample.get("disp"), "valid": sample.get("valid")}
        return upscale_pair(pair, case["size"]) if case.get("upscale") else pair
    height, width = (64, 160) if quick else case["size"]
    max_disp = 32 if quick else case["max_disp"]
    scene = render_synthetic_pair(height, width, max_disp, seed=1, index=0)

    def to_t(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32)).permute(2, 0, 1)

    return {"id": f"synthetic_{height}x{width}", "left": to_t(scene["left"]), "right": to_t(scene["right"]),
            "max_disp": max_disp, "disp": torch.from_numpy(scene["disp"]).float()[None],
            "valid": torch.from_numpy(np.isfinite(scene["disp"]) & (scene["disp"] > 0))}


def upscale_pair(pair: dict[str, Any], size: tuple[int, int]) -> dict[str, Any]:
    """``pair`` resized to ``size = (H, W)``: images bilinear, disparities nearest and scaled by the width ratio."""
    import torch.nn.functional as F

    width = size[1]
    scale = width / pair["left"].shape[-1]
    out = dict(pair, id=f"{pair['id']}_x{scale:.2f}")
    for key in ("left", "right"):
        out[key] = F.interpolate(pair[key][None], size=size, mode="bilinear", align_corners=False)[0].clamp(0, 1)
    if pair.get("disp") is not None and pair.get("valid") is not None:
        disp = F.interpolate(pair["disp"].reshape(1, 1, *pair["disp"].shape[-2:]), size=size, mode="nearest")
        valid = F.interpolate(pair["valid"].reshape(1, 1, *pair["valid"].shape[-2:]).float(), size=size,
                              mode="nearest")
        out["disp"], out["valid"] = (disp * scale)[0], valid[0, 0].bool()
    return out


def make_network(kind: str) -> tuple[torch.nn.Module, str]:
    """Pretrained Middlebury MC-CNN when available, else a random one of the same architecture."""
    try:
        from stereo_lightning.models.pretrained import load_mccnn_pretrained

        return load_mccnn_pretrained(kind), f"MC-CNN {kind} (CNES Middlebury weights)"  # type: ignore[arg-type]
    except (ModuleNotFoundError, FileNotFoundError):
        torch.manual_seed(0)
        if kind == "fast":
            return MCCNNFast(num_layers=5, num_features=64), "MC-CNN fast (random weights)"
        return MCCNNAccurate(num_layers=5, fc_layers=3), "MC-CNN accurate (random weights)"


# ----------------------------------------------------------------------------------------------- runs
def run_case(name: str, device: torch.device, quick: bool, bf16: bool = False,
             storage: str = "float16") -> dict[str, Any]:
    case = CASES[name]
    pair = load_pair(case, quick)
    network, network_name = make_network(case["network"])
    network = network.to(device)
    pipe = StereoPipeline.preset(case["preset"], "ours", volume_storage=storage).to(device)
    dtype = torch.bfloat16 if case["network"] == "accurate" or bf16 else None
    probe = MemoryProbe(device)
    stage_peaks: dict[str, float] = {}

    def callback(stage: str, seconds: float | None) -> None:
        if seconds is None:
            probe.begin()
        else:
            peak = probe.peak()
            if peak is not None:
                stage_peaks[stage] = max(stage_peaks.get(stage, 0.0), peak)
            print(f"  {stage:<14} {seconds:8.2f} s", file=sys.stderr, flush=True)

    left, right = pair["left"][None].to(device), pair["right"][None].to(device)
    height, width = left.shape[-2:]
    max_disp = int(pair["max_disp"])
    print(f"{name}: {pair['id']} {width}x{height} D={max_disp}, {network_name}, preset {case['preset']}",
          file=sys.stderr, flush=True)
    probe.start_pair()
    out = pipe.run_network(network, left, right, max_disp, dtype=dtype, stage_callback=callback)
    estimate = pipe.memory_estimate(network, int(height), int(width), max_disp, dtype=dtype) / MIB
    result: dict[str, Any] = {
        "case": name, "pair": pair["id"], "size": [int(width), int(height)], "max_disp": max_disp,
        "network": network_name, "preset": case["preset"], "dtype": str(dtype or "float32"),
        "chain": f"one volume, {storage}" if pipe.uses_one_volume(network) else "two volumes, float32",
        "timings": out["timings"], "peak_mib": stage_peaks, "estimate_mib": estimate,
    }
    if out["labels"] is not None:
        result["labels"] = {k: float((out["labels"] == v).float().mean()) for k, v in
                            (("correct", 0), ("mismatch", 1), ("occlusion", 2))}
    del out["cost_left"]
    disp = out["disp"].cpu()
    del out
    sgbm = None
    if case.get("sgbm", True):  # OpenCV SGBM on the same pair (CPU, 8-bit RGB).
        probe_cpu = MemoryProbe(torch.device("cpu"))
        probe_cpu.start_pair()
        probe_cpu.begin()
        start = time.perf_counter()
        sgbm = sgbm_disparity(pair["left"], pair["right"], max_disp)
        result["sgbm"] = {"seconds": time.perf_counter() - start, "peak_mib": probe_cpu.peak()}
    if pair.get("disp") is not None:
        target, valid = pair["disp"][None], pair["valid"][None]
        threshold = case["bad"]
        result["bad_threshold"] = threshold
        result["bad"] = 100 * float(bad_pixel_rate(disp, target, valid, threshold))
        if sgbm is not None:
            result["sgbm"]["bad"] = 100 * float(bad_pixel_rate(torch.from_numpy(sgbm)[None], target, valid,
                                                               threshold))
    return result


def fmt(value: float | None, digits: int = 1) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def report(results: list[dict[str, Any]]) -> str:
    lines = []
    for r in results:
        lines.append(f"### {r['case']}: {r['pair']} ({r['size'][0]}x{r['size'][1]}, D = {r['max_disp']}), "
                     f"{r['network']}, {r['dtype']}, preset {r['preset']}, {r['chain']}")
        lines += ["", "| stage | time s | peak MiB |", "|---|---:|---:|"]
        for stage in STAGES:
            if stage in r["timings"]:
                lines.append(f"| {stage} | {r['timings'][stage]:.2f} | {fmt(r['peak_mib'].get(stage), 0)} |")
        peak = max(r["peak_mib"].values()) if r["peak_mib"] else None
        lines.append(f"| **total** | **{r['timings']['total']:.2f}** | **{fmt(peak, 0)}** "
                     f"(estimate {r['estimate_mib']:.0f}) |")
        if "sgbm" in r:
            lines.append(f"| OpenCV SGBM (MODE_HH, CPU) | {r['sgbm']['seconds']:.2f} | "
                         f"{fmt(r['sgbm']['peak_mib'], 0)} |")
        if "bad" in r:
            sgbm_bad = f", SGBM {r['sgbm']['bad']:.2f} %" if "sgbm" in r else ""
            lines.append(f"\nbad-{r['bad_threshold']:g} (all GT pixels): pipeline {r['bad']:.2f} %{sgbm_bad}")
        if "labels" in r:
            lab = r["labels"]
            lines.append(f"labels: {100 * lab['correct']:.1f} % correct, {100 * lab['mismatch']:.1f} % mismatch, "
                         f"{100 * lab['occlusion']:.1f} % occlusion")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", nargs="+", choices=sorted(CASES), default=None,
                        help="default: kitti_fast mb_fast on CPU, all three on CUDA")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--quick", action="store_true", help="small synthetic pairs (a smoke run)")
    parser.add_argument("--bf16", action="store_true", help="run the fast networks' towers in bfloat16 too")
    parser.add_argument("--storage", choices=["float16", "float32"], default="float16",
                        help="volume storage of the one-volume chain (fast presets)")
    parser.add_argument("--json", default=None, help="write the results there")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    cases = args.cases or (["kitti_fast", "mb_fast"] if device.type == "cpu" else list(CASES))
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, device {device}"
          + (f" ({torch.cuda.get_device_name(device)})" if device.type == "cuda" else ""), file=sys.stderr)
    results = [run_case(name, device, args.quick, args.bf16, args.storage) for name in cases]
    print(report(results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
