# Trajectron++-style CVAE (Salzmann et al., ECCV 2020): discrete latent with 25 values (as
# Trajectron++), LSTM node history, per-class edge LSTMs on summed neighbour states with additive
# attention, map CNN, GRU decoder of per-step Gaussians integrated through unicycle (vehicles) or
# single-integrator (others) dynamics; trained with the negative ELBO. See docs/baselines.md for
# what is faithful and what is simplified.
extends: ../cat.yaml
name: baseline_trajectron
description: "Trajectron++-style CVAE, 25 latent values, ResNet-50 map CNN, ELBO"
model:
  arch: trajectron
  num_modes: 25
  map:
    backbone: resnet50
  trajectron:
    hidden: 128
    map_dim: 32
loss:
  name: trajectron
  kl_weight: 1.0
