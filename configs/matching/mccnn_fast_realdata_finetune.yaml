# Fine-tuning the CNES MC-CNN fast Middlebury weights (`pip install --no-deps mccnn==1.4.1`; 5 convs x 64, gray,
# hinge loss) on the Middlebury pairs of ../shared/realdata/scenes.json, validated through the whole Middlebury fast
# post-processing (the pipeline of configs/mb_mccnn_fast.yaml) as well as by winner-takes-all.
# Fixed split (as configs/gdn_realdata.yaml): the five Middlebury 2005/2006 pairs of val_ids are never trained on;
# the ten other Middlebury pairs (2001, 2003, 2005, 2014) train. Each pair's patches use its own ground truth and
# its own max_disp (the manifest's). A bounded CPU budget: max_time, then the last and the best checkpoints are in
# logs/mccnn_fast_realdata_finetune/.
#   stereo-lightning fit --config configs/matching/base.yaml --config configs/matching/mccnn_fast_realdata_finetune.yaml
#   stereo-lightning test --config configs/mb_mccnn_fast.yaml --model.pretrained null \
#     --model.checkpoint <ckpt> --data.include '^(mb2005h_laundry|mb2005h_moebius|mb2005h_reindeer|mb2006h_cloth3|mb2006h_wood2)$'
# --model.init_weights takes a pretrained name (mccnn_fast_mb) or a MatchingCostTask checkpoint of the same network.
trainer:
  max_epochs: 4
  max_time: "00:00:20:00"           # the CPU budget; the checkpoints are kept
  val_check_interval: 5000          # validate (and checkpoint) every 5000 batches; max_time stops first on 2 cores,
                                    # and last.ckpt is written when training ends
  num_sanity_val_steps: 0
  log_every_n_steps: 100
  logger:
    init_args: {name: mccnn_fast_realdata_finetune}
  callbacks:                        # the base's, with checkpoints named by step
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # the best on validation
      init_args: {monitor: val/bad, mode: min, auto_insert_metric_name: false,
                  filename: "step{step:06d}-bad{val/bad:.2f}"}
    - class_path: stereo_lightning.callbacks.LastCheckpoint     # last.ckpt: always the latest step
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: epoch}
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 2}
model:
  init_args:
    network:
      class_path: stereo_lightning.models.MCCNNFast
      init_args: {in_channels: 1, num_layers: 5, num_features: 64}   # the shape of mccnn_fast_mb
    init_weights: mccnn_fast_mb
    loss:
      class_path: stereo_lightning.losses.HingeLoss
      init_args: {margin: 0.2}
    optimizer:
      # a quarter of the from-scratch rate (0.002): a fine-tuning step, not a new training
      init_args: {lr: 0.0005, nesterov: false, weight_decay: 0.0}
    lr_scheduler:
      init_args: {milestones: [2]}
    val_threshold: 2.0              # WTA bad-2 on every ground-truth pixel (the pairs are at half size or smaller)
    val_mask: all
    # --model.val_pipeline middlebury_fast also scores val/pipeline_bad2 etc. through the post-processing of
    # mb_mccnn_fast.yaml (about 1-2.5 CPU minutes per pair here, so off within the 20-minute budget)
    val_pipeline: null
    channels_last: true             # faster also in float32 on this AVX2 CPU
data:
  class_path: stereo_lightning.data.ManifestPatchDataModule
  init_args:
    root: ../shared/realdata/scenes.json
    train_ids: [mb2001_sawtooth, mb2001_barn1, mb2001_barn2, mb2001_bull, mb2001_poster, mb2003_teddy,
                mb2005h_art, mb2005h_books, mb2005h_dolls, mb2014q_motorcycle]
    val_ids: [mb2005h_laundry, mb2005h_moebius, mb2005h_reindeer, mb2006h_cloth3, mb2006h_wood2]
    channels: 1
    patch_size: 11
    batch_size: 64                  # positions: 64 x (positive + negative) = the paper's 128 examples
    num_workers: 1
