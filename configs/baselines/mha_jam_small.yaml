# MHA-JAM at CPU size (tiny backbone, narrow layers) for tests, CI and the synthetic table.
extends: mha_jam.yaml
name: baseline_mha_jam_small
description: "MHA-JAM with a tiny map backbone and narrow layers (CPU, tests, CI)"
model:
  map:
    backbone: tiny
    tiny_channels: [8, 16, 32, 32]
  encoder:
    conv_channels: 16
    hidden: 32
  decoder:
    hidden: 32
  mha_jam:
    grid: 4
    map_channels: 16
    heads_per_mode: 1
    head_dim: 16
    decoder_hidden: 32
train:
  batch_size: 16
