# λ-ResMatch hybrid (Shaked & Wolf 2017): the λ-ResMatch accurate tower x 32 maps, a normalised dot-product head
# and a decision network of 2 x 128 units, hybrid loss 0.8 BCE + 0.2 hinge.
model:
  init_args:
    network:
      class_path: stereo_lightning.models.ResMatchHybrid
      init_args: {in_channels: 1, num_features: 32, fc_layers: 2, fc_units: 128}
    loss:
      class_path: stereo_lightning.losses.HybridLoss
      init_args: {alpha: 0.8, margin: 0.2}
