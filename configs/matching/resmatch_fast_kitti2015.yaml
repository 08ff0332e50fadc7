# λ-ResMatch fast (five [scaling conv + inner λ-block] stacks, hinge loss) on KITTI 2015.
# Values: PIPELINE_SPEC.md (resmatch / MC-CNN reference code); train with
#   stereo-lightning fit --config configs/matching/base.yaml \
#       --config configs/matching/resmatch_fast_kitti2015.yaml --data.root <dataset root>
trainer:
  logger:
    init_args: {name: kitti15_resmatch_fast}
  callbacks+:
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 3}
model:
  init_args:
    network:
      class_path: stereo_lightning.models.ResMatchFast
      init_args: {in_channels: 3}
    loss:
      class_path: stereo_lightning.losses.HingeLoss
      init_args: {margin: 0.2}
    optimizer:
      init_args: {lr: 0.002}
data:
  class_path: stereo_lightning.data.Kitti2015PatchDataModule   # crop_bottom 350 and the KITTI augmentation by default
  init_args:
    root: data/kitti2015          # the folder holding training/ (override with --data.root)
    channels: 3
    batch_size: 64             # positions: 64 x (positive + negative) = the paper's 128 examples
    num_workers: 2
    max_val_pairs: 40          # the 40 validation images of the seeded split; lower it to bound CPU time
