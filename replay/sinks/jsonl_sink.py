"""The JSON-lines sink: one line per replayed sample with every target's prediction.

Line fields: ``sample_index``, ``sample_token``, ``timestamp_us``, ``lag_ms``, ``late``,
``timings_ms`` (stages before logging), ``running`` (running metrics) and ``targets``: per target
``instance``, ``sample``, ``class``, ``prediction`` (``(K, T, 2)`` **global frame**, as in a nuScenes
submission), ``probabilities`` (``K``), ``scored`` and ``metrics`` (when scored). Written to a
temporary name and renamed on a clean close.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import IO, Any

from cattraj.errors import CattrajError
from cattraj.logformat import LogHeader
from cattraj.metrics.aggregate import SampleMetrics
from replay.sinks.base import RunInfo
from replay.timing import ReplaySummary
from viz.records import SampleFrame


def frame_record(frame: SampleFrame) -> dict[str, Any]:
    """The JSON object of one sample (floats kept at full precision)."""
    return {
        "sample_index": frame.sample_index, "sample_token": frame.sample_token,
        "timestamp_us": frame.timestamp_us, "lag_ms": frame.lag_ms, "late": frame.late,
        "timings_ms": frame.timings_ms, "running": frame.running,
        "targets": [{
            "instance": t.instance_token, "sample": t.sample_token, "class": t.class_name,
            "prediction": t.trajectories.tolist(), "probabilities": t.probabilities.tolist(),
            "scored": t.scored, "metrics": t.metrics,
        } for t in frame.targets],
    }


class JsonlSink:
    """Writes :func:`frame_record` lines to ``path``."""

    name = "jsonl"

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        if not self.path.resolve().parent.is_dir():
            raise CattrajError(f"--jsonl {self.path}: folder {self.path.resolve().parent} does not exist")
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self._f: IO[str] | None = None

    def open(self, run: RunInfo, header: LogHeader) -> None:
        self._f = open(self._tmp, "w", encoding="utf-8")

    def write(self, frame: SampleFrame, records: SampleMetrics | None) -> None:
        assert self._f is not None, "JsonlSink.open() was not called"
        self._f.write(json.dumps(frame_record(frame)) + "\n")

    def close(self, summary: ReplaySummary | None, ok: bool) -> None:
        if self._f is None:
            return
        self._f.close()
        self._f = None
        if ok:
            os.replace(self._tmp, self.path)
        else:
            self._tmp.unlink(missing_ok=True)
