# Component ablation, row "+ attention": z = (h_S0, h_att, O).
extends: ../cat.yaml
name: ablation_components_attention
description: "Target encoder + distance/area attention (no map)"
model:
  map:
    enabled: false
  attention:
    enabled: true
