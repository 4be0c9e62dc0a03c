"""The metrics sink: exactly the files ``cattraj eval`` writes for the same log, model and targets
(:func:`cattraj.evaluation_output.write_outputs`: ``predictions.json``, ``metrics.json``,
``samples.csv``, records in eval's order), plus ``replay.json`` with the replay's own summary
(throughput, latency per stage, lag)."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from cattraj.errors import CattrajError
from cattraj.logformat import LogHeader
from cattraj.metrics.aggregate import MetricsReport, SampleMetrics, aggregate
from replay.scoring import concat_metrics
from replay.sinks.base import RunInfo
from replay.timing import ReplaySummary
from viz.records import SampleFrame


class MetricsSink:
    """Collects the scored records and predictions; writes them into ``out_dir`` on a clean close."""

    name = "metrics"

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = Path(out_dir)
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise CattrajError(f"--metrics-out {self.out_dir} exists and is not a folder")
        self._parts: list[SampleMetrics] = []
        self._preds: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
        self.run: RunInfo | None = None
        self.report: MetricsReport | None = None

    def open(self, run: RunInfo, header: LogHeader) -> None:
        self.run = run
        self._parts, self._preds = [], {}

    def write(self, frame: SampleFrame, records: SampleMetrics | None) -> None:
        if records is None or not len(records):
            return
        self._parts.append(records)
        for t in frame.targets:
            if t.metrics is not None:
                self._preds[(t.instance_token, t.sample_token)] = (t.trajectories, t.probabilities)

    def records(self) -> SampleMetrics | None:
        """Every scored record so far, in eval's order (replay order for keys eval does not list)."""
        recs = concat_metrics(self._parts)
        if recs is None or self.run is None or not self.run.scored_keys:
            return recs
        rank = {k: i for i, k in enumerate(self.run.scored_keys)}
        keys = list(zip(recs.instance_tokens, recs.sample_tokens))
        order = sorted(range(len(keys)), key=lambda i: (rank.get(keys[i], len(rank)), i))
        return recs.subset(np.array(order, dtype=np.int64))

    def close(self, summary: ReplaySummary | None, ok: bool) -> None:
        if not ok or self.run is None:
            return
        from cattraj.evaluation import EvalResult
        from cattraj.evaluation_output import write_outputs

        recs = self.records()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        if recs is not None:
            self.report = aggregate(recs)
            keys = list(zip(recs.instance_tokens, recs.sample_tokens))
            run = self.run
            result = EvalResult(
                model=run.model_spec or run.model_name, split=run.split if run.target_mode == "split" else None,
                targets=run.target_mode, format_version=run.format_version, report=self.report,
                trajectories=[self._preds[k][0] for k in keys], probabilities=[self._preds[k][1] for k in keys],
                num_logs=1, timings={} if summary is None else {"total": summary.wall_s})
            write_outputs(result, self.out_dir)
        if summary is not None:
            fd, tmp = tempfile.mkstemp(prefix=".replay.json.", dir=self.out_dir)
            with os.fdopen(fd, "w") as f:
                json.dump(summary.to_dict(), f, indent=2)
            os.chmod(tmp, 0o666 & ~_umask())
            os.replace(tmp, self.out_dir / "replay.json")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
