"""The Rerun sink: a :class:`viz.recorder.RerunRecorder` behind the :class:`replay.sinks.base.Sink` protocol.

This is the only replay module that imports rerun (through ``viz.recorder``).
"""

from __future__ import annotations

from cattraj.logformat import LogHeader
from cattraj.metrics.aggregate import SampleMetrics
from replay.sinks.base import RunInfo
from replay.timing import ReplaySummary
from viz.recorder import RerunOptions, RerunRecorder
from viz.records import SampleFrame


def describe(run: RunInfo, header: LogHeader) -> str:
    """The recording's Markdown description (deterministic: no wall-clock values)."""
    lines = [
        f"# {header.name} — {run.model_name}",
        "",
        f"* location: {header.location}; dataset {header.version}; splits: {', '.join(header.splits) or 'none'}",
        f"* samples: {header.num_samples}; log format {header.format_version}",
        f"* model: `{run.model_name}` on {run.device}; run `{run.run_name}`",
        f"* targets: `{run.target_mode}`" + (f" (split {run.split})" if run.split else ""),
        f"* replay rate: {run.rate:g}" + (" (as fast as possible)" if run.rate == 0 else "x recorded"),
        "",
        header.description,
    ]
    return "\n".join(lines)


class RerunSink:
    """Streams or saves the replay as a Rerun recording (see :mod:`viz.layout` for the entities)."""

    name = "rerun"

    def __init__(self, options: RerunOptions) -> None:
        options.validate()
        self.options = options
        self.recorder: RerunRecorder | None = None

    def open(self, run: RunInfo, header: LogHeader) -> None:
        self.recorder = RerunRecorder(self.options, scene_name=run.scene_name, model_name=run.model_name,
                                      run_name=run.run_name, target_tokens=list(run.target_instances))
        self.recorder.open()
        self.recorder.log_scene(header.map, describe(run, header), run.properties)

    def write(self, frame: SampleFrame, records: SampleMetrics | None) -> None:
        assert self.recorder is not None, "RerunSink.open() was not called"
        self.recorder.log_sample(frame)

    def close(self, summary: ReplaySummary | None, ok: bool) -> None:
        if self.recorder is not None:
            self.recorder.close(ok=ok)
            self.recorder = None
