# Global Disparity Network (reflective confidence) on KITTI 2012, D = 228: as configs/gdn.yaml with the KITTI 2012
# data and post-processing values.
#   stereo-lightning fit --config configs/gdn/base.yaml --config configs/gdn/kitti2012.yaml --data.root <KITTI 2012> \
#       --data.matching <ckpt | name>
trainer:
  logger:
    init_args: {name: gdn_kitti2012}
  callbacks+:
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 3.0}
    - class_path: stereo_lightning.callbacks.LogConfidence
model:
  init_args:
    network:
      class_path: stereo_lightning.models.GlobalDisparityNetwork
      init_args: {num_disp: 228}      # = data.num_disp
data:
  class_path: stereo_lightning.data.CostPatchDataModule
  init_args:
    dataset: kitti2012             # Kitti2012Dataset: bottom 350 rows, 40 validation frames, ground truth "all"
    root: data/kitti2012           # the folder holding training/ (override with --data.root)
    matching: mccnn_fast_mb        # --data.matching <MatchingCostTask .ckpt or pretrained name>
    max_val_pairs: 10              # of the 40 validation frames of the seeded split
    num_disp: 228
    pipeline:                      # the CBCA / SGM values of StereoPipeline.preset('kitti2012_fast')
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
    batch_size: 128
    num_workers: 1
