"""A rich progress bar per epoch on stderr: steps, running loss and throughput (samples/s)."""

from __future__ import annotations

import sys
from typing import Any


class EpochBar:
    """One bar per epoch, or nothing (disabled; ``enabled=None`` means "when stderr is a terminal").

    ``quiet`` also silences the per-epoch summary lines of :meth:`message`.
    """

    def __init__(self, enabled: bool | None, quiet: bool = False) -> None:
        self.enabled = sys.stderr.isatty() if enabled is None else bool(enabled)
        self.quiet = quiet
        self._progress: Any = None
        self._task: Any = None

    def __enter__(self) -> "EpochBar":
        if self.enabled:
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                       TimeRemainingColumn)

            self._progress = Progress(
                TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                TimeRemainingColumn(), TextColumn("loss {task.fields[loss]}  {task.fields[rate]} samples/s"),
                console=Console(stderr=True))
            self._progress.start()
        return self

    def start_epoch(self, epoch: int, epochs: int, total: int, done: int = 0) -> None:
        if self._progress is not None:
            self._task = self._progress.add_task(f"epoch {epoch}/{epochs}", total=total, completed=done,
                                                 loss="-", rate="-")

    def update(self, loss: float, samples_per_s: float) -> None:
        if self._progress is not None and self._task is not None:
            self._progress.update(self._task, advance=1, loss=f"{loss:.4f}", rate=f"{samples_per_s:.1f}")

    def message(self, text: str) -> None:
        """A line above the bars (or on stderr when the bars are off; nothing when quiet)."""
        if self.quiet:
            return
        if self._progress is not None:
            self._progress.console.print(text)
        else:
            print(text, file=sys.stderr)

    def __exit__(self, *exc: Any) -> None:
        if self._progress is not None:
            self._progress.stop()
