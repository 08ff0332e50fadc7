# Global Disparity Network (reflective confidence), D = 128, on the real pairs of ../shared/realdata/scenes.json,
# from the volumes of the CNES MC-CNN fast Middlebury weights (`pip install --no-deps mccnn==1.4.1`) after the
# Middlebury fast SGM.
# Split by family (stereo_lightning.data.splits.REALDATA_VAL_IDS): the eleven scenes of val_ids validate and are
# never trained on (their siblings neither); every other scene whose disparities fit D = 128 trains
# (train_ids: null = "the rest that fits": all other Middlebury scenes and ETH3D; KITTI and SceneFlow need D > 128).
# Dense training on 64 x 64 tiles, the residual-to-WTA start (the untrained network is winner-takes-all), Adam with
# a cosine learning rate over the 20-minute budget (max_time); validation on the whole val volumes (bad-2, all
# ground-truth pixels) after every epoch; the best (val/bad) and the last checkpoints are in logs/gdn_realdata/.
#   stereo-lightning fit --config configs/gdn_realdata.yaml
seed_everything: 6
trainer:
  max_epochs: 1000                 # the budget is max_time
  max_time: "00:00:20:00"          # the CPU budget (with the build of the volumes: <= 30 minutes on 2 cores)
  val_check_interval: 300          # validate (and checkpoint) every 300 batches of 4 tiles (~1 min per validation)
  log_every_n_steps: 20
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: gdn_realdata}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # the best on validation
      init_args: {monitor: val/bad, mode: min, auto_insert_metric_name: false,
                  filename: "epoch{epoch:02d}-bad{val/bad:.2f}"}
    - class_path: stereo_lightning.callbacks.LastCheckpoint     # last.ckpt: always the latest step
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: step}
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 2.0}
    - class_path: stereo_lightning.callbacks.LogConfidence
model:
  class_path: stereo_lightning.tasks.GDNTask
  init_args:
    network:
      class_path: stereo_lightning.models.GlobalDisparityNetwork
      init_args: {num_disp: 128, residual_scale: 5.0}   # num_disp = data.num_disp; residual_scale: null = paper
    loss:
      class_path: stereo_lightning.losses.ReflectiveLoss
      init_args: {nll_weight: 0.85, confidence_weight: 0.15, target_weights: code, label_threshold: 1.0}
    optimizer:
      class_path: torch.optim.Adam
      init_args: {lr: 0.0003, weight_decay: 0.0}
    lr_scheduler:                  # cosine over the budget (max_time here), to 1 % of the lr
      class_path: stereo_lightning.tasks.schedules.BudgetSchedule
      init_args: {kind: cosine, final_factor: 0.01}
    val_threshold: 2.0
    val_mask: all
data:
  class_path: stereo_lightning.data.ManifestCostPatchDataModule
  init_args:
    root: ../shared/realdata/scenes.json
    matching: mccnn_fast_mb
    train_ids: null                # the rest that fits num_disp
    val_ids: [mb2005h_laundry, mb2005h_moebius, mb2005h_reindeer, mb2006h_cloth3, mb2006t3_cloth1, mb2006t3_cloth2,
              mb2006t3_cloth4, mb2006h_wood2, mb2006t3_wood1, mbe3q_playroom, mbe3q_recycle]
    num_disp: 128
    sampling: tiles                # dense training; `patches`: the paper's 9x9 windows (batch_size 128)
    tile_size: 64
    batch_size: 4                  # tiles per batch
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
    num_workers: 1
