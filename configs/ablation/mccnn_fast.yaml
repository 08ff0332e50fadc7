# MC-CNN fast (Zbontar & LeCun 2016): 5 convolutions x 32 maps, normalised dot product, hinge loss.
model:
  init_args:
    network:
      class_path: stereo_lightning.models.MCCNNFast
      init_args: {in_channels: 1, num_layers: 5, num_features: 32}
    loss:
      class_path: stereo_lightning.losses.HingeLoss
      init_args: {margin: 0.2}
