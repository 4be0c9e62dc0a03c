"""What the devkit baselines (MTP, CoverNet) share: backbone features + the agent state vector.

The devkit feeds ``[backbone(raster), speed, acceleration, yaw rate at t0]`` (its ``ASV_DIM = 3``)
into fully connected layers. We take the same three values from slot t0 of ``target_hist`` and
feed the raster through the same normalisation as the paper's model (/255, ImageNet mean/std;
the devkit tutorial passes raw 0-255 floats, which we do not copy).
"""

from __future__ import annotations

import torch
from torch import nn

from cattraj.batch import Batch
from cattraj.config import MapEncoderConfig
from cattraj.errors import CattrajError
from cattraj.models.map_encoder import RasterNormaliser, build_backbone

#: Entries of the agent state vector: speed, acceleration, yaw rate (``STATE_FIELDS[2:]``).
ASV_DIM: int = 3


class RasterAndStateFeatures(nn.Module):
    """``Batch -> (B, F + 3)``: backbone features of the raster and the target's state at t0."""

    def __init__(self, cfg: MapEncoderConfig) -> None:
        super().__init__()
        if not cfg.enabled:
            raise CattrajError("model.map.enabled: the MTP and CoverNet baselines need the raster")
        self.normalise = RasterNormaliser()
        self.backbone, backbone_dim = build_backbone(cfg)
        self.out_dim = backbone_dim + ASV_DIM

    def forward(self, batch: Batch) -> torch.Tensor:
        if batch.raster.dim() != 4:
            raise CattrajError(f"batch.raster: this baseline needs a raster, got shape {tuple(batch.raster.shape)}")
        feats = self.backbone(self.normalise(batch.raster))
        return torch.cat([feats, batch.target_hist[:, -1, 2:5]], dim=-1)


def relu_head(in_dim: int, hidden: tuple[int, ...] | list[int], out_dim: int) -> nn.Sequential:
    """The devkit baselines' head: ``Linear -> ReLU`` per width of ``hidden``, then ``Linear out_dim``
    (no activation after the last). Shared by MTP and Multipath (same layer order, so the same
    ``state_dict`` keys as building the list by hand)."""
    layers: list[nn.Module] = []
    prev = in_dim
    for width in hidden:
        layers += [nn.Linear(prev, width), nn.ReLU()]
        prev = width
    layers.append(nn.Linear(prev, out_dim))
    return nn.Sequential(*layers)
