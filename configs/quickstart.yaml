# Quickstart: a slim λ-ResMatch fast network (5 [scaling conv + inner λ-block] stacks, 32 features instead of 112,
# hinge loss; about 1.5x the multiply-adds of MC-CNN-fast per patch) trained for a few CPU minutes on the embedded
# synthetic stereo pairs, plus the real pairs of ../shared/realdata/scenes.json when present, minus every Middlebury
# pair (kept for the GDN and the evaluation of `stereo-lightning quickstart`). Validation: WTA bad-2 on synthetic pairs.
#   stereo-lightning fit --config configs/quickstart.yaml     # step 1 of `stereo-lightning quickstart`
seed_everything: 0
trainer:
  max_epochs: 12                    # the budget: 12 x 200 = 2400 steps (~4 CPU-minutes of one thread)
  limit_train_batches: 200          # an "epoch" here is 200 batches of 64 positions, then validation + checkpoint
  log_every_n_steps: 25
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: quickstart}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # the best on validation
      init_args: {monitor: val/bad, mode: min, auto_insert_metric_name: false,
                  filename: "epoch{epoch:02d}-bad{val/bad:.2f}"}
    - class_path: stereo_lightning.callbacks.LastCheckpoint     # last.ckpt: always the latest step
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: epoch}
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 2}
model:
  class_path: stereo_lightning.tasks.MatchingCostTask
  init_args:
    network:
      class_path: stereo_lightning.models.ResMatchFast
      init_args: {in_channels: 1, num_features: 32}
    loss:
      class_path: stereo_lightning.losses.HingeLoss
      init_args: {margin: 0.2}
    optimizer:
      class_path: torch.optim.SGD
      init_args: {lr: 0.002, momentum: 0.9, nesterov: true, weight_decay: 0.0001}
    lr_scheduler:
      class_path: torch.optim.lr_scheduler.MultiStepLR
      init_args: {milestones: [9], gamma: 0.1}   # lr / 10 for the last quarter of the budget
    val_threshold: 2.0
    val_mask: all
data:
  class_path: stereo_lightning.data.SyntheticPatchDataModule
  init_args:
    num_pairs: 40
    height: 128
    width: 224
    max_disp: 40
    extra_manifests: [../shared/realdata/scenes.json]
    extra_exclude: Middlebury
    channels: 1
    batch_size: 64
    num_workers: 1
    max_val_pairs: 4
