"""Cost-patch files: build time, file size and peak memory per image; chunk layouts; 9x9xD window reads per second.

Sizes (``H x W``, ``D``), one synthetic pair each (:class:`~stereo_lightning.data.datasets.SyntheticStereoDataset`):

* ``middlebury``: 500 x 700, D = 128 (a half-size Middlebury scene), ``middlebury_fast`` preset;
* ``kitti``: 375 x 1242, D = 228 (a whole KITTI image; the reference code crops to 350 rows), ``kitti2015_fast``;
* ``--quick``: 64 x 160, D = 32 (a smoke run).

The matching network is MC-CNN fast with the CNES Middlebury weights when the ``mc_cnn`` package is installed
(:func:`~stereo_lightning.models.pretrained.load_mccnn_pretrained`), else a randomly initialised MC-CNN fast of
the same shape (printed). On a shared machine the wall time varies with the load; the process CPU time is printed
beside it.
Each build goes through
:func:`~stereo_lightning.tasks.cost_patches.build_cost_patch_file` (Lightning's predict loop, one device)
into a temporary directory, after a small warm-up build (the first build of a process also loads the native
CBCA/SGM kernels and sets Lightning up: seconds that are paid once, not per image). Peak memory is the
resident-memory high-water mark of the build (``VmHWM`` after a reset through ``/proc/self/clear_refs``) above
the resident memory before it, minus one float32 volume (``H * W * D * 4`` bytes): the target is <= 1 GiB.

The layout table rewrites the KITTI volume (float16 ``1 - tanh(C)``) with other chunk shapes and compressions and
reads ``--reads`` random 9x9xD windows (clipped at the borders) from each, one process, chunk cache 1 MiB (the h5py
default). The last rows read windows through :class:`~stereo_lightning.data.cost_patches.CostPatchDataset`
from the joined (virtual-dataset) file, in the epoch's shuffled order.

Usage::

    python benchmarks/bench_cost_patches.py [--quick] [--sizes middlebury kitti] [--threads N] [--reads 3000]
        [--json results.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from bench_postprocess import _rss_peak_reset, _status_kb  # same folder: run as benchmarks/bench_cost_patches.py

from stereo_lightning.data.cost_patches import CostPatchDataset, read_cost_patch_info, shard_dir, shard_path
from stereo_lightning.data.datasets.synthetic import SyntheticStereoDataset
from stereo_lightning.data.patches import EpochShuffleSampler
from stereo_lightning.models.matching.mccnn import MCCNNFast
from stereo_lightning.postprocess.pipeline import StereoPipeline
from stereo_lightning.tasks.cost_patches import build_cost_patch_file

SIZES = {
    "quick": (64, 160, 32, "kitti2015_fast"),
    "middlebury": (500, 700, 128, "middlebury_fast"),
    "kitti": (375, 1242, 228, "kitti2015_fast"),
}


def _network() -> tuple[torch.nn.Module, str]:
    try:
        from stereo_lightning.models.pretrained import load_mccnn_pretrained

        return load_mccnn_pretrained("fast"), "MC-CNN fast, CNES Middlebury weights"
    except ModuleNotFoundError:
        torch.manual_seed(0)
        return MCCNNFast(1, 5, 64).eval(), "MC-CNN fast (5x64), random weights (mc_cnn not installed)"


def bench_build(name: str, network: torch.nn.Module, workdir: Path) -> dict[str, Any]:
    """Build the file of one synthetic pair; time, sizes, peak memory above one volume."""
    height, width, num_disp, preset = SIZES[name]
    data = SyntheticStereoDataset(num_pairs=1, height=height, width=width, max_disp=num_disp, channels=1)
    pipeline = StereoPipeline.preset(preset)
    path = workdir / f"{name}.h5"
    start = time.perf_counter()
    data[0]  # the pair is procedural: its rendering, part of every build below, is timed on its own
    render_s = time.perf_counter() - start
    can_reset = _rss_peak_reset()
    base = _status_kb("VmRSS")
    start, cpu_start = time.perf_counter(), time.process_time()
    build_cost_patch_file(network, pipeline, data, path, accelerator="cpu", progress=False)
    seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
    peak_mib = (_status_kb("VmHWM") - base) / 1024 if can_reset else float("nan")
    info = read_cost_patch_info(path)
    shard = shard_path(shard_dir(path, info["fingerprint"]), 0)
    volume_mib = height * width * num_disp * 4 / 2**20
    return {
        "size": name,
        "height": height,
        "width": width,
        "num_disp": num_disp,
        "preset": preset,
        "build_s": seconds,
        "cpu_s": cpu_seconds,
        "render_s": render_s,
        "shard_mib": shard.stat().st_size / 2**20,
        "joined_mib": path.stat().st_size / 2**20,
        "fp16_raw_mib": volume_mib / 2,
        "volume_fp32_mib": volume_mib,
        "peak_mib": peak_mib,
        "peak_above_volume_mib": peak_mib - volume_mib,
        "samples": info["num_samples"],
        "path": str(path),
        "shard": str(shard),
    }


def _random_centres(height: int, width: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    return rng.integers(0, height, n), rng.integers(0, width, n)


def bench_layouts(shard: Path, workdir: Path, reads: int) -> list[dict[str, Any]]:
    """Rewrite one volume in several layouts; file size and random 9x9xD window reads per second."""
    with h5py.File(shard, "r") as f:
        hwd = f["volume"][()]
    height, width, depth = hwd.shape
    dhw = np.ascontiguousarray(hwd.transpose(2, 0, 1))
    rows, cols = _random_centres(height, width, reads)
    layouts = [
        ("DHW", (depth, 16, 16), "lzf"),
        ("HWD", (16, 16, depth), "lzf"),
        ("DHW", (depth, 8, 8), "lzf"),
        ("HWD", (8, 8, depth), "lzf"),
        ("HWD", (4, 4, depth), "lzf"),
        ("DHW", (depth, 16, 16), "gzip"),
        ("HWD", (16, 16, depth), "gzip"),
        ("HWD", (8, 8, depth), "gzip"),
        ("HWD", (8, 8, depth), None),
    ]
    out = []
    for order, chunks, compression in layouts:
        path = workdir / "layout.h5"
        data = hwd if order == "HWD" else dhw
        start = time.perf_counter()
        with h5py.File(path, "w") as f:
            f.create_dataset("v", data=data, chunks=chunks, compression=compression)
        write_s = time.perf_counter() - start
        with h5py.File(path, "r") as f:
            ds = f["v"]
            start = time.perf_counter()
            for r, c in zip(rows, cols, strict=True):
                r0, r1, c0, c1 = max(r - 4, 0), min(r + 5, height), max(c - 4, 0), min(c + 5, width)
                _ = ds[r0:r1, c0:c1] if order == "HWD" else ds[:, r0:r1, c0:c1]
            read_s = time.perf_counter() - start
        size = path.stat().st_size
        path.unlink()
        out.append(
            {
                "layout": order,
                "chunks": list(chunks),
                "compression": str(compression),
                "mib": size / 2**20,
                "ratio": size / hwd.nbytes,
                "write_s": write_s,
                "reads_per_s": reads / read_s,
            }
        )
    return out


def bench_dataset(path: Path, num_disp: int, reads: int) -> dict[str, Any]:
    """Items per second of :class:`CostPatchDataset` on the joined file, in shuffled order."""
    ds = CostPatchDataset(path, num_disp)
    order = [i for _, i in EpochShuffleSampler(ds, num_replicas=1, rank=0, seed=0)][:reads]
    ds[order[0]]
    start = time.perf_counter()
    for i in order:
        ds[i]
    seconds = time.perf_counter() - start
    return {"items": len(order), "items_per_s": len(order) / seconds}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the benchmark and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="64x160, D = 32 only")
    parser.add_argument("--sizes", nargs="+", choices=["middlebury", "kitti"], default=["middlebury", "kitti"])
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--reads", type=int, default=3000, help="random windows per layout")
    parser.add_argument("--json", type=str, default=None, help="write the results here")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    network, net_name = _network()
    sizes = ["quick"] if args.quick else args.sizes
    print(
        f"# {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, "
        f"h5py {h5py.__version__} / HDF5 {h5py.version.hdf5_version}; network: {net_name}"
    )
    results: dict[str, Any] = {
        "network": net_name,
        "threads": torch.get_num_threads(),
        "builds": [],
        "layouts": [],
        "dataset": [],
    }
    with tempfile.TemporaryDirectory(prefix="bench_cost_patches_") as tmp:
        work = Path(tmp)
        if not args.quick:  # the first build of a process also loads the native kernels and sets Lightning up
            warm = bench_build("quick", network, work / "warmup") if (work / "warmup").mkdir() is None else {}
            results["warmup_s"] = warm["build_s"]
            print(f"warm-up build (64 x 160, D = 32, first of the process): {warm['build_s']:.2f} s")
        print(
            "| size | H x W | D | build s/image (of which rendering the pair) | process CPU s | "
            "shard MiB/image (fp16 raw) | peak MiB | above one fp32 volume MiB |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for name in sizes:
            r = bench_build(name, network, work)
            results["builds"].append(r)
            print(
                f"| {name} | {r['height']} x {r['width']} | {r['num_disp']} | "
                f"{r['build_s']:.2f} ({r['render_s']:.2f}) | {r['cpu_s']:.1f} | "
                f"{r['shard_mib']:.1f} ({r['fp16_raw_mib']:.1f}) | {r['peak_mib']:.0f} | "
                f"{r['peak_above_volume_mib']:.0f} |",
                flush=True,
            )
        last = results["builds"][-1]
        print(
            f"\nLayouts of the {last['size']} volume ({last['height']} x {last['width']} x {last['num_disp']} "
            f"float16), {args.reads} random 9x9xD windows:"
        )
        print("| layout | chunks | compression | MiB | of raw | write s | windows/s |")
        print("|---|---|---|---|---|---|---|")
        for r in bench_layouts(Path(last["shard"]), work, args.reads):
            results["layouts"].append(r)
            print(
                f"| {r['layout']} | {tuple(r['chunks'])} | {r['compression']} | {r['mib']:.1f} | {r['ratio']:.2f} | "
                f"{r['write_s']:.2f} | {r['reads_per_s']:.0f} |",
                flush=True,
            )
        print("\nCostPatchDataset items/s (joined virtual file, shuffled order, one process):")
        for r in results["builds"]:
            d = bench_dataset(Path(r["path"]), r["num_disp"], args.reads)
            d["size"] = r["size"]
            results["dataset"].append(d)
            print(f"  {r['size']}: {d['items_per_s']:.0f} items/s ({d['items']} items)", flush=True)
    for r in results["builds"]:
        r.pop("path"), r.pop("shard")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", str(os.cpu_count() or 1))
    sys.exit(0 if main() else 1)
