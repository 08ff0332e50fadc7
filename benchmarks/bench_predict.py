"""End-to-end ``stereo-lightning predict`` time per pair, quiet and next to a competing CPU-bound process.

Protocol: a manifest of ``N`` copies of one KITTI-size pair (``kitti2012_000070`` of ``../shared/realdata``,
1242 x 375, D = 228) is written to a temporary folder and ``python -m stereo_lightning predict --config <config>``
runs on it as a subprocess, once with ``--small`` copies and once with ``--large`` copies. The time per pair is
``(t_large - t_small) / (large - small)``, which cancels the start-up (imports, model build, weight loading, the
native kernels' first load). The per-stage seconds are the means over the pairs of the large run after the first
(``--model.results_file`` rows); "outside the stages" is the time per pair minus their sum (image decoding, the
writer's PFM / PNG files, the data loader and the Lightning loop). The CPU seconds per pair are the same difference
of the subprocesses' CPU times (all threads; on a shared machine CPU / threads estimates the time on idle cores).

``--load`` picks the conditions: ``quiet``, and ``busy`` with one competing CPU-bound process started by this
script (``--competitor spin``: a pure-Python busy loop; ``matmul``: a one-thread numpy matrix-multiply loop),
stopped when the run ends. The machine should otherwise be idle; the numbers of a shared machine are noisy, compare
ratios taken in one invocation. The last row is OpenCV StereoSGBM (HH, block 5, background fill;
``stereo_lightning.baselines``) on the same pair in this process under the same condition, image decoding excluded.

Usage::

    python benchmarks/bench_predict.py [--config configs/mb_mccnn_fast.yaml] [--small 1] [--large 3] \\
        [--load quiet busy] [--competitor spin|matmul] [--repeats 1] [--threads N] [--set KEY=VALUE ...] \\
        [--json out.json] [-- extra predict args]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
REALDATA = ROOT.parent / "shared" / "realdata" / "scenes.json"
COMPETITORS = {
    "spin": "while True: pass",
    "matmul": ("import os; os.environ['OMP_NUM_THREADS'] = '1'\n"
               "import numpy as np\na = np.random.rand(512, 512)\nwhile True: a = (a @ a) / 512.0"),
}
STAGE_ORDER = ("cost_volume", "cbca_pre", "sgm", "cbca_post", "selection", "left_right", "interpolation",
               "subpixel", "median", "bilateral")


def write_manifest(folder: Path, pair: str, copies: int) -> Path:
    """A manifest of ``copies`` copies of ``pair`` of ``../shared/realdata`` (absolute image paths, no GT)."""
    scenes = json.loads(REALDATA.read_text())["scenes"]
    scene = next((s for s in scenes if s["id"] == pair), None)
    if scene is None:
        raise SystemExit(f"bench_predict: pair {pair!r} not in {REALDATA}")
    base = REALDATA.parent
    entries = [{"id": f"{pair}_copy{i}", "left": str((base / scene["left"]).resolve()),
                "right": str((base / scene["right"]).resolve()), "max_disp": int(scene["max_disp"])}
               for i in range(copies)]
    path = folder / f"copies{copies}.json"
    path.write_text(json.dumps({"scenes": entries}))
    return path


ENV: dict[str, str] = {}
"""Extra environment of the ``predict`` subprocesses (``--set``), e.g. ``STEREO_LIGHTNING_SGM_PRECISION=int16``."""


def run_predict(config: Path, manifest: Path, work: Path, extra: list[str]) -> tuple[float, list[dict[str, Any]]]:
    """Wall-clock seconds of one ``predict`` subprocess and its per-pair rows."""
    tag = manifest.stem
    results = work / f"{tag}_rows.json"
    cmd = [sys.executable, "-m", "stereo_lightning", "predict", "--config", str(config),
           "--data.manifest", str(manifest), "--output_dir", str(work / f"out_{tag}"),
           "--model.results_file", str(results), "--overwrite", *extra]  # the folders are reused per condition
    env = dict(os.environ, **ENV)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    start = time.perf_counter()
    cpu = _children_cpu()
    proc = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - start
    CPU_SECONDS[tag] = _children_cpu() - cpu
    if proc.returncode != 0:
        raise SystemExit(f"bench_predict: `{' '.join(cmd)}` failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return seconds, json.loads(results.read_text())


CPU_SECONDS: dict[str, float] = {}
"""Process CPU seconds (user + system) of the last ``predict`` subprocess per manifest tag."""


def _children_cpu() -> float:
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def measure(config: Path, pair: str, small: int, large: int, work: Path, extra: list[str]) -> dict[str, Any]:
    """One 'large minus small' measurement: per-pair seconds, mean stage seconds and the outside-stage rest."""
    t_small, _ = run_predict(config, write_manifest(work, pair, small), work, extra)
    t_large, rows = run_predict(config, write_manifest(work, pair, large), work, extra)
    per_pair = (t_large - t_small) / (large - small)
    cpu_per_pair = (CPU_SECONDS[f"copies{large}"] - CPU_SECONDS[f"copies{small}"]) / (large - small)
    steady = rows[1:] if len(rows) > 1 else rows
    stages: dict[str, float] = {}
    for row in steady:
        for name, value in row["timings"].items():
            if name != "total":
                stages[name] = stages.get(name, 0.0) + value / len(steady)
    inside = sum(stages.values())
    return {"per_pair": per_pair, "cpu_per_pair": cpu_per_pair, "t_small": t_small, "t_large": t_large,
            "stages": stages, "inside": inside,
            "outside": per_pair - inside}


def time_sgbm(pair: str, repeats: int = 2) -> float:
    """Best wall-clock seconds of OpenCV StereoSGBM on ``pair`` (images decoded once, outside the clock)."""
    if str(ROOT / "src") not in sys.path:
        sys.path.insert(0, str(ROOT / "src"))
    from stereo_lightning.baselines import sgbm_disparity
    from stereo_lightning.io import read_image

    scene = next(s for s in json.loads(REALDATA.read_text())["scenes"] if s["id"] == pair)
    left = read_image(REALDATA.parent / scene["left"])
    right = read_image(REALDATA.parent / scene["right"])
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        sgbm_disparity(left, right, int(scene["max_disp"]))
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    """Parse the arguments, run the measurements and print the table."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "mb_mccnn_fast.yaml")
    parser.add_argument("--pair", default="kitti2012_000070")
    parser.add_argument("--small", type=int, default=1)
    parser.add_argument("--large", type=int, default=3)
    parser.add_argument("--load", nargs="+", choices=("quiet", "busy"), default=["quiet", "busy"])
    parser.add_argument("--competitor", choices=tuple(COMPETITORS), default="spin")
    parser.add_argument("--repeats", type=int, default=1, help="measurements per condition (conditions interleaved)")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=None,
                        help="OMP_NUM_THREADS of the predict runs and torch / OpenCV threads of the SGBM row")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="environment of the predict runs, e.g. STEREO_LIGHTNING_SGM_PRECISION=int16")
    parser.add_argument("extra", nargs="*", help="extra predict arguments (after --)")
    args = parser.parse_args()
    if args.large <= args.small:
        parser.error("--large must be greater than --small")
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            parser.error(f"--set takes KEY=VALUE, got {item!r}")
        ENV[key] = value
    if args.threads is not None:
        if args.threads < 1:
            parser.error("--threads must be >= 1")
        ENV["OMP_NUM_THREADS"] = str(args.threads)
        import cv2
        import torch

        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)
    config = args.config.resolve()
    results: dict[str, list[dict[str, Any]]] = {load: [] for load in args.load}
    with tempfile.TemporaryDirectory(prefix="bench_predict_") as tmp:
        work = Path(tmp)
        # one untimed run first: the native kernels' first build (a fresh STEREO_LIGHTNING_CACHE or a new
        # STEREO_LIGHTNING_NATIVE_MARCH) would otherwise land in the first measurement's small run
        run_predict(config, write_manifest(work, args.pair, 1), work, args.extra)
        for _ in range(args.repeats):
            for load in args.load:
                competitor = None
                if load == "busy":
                    competitor = subprocess.Popen([sys.executable, "-c", COMPETITORS[args.competitor]])
                try:
                    results[load].append(measure(config, args.pair, args.small, args.large, work, args.extra))
                    results[load][-1]["sgbm"] = time_sgbm(args.pair)
                finally:
                    if competitor is not None:
                        competitor.kill()
                        competitor.wait()
                r = results[load][-1]
                print(f"# {load}: {r['per_pair']:.2f} s per pair (t{args.large} {r['t_large']:.1f} s, "
                      f"t{args.small} {r['t_small']:.1f} s)", file=sys.stderr, flush=True)
    best = {load: min(runs, key=lambda r: r["per_pair"]) for load, runs in results.items()}
    names = [s for s in STAGE_ORDER if any(s in b["stages"] for b in best.values())]
    names += sorted({s for b in best.values() for s in b["stages"]} - set(names))
    print(f"config {args.config.name}, pair {args.pair}, {args.large} minus {args.small} copies, "
          f"competitor {args.competitor}, best of {args.repeats}; cpus {os.cpu_count()}, threads "
          f"{args.threads or 'default'}, env {ENV or '-'}, load average {os.getloadavg()[0]:.1f}")
    header = " | ".join(best)
    print(f"| stage | {header} |" + (" busy / quiet |" if len(best) == 2 else ""))
    print("|---|" + "---:|" * len(best) + ("---:|" if len(best) == 2 else ""))

    def line(label: str, values: list[float]) -> None:
        ratio = f" {values[1] / values[0]:.2f} |" if len(values) == 2 and values[0] > 0 else ""
        print(f"| {label} | " + " | ".join(f"{v:.3f}" for v in values) + " |" + ratio)

    for name in names:
        line(name, [b["stages"].get(name, 0.0) for b in best.values()])
    line("stages, sum", [b["inside"] for b in best.values()])
    line("outside the stages", [b["outside"] for b in best.values()])
    line("**per pair**", [b["per_pair"] for b in best.values()])
    line("CPU s per pair (the predict process, all threads)", [b["cpu_per_pair"] for b in best.values()])
    line("OpenCV StereoSGBM (HH, block 5)", [b["sgbm"] for b in best.values()])
    if args.json is not None:
        args.json.write_text(json.dumps({"config": str(args.config), "pair": args.pair, "runs": results}, indent=2))


if __name__ == "__main__":
    main()
