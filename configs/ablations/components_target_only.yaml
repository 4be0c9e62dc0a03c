# Component ablation, row "target encoder only": z = (h_S0, O).
extends: ../cat.yaml
name: ablation_components_target_only
description: "Target history encoder only (no map, no attention)"
model:
  map:
    enabled: false
  attention:
    enabled: false
