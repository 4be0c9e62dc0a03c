"""Training losses, one per module: ``mtp`` (devkit MTPLoss, and its min-ADE variant), ``covernet``,
``multipath`` (anchor classification + Gaussian offsets), ``trajectron`` (discrete-latent ELBO).

:func:`build_loss` turns a :class:`cattraj.config.LossConfig` into ``loss(output, batch) -> LossOutput``.
"""

from __future__ import annotations

from typing import Callable

from cattraj.batch import Batch, PredictionOutput
from cattraj.config import LossConfig
from cattraj.losses.common import LossOutput
from cattraj.losses.covernet import CoverNetLoss
from cattraj.losses.mtp import MTPLoss
from cattraj.losses.multipath import MultipathLoss
from cattraj.losses.trajectron import TrajectronLoss

LossFn = Callable[[PredictionOutput, Batch], LossOutput]


def build_loss(cfg: LossConfig) -> LossFn:
    """The loss a config names: ``mtp``, ``mtp_min_ade``, ``covernet``, ``multipath`` or ``trajectron``."""
    if cfg.name == "covernet":
        return CoverNetLoss()
    if cfg.name == "multipath":
        return MultipathLoss(regression_weight=cfg.regression_weight)
    if cfg.name == "trajectron":
        return TrajectronLoss(kl_weight=cfg.kl_weight)
    return MTPLoss(regression_weight=cfg.regression_weight, angle_threshold_deg=cfg.angle_threshold_deg,
                   seed=cfg.seed, mode_selection="min_ade" if cfg.name == "mtp_min_ade" else "angle")


__all__ = ["LossOutput", "MTPLoss", "CoverNetLoss", "MultipathLoss", "TrajectronLoss", "build_loss"]
