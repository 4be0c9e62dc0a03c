# The paper's architecture at CPU size: a tiny conv map backbone and fewer channels.
# For CPU runs, tests and CI; the structure (encoders, both attentions, K decoders) is unchanged.
extends: cat.yaml
name: cat_small
description: "cat with a tiny map backbone and narrow layers (CPU, tests, CI)"
model:
  map:
    backbone: tiny
    feature_dim: 32
    tiny_channels: [8, 16, 32, 32]
  encoder:
    conv_channels: 16
    hidden: 32
  decoder:
    hidden: 32
train:
  batch_size: 16
