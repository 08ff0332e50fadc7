# KITTI 2012, accurate network + the KITTI 2012 accurate post-processing of MC-CNN / λ-ResMatch (PIPELINE_SPEC §d:
# the kitti2012_accurate preset, left-right check and interpolation on). The network and its weights come from a
# MatchingCostTask checkpoint written by `stereo-lightning fit` (e.g. configs/matching/resmatch_hybrid_kitti2012.yaml):
#   stereo-lightning test --config configs/pipeline/kitti2012_accurate.yaml \
#       --model.checkpoint <ckpt> --data.root <root>
#   stereo-lightning predict --config configs/pipeline/kitti2012_accurate.yaml \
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
    init_args: {save_dir: logs, name: kitti2012_accurate_pipeline}
  callbacks:
    - class_path: stereo_lightning.callbacks.DisparityWriter
      init_args: {output_dir: outputs/kitti2012_accurate, layout: kitti2012, pfm: false, color: true}
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 3.0}
model:
  class_path: stereo_lightning.tasks.PipelineTask
  init_args:
    checkpoint: null               # required: --model.checkpoint <MatchingCostTask .ckpt>
    pipeline:                      # StereoPipeline.preset('kitti2012_accurate', variant='ours')
      class_path: stereo_lightning.postprocess.StereoPipeline
      init_args:
        cbca_arm_length: 5
        cbca_tau: 0.13
        cbca_iterations_pre: 2
        cbca_iterations_post: 0
        sgm_penalty_p1: 1.32
        sgm_penalty_p2: 24.25
        sgm_q1: 3.0
        sgm_q2: 2.0
        sgm_alpha1: 2.0
        sgm_tau_so: 0.08
        blur_sigma: 5.99
        blur_threshold: 6.0
        left_right_check: true
        interpolate: true
    dtype: auto                  # bfloat16 towers + decision network where the device runs it natively, else float32
    memory_budget_gb: auto
    thresholds: [1.0, 2.0, 3.0, 4.0]
data:
  class_path: stereo_lightning.data.StereoPairDataModule
  init_args:
    dataset: kitti2012
    root: data/KITTI2012
    split: val
    channels: 3
