"""The cattraj log format, version :data:`LOG_FORMAT_VERSION`: one MCAP file per scene.

Writing: :func:`write_scene` (atomic, deterministic). Reading: :func:`read_scene` (the exact
:class:`~cattraj.scene.Scene` back), :func:`read_header` (metadata and attachments only) and
:func:`iter_samples` (streams :class:`SampleRecord` in log-time order, for the replay engine).
The format is specified in ``docs/log-format.md``; keep the two in sync.

Layout of a file, in file order:

* header (profile ``""``, library :data:`LIBRARY`);
* metadata records ``cattraj.scene`` (format version, identity, counts), ``cattraj.splits``,
  ``cattraj.prediction``, ``cattraj.provenance``;
* attachments ``map/meta.json``, ``map/<layer>.png`` (one per mask), ``map/lanes.json``,
  ``scene/instances.json``;
* zstd chunks holding the schemas, channels and messages, in strict log-time order: at the first
  sample's time ``/map`` and ``/map/lanes``, then per sample ``/nusc/sample``, ``/nusc/ego``,
  ``/nusc/annotations``, ``/tf``, ``/markers/annotations``;
* the summary section (schemas, channels, statistics, chunk/attachment/metadata indexes).

Every message's ``log_time`` and ``publish_time`` is its sample's timestamp in nanoseconds.
Frames: every pose is in the nuScenes global (map) frame, metres, quaternions (w, x, y, z).
"""

from __future__ import annotations

import io
import re
from collections.abc import Iterator
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.records import Attachment, Channel, Message, Metadata, Schema

import cattraj
from cattraj import logformat_schema as js
from cattraj import logformat_viewer as fv
from cattraj.errors import CattrajError
from cattraj.logformat_container import (
    _PARSE_ERRORS,
    CHUNK_SIZE,
    MAGIC,
    check_complete,
    check_magic,
    iter_records,
    new_writer,
    read_bytes,
    read_summary,
    write_atomic,
)
from cattraj.logformat_schema import (
    ANNOTATIONS_SCHEMA,
    ANNOTATIONS_SCHEMA_NAME,
    EGO_SCHEMA,
    EGO_SCHEMA_NAME,
    SAMPLE_SCHEMA,
    SAMPLE_SCHEMA_NAME,
)
from cattraj.logformat_viewer import TOPIC_LANES, TOPIC_MAP, TOPIC_MARKERS, TOPIC_TF
from cattraj.scene import Lane, MapLayers, Scene, quaternion_yaw

__all__ = [
    "LOG_FORMAT_VERSION", "SUPPORTED_VERSIONS", "LIBRARY", "TOPIC_SAMPLE", "TOPIC_EGO",
    "TOPIC_ANNOTATIONS", "TOPIC_TF", "TOPIC_MARKERS", "TOPIC_MAP", "TOPIC_LANES", "META_SCENE",
    "META_SPLITS", "META_PREDICTION", "META_PROVENANCE", "ATT_MAP_META", "ATT_LANES",
    "ATT_INSTANCES", "SAMPLE_SCHEMA", "EGO_SCHEMA", "ANNOTATIONS_SCHEMA", "SampleRecord",
    "LogHeader", "write_scene", "read_scene", "read_header", "iter_samples", "scene_differences",
]

#: The version this code writes. Readers refuse every version not in :data:`SUPPORTED_VERSIONS`.
LOG_FORMAT_VERSION: str = "1.0"
SUPPORTED_VERSIONS: tuple[str, ...] = ("1.0",)
#: The MCAP header's ``library`` string: fixed, so that files are byte-identical across runs.
LIBRARY: str = "cattraj-logformat"

TOPIC_SAMPLE = "/nusc/sample"
TOPIC_EGO = "/nusc/ego"
TOPIC_ANNOTATIONS = "/nusc/annotations"
META_SCENE = "cattraj.scene"
META_SPLITS = "cattraj.splits"
META_PREDICTION = "cattraj.prediction"
META_PROVENANCE = "cattraj.provenance"
ATT_MAP_META = "map/meta.json"
ATT_LANES = "map/lanes.json"
ATT_INSTANCES = "scene/instances.json"
_MASK_ATT = "map/{}.png"
_LAYER_NAME = re.compile(r"^[a-z0-9_]+$")
_LANE_KINDS = ("lane", "lane_connector")

#: JSON topic -> (schema name, schema).
JSON_TOPICS: dict[str, tuple[str, dict[str, Any]]] = {
    TOPIC_SAMPLE: (SAMPLE_SCHEMA_NAME, SAMPLE_SCHEMA),
    TOPIC_EGO: (EGO_SCHEMA_NAME, EGO_SCHEMA),
    TOPIC_ANNOTATIONS: (ANNOTATIONS_SCHEMA_NAME, ANNOTATIONS_SCHEMA),
}
_MODEL_TOPICS = (TOPIC_SAMPLE, TOPIC_EGO, TOPIC_ANNOTATIONS)


