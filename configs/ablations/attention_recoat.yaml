# Attention ablation, row "ReCoAt (our implementation)": ReCoAt's distance attention with
# W_dist = 1 fixed and no area term. Paper: minADE5 1.88.
extends: ../cat.yaml
name: ablation_attention_recoat
description: "ReCoAt distance attention: f = alpha1 / d (W_dist fixed to 1), no area attention"
model:
  attention:
    distance_weight: fixed
    area: false
