"""Experiment configs: frozen dataclasses loaded from YAML files and validated field by field.

A YAML file maps onto :class:`ExperimentConfig`: top-level sections ``model``, ``loss``, ``train``,
``data`` and ``raster``, each a frozen dataclass. A file may start from another with
``extends: <relative path>`` (deep-merged, the extending file wins), which is how the ablations in
``configs/ablations/`` state only what differs from ``configs/cat.yaml``.

Validation raises :class:`cattraj.errors.CattrajError` naming the file and the dotted field:
unknown keys, wrong types (an int is accepted for a float; a bool is never an int) and values out
of the range a field declares in its metadata (``min``/``max``) or not among its ``Literal`` choices.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

import yaml

from cattraj.errors import CattrajError

#: Most modes a submission may carry (the nuScenes prediction challenge accepts up to 25).
MAX_MODES: int = 25


def _range(lo: float | None = None, hi: float | None = None) -> dict[str, float | None]:
    return {"min": lo, "max": hi}


@dataclass(frozen=True)
class MapEncoderConfig:
    """The raster encoder: a CNN backbone, global pooling, then Dense ``feature_dim`` (h_M)."""

    enabled: bool = True
    #: resnet50 (the paper), resnet18, or tiny (a 4-layer conv stack for CPU runs, tests and CI).
    backbone: Literal["resnet50", "resnet18", "tiny"] = "resnet50"
    #: Local file with torchvision ImageNet weights for the backbone (never downloaded); None = random init.
    pretrained_path: Optional[str] = None
    feature_dim: int = field(default=128, metadata=_range(1))
    #: Channels of the ``tiny`` backbone's conv layers (each halves the resolution).
    tiny_channels: tuple[int, ...] = field(default=(16, 32, 64, 128), metadata=_range(1))


@dataclass(frozen=True)
class TrajectoryEncoderConfig:
    """Conv1D -> LSTM x ``lstm_layers`` over the 5-step history (Fig. 2 of the paper)."""

    conv_channels: int = field(default=64, metadata=_range(1))
    kernel_size: int = field(default=3, metadata=_range(1, 5))
    hidden: int = field(default=128, metadata=_range(1))
    lstm_layers: int = field(default=2, metadata=_range(1, 4))
    #: One encoder for the target and its neighbours (the paper draws one module type; it is silent
    #: on sharing). False gives the neighbours their own weights.
    share_target_neighbour: bool = True
    #: Append the validity mask as an input channel, so a padded step differs from a real zero state.
    mask_channel: bool = True
    #: Fixed divisors of the 5 history features (x, y m; speed m/s; accel m/s^2; yaw rate rad/s),
    #: so the LSTM sees values of order 1 (our choice; the paper gives no normalisation).
    input_scale: tuple[float, ...] = field(default=(10.0, 10.0, 10.0, 2.0, 0.5), metadata=_range(1e-6))


@dataclass(frozen=True)
class AttentionConfig:
    """Relative-distance attention (eq. 5) and area attention (eq. 7) over the neighbours."""

    enabled: bool = True
    #: W_dist: ``fixed`` = 1 (ReCoAt), ``scalar`` = one learnable softplus-positive scalar,
    #: ``mlp`` = a small MLP of the distance with a softplus output (per-neighbour, order-invariant).
    distance_weight: Literal["fixed", "scalar", "mlp"] = "scalar"
    alpha_distance: float = field(default=1.0, metadata=_range(0.0))
    #: Distances below this (metres) are clamped to it before dividing (guards d = 0).
    min_distance: float = field(default=0.1, metadata=_range(1e-6))
    area: bool = True
    #: W of eq. 7: ``scalar`` = one learnable scalar, ``mlp`` = a small MLP of the area ratio.
    area_weight: Literal["scalar", "mlp"] = "scalar"
    alpha_area: float = field(default=1.0, metadata=_range(0.0))
    #: Areas (m^2) below this are clamped to it before dividing.
    min_area: float = field(default=0.01, metadata=_range(1e-6))
    mlp_hidden: int = field(default=16, metadata=_range(1))
    #: A learned linear value projection W_V of the neighbour encodings (per attention term).
    value_projection: bool = True


@dataclass(frozen=True)
class DecoderConfig:
    """K decoders, each a trajectory head and a score head (Fig. 3)."""

    hidden: int = field(default=128, metadata=_range(1))
    dropout: float = field(default=0.2, metadata=_range(0.0, 0.95))
    #: Stop the score head's gradient from flowing into the predicted trajectories.
    detach_score_input: bool = False
    #: The trajectory head predicts positions in units of this many metres (our choice, like
    #: ``input_scale``); the score head's path encoder sees them in the same units.
    output_scale: float = field(default=10.0, metadata=_range(1e-6))


@dataclass(frozen=True)
class BaselineHeadConfig:
    """The devkit baselines' heads (MTP and CoverNet)."""

    #: Hidden widths after the backbone (the devkit: one layer of 4096).
    hidden: tuple[int, ...] = field(default=(4096,), metadata=_range(1))
    #: CoverNet: ReLU after the last linear layer too, as the devkit does since its PR #758.
    final_relu: bool = True
    #: CoverNet: a ``.npy`` file holding the fixed trajectory set ``(K, 12, 2)`` (target frame).
    trajectory_set: Optional[str] = None
    #: CoverNet: epsilon (metres) of the greedy coverage used to build a set.
    epsilon: float = field(default=4.0, metadata=_range(1e-3))


