# Scores an accurate / hybrid matching network of the ablation (--model.checkpoint <last.ckpt>) on the five
# held-out Middlebury pairs of ../shared/realdata, halved by the data module (quarter of the full size, max
# disparity 64; the disparities are upsampled x2 and scored against the ground truth on disk, as the MiddEval3 SDK
# scores half-resolution results), through the Middlebury accurate post-processing of configs/mb_mccnn_acrt.yaml
# (CBCA, SGM, variant "ours"). Halving keeps the decision network over every pixel and disparity within the CPU
# budget: a quarter of the pixels and half the disparities.
#   stereo-lightning test --config configs/ablation/test_acrt.yaml --model.checkpoint <ckpt>
trainer:
  accelerator: auto
  devices: 1
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: ablation_test}
model:
  class_path: stereo_lightning.tasks.PipelineTask
  init_args:
    pipeline:                      # StereoPipeline.preset('middlebury_accurate', variant='ours')
      class_path: stereo_lightning.postprocess.StereoPipeline
      init_args:
        cbca_arm_length: 14
        cbca_tau: 0.02
        cbca_iterations_pre: 2
        cbca_iterations_post: 16
        sgm_penalty_p1: 1.3
        sgm_penalty_p2: 13.9
        sgm_q1: 4.5
        sgm_q2: 2.0
        sgm_alpha1: 2.75
        sgm_tau_so: 0.13
        blur_sigma: 1.67
        blur_threshold: 2.0
        left_right_check: true
        interpolate: true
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
    downscale: 2
