# Global Disparity Network (reflective confidence) on MiddEval3 half size. The paper trains no Middlebury GDN; D = 384
# covers every MiddEval3 training pair at half size (the largest, Vintage, has ndisp 380 there), so this network is
# about 2.8x the KITTI one per pixel. Errors at 1 px (the half-size proxy of bad-2), all ground-truth pixels.
#   stereo-lightning fit --config configs/gdn_middlebury.yaml --data.root <MiddEval3> --data.matching <ckpt | name>
seed_everything: 6
trainer:
  max_epochs: 15
  log_every_n_steps: 100
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: gdn_middlebury}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {monitor: val/bad, mode: min, save_last: true, auto_insert_metric_name: false,
                  filename: "epoch{epoch:02d}-bad{val/bad:.2f}"}
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: epoch}
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 1.0}
    - class_path: stereo_lightning.callbacks.LogConfidence
model:
  class_path: stereo_lightning.tasks.GDNTask
  init_args:
    network:
      class_path: stereo_lightning.models.GlobalDisparityNetwork
      init_args: {num_disp: 384}      # = data.num_disp
    loss:
      class_path: stereo_lightning.losses.ReflectiveLoss
      init_args: {nll_weight: 0.85, confidence_weight: 0.15, target_weights: code, label_threshold: 1.0}
    optimizer:
      class_path: torch.optim.SGD
      init_args: {lr: 0.002, momentum: 0.9, nesterov: true, weight_decay: 0.0001}   # the paper: lr 0.003
    lr_scheduler:
      class_path: torch.optim.lr_scheduler.MultiStepLR
      init_args: {milestones: [11], gamma: 0.1}
    val_threshold: 1.0
    val_mask: all
data:
  class_path: stereo_lightning.data.MiddEval3CostPatchDataModule
  init_args:
    root: data/MiddEval3           # the folder holding trainingH/ (override with --data.root)
    resolution: H
    matching: mccnn_fast_mb        # --data.matching <MatchingCostTask .ckpt or pretrained name>
    num_disp: 384
    pipeline:                      # the CBCA / SGM values of StereoPipeline.preset('middlebury_fast')
      class_path: stereo_lightning.postprocess.StereoPipeline
      init_args:
        cbca_arm_length: 0
        cbca_tau: 0.0
        cbca_iterations_pre: 0
        cbca_iterations_post: 0
        sgm_penalty_p1: 2.3
        sgm_penalty_p2: 24.3
        sgm_q1: 4.0
        sgm_q2: 2.0
        sgm_alpha1: 1.5
        sgm_tau_so: 0.08
    batch_size: 128
    num_workers: 1
