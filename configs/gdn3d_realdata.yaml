# Disparity-equivariant GDN (EquivariantGDN: 3-D convolutions over (d, y, x) of the 9x9xD window, weights shared
# along d, any D) with the reflective confidence, on the real pairs of ../shared/realdata/scenes.json whose
# disparities fit D = 128, from the volumes of the CNES MC-CNN fast Middlebury weights
# (`pip install --no-deps mccnn==1.4.1`) after the Middlebury fast SGM. The recommended GDN (docs/gdn.md).
# Our options beyond the paper (docs/ablation.md, GDN section):
# * the residual-to-WTA start (residual_scale): the untrained network is winner-takes-all;
# * the window NLL (target_weights: window): -log of the probability mass within 2 px of the ground truth, the
#   bad-2 event itself. With the code's {1,4,10,10,4,1}/30 target the network first learns to spread its
#   distribution, which moves the argmax away from WTA on the training tiles themselves;
# * the confidence label at the evaluation threshold (2 px).
# Data: the block of configs/gdn_realdata.yaml (the same cost-patch files): split by family, the eleven reported
# scenes (stereo_lightning.data.splits.REALDATA_VAL_IDS) never train and never validate; validation (checkpoint
# selection, refinement calibration) on the Midd1/Midd2 family, held out of training for it; the other 18 scenes
# with max_disp <= 128 train, plus the mirrored right views of the 6 with right-view ground truth.
# Dense training on 32 x 32 tiles (4 per step), Adam 1e-3 with a cosine over the budget: max_steps 1000, about
# 14 CPU-minutes at one thread (0.85 s per step) plus ~3 minutes per validation (the 3-D convolutions over two
# whole volumes and the refinement sweep), capped by max_time where the cores are shared. StartCheckpoint
# writes selected.ckpt: the best checkpoint on validation (NOC bad-2) when it beats winner-takes-all there, else the
# WTA-equal start. Checkpoints in logs/gdn3d_realdata/.
#   OMP_NUM_THREADS=1 stereo-lightning fit --config configs/gdn3d_realdata.yaml
#   stereo-lightning predict --config configs/mb_mccnn_fast_gdn.yaml \
#     --model.gdn_checkpoint logs/gdn3d_realdata/version_0/checkpoints/selected.ckpt \
#     --data.manifest ../shared/realdata/scenes.json --data.include Middlebury --output_dir out/gdn3d
seed_everything: 1
trainer:
  max_epochs: 1000                 # the budget is max_steps
  max_steps: 1000                  # ~14 CPU-minutes of one thread (4 tiles of 32 x 32 per step)
  max_time: "00:00:40:00"          # a cap for shared cores; the checkpoints are kept
  val_check_interval: 500          # validate (calibrate, checkpoint) every 500 batches (~3 min each)
  check_val_every_n_epoch: null    # val_check_interval counts steps across epochs
  num_sanity_val_steps: 0
  log_every_n_steps: 20
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: gdn3d_realdata}
  callbacks:
    - class_path: stereo_lightning.callbacks.RefinementCalibration  # before the checkpoints are written; the
      # validation files hold left volumes only, so it sweeps on their proxy of the right view and stores the clause
      # off (trust_proxy: false): calibrated that way it cost +3.3 to +5.2 pt bad-2 ALL (docs/gdn.md)
      init_args: {threshold: 2.0, mask: all, right_key: cost_right, right_from_left: true}
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # the best on validation
      init_args: {monitor: val/bad, mode: min, auto_insert_metric_name: false,
                  filename: "step{step:05d}-bad{val/bad:.2f}"}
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
      class_path: stereo_lightning.models.EquivariantGDN
      init_args: {num_disp: 128, channels: [8, 8, 8, 8], disparity_kernel: 3, input_shift: false,
                  residual_scale: 1.0, precision: fp32}   # inference (predict) runs bf16 where native
    loss:
      class_path: stereo_lightning.losses.ReflectiveLoss
      init_args: {nll_weight: 0.85, confidence_weight: 0.15, target_weights: window, window_radius: 2.0,
                  label_threshold: 2.0}
    optimizer:
      class_path: torch.optim.Adam
      init_args: {lr: 0.001, weight_decay: 0.0}
    lr_scheduler:                  # cosine over the budget (max_steps, or max_time if tighter), to 1 % of the lr
      class_path: stereo_lightning.tasks.schedules.BudgetSchedule
      init_args: {kind: cosine, final_factor: 0.01}
    val_threshold: 2.0
    val_mask: noc                  # the GDN trains on visible pixels; NOC is its target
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
    tile_size: 32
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
