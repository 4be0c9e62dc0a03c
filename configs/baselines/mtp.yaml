# MTP baseline with the devkit's structure: backbone(raster) + [speed, accel, yaw rate at t0]
# -> Linear 4096 -> ReLU -> Linear K*2T + K, trained with the devkit's MTP loss.
extends: ../cat.yaml
name: baseline_mtp
description: "MTP (devkit structure), ResNet-50, K=5, MTP loss"
model:
  arch: mtp
  num_modes: 5
  map:
    backbone: resnet50
  baseline:
    hidden: [4096]
loss:
  name: mtp
