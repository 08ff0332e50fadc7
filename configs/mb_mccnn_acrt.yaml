# Pretrained MC-CNN accurate (CNES Middlebury weights, `pip install --no-deps mccnn==1.4.1`) followed by the
# Middlebury accurate post-processing of MC-CNN / λ-ResMatch (CBCA L1 14 / tau1 0.02, 2 passes before SGM; SGM
# pi1 1.3 / pi2 13.9, q1 4.5 / q2 2, alpha1 2.75, tau_so 0.13; sub-pixel, 5x5 median, gated Gaussian sigma 1.67 / t 2),
# variant "ours": the right view is processed too, with the left-right check and the occlusion fill. Three values
# depart from MC-CNN's table, chosen on the training scenes of ../shared/realdata (none of REALDATA_VAL_IDS) and
# measured in docs/pipeline.md ("The accurate chain on these scenes"): MC-CNN tuned its values on half-size
# Middlebury 2014 (~1500 px wide), these scenes are at most 741 px wide, where its 16 CBCA passes after SGM and the
# mismatch interpolation over-smooth: 4 passes after SGM, `interpolate: occlusions` (the mismatched pixels keep their
# own disparities), and `decision_candidates: 8` (the decision network on the 8 lowest-cosine disparities per pixel
# and view: ~0.1 pt bad-2 against 16 for half the work). The reference chain: `--model.pipeline.left_right_check
# false --model.pipeline.interpolate false --model.pipeline.cbca_iterations_post 16
# --model.pipeline.decision_candidates null --model.pipeline.symmetric_decision false` (left view only).
# The CNES weights were trained with negatives on one side of the match only, which shifts their
# cost minimum by about +0.4 px: `symmetric_decision: auto` scores each pair in both input orders and averages them
# (twice the decision work; `--model.pipeline.symmetric_decision false` = the reference's single order).
# The network runs in bfloat16 where the device runs it natively (2-3x faster on CPUs with AVX-512-BF16 / AMX and on
# CUDA; the volumes stay float32), in float32 elsewhere (emulated bfloat16 is ~10x slower); `--model.dtype float32`
# forces full precision. Scores / writes the pairs of the manifest:
#   stereo-lightning test --config configs/mb_mccnn_acrt.yaml
#   stereo-lightning predict --config configs/mb_mccnn_acrt.yaml --data.manifest <scenes.json> --output_dir <dir>
# (predict writes every scene of the manifest; `--data.include Middlebury` restricts both commands to those
# families, e.g. for the Middlebury table of docs/benchmarks.md).
trainer:
  accelerator: auto
  devices: 1
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: mb_mccnn_acrt}
  callbacks:
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 2.0}
model:
  class_path: stereo_lightning.tasks.PipelineTask
  init_args:
    pretrained: mccnn_acrt_mb
    pipeline:                      # StereoPipeline.preset('middlebury_accurate', variant='ours')
      class_path: stereo_lightning.postprocess.StereoPipeline
      init_args:
        cbca_arm_length: 14
        cbca_tau: 0.02
        cbca_iterations_pre: 2
        cbca_iterations_post: 4        # MC-CNN's 16 over-smooth these <= 741 px wide scenes (docs/pipeline.md)
        sgm_penalty_p1: 1.3
        sgm_penalty_p2: 13.9
        sgm_q1: 4.5
        sgm_q2: 2.0
        sgm_alpha1: 2.75
        sgm_tau_so: 0.13
        blur_sigma: 1.67
        blur_threshold: 2.0
        left_right_check: true
        interpolate: occlusions    # fill the occlusions, keep the mismatched pixels' disparities; true = reference
        symmetric_decision: auto   # both input orders for these one-sided weights (docs/pipeline.md); false = reference
        decision_candidates: 8     # the decision network on the 8 best cosine disparities per pixel and view; null = all
    dtype: auto                  # bfloat16 where the device runs it natively (AMX / AVX-512-BF16 CPUs, CUDA), else float32
    memory_budget_gb: auto
    thresholds: [1.0, 2.0, 3.0, 4.0]
data:
  class_path: stereo_lightning.data.StereoPairDataModule
  init_args:
    manifest: ../shared/realdata/scenes.json
    include: null              # every scene; `--data.include Middlebury` scores / writes only those
    channels: 3
