# The quickstart's Global Disparity Network (D = 128) on the real pairs of ../shared/realdata/scenes.json, trained
# for 200 steps on the cost patches of the network `stereo-lightning quickstart` has just trained (it passes
# --data.matching <checkpoint>), with the mirrored right views of the scenes that have right-view ground truth.
# Validation (checkpoint selection, refinement calibration) on mb2003_teddy, which does not train; the five
# Middlebury 2005/2006 pairs the quickstart scores (tools/quickstart.py HELD_OUT) neither train nor validate.
# StartCheckpoint keeps the best checkpoint only when it beats winner-takes-all on that validation, else the
# residual start (= winner-takes-all):
#   stereo-lightning fit --config configs/gdn/base.yaml --config configs/quickstart/gdn.yaml --data.matching <ckpt>
trainer:
  max_epochs: 1000                 # the budget is max_steps
  max_steps: 200                   # ~3 CPU-minutes (0.93 CPU-s per step of 4 tiles of 64 x 64 at D = 128)
  val_check_interval: 100          # validate (calibrate, checkpoint) at steps 100 and 200
  check_val_every_n_epoch: null    # val_check_interval counts steps across epochs
  logger:
    init_args: {name: quickstart_gdn}
  callbacks+:
    # after each validation: tau2 / tau3 of the confidence refinement swept on the validation volumes, the best
    # (or enabled: false when none beats the refinement off) stored in the checkpoints for GDNSelector.refinement
    - class_path: stereo_lightning.callbacks.RefinementCalibration
      init_args: {threshold: 2.0, mask: all, right_key: cost_right, right_from_left: true, max_pairs: 2}
    # start.ckpt (the residual start: winner-takes-all) and selected.ckpt (the best only if it beats WTA)
    - class_path: stereo_lightning.callbacks.StartCheckpoint
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 2.0}
    - class_path: stereo_lightning.callbacks.LogConfidence
model:
  init_args:
    network:
      class_path: stereo_lightning.models.GlobalDisparityNetwork
      init_args: {num_disp: 128, residual_scale: 5.0}   # = data.num_disp; the residual-to-WTA start
    optimizer:                     # Adam, a cosine learning rate over the max_steps budget (docs/gdn.md)
      class_path: torch.optim.Adam
      init_args: {lr: 0.0003, weight_decay: 0.0}
    lr_scheduler:
      class_path: stereo_lightning.tasks.schedules.BudgetSchedule
      init_args: {kind: cosine, final_factor: 0.01}
    val_threshold: 2.0
    val_mask: all
data:
  class_path: stereo_lightning.data.ManifestCostPatchDataModule
  init_args:
    root: ../shared/realdata/scenes.json
    matching: mccnn_fast_mb        # the quickstart passes the checkpoint it has just trained instead
    train_ids: [mb2001_sawtooth, mb2001_barn1, mb2001_barn2, mb2001_bull, mb2001_poster,
                mb2014q_motorcycle, eth3d_terrace_2s, mb2005h_art, mb2005h_books, mb2005h_dolls]
    val_ids: [mb2003_teddy]        # checkpoint selection only; the scored pairs are tools/quickstart.py HELD_OUT
    mirror_right: true             # + the mirrored right views of sawtooth, art, books and dolls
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
    sampling: tiles                # dense training on 64 x 64 tiles, 4 per batch
    tile_size: 64
    batch_size: 4
    num_workers: 1