@dataclass(frozen=True)
class MultipathConfig:
    """Multipath (Chai et al. 2019): K = ``model.num_modes`` fixed anchors, offsets per anchor."""

    #: An anchors file from ``cattraj anchors`` (``.npz``: k-means of training futures, with its
    #: provenance); None builds data-free stand-in anchors (k-means of kinematic candidates).
    anchors: Optional[str] = None
    #: Seed of the k-means of the data-free stand-in anchors.
    seed: int = 0
    #: Standard deviations (metres) are ``exp(log_sigma)`` clamped to at least this.
    min_sigma: float = field(default=0.05, metadata=_range(1e-4))


@dataclass(frozen=True)
class MHAJAMConfig:
    """MHA-JAM (Messaoud et al. 2021): per-mode attention heads over the joint agent-map grid."""

    #: The map feature grid is ``grid x grid`` cells over the raster window (adaptive pooling).
    grid: int = field(default=8, metadata=_range(1, 64))
    #: Width of the joint cell features after the 1x1 projection of [map feature, neighbours].
    map_channels: int = field(default=64, metadata=_range(1))
    #: Attention heads per output mode (one head group per mode), and each head's width.
    heads_per_mode: int = field(default=2, metadata=_range(1, 16))
    head_dim: int = field(default=32, metadata=_range(1))
    #: The raster window (metres) the grid covers; must match the experiment's ``raster`` section.
    ahead: float = field(default=40.0, metadata=_range(0.0))
    behind: float = field(default=10.0, metadata=_range(0.0))
    left: float = field(default=25.0, metadata=_range(0.0))
    right: float = field(default=25.0, metadata=_range(0.0))
    #: Hidden width of the shared LSTM decoder.
    decoder_hidden: int = field(default=128, metadata=_range(1))


@dataclass(frozen=True)
class TrajectronConfig:
    """Trajectron++-style CVAE (Salzmann et al. 2020); the discrete latent has ``model.num_modes`` values."""

    #: Width of the node-history LSTM, the per-class edge LSTMs, the future encoder and the GRU decoder.
    hidden: int = field(default=64, metadata=_range(1))
    #: Width of the map CNN's output vector.
    map_dim: int = field(default=32, metadata=_range(1))
    #: Standard deviations of the per-step control noise are ``exp(log_sigma)`` clamped to at least this.
    min_sigma: float = field(default=0.05, metadata=_range(1e-4))


@dataclass(frozen=True)
class ModelConfig:
    """Which registered model to build (``arch``) and its hyperparameters."""

    arch: str = "cat"
    num_modes: int = field(default=5, metadata=_range(1, MAX_MODES))
    map: MapEncoderConfig = MapEncoderConfig()
    encoder: TrajectoryEncoderConfig = TrajectoryEncoderConfig()
    attention: AttentionConfig = AttentionConfig()
    decoder: DecoderConfig = DecoderConfig()
    #: O = (class one-hot, length, width) of the target in the context vector (eq. 8).
    target_properties: bool = True
    baseline: BaselineHeadConfig = BaselineHeadConfig()
    multipath: MultipathConfig = MultipathConfig()
    mha_jam: MHAJAMConfig = MHAJAMConfig()
    trajectron: TrajectronConfig = TrajectronConfig()