@dataclass(frozen=True)
class SampleRecord:
    """One sample as the replay engine streams it. Global frame, metres, quaternions wxyz.

    Shapes: ``n`` annotations of this sample, in table order.

    Attributes:
        index: position of the sample in its scene (0-based).
        token: sample token.
        timestamp_us: sample timestamp, microseconds.
        ego_translation: ``(3,)`` float64; ego_rotation: ``(4,)`` float64 (w, x, y, z).
        ann_tokens, ann_instance_tokens, ann_categories: ``(n,)`` strings.
        ann_translation: ``(n, 3)``; ann_size: ``(n, 3)`` width, length, height; ann_rotation:
            ``(n, 4)``; all float64.
        ann_prev_tokens / ann_next_tokens: ``(n,)`` neighbouring annotations of the same instance,
            ``""`` when there is none.
        ann_visibility: ``(n,)`` strings; ann_attributes: ``(n,)`` tuples of attribute names.
        ann_num_lidar_pts / ann_num_radar_pts: ``(n,)`` int32.
    """

    index: int
    token: str
    timestamp_us: int
    ego_translation: np.ndarray
    ego_rotation: np.ndarray
    ann_tokens: tuple[str, ...]
    ann_instance_tokens: tuple[str, ...]
    ann_categories: tuple[str, ...]
    ann_translation: np.ndarray
    ann_size: np.ndarray
    ann_rotation: np.ndarray
    ann_prev_tokens: tuple[str, ...]
    ann_next_tokens: tuple[str, ...]
    ann_visibility: tuple[str, ...]
    ann_attributes: tuple[tuple[str, ...], ...]
    ann_num_lidar_pts: np.ndarray
    ann_num_radar_pts: np.ndarray

    @property
    def num_annotations(self) -> int:
        return len(self.ann_tokens)

    @property
    def ego_yaw(self) -> float:
        """Ego yaw, radians, global frame."""
        return float(quaternion_yaw(self.ego_rotation))

    @property
    def ann_yaw(self) -> np.ndarray:
        """``(n,)`` float64 yaw of every annotation, radians, global frame."""
        return quaternion_yaw(self.ann_rotation)


@dataclass(frozen=True)
class LogHeader:
    """Everything of a log but its per-sample messages (read from metadata and attachments).

    Attributes:
        path: the log file.
        format_version: the log format version it was written with.
        writer: the package that wrote it, e.g. ``cattraj 0.1.0``.
        name, token, location, version, description: the scene's identity (see :class:`Scene`).
        num_samples, num_annotations: counts the messages must match.
        start_time_us / end_time_us: first and last sample timestamps, microseconds.
        instance_tokens / instance_categories: ``(I,)`` the scene's instance table.
        splits, prediction_tokens, provenance, map: as in :class:`Scene`.
    """

    path: Path
    format_version: str
    writer: str
    name: str
    token: str
    location: str
    version: str
    description: str
    num_samples: int
    num_annotations: int
    start_time_us: int
    end_time_us: int
    instance_tokens: tuple[str, ...]
    instance_categories: tuple[str, ...]
    splits: tuple[str, ...]
    prediction_tokens: tuple[str, ...]
    provenance: dict[str, str] = field(default_factory=dict)
    map: MapLayers = field(default_factory=lambda: MapLayers(0.1, (0, 0), {}))


# ==============================================================================================
# Writing


def _bad(path: Path, name: str, what: str) -> CattrajError:
    return CattrajError(f"cannot write {path}: Scene.{name} {what}")


def _check_array(path: Path, arr: Any, name: str, dtype: type, shape: tuple[int, ...],
                 finite: bool = False) -> np.ndarray:
    if not isinstance(arr, np.ndarray):
        raise _bad(path, name, f"must be a numpy array, got {type(arr).__name__}")
    if arr.dtype != np.dtype(dtype):
        raise _bad(path, name, f"must have dtype {np.dtype(dtype)}, got {arr.dtype}")
    if arr.shape != shape:
        raise _bad(path, name, f"has shape {arr.shape}, expected {shape}")
    if finite and not np.isfinite(arr).all():
        raise _bad(path, name, "holds NaN or infinite values")
    return arr


def _check_strings(path: Path, values: Any, name: str, n: int | None = None,
                   unique: bool = False) -> None:
    if not isinstance(values, tuple) or any(type(v) is not str for v in values):
        raise _bad(path, name, "must be a tuple of str")
    if n is not None and len(values) != n:
        raise _bad(path, name, f"has {len(values)} entries, expected {n}")
    if unique and len(set(values)) != len(values):
        raise _bad(path, name, "holds duplicate tokens")


def _check_range(path: Path, arr: np.ndarray, name: str, lo: int, hi: int) -> None:
    if arr.size and (arr.min() < lo or arr.max() >= hi):
        raise _bad(path, name, f"holds values outside [{lo}, {hi})")


def _check_map(path: Path, m: Any) -> None:
    if not isinstance(m, MapLayers):
        raise _bad(path, "map", f"must be a MapLayers, got {type(m).__name__}")
    if not isinstance(m.resolution, float) or not np.isfinite(m.resolution) or m.resolution <= 0:
        raise _bad(path, "map.resolution", f"must be a positive float, got {m.resolution!r}")
    if (not isinstance(m.origin_px, tuple) or len(m.origin_px) != 2
            or any(type(v) is not int for v in m.origin_px)):
        raise _bad(path, "map.origin_px", f"must be a tuple of two int, got {m.origin_px!r}")
    if (not isinstance(m.canvas_edge, tuple) or len(m.canvas_edge) != 2
            or any(not isinstance(v, float) or not np.isfinite(v) for v in m.canvas_edge)):
        raise _bad(path, "map.canvas_edge", f"must be a tuple of two finite float, got {m.canvas_edge!r}")
    if not isinstance(m.masks, dict):
        raise _bad(path, "map.masks", "must be a dict")
    shape = None
    for name, mask in m.masks.items():
        if not isinstance(name, str) or not _LAYER_NAME.match(name):
            raise _bad(path, "map.masks", f"has a layer name {name!r} that is not [a-z0-9_]+")
        where = f"map.masks[{name!r}]"
        if not isinstance(mask, np.ndarray) or mask.dtype != np.uint8 or mask.ndim != 2:
            raise _bad(path, where, "must be a 2-D uint8 numpy array")
        if mask.shape[0] == 0 or mask.shape[1] == 0:
            raise _bad(path, where, f"is empty (shape {mask.shape})")
        if shape is not None and mask.shape != shape:
            raise _bad(path, where, f"has shape {mask.shape}, other layers {shape}")
        shape = mask.shape
        if mask.max() > 1:
            raise _bad(path, where, "holds values other than 0 and 1")
    if not isinstance(m.lanes, tuple):
        raise _bad(path, "map.lanes", "must be a tuple of Lane")
    for i, lane in enumerate(m.lanes):
        where = f"map.lanes[{i}]"
        if not isinstance(lane, Lane) or type(lane.token) is not str:
            raise _bad(path, where, "must be a Lane with a str token")
        if lane.kind not in _LANE_KINDS:
            raise _bad(path, where, f"has kind {lane.kind!r}, expected one of {_LANE_KINDS}")
        p = lane.poses
        if not isinstance(p, np.ndarray) or p.dtype != np.float64 or p.ndim != 2 or p.shape[1] != 3:
            raise _bad(path, where + ".poses", "must be a (P, 3) float64 array")
        if not np.isfinite(p).all():
            raise _bad(path, where + ".poses", "holds NaN or infinite values")


