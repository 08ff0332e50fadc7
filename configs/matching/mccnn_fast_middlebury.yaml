# MC-CNN fast baseline on Middlebury (5 convs x 64, hinge).
# Training: the Middlebury 2001-2014 scenes with ground truth (2014 at half size with every ambient lighting and
# exposure, so d_exp / d_light apply); validation: the 2014 scenes 1-10 in sorted order (im1) plus scene 5 with
# im1E and im1L, bad-1 px on all GT pixels (the half-size proxy of bad-2). --data.years [2014] etc. reads fewer years.
# Values: PIPELINE_SPEC.md (resmatch / MC-CNN reference code); train with
#   stereo-lightning fit --config configs/matching/base.yaml \
#       --config configs/matching/mccnn_fast_middlebury.yaml --data.root <dataset root>
seed_everything: 42
trainer:
  max_epochs: 14
  logger:
    init_args: {name: middlebury_mccnn_fast}
  callbacks+:
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 1}
model:
  init_args:
    network:
      class_path: stereo_lightning.models.MCCNNFast
      init_args: {in_channels: 1, num_layers: 5, num_features: 64}
    loss:
      class_path: stereo_lightning.losses.HingeLoss
      init_args: {margin: 0.2}
    optimizer:
      init_args: {lr: 0.002, nesterov: false, weight_decay: 0.0}
    val_threshold: 1.0
    val_mask: all
data:
  class_path: stereo_lightning.data.MiddleburyPatchDataModule   # whole images, the Middlebury augmentation preset
  init_args:
    root: data/middlebury      # the folder holding 2001/ 2003/ 2005/ 2006/ 2014/ (override with --data.root)
    channels: 1
    batch_size: 64
    num_workers: 2
