# Global Disparity Network with the reflective confidence loss (Shaked & Wolf, CVPR 2017, §4) on KITTI 2015, D = 228.
# It trains on the 9x9xD cost patches of the matching network's left volumes after the preset's CBCA + SGM + CBCA
# (every non-occluded ground-truth pixel of the training split is a sample; the validation split's whole volumes
# score GDN against winner-takes-all). The files are built on first use under data/cost_patches/:
#   stereo-lightning fit --config configs/gdn.yaml --data.root <KITTI 2015 tree> --data.matching <ckpt | name>
# --data.matching takes a MatchingCostTask checkpoint (e.g. of configs/kitti15_mcnn.yaml) or a pretrained name
# (mccnn_fast_mb, mccnn_acrt_mb: the CNES Middlebury weights). Values: the authors' GDN code (lr 0.002, /10 at
# epoch 12, batch 128, Nesterov 0.9, weight decay 1e-4); the paper's options are noted inline.
seed_everything: 6
trainer:
  max_epochs: 15
  log_every_n_steps: 100
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: gdn_kitti2015}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # the best on validation
      init_args: {monitor: val/bad, mode: min, auto_insert_metric_name: false,
                  filename: "epoch{epoch:02d}-bad{val/bad:.2f}"}
    - class_path: stereo_lightning.callbacks.LastCheckpoint     # last.ckpt: always the latest step
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: epoch}
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 3.0}
    - class_path: stereo_lightning.callbacks.LogConfidence
model:
  class_path: stereo_lightning.tasks.GDNTask
  init_args:
    network:
      class_path: stereo_lightning.models.GlobalDisparityNetwork
      init_args: {num_disp: 228}      # = data.num_disp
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
data:
  class_path: stereo_lightning.data.Kitti2015CostPatchDataModule
  init_args:
    root: data/kitti2015           # the folder holding training/ (override with --data.root)
    matching: mccnn_fast_mb        # --data.matching <MatchingCostTask .ckpt or pretrained name>
    max_val_pairs: 10              # of the 40 validation frames of the seeded split; raise for the full set
    num_disp: 228
    pipeline:                      # the CBCA / SGM values of StereoPipeline.preset('kitti2015_fast')
      class_path: stereo_lightning.postprocess.StereoPipeline
      init_args:
        cbca_arm_length: 0
        cbca_tau: 0.0
        cbca_iterations_pre: 0
        cbca_iterations_post: 0
        sgm_penalty_p1: 2.3
        sgm_penalty_p2: 18.38
        sgm_q1: 3.0
        sgm_q2: 2.0
        sgm_alpha1: 1.25
        sgm_tau_so: 0.08
    batch_size: 128
    num_workers: 1
