"""The Rerun sink: :class:`viz.recorder.RerunRecorder` streams behind the :class:`replay.sinks.base.Sink` protocol.

This is the only replay module that imports rerun (through ``viz.recorder``).

A live viewer (``--connect`` or ``--rerun``) and the ``--save`` file are two separate recording
streams with the same recording id, so the network can never hold up or spoil the file: rerun's
gRPC client waits without end for a viewer that accepted the connection and then stopped reading
(``rr.disconnect`` never returns, nor does the process's exit-time flush), and keeps retrying one
that went away. The live stream is therefore closed with a deadline (:data:`LIVE_CLOSE_TIMEOUT_S`);
a viewer that does not take the whole recording by then is abandoned with one warning on stderr,
and the replay ends normally (exit code 0) with a complete ``--save`` file.
"""

from __future__ import annotations

import sys
import threading
from dataclasses import replace

from cattraj.logformat import LogHeader
from cattraj.metrics.aggregate import SampleMetrics
from replay.sinks.base import RunInfo
from replay.timing import ReplaySummary
from viz.recorder import RerunOptions, RerunRecorder
from viz.records import SampleFrame

#: Seconds a live viewer gets, when the replay ends, to take what is still queued for it.
LIVE_CLOSE_TIMEOUT_S = 5.0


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
    """Streams and/or saves the replay as a Rerun recording (see :mod:`viz.layout` for the entities)."""

    name = "rerun"

    def __init__(self, options: RerunOptions, live_close_timeout_s: float = LIVE_CLOSE_TIMEOUT_S) -> None:
        options.validate()
        self.options = options
        self.live_close_timeout_s = live_close_timeout_s
        self.file: RerunRecorder | None = None
        self.live: RerunRecorder | None = None
        #: Why the live viewer was abandoned at close (None: it took everything, or there was none).
        self.live_failure: str | None = None

    @property
    def _live_where(self) -> str:
        return self.options.connect or f"the spawned viewer ({self.options.bind}:{self.options.port})"

    def open(self, run: RunInfo, header: LogHeader) -> None:
        opts = self.options
        kinds = []
        if opts.save is not None:
            kinds.append(("file", replace(opts, spawn=False, connect=None)))
        if opts.spawn or opts.connect is not None:
            kinds.append(("live", replace(opts, save=None)))
        for kind, o in kinds:
            rec = RerunRecorder(o, scene_name=run.scene_name, model_name=run.model_name,
                                run_name=run.run_name, target_tokens=list(run.target_instances))
            rec.open()
            setattr(self, kind, rec)
            rec.log_scene(header.map, describe(run, header), run.properties)

    def write(self, frame: SampleFrame, records: SampleMetrics | None) -> None:
        assert self.file is not None or self.live is not None, "RerunSink.open() was not called"
        for rec in (self.file, self.live):
            if rec is not None:
                rec.log_sample(frame)

    def close(self, summary: ReplaySummary | None, ok: bool) -> None:
        live, self.live = self.live, None
        file, self.file = self.file, None
        try:
            if live is not None:
                self._close_live(live, ok)
        finally:
            if file is not None:
                file.close(ok=ok)

    def _close_live(self, live: RerunRecorder, ok: bool) -> None:
        """Close the live stream within the deadline, or abandon it with one warning."""
        timeout = self.live_close_timeout_s
        failure: list[str] = []
        try:
            live.rec.flush(timeout_sec=timeout)  # raises when the data could not all be sent in time
        except Exception as err:  # rerun raises a bare RuntimeError ("Flush timed out ...")
            failure.append(str(err) or type(err).__name__)

        def closer() -> None:
            try:
                live.close(ok=ok)
            except Exception as err:
                failure.append(str(err) or type(err).__name__)

        # rr.disconnect on a stalled connection never returns: close in a daemon thread and wait
        # at most the deadline (half of it when the flush has already failed).
        t = threading.Thread(target=closer, name="cattraj-rerun-live-close", daemon=True)
        t.start()
        t.join(timeout / 2 if failure else timeout)
        if t.is_alive():
            failure.append(f"the connection did not close within {timeout:g} s")
            # rerun's exit-time hook flushes every stream, this stalled one too, and would hang the
            # process at exit; every other stream of this replay is already closed.
            import rerun as rr

            rr.unregister_shutdown()
        if failure:
            self.live_failure = "; ".join(failure)
            saved = f"; --save {self.options.save} is complete" if self.options.save is not None and ok else ""
            print(f"warning: the viewer at {self._live_where} did not take the whole recording (it went "
                  f"away or stopped reading: {self.live_failure}); the replay finished without it{saved}",
                  file=sys.stderr)
