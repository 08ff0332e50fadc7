# The quickstart's Global Disparity Network (D = 128) on the real pairs of ../shared/realdata/scenes.json: the split
# of configs/gdn_realdata.yaml (the five Middlebury 2005/2006 pairs of val_ids are held out and scored by the
# quickstart), trained for a few minutes on the cost patches of the network `stereo-lightning quickstart` has just
# trained (it passes --data.matching <checkpoint>):
#   stereo-lightning fit --config configs/gdn/base.yaml --config configs/quickstart/gdn.yaml --data.matching <ckpt>
trainer:
  max_epochs: 3
  max_time: "00:00:04:30"          # the quickstart budget; the checkpoints are kept
  val_check_interval: 300          # validate (and checkpoint) every 300 batches: max_time may stop an epoch
  logger:
    init_args: {name: quickstart_gdn}
  callbacks+:
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 2.0}
    - class_path: stereo_lightning.callbacks.LogConfidence
model:
  init_args:
    network:
      class_path: stereo_lightning.models.GlobalDisparityNetwork
      init_args: {num_disp: 128}      # = data.num_disp
    optimizer:
      # lr 3x the code's 0.002 (paper 0.003): a bounded CPU budget sees ~1 % of the paper's training
      init_args: {lr: 0.006}
    lr_scheduler:
      init_args: {milestones: [2]}
    val_threshold: 2.0
    val_mask: all
data:
  class_path: stereo_lightning.data.ManifestCostPatchDataModule
  init_args:
    root: ../shared/realdata/scenes.json
    matching: mccnn_fast_mb        # the quickstart passes the checkpoint it has just trained instead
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
