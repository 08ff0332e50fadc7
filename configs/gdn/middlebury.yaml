# Global Disparity Network (reflective confidence) on MiddEval3 half size. The paper trains no Middlebury GDN; D = 384
# covers every MiddEval3 training pair at half size (the largest, Vintage, has ndisp 380 there), so this network is
# about 2.8x the KITTI one per pixel. Errors at 1 px (the half-size proxy of bad-2), all ground-truth pixels.
#   stereo-lightning fit --config configs/gdn/base.yaml --config configs/gdn/middlebury.yaml --data.root <MiddEval3> \
#       --data.matching <ckpt | name>
trainer:
  logger:
    init_args: {name: gdn_middlebury}
  callbacks+:
    - class_path: stereo_lightning.callbacks.LogDisparityImages
      init_args: {threshold: 1.0}
    - class_path: stereo_lightning.callbacks.LogConfidence
model:
  init_args:
    network:
      class_path: stereo_lightning.models.GlobalDisparityNetwork
      init_args: {num_disp: 384}      # = data.num_disp
    val_threshold: 1.0
    val_mask: all
data:
  class_path: stereo_lightning.data.CostPatchDataModule
  init_args:
    dataset: middeval3             # MiddEval3Dataset at its default resolution H (half size, the reference's)
    root: data/MiddEval3           # the folder holding trainingH/ (override with --data.root)
    matching: mccnn_fast_mb        # --data.matching <MatchingCostTask .ckpt or pretrained name>
    num_disp: 384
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
