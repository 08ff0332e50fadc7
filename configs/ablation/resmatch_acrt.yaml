# λ-ResMatch accurate without the hybrid loss (Table 3's "λ/λ without hybrid loss"; Shaked & Wolf 2017):
# 5 stacks of outer λ-blocks (2 inner λ-blocks each) x 32 maps, decision network of 2 x 128 units, BCE.
model:
  init_args:
    network:
      class_path: stereo_lightning.models.ResMatchAccurate
      init_args: {in_channels: 1, num_features: 32, fc_layers: 2, fc_units: 128}
    loss:
      class_path: stereo_lightning.losses.BCELoss
