# λ-ResMatch hybrid on the 15 MiddEval3 training pairs only (half size, colour), for who has only MiddEval3; the
# paper's recipe (every Middlebury year with ground truth) is configs/matching/resmatch_hybrid_middlebury.yaml.
# Validation = bad-1 px on all GT pixels (half-size proxy of bad-2) of the seeded 20 % split.
# Values: PIPELINE_SPEC.md (resmatch / MC-CNN reference code); train with
#   stereo-lightning fit --config configs/matching/base.yaml \
#       --config configs/matching/resmatch_hybrid_middeval3.yaml --data.root <dataset root>
trainer:
  logger:
    init_args: {name: middeval3_resmatch_hybrid}
  callbacks+:
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 1}
model:
  init_args:
    network:
      class_path: stereo_lightning.models.ResMatchHybrid
      init_args: {in_channels: 3, fc_layers: 4}   # Middlebury: one decision layer fewer than KITTI
    loss:
      class_path: stereo_lightning.losses.HybridLoss
      init_args: {alpha: 0.8, margin: 0.2}
    optimizer:
      init_args: {weight_decay: 0.0}   # resmatch: no weight decay on Middlebury accurate/hybrid
    val_threshold: 1.0
    val_mask: all
data:
  class_path: stereo_lightning.data.MiddEval3PatchDataModule   # whole images, the Middlebury augmentation preset
  init_args:
    root: data/MiddEval3       # the folder holding trainingH/ (override with --data.root)
    resolution: H
    channels: 3
    batch_size: 64
    num_workers: 2
