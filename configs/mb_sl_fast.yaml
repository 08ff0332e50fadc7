# MC-CNN fast with the weights fine-tuned here (`sl_fast_mb`: the CNES `mccnn_fast_mb` weights fine-tuned by
# configs/mccnn_fast_realdata_finetune.yaml on the real Middlebury pairs; docs/pretrained.md), followed by the same
# Middlebury fast post-processing as configs/mb_mccnn_fast.yaml (SGM pi1 2.3 / pi2 24.3, q1 4 / q2 2, alpha1 1.5,
# tau_so 0.08; no CBCA; sub-pixel, 5x5 median, gated Gaussian sigma 6 / t 2; variant "ours", with the left-right
# check and the interpolation). The weights ship in the package: the `mccnn` package is not needed.
# Scores / writes the pairs of the manifest, as configs/mb_mccnn_fast.yaml:
#   stereo-lightning test --config configs/mb_sl_fast.yaml
#   stereo-lightning predict --config configs/mb_sl_fast.yaml --data.manifest <scenes.json> --output_dir <dir>
# (`--data.include Middlebury` restricts both commands to those families.)
# One pair: a source on the command line replaces the config's manifest (and its include / exclude):
#   stereo-lightning predict --config configs/mb_sl_fast.yaml --data.left L.png --data.right R.png \
#       --data.max_disp 64 --output_dir <dir>
trainer:
  accelerator: auto
  devices: 1
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: mb_sl_fast}
  callbacks:
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 2.0}
model:
  class_path: stereo_lightning.tasks.PipelineTask
  init_args:
    pretrained: sl_fast_mb       # shipped in the package (docs/pretrained.md); no mccnn package needed
    pipeline:                      # StereoPipeline.preset('middlebury_fast', variant='ours')
      class_path: stereo_lightning.postprocess.StereoPipeline
      init_args:
        cbca_arm_length: 0
        cbca_tau: 0.0
        cbca_iterations_pre: 0
        cbca_iterations_post: 0
        sgm_penalty_p1: 2.3
        sgm_penalty_p2: 24.3
        sgm_q1: 4.0
        sgm_q2: 2.0
        sgm_alpha1: 1.5
        sgm_tau_so: 0.08
        blur_sigma: 6.0
        blur_threshold: 2.0
        left_right_check: true
        interpolate: true
        volume_storage: float16    # both views from one float16 volume (docs/pipeline.md, "One volume")
    memory_budget_gb: auto
    thresholds: [1.0, 2.0, 3.0, 4.0]
data:
  class_path: stereo_lightning.data.StereoPairDataModule
  init_args:
    manifest: ../shared/realdata/scenes.json
    include: null              # every scene; `--data.include Middlebury` scores / writes only those
    channels: 3
