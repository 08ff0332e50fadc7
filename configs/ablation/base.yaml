# The ablation of docs/ablation.md (experiments/ablation.py writes it): every matching network trains on the same
# patch pairs for the same number of SGD steps (equal training examples per architecture), from a seed given on
# the command line, and is scored on pairs it never saw. Each row is this file plus one network file:
#   stereo-lightning fit --config configs/ablation/base.yaml --config configs/ablation/<row>.yaml --seed_everything 1
# Fixed split (as configs/gdn_realdata.yaml): the ten Middlebury pairs of ../shared/realdata below train; the five
# Middlebury 2005/2006 pairs of the held-out split are never trained on or validated on (no model selection: the
# checkpoint scored is the last one). Gray input for every network, so the rows differ only in the architecture
# and the loss. CPU scale: 32 feature maps, 128-unit decision layers (the paper: 112 and 384), 1500 steps of
# 64 positions (192 k examples, positive + negative; the paper trains for 14 epochs of tens of millions).
trainer:
  max_steps: 1500
  max_epochs: -1
  limit_val_batches: 0
  num_sanity_val_steps: 0
  log_every_n_steps: 100
  enable_progress_bar: true
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: ablation}
  callbacks:
    - class_path: stereo_lightning.callbacks.LastCheckpoint     # last.ckpt: always the latest step
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: step}
model:
  class_path: stereo_lightning.tasks.MatchingCostTask
  init_args:
    # Adam for every row: with the paper's SGD (lr 0.003, momentum 0.9) the accurate heads stayed on the BCE plateau
    # (loss 0.693) for all the steps tried (200 for λ-ResMatch, 600 for MC-CNN, also at lr 0.02); the same optimizer
    # for all rows keeps the comparison equal
    optimizer:
      class_path: torch.optim.Adam
      init_args: {lr: 0.001}
    lr_scheduler:
      class_path: torch.optim.lr_scheduler.MultiStepLR
      init_args: {milestones: [1000000], gamma: 0.1}   # constant rate over the short budget
    channels_last: true
data:
  class_path: stereo_lightning.data.ManifestPatchDataModule
  init_args:
    root: ../shared/realdata/scenes.json
    train_ids: [mb2001_sawtooth, mb2001_barn1, mb2001_barn2, mb2001_bull, mb2001_poster, mb2003_teddy,
                mb2005h_art, mb2005h_books, mb2005h_dolls, mb2014q_motorcycle]
    val_ids: [mb2005h_laundry, mb2005h_moebius, mb2005h_reindeer, mb2006h_cloth3, mb2006h_wood2]
    channels: 1
    patch_size: 11
    batch_size: 64
    num_workers: 1
