#!/usr/bin/env bash
# The CUDA checks, for a machine with an NVIDIA GPU (none of this runs on a CPU-only machine).
#
#   benchmarks/gpu_check.sh [OUT_DIR]        # OUT_DIR (default: $OUT, else ./gpu_check) receives the logs / JSON
#
# 1. the device: name, compute capability, whether bfloat16 is native (the rule of PipelineTask(dtype="auto"));
# 2. the CUDA-marked tests: `pytest -m gpu` (tests/conftest.py skips them without a device; -m replaces the
#    default `-m 'not slow'` of pyproject.toml, so slow CUDA tests run too);
# 3. the post-processing steps on CUDA (the tensor backend: the native kernels are CPU-only);
# 4. the whole pipeline per stage on CUDA (MC-CNN fast, KITTI and Middlebury sizes), float32 and bfloat16 towers;
# 5. the 2900x2000, max disparity 400 pair (mb2005h_art upscaled; `mb_full`) on CUDA, bfloat16 towers, with its
#    per-stage peak memory (the CUDA caching allocator's);
# 6. one summary table of steps 1, 2, 4 and 5 (device, test counts, per case and dtype: total, cost volume, SGM,
#    peak, bad pixels, OpenCV SGBM), also written to OUT_DIR/summary.md.
# (The int8 towers of models/quantized.py are CPU-only; CUDA networks refuse STEREO_LIGHTNING_TOWER_PRECISION=int8.)
#
# Environment: PYTHON (default: python), QUICK=1 for the benchmarks' smoke sizes. Exits non-zero on the first
# failing step; the logs of the steps that ran stay in OUT_DIR.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
DEST=${1:-${OUT:-gpu_check}}
mkdir -p "$DEST"
export PYTHONPATH="src${PYTHONPATH:+:$PYTHONPATH}"
quick=()
if [[ -n "${QUICK:-}" ]]; then quick=(--quick); fi

"$PY" - <<'PYEOF' 2>&1 | tee "$DEST/device.txt"
import torch
from stereo_lightning.models.gdn import native_bf16
assert torch.cuda.is_available(), "gpu_check.sh: no CUDA device visible to torch"
print(f"torch {torch.__version__}, CUDA {torch.version.cuda}, {torch.cuda.get_device_name(0)}, "
      f"capability {torch.cuda.get_device_capability(0)}, native bf16 {native_bf16('cuda')}")
PYEOF
"$PY" -m pytest -q -m gpu tests 2>&1 | tee "$DEST/pytest_gpu.txt"
"$PY" benchmarks/bench_postprocess.py --device cuda --sizes kitti middlebury \
    --steps sgm_torch cbca_torch wta lr_check occlusion mismatch subpixel median_torch bilateral_torch \
    "${quick[@]}" --json "$DEST/bench_postprocess_cuda.json" 2>&1 | tee "$DEST/bench_postprocess_cuda.txt"
"$PY" benchmarks/bench_pipeline.py --device cuda --cases kitti_fast mb_fast "${quick[@]}" \
    --json "$DEST/bench_pipeline_cuda_fp32.json" 2>&1 | tee "$DEST/bench_pipeline_cuda_fp32.txt"
"$PY" benchmarks/bench_pipeline.py --device cuda --cases kitti_fast mb_fast --bf16 "${quick[@]}" \
    --json "$DEST/bench_pipeline_cuda.json" 2>&1 | tee "$DEST/bench_pipeline_cuda.txt"
"$PY" benchmarks/bench_pipeline.py --device cuda --cases mb_full --bf16 "${quick[@]}" \
    --json "$DEST/bench_pipeline_cuda_full.json" 2>&1 | tee "$DEST/bench_pipeline_cuda_full.txt"
"$PY" - "$DEST" <<'PYEOF' 2>&1 | tee "$DEST/summary.md"
import json, re, sys
from pathlib import Path
dest = Path(sys.argv[1])
tests = (dest / "pytest_gpu.txt").read_text().strip().splitlines()
print((dest / "device.txt").read_text().strip() + "; pytest -m gpu: " + (tests[-1] if tests else "?"))
print("| case | pair | size, D | towers | total s | cost volume s | SGM s | peak MiB | bad % | SGBM s | SGBM bad % |")
print("|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
for name in ("bench_pipeline_cuda_fp32.json", "bench_pipeline_cuda.json", "bench_pipeline_cuda_full.json"):
    for r in json.loads((dest / name).read_text()):
        t, sgbm = r["timings"], r.get("sgbm") or {}
        peak = max(r["peak_mib"].values()) if r["peak_mib"] else float("nan")
        cells = [r["case"], r["pair"], f"{r['size'][0]}x{r['size'][1]}, {r['max_disp']}",
                 re.sub(r"^torch\.", "", r["dtype"]), f"{t['total']:.2f}", f"{t.get('cost_volume', 0):.2f}",
                 f"{t.get('sgm', 0):.2f}", f"{peak:.0f}", f"{r.get('bad', float('nan')):.2f}",
                 f"{sgbm.get('seconds', float('nan')):.2f}", f"{sgbm.get('bad', float('nan')):.2f}"]
        print("| " + " | ".join(cells) + " |")
PYEOF
echo "gpu_check.sh: all steps passed; results in $DEST"
