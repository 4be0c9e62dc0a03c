# Multipath at CPU size (tiny map backbone, narrow head) for tests, CI and the synthetic table.
extends: multipath.yaml
name: baseline_multipath_small
description: "Multipath with a tiny map backbone and a narrow head (CPU, tests, CI)"
model:
  map:
    backbone: tiny
    tiny_channels: [8, 16, 32, 32]
  baseline:
    hidden: [64]
train:
  batch_size: 16
