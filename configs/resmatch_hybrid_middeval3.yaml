# λ-ResMatch hybrid on the 15 MiddEval3 training pairs only (half size, colour), for who has only MiddEval3; the
# paper's recipe (every Middlebury year with ground truth) is configs/resmatch_hybrid_middeval3.yaml. Validation = bad-1 px on
# all GT pixels (half-size proxy of bad-2) of the seeded 20 % split.
# Values: PIPELINE_SPEC.md (resmatch / MC-CNN reference code); train with
#   stereo-lightning fit --config configs/resmatch_hybrid_middeval3.yaml --data.root <dataset root>
seed_everything: 6
trainer:
  max_epochs: 15
  log_every_n_steps: 50
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: middeval3_resmatch_hybrid}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {monitor: val/bad, mode: min, save_last: true, auto_insert_metric_name: false,
                  filename: "epoch{epoch:02d}-bad{val/bad:.2f}"}
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: epoch}
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 1}
model:
  class_path: stereo_lightning.tasks.MatchingCostTask
  init_args:
    network:
      class_path: stereo_lightning.models.ResMatchHybrid
      init_args: {in_channels: 3, fc_layers: 4}   # Middlebury: one decision layer fewer than KITTI
    loss:
      class_path: stereo_lightning.losses.HybridLoss
      init_args: {alpha: 0.8, margin: 0.2}
    optimizer:
      class_path: torch.optim.SGD
      init_args: {lr: 0.003, momentum: 0.9, nesterov: true, weight_decay: 0.0}   # resmatch: no weight decay on Middlebury accurate/hybrid
    lr_scheduler:
      class_path: torch.optim.lr_scheduler.MultiStepLR
      init_args: {milestones: [11], gamma: 0.1}   # lr / 10 from the 12th epoch (reference: epoch == 12, 1-indexed)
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
