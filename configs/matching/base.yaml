# What every matching-network training of this folder shares (never run alone): the trainer, its checkpoint and
# learning-rate callbacks, MatchingCostTask with SGD (the resmatch reference code: lr 0.003, Nesterov momentum 0.9,
# weight decay 1e-4, lr / 10 from the 12th epoch) and the KITTI validation (bad-3, non-occluded pixels).
# Each recipe of this folder is stacked on it; a later --config replaces the values it names (the rest of a class's
# init_args stays), and `callbacks+:` appends to the callbacks below:
#   stereo-lightning fit --config configs/matching/base.yaml --config configs/matching/<recipe>.yaml --data.root <root>
seed_everything: 6
trainer:
  max_epochs: 15
  log_every_n_steps: 50
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs}       # each recipe names its run
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # the best on validation
      init_args: {monitor: val/bad, mode: min, auto_insert_metric_name: false,
                  filename: "epoch{epoch:02d}-bad{val/bad:.2f}"}
    - class_path: stereo_lightning.callbacks.LastCheckpoint     # last.ckpt: always the latest step
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: epoch}
model:
  class_path: stereo_lightning.tasks.MatchingCostTask
  init_args:
    optimizer:
      class_path: torch.optim.SGD
      init_args: {lr: 0.003, momentum: 0.9, nesterov: true, weight_decay: 0.0001}
    lr_scheduler:
      class_path: torch.optim.lr_scheduler.MultiStepLR
      init_args: {milestones: [11], gamma: 0.1}   # lr / 10 from the 12th epoch (reference: epoch == 12, 1-indexed)
    val_threshold: 3.0
    val_mask: noc