def _check_scene(scene: Scene, path: Path) -> None:
    """Refuse a Scene that does not meet the :class:`Scene` contract exactly (dtypes included)."""
    if not isinstance(scene, Scene):
        raise CattrajError(f"cannot write {path}: expected a Scene, got {type(scene).__name__}")
    for name in ("name", "token", "location", "version", "description"):
        if type(getattr(scene, name)) is not str:
            raise _bad(path, name, "must be a str")
    _check_strings(path, scene.sample_tokens, "sample_tokens", unique=True)
    s = len(scene.sample_tokens)
    if s == 0:
        raise _bad(path, "sample_tokens", "is empty: a scene has at least one sample")
    ts = _check_array(path, scene.timestamps_us, "timestamps_us", np.int64, (s,))
    if ts[0] < 0 or ts[-1] > (2**63 - 1) // 1000 or (s > 1 and (np.diff(ts) <= 0).any()):
        raise _bad(path, "timestamps_us", "must be non-negative and strictly increasing")
    _check_array(path, scene.ego_translation, "ego_translation", np.float64, (s, 3), finite=True)
    _check_array(path, scene.ego_rotation, "ego_rotation", np.float64, (s, 4), finite=True)
    _check_strings(path, scene.instance_tokens, "instance_tokens", unique=True)
    n_inst = len(scene.instance_tokens)
    _check_strings(path, scene.instance_categories, "instance_categories", n_inst)
    _check_strings(path, scene.ann_tokens, "ann_tokens", unique=True)
    a = len(scene.ann_tokens)
    sample = _check_array(path, scene.ann_sample, "ann_sample", np.int32, (a,))
    _check_range(path, sample, "ann_sample", 0, s)
    if a > 1 and (np.diff(sample) < 0).any():
        raise _bad(path, "ann_sample", "must be sorted (annotations grouped by sample)")
    _check_range(path, _check_array(path, scene.ann_instance, "ann_instance", np.int32, (a,)),
                 "ann_instance", 0, n_inst)
    _check_array(path, scene.ann_translation, "ann_translation", np.float64, (a, 3), finite=True)
    _check_array(path, scene.ann_size, "ann_size", np.float64, (a, 3), finite=True)
    _check_array(path, scene.ann_rotation, "ann_rotation", np.float64, (a, 4), finite=True)
    with np.errstate(all="ignore"):  # the logged yaw must exist (huge quaternions overflow)
        for name in ("ego_rotation", "ann_rotation"):
            if not np.isfinite(quaternion_yaw(getattr(scene, name))).all():
                raise _bad(path, name, "holds quaternions too large to give a finite yaw")
    for name in ("ann_prev", "ann_next"):
        _check_range(path, _check_array(path, getattr(scene, name), name, np.int32, (a,)), name, -1, a)
    _check_strings(path, scene.ann_visibility, "ann_visibility", a)
    attrs = scene.ann_attributes
    if not isinstance(attrs, tuple) or len(attrs) != a or any(
            not isinstance(t, tuple) or any(type(x) is not str for x in t) for t in attrs):
        raise _bad(path, "ann_attributes", f"must be a tuple of {a} tuples of str")
    _check_array(path, scene.ann_num_lidar_pts, "ann_num_lidar_pts", np.int32, (a,))
    _check_array(path, scene.ann_num_radar_pts, "ann_num_radar_pts", np.int32, (a,))
    _check_strings(path, scene.prediction_tokens, "prediction_tokens")
    _check_strings(path, scene.splits, "splits")
    prov = scene.provenance
    if not isinstance(prov, dict) or any(type(k) is not str or type(v) is not str for k, v in prov.items()):
        raise _bad(path, "provenance", "must be a dict of str to str")
    _check_map(path, scene.map)


