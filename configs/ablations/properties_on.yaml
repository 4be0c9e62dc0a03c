# Physical-properties ablation, row "with": O = (class one-hot, length, width) in z.
# Paper: minADE5 1.73, minFDE5 3.57 (the weighted-distance row).
extends: attention_weighted_distance.yaml
name: ablation_properties_on
description: "Weighted distance attention, with the target's physical properties in z"
model:
  target_properties: true
