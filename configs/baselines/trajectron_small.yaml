# The Trajectron++-style CVAE at CPU size (tiny backbone, narrow layers, 10 latent values).
extends: trajectron.yaml
name: baseline_trajectron_small
description: "Trajectron++-style CVAE with a tiny map backbone, 10 latent values (CPU, tests, CI)"
model:
  num_modes: 10
  map:
    backbone: tiny
    tiny_channels: [8, 16, 32, 32]
  trajectron:
    hidden: 32
    map_dim: 16
train:
  batch_size: 16
