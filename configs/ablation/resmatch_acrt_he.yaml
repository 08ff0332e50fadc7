# λ-ResMatch accurate (λ/λ, BCE) as resmatch_acrt.yaml, initialised as He et al. (2015): the counterpart of
# mccnn_acrt_he.yaml, so the two accurate towers are also compared with an initialisation that trains both.
model:
  init_args:
    network:
      class_path: stereo_lightning.models.ResMatchAccurate
      init_args: {in_channels: 1, num_features: 32, fc_layers: 2, fc_units: 128}
    loss:
      class_path: stereo_lightning.losses.BCELoss
    weight_init: he
