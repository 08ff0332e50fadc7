# MC-CNN accurate (Zbontar & LeCun 2016): 5 convolutions x 32 maps, decision network of 2 x 128 units, BCE.
model:
  init_args:
    network:
      class_path: stereo_lightning.models.MCCNNAccurate
      init_args: {in_channels: 1, num_layers: 5, num_features: 32, fc_layers: 2, fc_units: 128}
    loss:
      class_path: stereo_lightning.losses.BCELoss
