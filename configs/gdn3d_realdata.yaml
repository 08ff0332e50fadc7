# Disparity-equivariant GDN (EquivariantGDN: 3-D convolutions over (d, y, x) of the 9x9xD window, weights shared
# along d, any D) with the reflective confidence, on the real pairs of ../shared/realdata/scenes.json whose
# disparities fit D = 128, from the volumes of the CNES MC-CNN fast Middlebury weights
# (`pip install --no-deps mccnn==1.4.1`) after the Middlebury fast SGM. Our options beyond the paper
# (docs/ablation.md, GDN section): the input shift C - min_d C (the option that helped there), the residual-to-WTA
# start (the untrained network is winner-takes-all) and the confidence label at the evaluation threshold (2 px);
# `target_weights: centred` (the target centred on the ground truth) is the other option measured there.
# Split by family (siblings stay together): the eleven val_ids never train; train = every other scene with
# max_disp <= 128. After every validation RefinementCalibration sweeps tau2 / tau3 of the confidence refinement on
# the validation volumes and stores the best (or enabled: false) in the checkpoints, where GDNSelector.refinement
# reads it (the right view: the batch's `cost_right` volume, else the left volume re-indexed to the right view, an
# approximation after SGM). A bounded CPU budget: 30 minutes (max_time) on 2 cores; the last and the best checkpoints are in
# logs/gdn3d_realdata/.
#   stereo-lightning fit --config configs/gdn3d_realdata.yaml
seed_everything: 6
trainer:
  max_epochs: 15
  log_every_n_steps: 50
  max_time: "00:00:30:00"          # the CPU budget; the checkpoints are kept
  val_check_interval: 50            # validate (and calibrate, and checkpoint) every 50 batches
  limit_val_batches: 3              # 3 of the 11 validation volumes per validation: the 3-D convolutions of a whole
                                    # volume take minutes on a shared CPU core (~10 GFLOP/s measured)
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: gdn3d_realdata}
  callbacks:
    - class_path: stereo_lightning.callbacks.RefinementCalibration  # before the checkpoints are written
      init_args: {threshold: 2.0, mask: all, right_key: cost_right, right_from_left: true, max_pairs: 2}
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
      class_path: stereo_lightning.models.EquivariantGDN
      init_args: {num_disp: 128, channels: [8, 8, 8, 8], disparity_kernel: 3, input_shift: true, residual_scale: 1.0}
    loss:
      class_path: stereo_lightning.losses.ReflectiveLoss
      init_args: {nll_weight: 0.85, confidence_weight: 0.15, target_weights: code, label_threshold: 2.0,
                  confidence_pixels: visible}
    optimizer:
      class_path: torch.optim.Adam
      init_args: {lr: 0.001}
    lr_scheduler:                   # per epoch: the 30-minute budget ends inside the first epoch (constant lr)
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
                mb2014q_motorcycle, eth3d_terrace_2s, mb2005h_art, mb2005h_books, mb2005h_dolls,
                mbe3q_artl, mbe3q_motorcyclee, mbe3q_piano, mbe3q_pianol, mbe3q_shelves,
                mb2006t3_lampshade1, mb2006t3_lampshade2, mb2006t3_midd1, mb2006t3_midd2]
    val_ids: [mb2005h_laundry, mb2005h_moebius, mb2005h_reindeer, mb2006h_cloth3, mb2006t3_cloth1,
              mb2006t3_cloth2, mb2006t3_cloth4, mb2006h_wood2, mb2006t3_wood1, mbe3q_playroom, mbe3q_recycle]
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
    batch_size: 4                  # tiles per batch with the dense tile training; 128 for 9x9 patches
    num_workers: 1