def _encode_png(mask: np.ndarray) -> bytes:
    """A {0, 1} mask as a 1-bit grayscale PNG (lossless; cv2 thresholds non-zero to 1)."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(mask), [cv2.IMWRITE_PNG_BILEVEL, 1])
    if not ok:  # pragma: no cover - cv2 fails only on unsupported arrays, which were refused
        raise CattrajError("cv2 could not encode a map mask as PNG")
    return buf.tobytes()


class _AnnotationColumns:
    """The annotation columns of a Scene as Python lists, converted once per write."""

    def __init__(self, scene: Scene) -> None:
        tok, inst, cat = scene.ann_tokens, scene.instance_tokens, scene.instance_categories
        ai = scene.ann_instance.tolist()
        self.tokens = tok
        self.instance = [inst[k] for k in ai]
        self.category = [cat[k] for k in ai]
        self.prev = [tok[k] if k >= 0 else "" for k in scene.ann_prev.tolist()]
        self.next = [tok[k] if k >= 0 else "" for k in scene.ann_next.tolist()]
        self.translation = scene.ann_translation.tolist()
        self.size = scene.ann_size.tolist()
        self.rotation = scene.ann_rotation.tolist()
        self.yaw = quaternion_yaw(scene.ann_rotation).tolist()
        self.visibility = scene.ann_visibility
        self.attributes = scene.ann_attributes
        self.lidar = scene.ann_num_lidar_pts.tolist()
        self.radar = scene.ann_num_radar_pts.tolist()

    def records(self, lo: int, hi: int) -> list[dict[str, Any]]:
        """The ``/nusc/annotations`` records of annotations ``lo:hi``."""
        return [{
            "token": self.tokens[i], "instance_token": self.instance[i], "category": self.category[i],
            "translation": self.translation[i], "size": self.size[i], "rotation": self.rotation[i],
            "yaw": self.yaw[i], "prev": self.prev[i], "next": self.next[i],
            "visibility": self.visibility[i], "attributes": list(self.attributes[i]),
            "num_lidar_pts": self.lidar[i], "num_radar_pts": self.radar[i],
        } for i in range(lo, hi)]


def encode_scene(scene: Scene, chunk_size: int = CHUNK_SIZE) -> bytes:
    """The bytes of the log of ``scene`` (assumed checked). Deterministic: no clock is read."""
    ts_us = scene.timestamps_us.tolist()
    t0 = ts_us[0] * 1000
    m = scene.map
    buf = io.BytesIO()
    w = new_writer(buf, chunk_size)
    w.start(profile="", library=LIBRARY)
    w.add_metadata(META_SCENE, {
        "format_version": LOG_FORMAT_VERSION, "writer": f"cattraj {cattraj.__version__}",
        "name": scene.name, "token": scene.token, "location": scene.location,
        "version": scene.version, "description": scene.description,
        "num_samples": str(scene.num_samples), "num_instances": str(len(scene.instance_tokens)),
        "num_annotations": str(scene.num_annotations), "num_lanes": str(len(m.lanes)),
        "start_time_us": str(ts_us[0]), "end_time_us": str(ts_us[-1]),
    })
    w.add_metadata(META_SPLITS, {"splits": js.dumps(list(scene.splits)).decode()})
    w.add_metadata(META_PREDICTION, {"tokens": js.dumps(list(scene.prediction_tokens)).decode()})
    w.add_metadata(META_PROVENANCE, dict(scene.provenance))

    layers = list(m.masks)
    shape = list(m.shape) if layers else None
    w.add_attachment(t0, t0, ATT_MAP_META, "application/json", js.dumps({
        "resolution": m.resolution, "origin_px": list(m.origin_px),
        "canvas_edge": list(m.canvas_edge), "shape": shape, "layers": layers}))
    for name in layers:
        w.add_attachment(t0, t0, _MASK_ATT.format(name), "image/png", _encode_png(m.masks[name]))
    w.add_attachment(t0, t0, ATT_LANES, "application/json", js.dumps({"lanes": [
        {"token": ln.token, "kind": ln.kind, "poses": ln.poses.tolist()} for ln in m.lanes]}))
    w.add_attachment(t0, t0, ATT_INSTANCES, "application/json", js.dumps({"instances": [
        {"token": t, "category": c} for t, c in zip(scene.instance_tokens, scene.instance_categories)]}))

    channels: dict[str, int] = {}
    for topic, (name, schema) in JSON_TOPICS.items():
        sid = w.register_schema(name, "jsonschema", js.schema_bytes(schema))
        channels[topic] = w.register_channel(topic, "json", sid)
    proto_ids: dict[type, int] = {}
    for topic, cls in fv.VIEWER_TOPICS.items():
        if cls not in proto_ids:
            proto_ids[cls] = w.register_schema(cls.DESCRIPTOR.full_name, "protobuf",
                                               fv.file_descriptor_set(cls))
        channels[topic] = w.register_channel(topic, "protobuf", proto_ids[cls])
    seq = {topic: 0 for topic in channels}

    def put(topic: str, t_ns: int, data: bytes) -> None:
        w.add_message(channels[topic], log_time=t_ns, data=data, publish_time=t_ns, sequence=seq[topic])
        seq[topic] += 1

    grid = fv.map_grid(ts_us[0], m)
    if grid is not None:
        put(TOPIC_MAP, t0, grid)
    put(TOPIC_LANES, t0, fv.lanes_update(ts_us[0], m.lanes))

    ego_tr, ego_rot = scene.ego_translation, scene.ego_rotation
    ego_yaw = quaternion_yaw(ego_rot).tolist()
    cols = _AnnotationColumns(scene)
    bounds = np.searchsorted(scene.ann_sample, np.arange(scene.num_samples + 1), side="left").tolist()
    for i, token in enumerate(scene.sample_tokens):
        t_ns = ts_us[i] * 1000
        lo, hi = bounds[i], bounds[i + 1]
        records = cols.records(lo, hi)
        put(TOPIC_SAMPLE, t_ns, js.dumps({"token": token, "index": i, "timestamp_us": ts_us[i],
                                          "scene_token": scene.token}))
        put(TOPIC_EGO, t_ns, js.dumps({"sample_token": token, "translation": ego_tr[i].tolist(),
                                       "rotation": ego_rot[i].tolist(), "yaw": ego_yaw[i]}))
        put(TOPIC_ANNOTATIONS, t_ns, js.dumps({"sample_token": token, "annotations": records}))
        put(TOPIC_TF, t_ns, fv.frame_transform(ts_us[i], ego_tr[i], ego_rot[i]))
        put(TOPIC_MARKERS, t_ns, fv.annotation_update(
            ts_us[i], cols.tokens[lo:hi], cols.instance[lo:hi], cols.category[lo:hi],
            cols.translation[lo:hi], cols.size[lo:hi], cols.rotation[lo:hi]))
    w.finish()
    return buf.getvalue()


def write_scene(scene: Scene, path: Path, *, chunk_size: int = CHUNK_SIZE) -> None:
    """Write ``scene`` as one MCAP log at ``path``, atomically and deterministically.

    The same Scene always gives byte-identical files (no clock is read). The file appears at
    ``path`` only once complete (temporary name in the same folder, fsync, rename); on any failure
    nothing is left behind and an existing file at ``path`` is untouched.

    Args:
        scene: a Scene meeting its documented contract exactly (dtypes, shapes, tuple types,
            finite floats, masks in {0, 1}); anything else raises :class:`CattrajError`.
        path: the ``.mcap`` file to (re)place; its folder must exist.
        chunk_size: chunk threshold in bytes (default 1 MiB). Smaller values only serve tests.
    """
    path = Path(path)
    _check_scene(scene, path)
    try:
        data = encode_scene(scene, chunk_size)
    except ValueError as ex:  # json refusing a value the checks let through
        raise CattrajError(f"cannot write {path}: {ex}") from None
    try:
        write_atomic(path, data)
    except OSError as ex:
        raise CattrajError(f"cannot write {path}: {ex.strerror or ex}") from None


# ==============================================================================================
# Reading: header (metadata + attachments)


def _meta_ints(meta: dict[str, str], keys: tuple[str, ...], where: str) -> dict[str, int]:
    out = {}
    for k in keys:
        v = meta.get(k)
        if v is None or not re.fullmatch(r"-?[0-9]+", v):
            raise CattrajError(f"{where}: key '{k}' is {'missing' if v is None else repr(v) + ', not an integer'}")
        out[k] = int(v)
    return out


def _check_version(meta: dict[str, str], path: Path) -> str:
    version = meta.get("format_version")
    if version is None:
        raise CattrajError(f"{path}: metadata '{META_SCENE}' has no 'format_version'")
    if version not in SUPPORTED_VERSIONS:
        raise CattrajError(f"{path}: log format version {version!r} is not supported; this reader "
                           f"knows {', '.join(SUPPORTED_VERSIONS)} (written by "
                           f"{meta.get('writer', 'an unknown writer')}; upgrade cattraj or "
                           "re-convert the scene)")
    return version


def _json_meta(metas: dict[str, dict[str, str]], name: str, key: str, path: Path) -> tuple[str, ...]:
    rec = metas.get(name)
    if rec is None:
        raise CattrajError(f"{path}: metadata record '{name}' is missing")
    if key not in rec:
        raise CattrajError(f"{path}: metadata '{name}' has no key '{key}'")
    return js.str_list(js.loads(rec[key], f"{path}: metadata '{name}'"), key, f"{path}: metadata '{name}'")


def _decode_mask(data: bytes, shape: tuple[int, int], where: str) -> np.ndarray:
    # 1-bit grayscale PNGs decode to exactly {0, 255}; check the IHDR before trusting that.
    if len(data) < 26 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        raise CattrajError(f"{where}: not a PNG file")
    w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if (h, w) != shape or data[24] != 1 or data[25] != 0:
        raise CattrajError(f"{where}: expected a 1-bit grayscale PNG of {shape[1]}x{shape[0]}, got "
                           f"{w}x{h} with bit depth {data[24]} and colour type {data[25]}")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.shape != shape or img.dtype != np.uint8:
        raise CattrajError(f"{where}: the PNG does not decode")
    return img >> 7


def _decode_map(atts: dict[str, bytes], n_lanes: int, path: Path) -> MapLayers:
    def att(name: str) -> bytes:
        if name not in atts:
            raise CattrajError(f"{path}: attachment '{name}' is missing")
        return atts[name]

    where = f"{path}: attachment '{ATT_MAP_META}'"
    meta = js.as_object(js.loads(att(ATT_MAP_META), where), where)
    res = js.req_num(meta, "resolution", where)
    origin = js.num_array(js.req(meta, "origin_px", where), (2,), "origin_px", where)
    edge = js.num_array(js.req(meta, "canvas_edge", where), (2,), "canvas_edge", where)
    if not all(float(v).is_integer() for v in origin):
        raise CattrajError(f"{where}: field 'origin_px' must hold integers")
    layers = js.str_list(js.req(meta, "layers", where), "layers", where)
    raw_shape = js.req(meta, "shape", where)
    masks: dict[str, np.ndarray] = {}
    if layers:
        shp = js.num_array(raw_shape, (2,), "shape", where)
        shape = (int(shp[0]), int(shp[1]))
        for name in layers:
            masks[name] = _decode_mask(att(_MASK_ATT.format(name)), shape,
                                       f"{path}: attachment '{_MASK_ATT.format(name)}'")
    where = f"{path}: attachment '{ATT_LANES}'"
    lanes_json = js.object_list(js.req(js.as_object(js.loads(att(ATT_LANES), where), where), "lanes", where),
                                "lanes", where)
    if len(lanes_json) != n_lanes:
        raise CattrajError(f"{where}: holds {len(lanes_json)} lanes, metadata says {n_lanes}")
    lanes = []
    for i, ln in enumerate(lanes_json):
        w = f"{where}, lane {i}"
        kind = js.req_str(ln, "kind", w)
        if kind not in _LANE_KINDS:
            raise CattrajError(f"{w}: field 'kind' is {kind!r}, expected one of {_LANE_KINDS}")
        lanes.append(Lane(token=js.req_str(ln, "token", w), kind=kind,
                          poses=js.num_array(js.req(ln, "poses", w), (-1, 3), "poses", w)))
    return MapLayers(resolution=res, origin_px=(int(origin[0]), int(origin[1])), masks=masks,
                     lanes=tuple(lanes), canvas_edge=(float(edge[0]), float(edge[1])))


def _parse_header(metas: dict[str, dict[str, str]], atts: dict[str, bytes], path: Path) -> LogHeader:
    scene_meta = metas.get(META_SCENE)
    if scene_meta is None:
        raise CattrajError(f"{path}: not a cattraj log: no '{META_SCENE}' metadata record")
    version = _check_version(scene_meta, path)
    where = f"{path}: metadata '{META_SCENE}'"
    strs = {}
    for k in ("writer", "name", "token", "location", "version", "description"):
        if k not in scene_meta:
            raise CattrajError(f"{where}: key '{k}' is missing")
        strs[k] = scene_meta[k]
    ints = _meta_ints(scene_meta, ("num_samples", "num_instances", "num_annotations", "num_lanes",
                                   "start_time_us", "end_time_us"), where)
    where = f"{path}: attachment '{ATT_INSTANCES}'"
    if ATT_INSTANCES not in atts:
        raise CattrajError(f"{path}: attachment '{ATT_INSTANCES}' is missing")
    inst = js.object_list(js.req(js.as_object(js.loads(atts[ATT_INSTANCES], where), where),
                                 "instances", where), "instances", where)
    inst_tokens = js.str_column(js.column(inst, "token", where), "token", where)
    inst_cats = js.str_column(js.column(inst, "category", where), "category", where)
    if len(inst_tokens) != ints["num_instances"] or len(set(inst_tokens)) != len(inst_tokens):
        raise CattrajError(f"{where}: holds {len(inst_tokens)} instances ({len(set(inst_tokens))} "
                           f"distinct), metadata says {ints['num_instances']}")
    if META_PROVENANCE not in metas:
        raise CattrajError(f"{path}: metadata record '{META_PROVENANCE}' is missing")
    return LogHeader(
        path=path, format_version=version, writer=strs["writer"], name=strs["name"],
        token=strs["token"], location=strs["location"], version=strs["version"],
        description=strs["description"], num_samples=ints["num_samples"],
        num_annotations=ints["num_annotations"], start_time_us=ints["start_time_us"],
        end_time_us=ints["end_time_us"], instance_tokens=inst_tokens, instance_categories=inst_cats,
        splits=_json_meta(metas, META_SPLITS, "splits", path),
        prediction_tokens=_json_meta(metas, META_PREDICTION, "tokens", path),
        provenance=dict(metas[META_PROVENANCE]), map=_decode_map(atts, ints["num_lanes"], path))


def _add_meta(metas: dict[str, dict[str, str]], rec: Metadata, path: Path) -> None:
    if rec.name in metas:
        raise CattrajError(f"{path}: metadata record '{rec.name}' appears twice")
    metas[rec.name] = rec.metadata


def _verified_header(data: bytes, path: Path) -> tuple[LogHeader, Any]:
    """Verify a complete log's bytes; return its header and MCAP summary."""
    check_complete(data, path)
    summary, reader = read_summary(data, path)
    metas: dict[str, dict[str, str]] = {}
    atts: dict[str, bytes] = {}
    try:
        for rec in reader.iter_metadata():
            _add_meta(metas, rec, path)
        if META_SCENE in metas:  # the version decides how the rest is read: check it first
            _check_version(metas[META_SCENE], path)
        for att in reader.iter_attachments():
            if att.name in atts:
                raise CattrajError(f"{path}: attachment '{att.name}' appears twice")
            atts[att.name] = att.data
    except _PARSE_ERRORS as ex:
        raise CattrajError(f"{path}: corrupt MCAP metadata or attachment ({type(ex).__name__}: {ex})") from None
    return _parse_header(metas, atts, path), summary


