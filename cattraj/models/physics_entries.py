"""Registry entries ``cv`` and ``oracle``: the physics baselines of ``cattraj.predictors.physics``.

They have no parameters; :class:`PhysicsModel` only wraps a physics predictor as an ``nn.Module``
so that ``build_model`` serves every config in ``configs/`` alike. Outputs land on the batch's device.
"""

from __future__ import annotations

import torch
from torch import nn

from cattraj.batch import Batch, PredictionOutput
from cattraj.config import ModelConfig
from cattraj.models.registry import register_model


class PhysicsModel(nn.Module):
    """``Batch -> PredictionOutput`` (K = 1) through a physics predictor class."""

    def __init__(self, name: str) -> None:
        super().__init__()
        from cattraj.predictors.physics import ConstantVelocityHeading, PhysicsOracle

        self.predictor_cls = {"cv": ConstantVelocityHeading, "oracle": PhysicsOracle}[name]
        self.name = name

    def forward(self, batch: Batch) -> PredictionOutput:
        return self.predictor_cls(batch.target_hist.device).predict(batch)


@register_model("cv", "Constant velocity and heading (devkit physics baseline; no parameters)")
def build_cv(cfg: ModelConfig) -> PhysicsModel:
    return PhysicsModel("cv")


@register_model("oracle", "Physics oracle: best of four physics models against the true future (devkit)")
def build_oracle(cfg: ModelConfig) -> PhysicsModel:
    return PhysicsModel("oracle")
