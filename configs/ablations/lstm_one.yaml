# LSTM ablation, row "one LSTM layer": Conv1D -> LSTM (128). Paper: minADE5 1.76.
# Built on the weighted-distance row (its 1.73 is this table's two-layer row).
extends: attention_weighted_distance.yaml
name: ablation_lstm_one
description: "Weighted distance attention, trajectory encoders with one LSTM layer"
model:
  encoder:
    lstm_layers: 1