def read_header(path: Path) -> LogHeader:
    """The header of a complete log: metadata records and attachments, no message is decoded.

    The whole file is read once to verify its CRCs (a few ms); chunks are not decompressed.
    Raises :class:`CattrajError` for a missing, truncated, corrupt, foreign or unknown-version file.
    """
    path = Path(path)
    return _verified_header(read_bytes(path), path)[0]


# ==============================================================================================
# Reading: samples


def _check_channel(ch: Channel, schemas: dict[int, Schema], path: Path) -> str | None:
    """The topic of a known channel after checking its schema; None for a topic we do not know."""
    topic = ch.topic
    if topic in JSON_TOPICS:
        want_name, want_schema = JSON_TOPICS[topic]
        want_enc, msg_enc = "jsonschema", "json"
    elif topic in fv.VIEWER_TOPICS:
        want_name, want_schema = fv.VIEWER_TOPICS[topic].DESCRIPTOR.full_name, None
        want_enc, msg_enc = "protobuf", "protobuf"
    else:
        return None
    schema = schemas.get(ch.schema_id)
    got = "no schema" if schema is None else f"schema '{schema.name}' ({schema.encoding})"
    if schema is None or schema.name != want_name or schema.encoding != want_enc or \
            ch.message_encoding != msg_enc:
        raise CattrajError(f"{path}: channel '{topic}' has {got} and message encoding "
                           f"'{ch.message_encoding}'; expected schema '{want_name}' ({want_enc}) "
                           f"with '{msg_enc}' messages")
    if want_schema is not None and js.loads(schema.data, f"{path}: schema '{schema.name}'") != want_schema:
        raise CattrajError(f"{path}: channel '{topic}' has a '{want_name}' schema whose content "
                           f"differs from format version {LOG_FORMAT_VERSION}'s")
    return topic


