# Multipath (Chai et al., CoRL 2019): K = 16 fixed anchors (k-means of training futures, built with
# `cattraj anchors LOGS --split train --k 16 --out anchors/multipath_train_k16.npz`), the devkit
# baselines' encoder (ResNet-50 raster features + speed, accel, yaw rate at t0) -> FC 4096 -> per
# anchor a score and per-step Gaussian offsets; anchor classification + offset NLL.
# anchors: null builds data-free stand-in anchors (k-means of kinematic candidates); point it at
# the .npz for a real run. Checkpoints carry the anchors (eval and replay never need the file).
extends: ../cat.yaml
name: baseline_multipath
description: "Multipath, ResNet-50, K=16 k-means anchors, anchor CE + Gaussian offset NLL"
model:
  arch: multipath
  num_modes: 16
  map:
    backbone: resnet50
  baseline:
    hidden: [4096]
  multipath:
    anchors: null
    seed: 0
loss:
  name: multipath
  regression_weight: 1.0
