# Attention ablation, row "weighted distance": learnable W_dist (eq. 5), no area term.
# Paper: minADE5 1.73, minFDE5 3.57. The properties and LSTM ablations start from this row.
extends: ../cat.yaml
name: ablation_attention_weighted_distance
description: "Weighted distance attention (learnable W_dist), no area attention"
model:
  attention:
    distance_weight: scalar
    area: false