def _decode_sample(parts: dict[str, bytes], index: int, log_time: int, scene_token: str,
                   path: Path) -> SampleRecord:
    w = f"{path}: {TOPIC_SAMPLE} message of sample {index}"
    s = js.as_object(js.loads(parts[TOPIC_SAMPLE], w), w)
    token = js.req_str(s, "token", w)
    if js.req_int(s, "index", w, lo=0) != index:
        raise CattrajError(f"{w}: field 'index' is {s['index']}, expected {index} (samples missing?)")
    ts = js.req_int(s, "timestamp_us", w, lo=0)
    if ts * 1000 != log_time:
        raise CattrajError(f"{w}: timestamp_us {ts} does not match the message log_time {log_time} ns")
    if js.req_str(s, "scene_token", w) != scene_token:
        raise CattrajError(f"{w}: field 'scene_token' is {s['scene_token']!r}, the log's scene is "
                           f"{scene_token!r}")
    w = f"{path}: {TOPIC_EGO} message of sample {index}"
    e = js.as_object(js.loads(parts[TOPIC_EGO], w), w)
    if js.req_str(e, "sample_token", w) != token:
        raise CattrajError(f"{w}: field 'sample_token' does not match the sample's token {token!r}")
    ego_t = js.num_array(js.req(e, "translation", w), (3,), "translation", w)
    ego_r = js.num_array(js.req(e, "rotation", w), (4,), "rotation", w)
    js.req_num(e, "yaw", w)
    w = f"{path}: {TOPIC_ANNOTATIONS} message of sample {index}"
    a = js.as_object(js.loads(parts[TOPIC_ANNOTATIONS], w), w)
    if js.req_str(a, "sample_token", w) != token:
        raise CattrajError(f"{w}: field 'sample_token' does not match the sample's token {token!r}")
    recs = js.object_list(js.req(a, "annotations", w), "annotations", w)
    col = {k: js.column(recs, k, w) for k in js.ANNOTATION_FIELDS}
    js.num_array(col["yaw"], (-1,), "yaw", w)
    attributes = []
    for i, v in enumerate(col["attributes"]):
        attributes.append(js.str_list(v, "attributes", f"{w}, record {i}"))
    return SampleRecord(
        index=index, token=token, timestamp_us=ts, ego_translation=ego_t, ego_rotation=ego_r,
        ann_tokens=js.str_column(col["token"], "token", w),
        ann_instance_tokens=js.str_column(col["instance_token"], "instance_token", w),
        ann_categories=js.str_column(col["category"], "category", w),
        ann_translation=js.num_array(col["translation"], (-1, 3), "translation", w),
        ann_size=js.num_array(col["size"], (-1, 3), "size", w),
        ann_rotation=js.num_array(col["rotation"], (-1, 4), "rotation", w),
        ann_prev_tokens=js.str_column(col["prev"], "prev", w),
        ann_next_tokens=js.str_column(col["next"], "next", w),
        ann_visibility=js.str_column(col["visibility"], "visibility", w),
        ann_attributes=tuple(attributes),
        ann_num_lidar_pts=js.int_array(col["num_lidar_pts"], "num_lidar_pts", w),
        ann_num_radar_pts=js.int_array(col["num_radar_pts"], "num_radar_pts", w))


