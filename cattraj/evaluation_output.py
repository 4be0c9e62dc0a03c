"""The files and the table of ``cattraj eval``.

``OUT/predictions.json``: the nuScenes submission (a JSON list of ``{"instance", "sample",
"prediction": [K][T][2] global frame, "probabilities": [K]}``, K <= 25), which the devkit's
``python -m nuscenes.eval.prediction.compute_metrics`` reads. ``OUT/metrics.json``: the devkit's flat
keys (``MinADEK_5``, ``MissRateTopK_2_5``, ``OffRoadRate``, ...), ``per_class``, ``num_samples``,
``model``, ``split``, ``targets``, ``format_version`` (the logs' log-format version),
``cattraj_version``. ``OUT/samples.csv``: one record per target
(:meth:`cattraj.metrics.aggregate.MetricsReport.write`).

All three are written into a temporary folder inside ``OUT`` and renamed into place only when all
are complete, ``metrics.json`` last; on any error nothing new appears (a folder ``OUT`` that this call
created is removed again).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cattraj.errors import CattrajError
from cattraj.metrics.aggregate import miss_key

if TYPE_CHECKING:
    from cattraj.evaluation import EvalResult

#: The output files, in the order they are renamed into place (``metrics.json`` last: it marks a
#: finished run).
OUTPUT_FILES: tuple[str, ...] = ("samples.csv", "predictions.json", "metrics.json")


def check_out_dir(out: Path | str) -> None:
    """Refuse an ``--out`` that exists but is not a folder."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise CattrajError(f"--out {path}: exists and is not a folder")


def _write_predictions(result: "EvalResult", path: Path) -> None:
    # Streamed record by record: the whole submission never exists as one list of Python floats.
    # json writes floats with repr, so the devkit reads back exactly our float64 values.
    with open(path, "w") as f:
        f.write("[")
        for n, rec in enumerate(result.submission_records()):
            f.write(",\n" if n else "\n")
            json.dump(rec, f, separators=(",", ":"))
        f.write("\n]\n")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_outputs(result: "EvalResult", out: Path | str) -> dict[str, Path]:
    """Write ``predictions.json``, ``metrics.json`` and ``samples.csv`` into ``out``; return their paths."""
    out = Path(out)
    check_out_dir(out)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".eval-", dir=out))
    try:
        result.report.write(stage)  # samples.csv (+ a metrics.json without the run's identity)
        with open(stage / "metrics.json", "w") as f:
            json.dump(result.metrics_dict(), f, indent=2)
            f.write("\n")
        _write_predictions(result, stage / "predictions.json")
        mode = 0o666 & ~_umask()  # mkstemp files are 0600; outputs get the usual permissions
        for name in OUTPUT_FILES:
            os.chmod(stage / name, mode)
        for name in OUTPUT_FILES:
            os.replace(stage / name, out / name)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
    shutil.rmtree(stage, ignore_errors=True)
    return {name: out / name for name in OUTPUT_FILES}


def _cell(value: Any) -> str:
    if isinstance(value, int):
        return str(value)
    return "-" if value is None else f"{value:.4f}"


def format_table(result: "EvalResult") -> str:
    """The printed summary: one row per metric (the devkit's names), one column overall and one per class."""
    rep = result.report
    s = rep.samples
    keys = ([f"MinADEK_{k}" for k in s.ks] + [f"MinFDEK_{k}" for k in s.ks]
            + [f"{miss_key(s.tolerance)}_{k}" for k in s.ks] + ["OffRoadRate"])
    scopes = [("overall", rep.metrics, len(s))] + [(c, v, rep.class_counts[c]) for c, v in rep.per_class.items()]
    label = max(len(k) for k in keys + ["num_samples"])
    width = max(9, *(len(c) for c, _, _ in scopes))
    sel = f"split {result.split}" if result.targets == "split" else f"targets {result.targets}"
    lines = [f"model {result.model} | {sel} | {len(s)} targets | {result.num_logs} logs",
             " ".join([f"{'metric':<{label}}"] + [f"{c:>{width}}" for c, _, _ in scopes]),
             " ".join([f"{'num_samples':<{label}}"] + [f"{n:>{width}}" for _, _, n in scopes])]
    for key in keys:
        lines.append(" ".join([f"{key:<{label}}"] + [f"{_cell(v.get(key)):>{width}}" for _, v, _ in scopes]))
    return "\n".join(lines)
