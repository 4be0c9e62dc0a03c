# Component ablation, row "+ map": z = (h_M, h_S0, O).
extends: ../cat.yaml
name: ablation_components_map
description: "Target encoder + map encoder (no attention)"
model:
  map:
    enabled: true
  attention:
    enabled: false
