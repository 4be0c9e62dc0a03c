"""Training losses, one per module: ``mtp`` (devkit MTPLoss, and its min-ADE variant), ``covernet``.

:func:`build_loss` turns a :class:`cattraj.config.LossConfig` into ``loss(output, batch) -> LossOutput``.
"""

from __future__ import annotations

from typing import Callable

from cattraj.batch import Batch, PredictionOutput
from cattraj.config import LossConfig
from cattraj.losses.common import LossOutput
from cattraj.losses.covernet import CoverNetLoss
from cattraj.losses.mtp import MTPLoss

LossFn = Callable[[PredictionOutput, Batch], LossOutput]


def build_loss(cfg: LossConfig) -> LossFn:
    """The loss a config names: ``mtp``, ``mtp_min_ade`` or ``covernet``."""
    if cfg.name == "covernet":
        return CoverNetLoss()
    return MTPLoss(regression_weight=cfg.regression_weight, angle_threshold_deg=cfg.angle_threshold_deg,
                   seed=cfg.seed, mode_selection="min_ade" if cfg.name == "mtp_min_ade" else "angle")


__all__ = ["LossOutput", "MTPLoss", "CoverNetLoss", "build_loss"]
