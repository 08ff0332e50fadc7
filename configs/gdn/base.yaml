# What every Global Disparity Network training (Shaked & Wolf, CVPR 2017, §4) stacked on it shares (never run
# alone): the trainer, its checkpoint and learning-rate callbacks, GDNTask with the reflective confidence loss and
# the values of the authors' GDN code (lr 0.002, /10 at epoch 12, Nesterov 0.9, weight decay 1e-4; the paper's
# options are noted inline) and the KITTI validation (bad-3, non-occluded pixels). A recipe adds the network's D,
# the cost-patch data module and its pipeline, and appends its image callbacks (`callbacks+:`):
#   stereo-lightning fit --config configs/gdn/base.yaml --config configs/gdn/<recipe>.yaml --data.root <root> \
#       --data.matching <ckpt | name>
seed_everything: 6
trainer:
  max_epochs: 15
  log_every_n_steps: 100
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
  class_path: stereo_lightning.tasks.GDNTask
  init_args:
    loss:
      class_path: stereo_lightning.losses.ReflectiveLoss
      init_args: {nll_weight: 0.85, confidence_weight: 0.15, target_weights: code, label_threshold: 1.0}
    optimizer:
      class_path: torch.optim.SGD
      init_args: {lr: 0.002, momentum: 0.9, nesterov: true, weight_decay: 0.0001}   # the paper: lr 0.003
    lr_scheduler:
      class_path: torch.optim.lr_scheduler.MultiStepLR
      init_args: {milestones: [11], gamma: 0.1}
    val_threshold: 3.0
    val_mask: noc
