# Physical-properties ablation, row "without": no O = (class, length, width) in z.
# Paper: minADE5 1.76, minFDE5 3.48. Built on the weighted-distance row (its figures, 1.73/3.57,
# are this table's "with" row).
extends: attention_weighted_distance.yaml
name: ablation_properties_off
description: "Weighted distance attention, without the target's physical properties in z"
model:
  target_properties: false
