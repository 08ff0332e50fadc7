# Shaked & Wolf (CVPR 2017) Table 3 row "ResNet(A)" on KITTI 2015: the accurate network (5 stacks of outer blocks
# of two inner blocks, decision MLP 4 x 384, BCE) with one level of identity (A) shortcuts, no outer shortcut.
# The paper's ablation trains on 20 % of the training images; this config trains on the whole training split.
# Values: PIPELINE_SPEC.md (resmatch / MC-CNN reference code); train with
#   stereo-lightning fit --config configs/matching/base.yaml \
#       --config configs/matching/resmatch_acrt_kitti2015_resnet_a.yaml --data.root <dataset root>
trainer:
  logger:
    init_args: {name: kitti15_resmatch_acrt_resnet_a}
  callbacks+:
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 3}
model:
  init_args:
    network:
      class_path: stereo_lightning.models.ResMatchAccurate
      init_args: {in_channels: 3, inner_shortcut: identity, outer_shortcut: none}
    loss:
      class_path: stereo_lightning.losses.BCELoss
data:
  class_path: stereo_lightning.data.Kitti2015PatchDataModule   # crop_bottom 350 and the KITTI augmentation by default
  init_args:
    root: data/kitti2015          # the folder holding training/ (override with --data.root)
    channels: 3
    batch_size: 64             # positions: 64 x (positive + negative) = the paper's 128 examples
    num_workers: 2
    max_val_pairs: 40          # the 40 validation images of the seeded split; lower it to bound CPU time
