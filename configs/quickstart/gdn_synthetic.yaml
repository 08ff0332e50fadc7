# The quickstart's Global Disparity Network where ../shared/realdata is absent: D = 40, trained for 400 steps on
# the cost patches of the embedded synthetic pairs (those of configs/quickstart.yaml) and their mirrored right
# views, validated on the 20 % of those pairs that do not train; the quickstart then scores synthetic test pairs
# drawn with another seed. StartCheckpoint keeps the best checkpoint only when it beats winner-takes-all on that
# validation, else the residual start (= winner-takes-all):
#   stereo-lightning fit --config configs/gdn/base.yaml --config configs/quickstart/gdn_synthetic.yaml \
#       --data.matching <ckpt>
trainer:
  max_epochs: 1000                 # the budget is max_steps
  max_steps: 400                   # ~2 CPU-minutes at D = 40
  val_check_interval: 200          # validate (calibrate, checkpoint) at steps 200 and 400
  check_val_every_n_epoch: null    # val_check_interval counts steps across epochs
  logger:
    init_args: {name: quickstart_gdn_synthetic}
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
      init_args: {num_disp: 40, residual_scale: 5.0}   # = data.num_disp; the residual-to-WTA start
    optimizer:                     # Adam, a cosine learning rate over the max_steps budget (docs/gdn.md)
      class_path: torch.optim.Adam
      init_args: {lr: 0.0003, weight_decay: 0.0}
    lr_scheduler:
      class_path: stereo_lightning.tasks.schedules.BudgetSchedule
      init_args: {kind: cosine, final_factor: 0.01}
    val_threshold: 2.0
    val_mask: all
data:
  class_path: stereo_lightning.data.SyntheticCostPatchDataModule
  init_args:
    matching: mccnn_fast_mb        # the quickstart passes the checkpoint it has just trained instead
    num_pairs: 40                  # the pairs of configs/quickstart.yaml (scene seed 0), split 80/20
    height: 128
    width: 224
    max_disp: 40
    num_disp: 40
    mirror_right: true             # + the mirrored right views (every synthetic pair has right-view truth)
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
