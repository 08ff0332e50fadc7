# Global Disparity Network (reflective confidence), D = 128, on the real pairs of ../shared/realdata/scenes.json
# whose disparities fit (Middlebury 2001-2014 and ETH3D; KITTI and SceneFlow need D > 128), from the volumes of the
# CNES MC-CNN fast Middlebury weights (`pip install --no-deps mccnn==1.4.1`) after the Middlebury fast SGM.
# Fixed split: the five Middlebury 2005/2006 pairs listed under val_ids are never trained on (they validate and are
# the held-out pairs of docs/gdn.md); the other eleven pairs train. A bounded CPU budget: 25 minutes of training
# (max_time) on 2 cores, then the last and the best checkpoints are in logs/gdn_realdata/.
#   stereo-lightning fit --config configs/gdn_realdata.yaml
seed_everything: 6
trainer:
  max_epochs: 15
  log_every_n_steps: 100
  max_time: "00:00:25:00"          # the CPU budget; the checkpoints are kept
  val_check_interval: 1000          # validate (and checkpoint) every 1000 batches: max_time may stop an epoch
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: gdn_realdata}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # the best on validation
      init_args: {monitor: val/bad, mode: min, auto_insert_metric_name: false,
                  filename: "epoch{epoch:02d}-bad{val/bad:.2f}"}
    - class_path: stereo_lightning.callbacks.LastCheckpoint     # last.ckpt: always the latest step
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: epoch}
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 2.0}
    - class_path: stereo_lightning.callbacks.LogConfidence
model:
  class_path: stereo_lightning.tasks.GDNTask
  init_args:
    network:
      class_path: stereo_lightning.models.GlobalDisparityNetwork
      init_args: {num_disp: 128}      # = data.num_disp
    loss:
      class_path: stereo_lightning.losses.ReflectiveLoss
      init_args: {nll_weight: 0.85, confidence_weight: 0.15, target_weights: code, label_threshold: 1.0}
    optimizer:
      class_path: torch.optim.SGD
      # lr 3x the code's 0.002 (paper 0.003): a bounded CPU budget sees ~1 % of the paper's training
      init_args: {lr: 0.006, momentum: 0.9, nesterov: true, weight_decay: 0.0001}
    lr_scheduler:
      class_path: torch.optim.lr_scheduler.MultiStepLR
      init_args: {milestones: [4], gamma: 0.1}
    val_threshold: 2.0
    val_mask: all
data:
  class_path: stereo_lightning.data.ManifestCostPatchDataModule
  init_args:
    root: ../shared/realdata/scenes.json
    matching: mccnn_fast_mb
    train_ids: [mb2001_sawtooth, mb2001_barn1, mb2001_barn2, mb2001_bull, mb2001_poster, mb2003_teddy,
                mb2014q_motorcycle, eth3d_terrace_2s, mb2005h_art, mb2005h_books, mb2005h_dolls]
    val_ids: [mb2005h_laundry, mb2005h_moebius, mb2005h_reindeer, mb2006h_cloth3, mb2006h_wood2]
    num_disp: 128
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
