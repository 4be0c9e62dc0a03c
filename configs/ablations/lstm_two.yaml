# LSTM ablation, row "two LSTM layers": Conv1D -> LSTM (128) -> LSTM (128). Paper: minADE5 1.73.
extends: attention_weighted_distance.yaml
name: ablation_lstm_two
description: "Weighted distance attention, trajectory encoders with two LSTM layers"
model:
  encoder:
    lstm_layers: 2
