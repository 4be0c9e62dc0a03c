# Component ablation, row "+ map + attention": z = (h_M, h_S0, h_att, O), the full model.
extends: ../cat.yaml
name: ablation_components_map_attention
description: "Target encoder + map + attention (the full model)"
model:
  map:
    enabled: true
  attention:
    enabled: true
