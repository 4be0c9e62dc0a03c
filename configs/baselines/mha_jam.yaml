# MHA-JAM (Messaoud et al., IV 2021): multi-head attention over a joint grid of map features and
# neighbour encodings, one head group per output mode (K = 5), LSTM decoder, MTP loss.
# model.mha_jam.{ahead,behind,left,right} must match the raster section (the devkit window).
extends: ../cat.yaml
name: baseline_mha_jam
description: "MHA-JAM, ResNet-50 map grid 8x8, 2 heads per mode, K=5, MTP loss"
model:
  arch: mha_jam
  num_modes: 5
  map:
    backbone: resnet50
  mha_jam:
    grid: 8
    map_channels: 64
    heads_per_mode: 2
    head_dim: 32
    decoder_hidden: 128
loss:
  name: mtp
