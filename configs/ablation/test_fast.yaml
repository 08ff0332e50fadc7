# Scores a matching network of the ablation (--model.checkpoint <last.ckpt>) on the five held-out Middlebury pairs
# of ../shared/realdata at the size on disk (2005/2006 half size, max disparity 128) through the Middlebury fast
# post-processing of configs/mb_mccnn_fast.yaml (variant "ours": both views, left-right check, interpolation).
#   stereo-lightning test --config configs/ablation/test_fast.yaml --model.checkpoint <ckpt>
trainer:
  accelerator: auto
  devices: 1
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: ablation_test}
model:
  class_path: stereo_lightning.tasks.PipelineTask
  init_args:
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
        volume_storage: float16
    dtype: float32
    num_logged_images: 0
    stage_progress: false
    thresholds: [1.0, 2.0, 3.0, 4.0]
data:
  class_path: stereo_lightning.data.StereoPairDataModule
  init_args:
    manifest: ../shared/realdata/scenes.json
    include: '^(mb2005h_laundry|mb2005h_moebius|mb2005h_reindeer|mb2006h_cloth3|mb2006h_wood2)$'
    channels: 1
