# CoverNet baseline with the devkit's structure: backbone(raster) + [speed, accel, yaw rate at t0]
# -> Linear 4096 -> ReLU -> Linear K -> ReLU (the devkit's final ReLU, reproduced: final_relu true),
# a classification over a fixed trajectory set built by greedy epsilon-coverage of training futures.
# trajectory_set: a .npy (K, 12, 2) built with cattraj.models.trajectory_set.build_trajectory_set;
# null builds a data-free stand-in set from kinematic candidates (see docs/model.md).
# model.num_modes is not used: K is the size of the set.
extends: ../cat.yaml
name: baseline_covernet
description: "CoverNet (devkit structure, final ReLU kept), ResNet-50, eps = 8 m set, cross-entropy"
model:
  arch: covernet
  map:
    backbone: resnet50
  baseline:
    hidden: [4096]
    final_relu: true
    trajectory_set: null
    epsilon: 8.0
loss:
  name: covernet
