# The Global Disparity Network rows of the ablation (Shaked & Wolf 2017, reflective confidence loss), D = 128: trained
# for a fixed number of steps on the 9x9xD cost patches of one ablation matching network (--data.matching
# <last.ckpt>; experiments/ablation.py passes the λ-ResMatch fast network of the same seed) after the Middlebury fast
# SGM, on the training pairs of base.yaml plus ETH3D terrace (the split of configs/gdn_realdata.yaml); the five
# held-out Middlebury pairs are never trained on or validated on (the last checkpoint is scored).
#   stereo-lightning fit --config configs/ablation/gdn.yaml --data.matching <ckpt> --seed_everything 1
trainer:
  max_steps: 1500
  max_epochs: -1
  limit_val_batches: 0
  num_sanity_val_steps: 0
  log_every_n_steps: 100
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: ablation_gdn}
  callbacks:
    - class_path: stereo_lightning.callbacks.LastCheckpoint     # last.ckpt: always the latest step
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: step}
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
      init_args: {lr: 0.006, momentum: 0.9, nesterov: true, weight_decay: 0.0001}
    lr_scheduler:
      class_path: torch.optim.lr_scheduler.MultiStepLR
      init_args: {milestones: [1000000], gamma: 0.1}
data:
  class_path: stereo_lightning.data.ManifestCostPatchDataModule
  init_args:
    root: ../shared/realdata/scenes.json
    matching: null                 # the ablation's λ-ResMatch fast checkpoint of the same seed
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
    channels: 1
    batch_size: 128
    num_workers: 1
