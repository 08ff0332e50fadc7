# Pretrained MC-CNN fast (CNES Middlebury weights, `pip install --no-deps mccnn==1.4.1`) followed by the Middlebury
# fast post-processing of configs/mb_mccnn_fast.yaml, with a trained Global Disparity Network in place of
# winner-takes-all (Shaked & Wolf, CVPR 2017, §4-5): on both views the GDN reads the post-SGM volumes and gives
# disparity = argmax and confidence = its sigmoid output; the left-right check adds the confidence clause
# (tau_confidence 0.7, tau_margin 0.1); sub-pixel enhancement stays on the post-SGM volume. bfloat16 where the
# CPU / GPU runs it natively (`--model.gdn_precision fp32` forces float32).
# The GDN comes from a GDNTask checkpoint (`stereo-lightning fit --config configs/gdn/base.yaml --config
# configs/gdn/middlebury.yaml`, or configs/gdn_realdata.yaml) whose num_disp is at least every scene's max_disp:
#   stereo-lightning predict --config configs/mb_mccnn_fast_gdn.yaml --model.gdn_checkpoint <ckpt> \
#       --data.manifest <scenes.json> --output_dir <dir>      # <dir>/<scene id>.pfm and .png
#   (add `--trainer.callbacks.init_args.confidence true` for <dir>/<scene id>_conf.pfm, the GDN confidence of
#   every pixel: it sets the option of the last callback, the DisparityWriter)
#   stereo-lightning test --config configs/mb_mccnn_fast_gdn.yaml --model.gdn_checkpoint <ckpt>
# The paper's thresholds (tau 1 with <= / >=) instead of the code's: --model.pipeline.tau_consistency 1
# --model.pipeline.tau_mismatch 1 --model.pipeline.tau_comparison inclusive.
trainer:
  accelerator: auto
  devices: 1
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: mb_mccnn_fast_gdn}
  callbacks:
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 2.0}
    - class_path: stereo_lightning.callbacks.DisparityWriter   # predict only; --output_dir redirects it
      init_args: {output_dir: outputs/mb_mccnn_fast_gdn, confidence: false}
model:
  class_path: stereo_lightning.tasks.PipelineTask
  init_args:
    pretrained: mccnn_fast_mb
    gdn_checkpoint: checkpoints/gdn_middlebury.ckpt   # --model.gdn_checkpoint <GDNTask .ckpt>
    gdn_precision: auto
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
    memory_budget_gb: auto
    thresholds: [1.0, 2.0, 3.0, 4.0]
data:
  class_path: stereo_lightning.data.StereoPairDataModule
  init_args:
    manifest: ../shared/realdata/scenes.json
    include: null              # every scene; `--data.include Middlebury` scores / writes only those
    channels: 3
