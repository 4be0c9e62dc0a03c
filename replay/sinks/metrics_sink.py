"""The metrics sink: the per-target records and ``metrics.json`` that ``cattraj eval`` writes
(:meth:`cattraj.metrics.aggregate.MetricsReport.write`: ``metrics.json`` + ``samples.csv``), plus
``replay.json`` with the replay's own summary (throughput, latency per stage, lag)."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from cattraj.errors import CattrajError
from cattraj.logformat import LogHeader
from cattraj.metrics.aggregate import MetricsReport, SampleMetrics, aggregate
from replay.scoring import concat_metrics
from replay.sinks.base import RunInfo
from replay.timing import ReplaySummary
from viz.records import SampleFrame


class MetricsSink:
    """Collects the scored records; writes them into ``out_dir`` when the replay ends cleanly."""

    name = "metrics"

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = Path(out_dir)
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise CattrajError(f"--metrics-out {self.out_dir} exists and is not a folder")
        self._parts: list[SampleMetrics] = []
        self.report: MetricsReport | None = None

    def open(self, run: RunInfo, header: LogHeader) -> None:
        self._parts = []

    def write(self, frame: SampleFrame, records: SampleMetrics | None) -> None:
        if records is not None and len(records):
            self._parts.append(records)

    def records(self) -> SampleMetrics | None:
        """Every scored record so far, in replay order."""
        return concat_metrics(self._parts)

    def close(self, summary: ReplaySummary | None, ok: bool) -> None:
        if not ok:
            return
        recs = self.records()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        if recs is not None:
            self.report = aggregate(recs)
            self.report.write(self.out_dir)
        if summary is not None:
            fd, tmp = tempfile.mkstemp(prefix=".replay.json.", dir=self.out_dir)
            with os.fdopen(fd, "w") as f:
                json.dump(summary.to_dict(), f, indent=2)
            os.replace(tmp, self.out_dir / "replay.json")
