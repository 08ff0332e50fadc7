# Fine-tuning the CNES MC-CNN fast Middlebury weights (`mccnn_fast_mb`: 5 convs x 64, gray, hinge loss;
# `pip install --no-deps mccnn==1.4.1` for the starting weights only) on every Middlebury scene of
# ../shared/realdata/scenes.json outside a validation split chosen by family (siblings together), within a
# 60-minute budget on 2 CPU cores. Its result ships as the pretrained name `sl_fast_mb` (docs/pretrained.md):
#   OMP_NUM_THREADS=1 stereo-lightning fit --config configs/mccnn_fast_realdata_finetune.yaml --seed_everything 2 \
#     --data.init_args.seed 2 --trainer.logger.init_args.name seed2
#   stereo-lightning test --config configs/mb_mccnn_fast.yaml --model.pretrained null --model.checkpoint <ckpt> \
#     --data.manifest ../shared/realdata/scenes.json --data.include '<the val_ids below as one regex>'
# (docs/training.md, "The shipped fine-tuning", has the numbers and the exact commands.)
#
# Split. Validation (never trained on), 11 pairs: Middlebury 2005 Laundry / Moebius / Reindeer, 2006 Cloth1-4 and
# Wood1-2 (half and third size), MiddEval3 Playroom and Recycle. Training, 19 pairs: every other Middlebury pair
# (2001 x5, 2003 Teddy, 2005 Art / Books / Dolls, 2006 Lampshade1-2 / Midd1-2, the 2014 Motorcycle at quarter size,
# MiddEval3 ArtL / MotorcycleE / Piano / PianoL / Shelves). Art and ArtL, Piano and PianoL, Motorcycle and
# MotorcycleE are sibling pairs and train together. The KITTI, ETH3D and SceneFlow pairs of the manifest are left
# out: the patch builder would take them (each pair has its own max_disp), but the starting weights and the target
# are Middlebury's, and three pairs of other domains (a road scene, an outdoor terrace, a synthetic render) would
# only dilute a 19-pair Middlebury set.
#
# Schedule. BudgetSchedule (stereo_lightning.tasks.schedules), stepped every SGD step: a linear warm-up over the
# first 2 % of the budget, then a cosine from lr 1e-3 to 1e-5 at its end. It follows the tighter of max_steps
# (20000 steps of 64 positions) and max_time (58 minutes of training): on a loaded machine the time budget ends the
# run first and the schedule still anneals to its end (the steps reached are in the log). 20000 steps are 26
# minutes at one thread on an idle core (13 steps/s); with two runs side by side on the 2-core machine the seeds of
# docs/training.md reached them in 29-30 minutes (11 steps/s). The gain grows with the steps: 12000-step runs
# gained 0.49-0.50 points (ALL), 3845-7145-step runs (stopped by max_time on a loaded machine) 0.37-0.45.
# Validation. None during the run (limit_val_batches: 0): the result is last.ckpt, the end of the cosine, scored
# through the whole pipeline with `test` (above). WTA bad-2 is a poor guide to the pipeline's error here
# (docs/training.md), and a whole-pipeline validation of the 11 pairs costs 3.5-6 minutes at that load; to select
# by it anyway: --trainer.limit_val_batches 1.0 --model.val_pipeline middlebury_fast validates every
# val_check_interval steps (val/pipeline_bad2, _noc: ALL and NOC); the ModelCheckpoint below keeps the best by its
# monitor (val/bad, the WTA number; monitor val/pipeline_bad2 to keep the pipeline's best) next to last.ckpt.
seed_everything: 1
trainer:
  max_steps: 20000                  # the budget (SGD steps of 64 positions); the schedule follows it
  max_epochs: -1                    # no epoch budget: max_steps (or max_time) ends the run
  max_time: "00:00:58:00"           # the cap; the schedule follows it instead when it is the tighter budget
  limit_val_batches: 0              # no validation during the run: the result is last.ckpt (header)
  val_check_interval: 5000          # with --trainer.limit_val_batches 1.0: validate every 5000 steps
  check_val_every_n_epoch: null
  num_sanity_val_steps: 0
  log_every_n_steps: 50
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: mccnn_fast_realdata_finetune}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # the best on validation
      init_args: {monitor: val/bad, mode: min, auto_insert_metric_name: false,
                  filename: "step{step:06d}-bad{val/bad:.2f}"}
    - class_path: stereo_lightning.callbacks.LastCheckpoint     # last.ckpt: always the latest step
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: step}
model:
  class_path: stereo_lightning.tasks.MatchingCostTask
  init_args:
    network:
      class_path: stereo_lightning.models.MCCNNFast
      init_args: {in_channels: 1, num_layers: 5, num_features: 64}   # the shape of mccnn_fast_mb
    init_weights: mccnn_fast_mb
    loss:
      class_path: stereo_lightning.losses.HingeLoss
      init_args: {margin: 0.2}
    optimizer:
      class_path: torch.optim.SGD
      init_args: {lr: 0.001, momentum: 0.9, nesterov: false, weight_decay: 0.0}
    lr_scheduler:                   # per step: warm-up over 2 %, cosine to 1 % over the budget
      class_path: stereo_lightning.tasks.schedules.BudgetSchedule
      init_args: {kind: cosine, final_factor: 0.01, warmup: 0.02}
    val_threshold: 2.0              # WTA bad-2 on every ground-truth pixel
    val_mask: all
    extra_thresholds: [1.0, 3.0]
    val_pipeline: null              # --model.val_pipeline middlebury_fast: also the whole pipeline (slow, above)
    channels_last: true             # faster also in float32 on the AVX2 development CPU
    num_logged_images: 0
data:
  class_path: stereo_lightning.data.ManifestPatchDataModule
  init_args:
    root: ../shared/realdata/scenes.json
    train_ids: [mb2001_sawtooth, mb2001_barn1, mb2001_barn2, mb2001_bull, mb2001_poster, mb2003_teddy,
                mb2005h_art, mb2005h_books, mb2005h_dolls, mb2014q_motorcycle,
                mbe3q_artl, mbe3q_motorcyclee, mbe3q_piano, mbe3q_pianol, mbe3q_shelves,
                mb2006t3_lampshade1, mb2006t3_lampshade2, mb2006t3_midd1, mb2006t3_midd2]
    val_ids: [mb2005h_laundry, mb2005h_moebius, mb2005h_reindeer, mb2006h_cloth3, mb2006t3_cloth1,
              mb2006t3_cloth2, mb2006t3_cloth4, mb2006h_wood2, mb2006t3_wood1, mbe3q_playroom, mbe3q_recycle]
    channels: 1
    patch_size: 11
    batch_size: 64                  # positions: 64 x (positive + negative) = the paper's 128 examples
    num_workers: 0
