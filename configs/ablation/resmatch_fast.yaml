# λ-ResMatch fast (Shaked & Wolf 2017): 5 [scaling conv + inner λ-block] stacks x 32 maps, normalised dot product,
# hinge loss.
model:
  init_args:
    network:
      class_path: stereo_lightning.models.ResMatchFast
      init_args: {in_channels: 1, num_features: 32}
    loss:
      class_path: stereo_lightning.losses.HingeLoss
      init_args: {margin: 0.2}
