# Table 3 row "λ/A" (Shaked & Wolf 2017): the λ-ResMatch accurate tower of resmatch_acrt.yaml with inner shortcut
# lambda and outer shortcut identity (identity = A, the plain residual shortcut), decision network of 2 x 128 units, BCE.
model:
  init_args:
    network:
      class_path: stereo_lightning.models.ResMatchAccurate
      init_args: {in_channels: 1, num_features: 32, fc_layers: 2, fc_units: 128, inner_shortcut: lambda, outer_shortcut: identity}
    loss:
      class_path: stereo_lightning.losses.BCELoss
