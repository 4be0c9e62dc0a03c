# Physics baseline: the devkit's PhysicsOracle (best of four physics models against the truth). K = 1.
extends: ../cat.yaml
name: baseline_oracle
description: "Physics oracle (no parameters, no training; sees the ground truth by design)"
model:
  arch: oracle
  num_modes: 1
