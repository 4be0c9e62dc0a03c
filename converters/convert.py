"""``cattraj convert nuscenes``: nuScenes scenes -> one self-contained MCAP log per scene.

The main process reads and validates the tables once (:mod:`converters.nuscenes_reader`) and hands
each worker one small per-scene payload; the worker rasterises the scene's map region
(:mod:`converters.map_expansion`, maps cached per worker), builds the :class:`~cattraj.scene.Scene`
and writes it with :func:`cattraj.logformat.write_scene`. A log is a function of its scene only, so
the bytes do not depend on ``--jobs`` or on the run.

No partial output: each run writes into a private hidden folder under ``out`` and renames finished
logs into place; the folder is removed when the run ends, and a later run removes folders left by
runs that were killed. An existing ``<scene>.mcap`` is kept unless ``overwrite``.
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
import sys
import time
import uuid
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import cattraj
from cattraj.errors import CattrajError
from cattraj.processes import pid_alive
from cattraj.scene import Scene
from converters.map_expansion import load_map, map_layers_for_region
from converters.nuscenes_reader import (PREDICTION_SCENES, ScenePayload, list_scene_names,
                                        read_scenes)
from converters.splits import split_scenes, splits_of_scene

CONVERTER = "cattraj.converters.convert"
_TMP_PREFIX = ".cattraj-convert-"


@dataclass(frozen=True)
class ConvertSummary:
    """What a conversion did. ``scenes`` converted now; ``skipped`` kept because they existed."""

    scenes: int
    skipped: int
    samples: int
    annotations: int
    bytes: int
    seconds: float
    outputs: tuple[Path, ...]  # every selected scene's log (converted or kept), scene-table order

    @property
    def scenes_per_second(self) -> float:
        return self.scenes / self.seconds if self.seconds > 0 else float("inf")


# --------------------------------------------------------------------------------------------
# One scene
# --------------------------------------------------------------------------------------------

def scene_from_payload(payload: ScenePayload) -> Scene:
    """Build the :class:`Scene` of one payload: adds the map region, splits and provenance."""
    pmap = load_map(payload.dataroot, payload.location)
    layers = map_layers_for_region(payload.dataroot, payload.location, payload.region_points_xy())
    pred_file = Path(payload.dataroot) / PREDICTION_SCENES
    provenance = {
        "converter": CONVERTER,
        "converter_version": cattraj.__version__,
        "dataset": "nuscenes",
        "dataset_version": payload.version,
        "source": (f"nuScenes {payload.version} tables; maps/expansion/{payload.location}.json "
                   f"(map version {pmap.version}); "
                   + (str(PREDICTION_SCENES) if pred_file.is_file() else "no prediction_scenes.json")),
        "map_version": str(pmap.version),
    }
    return Scene(
        name=payload.name, token=payload.token, location=payload.location, version=payload.version,
        sample_tokens=payload.sample_tokens, timestamps_us=payload.timestamps_us,
        ego_translation=payload.ego_translation, ego_rotation=payload.ego_rotation,
        instance_tokens=payload.instance_tokens, instance_categories=payload.instance_categories,
        ann_tokens=payload.ann_tokens, ann_sample=payload.ann_sample,
        ann_instance=payload.ann_instance, ann_translation=payload.ann_translation,
        ann_size=payload.ann_size, ann_rotation=payload.ann_rotation, ann_prev=payload.ann_prev,
        ann_next=payload.ann_next, ann_visibility=payload.ann_visibility,
        ann_attributes=payload.ann_attributes, ann_num_lidar_pts=payload.ann_num_lidar_pts,
        ann_num_radar_pts=payload.ann_num_radar_pts, prediction_tokens=payload.prediction_tokens,
        splits=tuple(splits_of_scene(payload.name)), map=layers,
        description=payload.description, provenance=provenance,
    )


def scene_from_nuscenes(dataroot: Path, version: str, scene_name: str) -> Scene:
    """Read one scene of a nuScenes dataroot into a :class:`Scene` (global frame, see its docs)."""
    (payload,) = read_scenes(Path(dataroot), version, [scene_name])
    return scene_from_payload(payload)


def _convert_one(payload: ScenePayload, tmp_dir: str, final: str) -> tuple[str, int, int, int]:
    """Worker: build and write one scene; returns (name, samples, annotations, bytes)."""
    from cattraj.logformat import write_scene

    scene = scene_from_payload(payload)
    tmp = Path(tmp_dir) / Path(final).name
    write_scene(scene, tmp)
    size = tmp.stat().st_size
    os.replace(tmp, final)
    return payload.name, scene.num_samples, scene.num_annotations, size


# --------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------

def select_scenes(dataroot: Path, version: str, split: str | None, scenes: list[str]) -> list[str]:
    """The scene names to convert, in scene-table order (``split`` and ``scenes`` are exclusive)."""
    if split and scenes:
        raise CattrajError("give either --split or --scene, not both")
    names = list_scene_names(Path(dataroot), version)
    if split:
        member = set(split_scenes(split))
        chosen = [n for n in names if n in member]
        if not chosen:
            raise CattrajError(f"no scene of split {split!r} is in {Path(dataroot) / version} "
                               f"({len(names)} scenes there)")
        return chosen
    if scenes:
        known = set(names)
        for n in scenes:
            if n not in known:
                shown = ", ".join(names[:20]) + (f", ... ({len(names)} in all)" if len(names) > 20 else "")
                raise CattrajError(f"unknown scene {n!r} in {Path(dataroot) / version} (scenes: {shown})")
        wanted = set(scenes)
        return [n for n in names if n in wanted]
    return names


def _sweep_stale(out: Path) -> None:
    """Remove the private folders of earlier runs that were killed before cleaning up."""
    for d in out.glob(_TMP_PREFIX + "*"):
        try:
            pid = int(d.name[len(_TMP_PREFIX):].split("-")[0])
        except ValueError:
            continue
        if d.is_dir() and not pid_alive(pid):
            shutil.rmtree(d, ignore_errors=True)


class _Progress:
    """A rich progress bar on stderr, or nothing (``enabled`` False or stderr not a terminal)."""

    def __init__(self, total: int, enabled: bool) -> None:
        self._bar = None
        if enabled and total and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

            self._bar = Progress("converting", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                                 console=Console(stderr=True), transient=True)
            self._task = self._bar.add_task("scenes", total=total)

    def __enter__(self) -> "_Progress":
        if self._bar is not None:
            self._bar.__enter__()
        return self

    def advance(self) -> None:
        if self._bar is not None:
            self._bar.advance(self._task)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)


def run_convert(dataroot: Path, version: str, out: Path, split: str | None, scenes: list[str],
                jobs: int, overwrite: bool, progress: bool = True) -> ConvertSummary:
    """Convert the selected scenes of ``<dataroot>/<version>`` into ``out/<scene-name>.mcap``.

    Args:
        dataroot: nuScenes dataroot. version: version folder (``v1.0-mini``, ...).
        out: output folder (created when needed).
        split: only the scenes of this prediction-task split (see :mod:`converters.splits`) that
            exist in the dataset. scenes: only these scene names. Neither: every scene.
        jobs: worker processes (1: in this process). Workers are *spawned*, so a script calling
            this with ``jobs > 1`` needs the usual ``if __name__ == "__main__":`` guard.
        overwrite: rewrite existing logs (otherwise they are kept and counted as skipped).
        progress: show a progress bar when stderr is a terminal.

    Returns:
        A :class:`ConvertSummary`; a one-line summary is also printed.

    Raises:
        CattrajError: bad input (nothing of the failing scene is written).
    """
    t0 = time.perf_counter()
    dataroot, out = Path(dataroot), Path(out)
    if jobs < 1:
        raise CattrajError(f"--jobs must be at least 1, got {jobs}")
    if out.exists() and not out.is_dir():
        raise CattrajError(f"output {out} exists and is not a folder")
    names = select_scenes(dataroot, version, split, list(scenes))
    finals = {n: out / f"{n}.mcap" for n in names}
    todo = [n for n in names if overwrite or not finals[n].exists()]
    skipped = len(names) - len(todo)
    payloads = read_scenes(dataroot, version, todo) if todo else []

    samples = annotations = nbytes = 0
    if out.is_dir():
        # also when nothing is left to convert: a run killed after its last log was renamed
        # into place, but before it removed its private folder, leaves only that folder behind
        _sweep_stale(out)
    if payloads:
        out.mkdir(parents=True, exist_ok=True)
        tmp_dir = out / f"{_TMP_PREFIX}{os.getpid()}-{uuid.uuid4().hex[:8]}"
        tmp_dir.mkdir()
        try:
            with _Progress(len(payloads), progress) as bar:
                for _, s, a, b in _run_all(payloads, tmp_dir, finals, jobs, bar):
                    samples, annotations, nbytes = samples + s, annotations + a, nbytes + b
        finally:
            shutil.rmtree(tmp_dir, ignore_errors=True)
    seconds = time.perf_counter() - t0
    summary = ConvertSummary(scenes=len(payloads), skipped=skipped, samples=samples,
                             annotations=annotations, bytes=nbytes, seconds=seconds,
                             outputs=tuple(finals[n] for n in names))
    print(f"converted {summary.scenes} scene(s) ({summary.skipped} existing kept) into {out}: "
          f"{samples} samples, {annotations} annotations, {nbytes} bytes in {seconds:.1f} s")
    return summary


def _run_all(payloads: list[ScenePayload], tmp_dir: Path, finals: dict[str, Path], jobs: int,
             bar: _Progress):
    if jobs == 1 or len(payloads) == 1:
        for p in payloads:
            yield _convert_one(p, str(tmp_dir), str(finals[p.name]))
            bar.advance()
        return
    # spawn: workers start clean and receive only their payloads, never the parent's memory.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(jobs, len(payloads)), mp_context=ctx) as pool:
        futures = {pool.submit(_convert_one, p, str(tmp_dir), str(finals[p.name])): p.name for p in payloads}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    yield fut.result()
                    bar.advance()
        except BrokenProcessPool:
            raise CattrajError("a conversion worker died (killed, out of memory, or a calling script "
                               "without the `if __name__ == '__main__':` guard that jobs > 1 needs); "
                               "finished logs were kept, rerun to convert the rest") from None
        finally:
            for fut in pending:
                fut.cancel()
