# MC-CNN accurate as mccnn_acrt.yaml, initialised as He et al. (2015) instead of the Torch-7 default, with which
# the plain stack starts with first-layer gradients around 1e-4 (under SGD it stays on the BCE plateau, loss ln 2).
model:
  init_args:
    network:
      class_path: stereo_lightning.models.MCCNNAccurate
      init_args: {in_channels: 1, num_layers: 5, num_features: 32, fc_layers: 2, fc_units: 128}
    loss:
      class_path: stereo_lightning.losses.BCELoss
    weight_init: he
