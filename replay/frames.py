"""Frame assembly: the scene *as logged so far*, grown one streamed sample at a time.

Every model input of the replay is built from :meth:`LogSoFar.scene`, a :class:`~cattraj.scene.Scene`
holding only the samples decoded so far: the annotations of samples ``<= t``, their ``prev`` links,
and ``next`` links cut to -1 where they point past ``t``. Nothing read later can reach an input.
Annotation ``i`` of that scene is annotation ``i`` of the full log (both are sorted by sample, in
table order), which :meth:`LogSoFar.append` checks against the full scene when it is given.
"""

from __future__ import annotations

import numpy as np

from cattraj.classes import class_id_of_category
from cattraj.errors import CattrajError
from cattraj.logformat import LogHeader, SampleRecord
from cattraj.scene import Scene
from cattraj.tracks import chain_window
from viz.records import AgentsFrame

#: Seconds of agent history drawn in the world view.
HISTORY_SECONDS: float = 2.0


class LogSoFar:
    """The samples of one log decoded so far, as a Scene (global frame, as logged)."""

    def __init__(self, header: LogHeader) -> None:
        self.header = header
        self._records: list[SampleRecord] = []
        self._ann_index: dict[str, int] = {}
        self._inst_index = {t: i for i, t in enumerate(header.instance_tokens)}
        self._prev: list[int] = []
        self._next_tokens: list[str] = []
        self._instance: list[int] = []
        self._tokens: list[str] = []
        self._visibility: list[str] = []
        self._attributes: list[tuple[str, ...]] = []
        self._scene: Scene | None = None

    @property
    def num_samples(self) -> int:
        return len(self._records)

    def append(self, rec: SampleRecord) -> None:
        """Add the next streamed sample (must be sample ``num_samples`` of the log)."""
        where = f"{self.header.path}: sample {rec.index}"
        if rec.index != len(self._records):
            raise CattrajError(f"{where} arrives out of order (expected sample {len(self._records)})")
        for j, tok in enumerate(rec.ann_tokens):
            inst = self._inst_index.get(rec.ann_instance_tokens[j])
            if inst is None:
                raise CattrajError(f"{where}: annotation {tok!r} names unknown instance "
                                   f"{rec.ann_instance_tokens[j]!r}")
            prev_tok = rec.ann_prev_tokens[j]
            prev = -1 if prev_tok == "" else self._ann_index.get(prev_tok)
            if prev is None:
                raise CattrajError(f"{where}: annotation {tok!r}: 'prev' {prev_tok!r} is not an earlier annotation")
            self._ann_index[tok] = len(self._prev)
            self._prev.append(prev)
            self._next_tokens.append(rec.ann_next_tokens[j])
            self._instance.append(inst)
        self._tokens.extend(rec.ann_tokens)
        self._visibility.extend(rec.ann_visibility)
        self._attributes.extend(rec.ann_attributes)
        self._records.append(rec)
        self._scene = None

    def scene(self) -> Scene:
        """The Scene of the samples so far (cached until the next :meth:`append`)."""
        if self._scene is not None:
            return self._scene
        recs, h = self._records, self.header
        if not recs:
            raise CattrajError(f"{h.path}: no sample decoded yet")
        counts = [r.num_annotations for r in recs]
        nxt = np.array([self._ann_index.get(t, -1) if t else -1 for t in self._next_tokens], np.int32)
        sample_tokens = tuple(r.token for r in recs)
        known = set(sample_tokens)
        pred = tuple(t for t in h.prediction_tokens if t.rpartition("_")[2] in known)

        def cat(name: str, tail: tuple[int, ...], dtype: type) -> np.ndarray:
            parts = [getattr(r, name) for r in recs]
            arr = np.concatenate(parts) if parts else np.zeros((0,) + tail)
            return arr.astype(dtype, copy=False).reshape((-1,) + tail)

        self._scene = Scene(
            name=h.name, token=h.token, location=h.location, version=h.version,
            sample_tokens=sample_tokens,
            timestamps_us=np.array([r.timestamp_us for r in recs], np.int64),
            ego_translation=np.stack([r.ego_translation for r in recs]).astype(np.float64),
            ego_rotation=np.stack([r.ego_rotation for r in recs]).astype(np.float64),
            instance_tokens=h.instance_tokens, instance_categories=h.instance_categories,
            ann_tokens=tuple(self._tokens),
            ann_sample=np.repeat(np.arange(len(recs), dtype=np.int32), counts),
            ann_instance=np.array(self._instance, np.int32),
            ann_translation=cat("ann_translation", (3,), np.float64),
            ann_size=cat("ann_size", (3,), np.float64),
            ann_rotation=cat("ann_rotation", (4,), np.float64),
            ann_prev=np.array(self._prev, np.int32), ann_next=nxt,
            ann_visibility=tuple(self._visibility),
            ann_attributes=tuple(self._attributes),
            ann_num_lidar_pts=cat("ann_num_lidar_pts", (), np.int32),
            ann_num_radar_pts=cat("ann_num_radar_pts", (), np.int32),
            prediction_tokens=pred, splits=h.splits, map=h.map, description=h.description,
            provenance=dict(h.provenance),
        )
        return self._scene


def check_prefix(past: Scene, full: Scene) -> None:
    """Raise unless ``past``'s annotations are the first annotations of ``full`` (same tokens)."""
    n = past.num_annotations
    if full.ann_tokens[:n] != past.ann_tokens or full.sample_tokens[:past.num_samples] != past.sample_tokens:
        raise CattrajError(f"scene {full.name}: the streamed samples differ from the log read whole")


def agents_frame(past: Scene, sample_index: int) -> AgentsFrame:
    """Every agent annotated at ``sample_index`` of the log so far, with its past 2 s (global frame)."""
    anns = past.annotations_of_sample(sample_index)
    if anns.size == 0:
        return AgentsFrame.empty()
    window = chain_window(past, HISTORY_SECONDS, "prev")[anns]  # (n, 4), most recent first
    xy = np.asarray(past.ann_translation, dtype=np.float64)
    histories = []
    for a, row in zip(anns.tolist(), window):
        back = row[row >= 0][::-1]
        histories.append(np.concatenate([xy[back, :2], xy[a:a + 1, :2]], axis=0))
    cats = past.instance_categories
    inst = np.asarray(past.ann_instance)[anns]
    size = np.asarray(past.ann_size, dtype=np.float64)[anns]  # w, l, h
    return AgentsFrame(
        instance_tokens=[past.instance_tokens[i] for i in inst.tolist()],
        class_ids=np.array([class_id_of_category(cats[i]) for i in inst.tolist()], np.int64),
        centers=xy[anns].copy(),
        sizes_lwh=size[:, [1, 0, 2]],
        yaws=past.ann_yaw[anns],
        histories=histories,
    )