def _walk_samples(data: bytes, path: Path, scene_token: str | None) -> Iterator[SampleRecord]:
    """Stream the samples of ``data`` in file order (= log-time order, which is checked).

    ``scene_token`` None means the header was not read (a file cut short): the ``cattraj.scene``
    metadata record must then come before the first message, and its version is checked there.
    """
    schemas: dict[int, Schema] = {}
    topics: dict[int, str | None] = {}
    metas: dict[str, dict[str, str]] = {}
    pending: dict[str, bytes] = {}
    group_time, last_time, index = -1, -1, 0
    records = iter_records(data, path)
    while True:
        try:
            rec = next(records)
        except StopIteration:
            break
        except CattrajError as ex:
            raise CattrajError(f"{ex.message}; {index} complete samples precede it") from None
        if isinstance(rec, Metadata) and scene_token is None:
            _add_meta(metas, rec, path)
            if rec.name == META_SCENE:
                _check_version(rec.metadata, path)
                scene_token = rec.metadata.get("token")
                if scene_token is None:
                    raise CattrajError(f"{path}: metadata '{META_SCENE}' has no 'token'")
        elif isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            topics[rec.id] = _check_channel(rec, schemas, path)
        elif isinstance(rec, Message):
            if scene_token is None:
                raise CattrajError(f"{path}: not a cattraj log: a message comes before any "
                                   f"'{META_SCENE}' metadata record")
            if rec.channel_id not in topics:
                raise CattrajError(f"{path}: message on channel id {rec.channel_id}, which has no "
                                   "channel record")
            if rec.log_time < last_time:
                raise CattrajError(f"{path}: messages are not in log-time order ({rec.log_time} ns "
                                   f"after {last_time} ns)")
            last_time = rec.log_time
            topic = topics[rec.channel_id]
            if topic not in _MODEL_TOPICS:
                continue
            if pending and rec.log_time != group_time:
                missing = sorted(set(_MODEL_TOPICS) - set(pending))
                raise CattrajError(f"{path}: sample {index} at {group_time} ns lacks {missing} messages")
            group_time = rec.log_time
            if topic in pending:
                raise CattrajError(f"{path}: two '{topic}' messages at {group_time} ns")
            pending[topic] = rec.data
            if len(pending) == len(_MODEL_TOPICS):
                yield _decode_sample(pending, index, group_time, scene_token, path)
                pending = {}
                index += 1
    if pending:
        missing = sorted(set(_MODEL_TOPICS) - set(pending))
        raise CattrajError(f"{path}: sample {index} at {group_time} ns lacks {missing} messages")


def _is_finished(data: bytes) -> bool:
    """True when ``data`` ends like a finished MCAP (footer + magic); says nothing of integrity."""
    return len(data) >= 8 + 29 + 8 and data[-8:] == MAGIC and data[-8 - 29] == 0x02


def iter_samples(path: Path) -> Iterator[SampleRecord]:
    """Stream a log's samples in log-time order, one :class:`SampleRecord` per sample.

    A finished file is verified first (CRCs, summary, format version, channel schemas) and must
    hold exactly the number of samples its metadata states. A file cut short (no footer) streams
    the samples that lie intact before the cut and then raises :class:`CattrajError`, so that a
    consumer never mistakes a truncated log for a short one. Any other problem raises
    :class:`CattrajError` as well, naming the file and what is wrong.
    """
    path = Path(path)
    data = read_bytes(path)
    check_magic(data, path)
    if not _is_finished(data):
        yield from _walk_samples(data, path, None)
        raise CattrajError(f"{path}: truncated MCAP: the file ends without its footer")
    header, _ = _verified_header(data, path)
    n = 0
    for rec in _walk_samples(data, path, header.token):
        n += 1
        yield rec
    if n != header.num_samples:
        raise CattrajError(f"{path}: holds {n} samples, but its metadata says {header.num_samples} "
                           "(incomplete log)")


