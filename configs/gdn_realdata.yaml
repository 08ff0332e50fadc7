# Global Disparity Network (reflective confidence), D = 128, on the real pairs of ../shared/realdata/scenes.json,
# from the volumes of the CNES MC-CNN fast Middlebury weights (`pip install --no-deps mccnn==1.4.1`) after the
# Middlebury fast SGM.
# Split by family (stereo_lightning.data.splits.REALDATA_VAL_IDS): the eleven reported scenes never train and never
# validate (their siblings neither); scored afterwards with `predict` + `score` or experiments/eval_gdn.py. The
# in-training validation (checkpoint selection, refinement calibration) runs on the Midd1/Midd2 family, held out of
# training for it: a cheap subset (two third-size scenes) that is not the reported one. The other 18 scenes whose
# disparities fit D = 128 train (KITTI and SceneFlow need D > 128), plus the mirrored right views of the 6 of them
# with right-view ground truth (mirror_right: the right volume flipped along x with its flipped ground truth, what
# right_selector gdn_mirrored selects on).
# Dense training on 64 x 64 tiles, the residual-to-WTA start (the untrained network is winner-takes-all), Adam with
# a cosine learning rate over the budget: max_steps 2000 (about 31 CPU-minutes at ~0.93 CPU-s per step of 4 tiles,
# one thread), capped by max_time where the cores are shared (the cosine follows the tighter budget). Validation
# every 250 steps; StartCheckpoint writes selected.ckpt: the best checkpoint on validation when it beats
# winner-takes-all there, else the WTA-equal start. Checkpoints in logs/gdn_realdata/.
#   stereo-lightning fit --config configs/gdn_realdata.yaml
seed_everything: 6
trainer:
  max_epochs: 1000                 # the budget is max_steps
  max_steps: 2000                  # ~31 CPU-minutes of one thread (4 tiles of 64 x 64 per step)
  max_time: "00:00:45:00"          # a cap for shared cores; the checkpoints are kept
  val_check_interval: 250          # validate (calibrate, checkpoint) every 250 batches of 4 tiles
  check_val_every_n_epoch: null    # val_check_interval counts steps across epochs
  log_every_n_steps: 20
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: gdn_realdata}
  callbacks:
    - class_path: stereo_lightning.callbacks.RefinementCalibration  # before the checkpoints are written
      init_args: {threshold: 2.0, mask: all, right_key: cost_right, right_from_left: true}
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # the best on validation
      init_args: {monitor: val/bad, mode: min, auto_insert_metric_name: false,
                  filename: "epoch{epoch:02d}-bad{val/bad:.2f}"}
    - class_path: stereo_lightning.callbacks.LastCheckpoint     # last.ckpt: always the latest step
    - class_path: stereo_lightning.callbacks.StartCheckpoint    # start.ckpt (= WTA) and selected.ckpt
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
      init_args: {lr: 0.0001, weight_decay: 0.0}
    lr_scheduler:                  # cosine over the budget (max_steps, or max_time if tighter), to 1 % of the lr
      class_path: stereo_lightning.tasks.schedules.BudgetSchedule
      init_args: {kind: cosine, final_factor: 0.01}
    val_threshold: 2.0
    val_mask: all
data:
  class_path: stereo_lightning.data.ManifestCostPatchDataModule
  init_args:
    root: ../shared/realdata/scenes.json
    matching: mccnn_fast_mb
    train_ids: [mb2001_sawtooth, mb2001_barn1, mb2001_barn2, mb2001_bull, mb2001_poster, mb2003_teddy,
                mb2014q_motorcycle, eth3d_terrace_2s, mb2005h_art, mb2005h_books, mb2005h_dolls,
                mbe3q_artl, mbe3q_motorcyclee, mbe3q_piano, mbe3q_pianol, mbe3q_shelves,
                mb2006t3_lampshade1, mb2006t3_lampshade2]
    val_ids: [mb2006t3_midd1, mb2006t3_midd2]   # checkpoint selection only; the reported scenes: REALDATA_VAL_IDS
    mirror_right: true             # + the mirrored right views of the training scenes with disp_right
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
