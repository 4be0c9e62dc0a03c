# Physics baseline: constant velocity and heading (the devkit's ConstantVelocityHeading). K = 1.
extends: ../cat.yaml
name: baseline_cv
description: "Constant velocity and heading (no parameters, no training)"
model:
  arch: cv
  num_modes: 1