def read_scene(path: Path) -> Scene:
    """The exact :class:`Scene` a log was written from (every field, dtype and bit).

    Refuses, with a :class:`CattrajError` naming the file and the problem: a missing file, a file
    that is not MCAP, a truncated or corrupt one (any byte changed), one without a summary, an
    unknown format version, a known topic with a foreign schema, missing or mistyped fields,
    counts that disagree with the metadata, and tokens that do not resolve.
    """
    path = Path(path)
    data = read_bytes(path)
    header, summary = _verified_header(data, path)
    samples = list(_walk_samples(data, path, header.token))
    if len(samples) != header.num_samples:
        raise CattrajError(f"{path}: holds {len(samples)} samples, but its metadata says "
                           f"{header.num_samples} (incomplete log)")
    stats = summary.statistics
    if stats is not None:
        counts: dict[str, int] = {}
        for cid, ch in summary.channels.items():
            counts[ch.topic] = counts.get(ch.topic, 0) + stats.channel_message_counts.get(cid, 0)
        for topic in _MODEL_TOPICS:
            if counts.get(topic, 0) != len(samples):
                raise CattrajError(f"{path}: the summary counts {counts.get(topic, 0)} '{topic}' "
                                   f"messages, the log holds {len(samples)} samples")
    return _assemble(header, samples, path)


def _assemble(header: LogHeader, samples: list[SampleRecord], path: Path) -> Scene:
    """Build the Scene from its header and samples, resolving instance and prev/next tokens."""
    s = len(samples)
    if s == 0:
        raise CattrajError(f"{path}: the log holds no sample")
    counts = [r.num_annotations for r in samples]
    a = sum(counts)
    if a != header.num_annotations:
        raise CattrajError(f"{path}: holds {a} annotations, its metadata says {header.num_annotations}")
    tokens = tuple(t for r in samples for t in r.ann_tokens)
    ann_index = {t: i for i, t in enumerate(tokens)}
    if len(ann_index) != a:
        raise CattrajError(f"{path}: an annotation token appears twice")
    inst_index = {t: i for i, t in enumerate(header.instance_tokens)}
    ann_instance = np.empty(a, np.int32)
    prev = np.empty(a, np.int32)
    nxt = np.empty(a, np.int32)
    i = 0
    for r in samples:
        for j in range(r.num_annotations):
            it = r.ann_instance_tokens[j]
            k = inst_index.get(it)
            if k is None:
                raise CattrajError(f"{path}: annotation {r.ann_tokens[j]!r} of sample {r.index} names "
                                   f"instance {it!r}, which is not in '{ATT_INSTANCES}'")
            if header.instance_categories[k] != r.ann_categories[j]:
                raise CattrajError(f"{path}: annotation {r.ann_tokens[j]!r} has category "
                                   f"{r.ann_categories[j]!r}, its instance {header.instance_categories[k]!r}")
            ann_instance[i] = k
            for arr, link, name in ((prev, r.ann_prev_tokens[j], "prev"), (nxt, r.ann_next_tokens[j], "next")):
                if link == "":
                    arr[i] = -1
                elif link in ann_index:
                    arr[i] = ann_index[link]
                else:
                    raise CattrajError(f"{path}: annotation {r.ann_tokens[j]!r}: '{name}' token {link!r} "
                                       "is not an annotation of this scene")
            i += 1

    def cat(name: str, tail: tuple[int, ...], dtype: type) -> np.ndarray:
        parts = [getattr(r, name) for r in samples]
        return np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros((0,) + tail, dtype)

    return Scene(
        name=header.name, token=header.token, location=header.location, version=header.version,
        sample_tokens=tuple(r.token for r in samples),
        timestamps_us=np.array([r.timestamp_us for r in samples], np.int64),
        ego_translation=np.stack([r.ego_translation for r in samples]),
        ego_rotation=np.stack([r.ego_rotation for r in samples]),
        instance_tokens=header.instance_tokens, instance_categories=header.instance_categories,
        ann_tokens=tokens, ann_sample=np.repeat(np.arange(s, dtype=np.int32), counts),
        ann_instance=ann_instance, ann_translation=cat("ann_translation", (3,), np.float64),
        ann_size=cat("ann_size", (3,), np.float64), ann_rotation=cat("ann_rotation", (4,), np.float64),
        ann_prev=prev, ann_next=nxt,
        ann_visibility=tuple(v for r in samples for v in r.ann_visibility),
        ann_attributes=tuple(v for r in samples for v in r.ann_attributes),
        ann_num_lidar_pts=cat("ann_num_lidar_pts", (), np.int32),
        ann_num_radar_pts=cat("ann_num_radar_pts", (), np.int32),
        prediction_tokens=header.prediction_tokens, splits=header.splits, map=header.map,
        description=header.description, provenance=dict(header.provenance))


# ==============================================================================================
# Comparison


def _same_array(a: Any, b: Any) -> bool:
    if not isinstance(a, np.ndarray) or not isinstance(b, np.ndarray):
        return False
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype.kind == "f":  # bit-exact: tells -0.0 from 0.0 and compares NaN payloads
        return bool(np.array_equal(a.view(np.uint8), b.view(np.uint8))) if a.size else True
    return bool(np.array_equal(a, b))


def scene_differences(a: Scene, b: Scene) -> list[str]:
    """The names of the fields where two Scenes differ (empty when identical).

    Arrays must match in dtype, shape and every bit; map masks and lanes are compared the same
    way, and dict/tuple fields by equality (dict order is ignored).
    """
    diffs = []
    for f in fields(Scene):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "map":
            for g in ("resolution", "origin_px", "canvas_edge"):
                if getattr(x, g) != getattr(y, g):
                    diffs.append(f"map.{g}")
            if list(x.masks) != list(y.masks):
                diffs.append("map.masks (layer names)")
            else:
                diffs += [f"map.masks[{k!r}]" for k in x.masks if not _same_array(x.masks[k], y.masks[k])]
            if len(x.lanes) != len(y.lanes):
                diffs.append("map.lanes (count)")
            else:
                for i, (p, q) in enumerate(zip(x.lanes, y.lanes)):
                    if p.token != q.token or p.kind != q.kind or not _same_array(p.poses, q.poses):
                        diffs.append(f"map.lanes[{i}]")
        elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not _same_array(x, y):
                diffs.append(f.name)
        elif type(x) is not type(y) or x != y:
            diffs.append(f.name)
    return diffs
