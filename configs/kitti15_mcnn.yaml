# λ-ResMatch hybrid (matching cost network) on KITTI 2015, colour input.
# Values: PIPELINE_SPEC.md (resmatch / MC-CNN reference code); train with
#   stereo-lightning fit --config configs/kitti15_mcnn.yaml --data.root <dataset root>
seed_everything: 6
trainer:
  max_epochs: 15
  log_every_n_steps: 50
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: kitti15_resmatch_hybrid}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # the best on validation
      init_args: {monitor: val/bad, mode: min, auto_insert_metric_name: false,
                  filename: "epoch{epoch:02d}-bad{val/bad:.2f}"}
    - class_path: stereo_lightning.callbacks.LastCheckpoint     # last.ckpt: always the latest step
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: epoch}
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 3}
model:
  class_path: stereo_lightning.tasks.MatchingCostTask
  init_args:
    network:
      class_path: stereo_lightning.models.ResMatchHybrid
      init_args: {in_channels: 3}
    loss:
      class_path: stereo_lightning.losses.HybridLoss
      init_args: {alpha: 0.8, margin: 0.2}
    optimizer:
      class_path: torch.optim.SGD
      init_args: {lr: 0.003, momentum: 0.9, nesterov: true, weight_decay: 0.0001}
    lr_scheduler:
      class_path: torch.optim.lr_scheduler.MultiStepLR
      init_args: {milestones: [11], gamma: 0.1}   # lr / 10 from the 12th epoch (reference: epoch == 12, 1-indexed)
    val_threshold: 3.0
    val_mask: noc
data:
  class_path: stereo_lightning.data.Kitti2015PatchDataModule   # crop_bottom 350 and the KITTI augmentation by default
  init_args:
    root: data/kitti2015          # the folder holding training/ (override with --data.root)
    channels: 3
    batch_size: 64             # positions: 64 x (positive + negative) = the paper's 128 examples
    num_workers: 2
    max_val_pairs: 40          # the 40 validation images of the seeded split; lower it to bound CPU time
