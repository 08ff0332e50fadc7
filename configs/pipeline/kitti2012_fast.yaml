# KITTI 2012, fast network + the KITTI 2012 fast post-processing of MC-CNN / λ-ResMatch (PIPELINE_SPEC §d:
# the kitti2012_fast preset, left-right check and interpolation on). The network and its weights come from a
# MatchingCostTask checkpoint written by `stereo-lightning fit` (e.g. configs/matching/mccnn_fast_kitti2012.yaml):
#   stereo-lightning test --config configs/pipeline/kitti2012_fast.yaml \
#       --model.checkpoint <ckpt> --data.root <root>
#   stereo-lightning predict --config configs/pipeline/kitti2012_fast.yaml \
#       --model.checkpoint <ckpt> --data.root <root> --data.split all --data.subset testing \
#       --output_dir <dir>        # writes <dir>/disp_0/<frame>_10.png
# A checkpoint saved outside the CLI does not record its architecture: add it with --model.network
# (e.g. --model.network stereo_lightning.models.MCCNNFast --model.network.num_layers 4).
# `test` scores the 40 validation images of the seeded 80/20 split (ALL = disp_occ, NOC = disp_noc).
trainer:
  accelerator: auto
  devices: 1
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: kitti2012_fast_pipeline}
  callbacks:
    - class_path: stereo_lightning.callbacks.DisparityWriter
      init_args: {output_dir: outputs/kitti2012_fast, layout: kitti2012, pfm: false, color: true}
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 3.0}
model:
  class_path: stereo_lightning.tasks.PipelineTask
  init_args:
    checkpoint: null               # required: --model.checkpoint <MatchingCostTask .ckpt>
    pipeline:                      # StereoPipeline.preset('kitti2012_fast', variant='ours')
      class_path: stereo_lightning.postprocess.StereoPipeline
      init_args:
        cbca_arm_length: 0
        cbca_tau: 0.0
        cbca_iterations_pre: 0
        cbca_iterations_post: 0
        sgm_penalty_p1: 4.0
        sgm_penalty_p2: 55.72
        sgm_q1: 3.0
        sgm_q2: 2.5
        sgm_alpha1: 1.5
        sgm_tau_so: 0.02
        blur_sigma: 7.74
        blur_threshold: 5.0
        left_right_check: true
        interpolate: true
    memory_budget_gb: auto
    thresholds: [1.0, 2.0, 3.0, 4.0]
data:
  class_path: stereo_lightning.data.StereoPairDataModule
  init_args:
    dataset: kitti2012
    root: data/KITTI2012
    split: val
    channels: 3