@dataclass(frozen=True)
class LossConfig:
    """Training loss: ``mtp`` (devkit MTPLoss), ``mtp_min_ade`` (no angle gating), ``covernet``,
    ``multipath`` (anchor classification + Gaussian offset NLL) or ``trajectron`` (discrete-latent ELBO)."""

    name: Literal["mtp", "mtp_min_ade", "covernet", "multipath", "trajectron"] = "mtp"
    regression_weight: float = field(default=1.0, metadata=_range(0.0))
    angle_threshold_deg: float = field(default=5.0, metadata=_range(0.0, 180.0))
    #: Seed of the generator that draws the random mode when no mode is within the angle.
    seed: int = 0
    #: ``trajectron``: weight beta of KL(q(z|x,y) || p(z|x)) in the ELBO.
    kl_weight: float = field(default=1.0, metadata=_range(0.0))


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation (the paper: Nadam, lr 6e-4, StepLR every 2 epochs, 50 epochs)."""

    optimizer: Literal["nadam", "adam", "sgd"] = "nadam"
    lr: float = field(default=6e-4, metadata=_range(0.0))
    lr_step_epochs: int = field(default=2, metadata=_range(1))
    lr_gamma: float = field(default=0.9, metadata=_range(0.0, 1.0))
    epochs: int = field(default=50, metadata=_range(1))
    batch_size: int = field(default=32, metadata=_range(1))
    weight_decay: float = field(default=0.0, metadata=_range(0.0))
    grad_clip: Optional[float] = None
    seed: int = 0
    num_workers: int = field(default=2, metadata=_range(0))


@dataclass(frozen=True)
class DataConfig:
    """Sample assembly: how many neighbours, from how far."""

    max_neighbours: int = field(default=16, metadata=_range(0, 256))
    #: Agents farther than this (metres, at t0) from the target are not neighbours.
    neighbour_radius: float = field(default=30.0, metadata=_range(0.0))
    #: Which target classes are prediction targets (the challenge: vehicles only).
    targets: Literal["challenge", "all"] = "challenge"


@dataclass(frozen=True)
class RasterConfig:
    """The input raster (the devkit's window, rendered at the paper's 240 x 240)."""

    size: int = field(default=240, metadata=_range(8, 2048))
    ahead: float = field(default=40.0, metadata=_range(0.0))
    behind: float = field(default=10.0, metadata=_range(0.0))
    left: float = field(default=25.0, metadata=_range(0.0))
    right: float = field(default=25.0, metadata=_range(0.0))


@dataclass(frozen=True)
class ExperimentConfig:
    """One run: a model, its loss, the training schedule, sample assembly and the raster."""

    name: str = "cat"
    description: str = ""
    model: ModelConfig = ModelConfig()
    loss: LossConfig = LossConfig()
    train: TrainConfig = TrainConfig()
    data: DataConfig = DataConfig()
    raster: RasterConfig = RasterConfig()


# ----------------------------------------------------------------------------------------------
# Loading and validation


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, where: str) -> Any:
    """Check ``value`` against the annotation ``tp`` and return it in the field's form."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(value, inner[0], where)
    if origin is Literal:
        if value not in args:
            raise CattrajError(f"{where}: {value!r} is not one of {', '.join(map(repr, args))}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise CattrajError(f"{where}: expected a list, got {type(value).__name__} {value!r}")
        return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise CattrajError(f"{where}: expected a mapping, got {type(value).__name__} {value!r}")
        return _build(tp, value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise CattrajError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise CattrajError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CattrajError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise CattrajError(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config annotation {_type_name(tp)} at {where}")  # a bug, not input


def _build(cls: type, data: dict[str, Any], where: str) -> Any:
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise CattrajError(f"{where or 'top level'}: unknown key {unknown[0]!r} (known: {', '.join(known)})")
    kwargs = {}
    for name, value in data.items():
        sub = f"{where}.{name}" if where else name
        conv = _convert(value, hints[name], sub)
        meta = known[name].metadata
        if conv is not None and ("min" in meta or "max" in meta):
            lo, hi = meta.get("min"), meta.get("max")
            items = conv if isinstance(conv, tuple) else (conv,)
            for item in items:
                if (lo is not None and item < lo) or (hi is not None and item > hi):
                    raise CattrajError(f"{sub}: {item!r} is out of range [{lo}, {hi}]")
        kwargs[name] = conv
    return cls(**kwargs)


def config_from_dict(data: dict[str, Any], source: str = "<dict>") -> ExperimentConfig:
    """Validate a plain mapping (as read from YAML) into an :class:`ExperimentConfig`."""
    if not isinstance(data, dict):
        raise CattrajError(f"{source}: the top level must be a mapping, got {type(data).__name__}")
    return _prefixed(data, source)


def _prefixed(data: dict[str, Any], source: str) -> ExperimentConfig:
    try:
        return _build(ExperimentConfig, data, "")
    except CattrajError as err:
        raise CattrajError(f"{source}: {err.message}") from None


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _read_yaml(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    if path in chain:
        raise CattrajError(f"{path}: 'extends' forms a cycle ({' -> '.join(map(str, chain + (path,)))})")
    if not path.is_file():
        raise CattrajError(f"{path}: config file not found")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise CattrajError(f"{path}: not valid YAML ({err})") from None
    if not isinstance(data, dict):
        raise CattrajError(f"{path}: the top level must be a mapping, got {type(data).__name__}")
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise CattrajError(f"{path}: extends: expected a relative path string, got {parent!r}")
    base = _read_yaml((path.parent / parent).resolve(), chain + (path,))
    return _deep_merge(base, data)


def load_config(path: str | Path) -> ExperimentConfig:
    """Read and validate a YAML config (following ``extends``); errors name the file and field."""
    path = Path(path).resolve()
    return _prefixed(_read_yaml(path, ()), str(path))


def override(config: ExperimentConfig, changes: dict[str, Any]) -> ExperimentConfig:
    """A copy with dotted fields replaced, validated: ``override(c, {"model.map.backbone": "tiny"})``."""
    data = to_dict(config)
    for dotted, value in changes.items():
        node = data
        *parents, leaf = dotted.split(".")
        for part in parents:
            if not isinstance(node.get(part), dict):
                raise CattrajError(f"override {dotted!r}: {part!r} is not a config section")
            node = node[part]
        if leaf not in node:
            raise CattrajError(f"override {dotted!r}: unknown key {leaf!r}")
        node[leaf] = value
    return _prefixed(data, "override")


def to_dict(config: Any) -> dict[str, Any]:
    """A plain, YAML-safe mapping of a config (tuples become lists), e.g. to store with a checkpoint."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        return v

    return plain(config)
