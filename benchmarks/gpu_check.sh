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
#    per-stage peak memory (the CUDA caching allocator's).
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
"$PY" benchmarks/bench_pipeline.py --device cuda --cases kitti_fast mb_fast --bf16 "${quick[@]}" \
    --json "$DEST/bench_pipeline_cuda.json" 2>&1 | tee "$DEST/bench_pipeline_cuda.txt"
"$PY" benchmarks/bench_pipeline.py --device cuda --cases mb_full --bf16 "${quick[@]}" \
    --json "$DEST/bench_pipeline_cuda_full.json" 2>&1 | tee "$DEST/bench_pipeline_cuda_full.txt"
echo "gpu_check.sh: all steps passed; results in $DEST"
