# MC-CNN accurate baseline on KITTI 2012 (gray, 4 convs x 112, 4 FC x 384, BCE; 14 epochs).
# Values: PIPELINE_SPEC.md (resmatch / MC-CNN reference code); train with
#   stereo-lightning fit --config configs/matching/base.yaml \
#       --config configs/matching/mccnn_acrt_kitti2012.yaml --data.root <dataset root>
seed_everything: 42
trainer:
  max_epochs: 14
  logger:
    init_args: {name: kitti12_mccnn_acrt}
  callbacks+:
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 3}
model:
  init_args:
    network:
      class_path: stereo_lightning.models.MCCNNAccurate
      init_args: {in_channels: 1, num_layers: 4, num_features: 112, fc_layers: 4, fc_units: 384}
    loss:
      class_path: stereo_lightning.losses.BCELoss
    optimizer:
      init_args: {nesterov: false, weight_decay: 0.0}
data:
  class_path: stereo_lightning.data.Kitti2012PatchDataModule   # crop_bottom 350 and the KITTI augmentation by default
  init_args:
    root: data/kitti2012          # the folder holding training/ (override with --data.root)
    channels: 1
    batch_size: 64             # positions: 64 x (positive + negative) = the paper's 128 examples
    num_workers: 2
    max_val_pairs: 40          # the 40 validation images of the seeded split; lower it to bound CPU time
