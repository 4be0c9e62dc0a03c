"""The ``cattraj`` command line. Entry points only wire arguments to the modules that do the work.

Every command imports its implementation lazily, so ``cattraj --help`` is fast and a command
never pulls in what it does not use (replay without a viewer never imports rerun).
Bad input raises :class:`cattraj.errors.CattrajError`: one line on stderr and exit code 2,
the traceback only with ``--debug``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from cattraj.errors import CattrajError

app = typer.Typer(
    name="cattraj",
    help="Class-aware attention for multimodal trajectory prediction: convert, train, eval, replay.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
convert_app = typer.Typer(help="Convert datasets into cattraj MCAP logs.", no_args_is_help=True)
app.add_typer(convert_app, name="convert")

_DEBUG = {"on": False}


@app.callback()
def _root(debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors.")) -> None:
    _DEBUG["on"] = debug


@app.command()
def synth(
    out: Path = typer.Argument(..., help="Dataset root to create (the nuScenes dataroot layout)."),
    scenes: int = typer.Option(10, "--scenes", help="Number of scenes."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the output is a function of it."),
    version: str = typer.Option("v1.0-mini", "--version", help="Version folder name."),
    splits: Optional[str] = typer.Option(
        None, "--splits", help="Comma-separated split names to draw scene names from "
        "(default: mini_train,mini_val for v1.0-mini, train,train_val,val otherwise)."),
    samples: int = typer.Option(40, "--samples", help="Samples (keyframes at 2 Hz) per scene."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing dataset."),
) -> None:
    """Generate a synthetic world in the exact nuScenes on-disk format."""
    from converters.synth.cli import run_synth

    run_synth(out=out, scenes=scenes, seed=seed, version=version, splits=splits, samples=samples,
              overwrite=overwrite)


@convert_app.command("nuscenes")
def convert_nuscenes(
    dataroot: Path = typer.Option(..., "--dataroot", help="nuScenes dataroot."),
    version: str = typer.Option(..., "--version", help="Version folder, e.g. v1.0-mini."),
    out: Path = typer.Option(..., "--out", help="Output folder for one .mcap per scene."),
    split: Optional[str] = typer.Option(None, "--split", help="Only the scenes of this split."),
    scene: Optional[list[str]] = typer.Option(None, "--scene", help="Only these scenes (repeatable)."),
    jobs: int = typer.Option(1, "--jobs", help="Worker processes."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Rewrite existing outputs."),
) -> None:
    """Convert nuScenes scenes into MCAP logs (one per scene)."""
    from converters.convert import run_convert

    run_convert(dataroot=dataroot, version=version, out=out, split=split, scenes=scene or [],
                jobs=jobs, overwrite=overwrite)


@app.command()
def info(
    log: Path = typer.Argument(..., help="A cattraj .mcap log."),
    as_json: bool = typer.Option(False, "--json", help="Print plain JSON fields."),
) -> None:
    """Describe a log: topics, counts, duration, agents per class, map extent, splits, version."""
    from cattraj.loginfo import run_info

    run_info(log=log, as_json=as_json)


@app.command("eval")
def eval_cmd(
    logs: Path = typer.Argument(..., help="Folder of cattraj .mcap logs (one per scene)."),
    model: Optional[str] = typer.Option(None, "--model", help="cv (the default), oracle, or a checkpoint PATH.pt."),
    predictions: Optional[Path] = typer.Option(None, "--predictions", help="Score this nuScenes submission "
                                               "JSON (global frame, every target of the selection) instead "
                                               "of running a model."),
    out: Path = typer.Option(..., "--out", help="Folder for predictions.json, metrics.json, samples.csv."),
    split: Optional[str] = typer.Option(None, "--split", help="The challenge targets of this split "
                                        "(mini_train, mini_val, train, train_val, val)."),
    targets: Optional[str] = typer.Option(None, "--targets", help="Targets by rule instead of --split: "
                                          "moving (moving vehicles) or all (six classes); full 6 s future."),
    device: str = typer.Option("auto", "--device", help="auto (cuda if available), cpu or cuda."),
    batch_size: int = typer.Option(64, "--batch-size", help="Targets per forward pass."),
    workers: int = typer.Option(0, "--workers", help="DataLoader worker processes (0 = in process)."),
) -> None:
    """Evaluate a model on logs: nuScenes submission, devkit-exact metrics (overall and per class).

    Give exactly one of --split (the challenge targets) or --targets (by rule), and --model or
    --predictions (a submission file to score).
    """
    from cattraj.evaluation import run_eval

    run_eval(logs=logs, model=model, out=out, split=split, targets=targets, device=device,
             batch_size=batch_size, workers=workers, predictions=predictions)


@app.command("compare")
def compare_cmd(
    new: Path = typer.Argument(..., help="Fresh metrics.json."),
    baseline: Path = typer.Argument(..., help="Baseline metrics.json."),
    tolerance: float = typer.Option(0.02, "--tolerance", help="Allowed relative increase."),
    metric: Optional[list[str]] = typer.Option(None, "--metric", help="Gate only these (repeatable)."),
    per_class: bool = typer.Option(False, "--per-class", help="Also gate the per-class values."),
) -> None:
    """Compare metrics against a baseline; exit 1 when a gated metric is worse (lower is better)."""
    from cattraj.compare import run_compare

    raise typer.Exit(run_compare(new, baseline, tolerance, metric, per_class))


@app.command("replay")
def replay_cmd(
    log: Path = typer.Argument(..., help="A cattraj .mcap log."),
    model: str = typer.Option("cv", "--model", help="cv, oracle, or a checkpoint PATH.pt."),
    rerun: bool = typer.Option(False, "--rerun", help="Spawn a Rerun viewer (needs a display)."),
    connect: Optional[str] = typer.Option(None, "--connect",
                                          help="Stream to a running viewer: rerun+http://HOST:PORT/proxy."),
    save: Optional[Path] = typer.Option(None, "--save", help="Write the recording to OUT.rrd."),
    rate: float = typer.Option(1.0, "--rate", help="Pace: 1 = recorded speed, 2 = twice as fast, "
                               "0 = as fast as possible."),
    device: str = typer.Option("auto", "--device", help="auto, cpu or cuda."),
    targets: str = typer.Option("moving", "--targets", help="split, moving or all."),
    split: Optional[str] = typer.Option(None, "--split",
                                        help="Split for --targets split (default: the scene's first)."),
    start: Optional[float] = typer.Option(None, "--start", help="First second to replay (from the log start)."),
    end: Optional[float] = typer.Option(None, "--end", help="Last second to replay (from the log start)."),
    memory_limit: str = typer.Option("2GB", "--memory-limit", help="Memory limit of the spawned viewer."),
    bind: str = typer.Option("127.0.0.1", "--bind", help="Address the spawned viewer listens on."),
    port: int = typer.Option(9876, "--port", help="Port the spawned viewer listens on."),
    jsonl: Optional[Path] = typer.Option(None, "--jsonl", help="Write one JSON line per sample here."),
    metrics_out: Optional[Path] = typer.Option(None, "--metrics-out",
                                               help="Write metrics.json and per-sample records here."),
    batch_size: int = typer.Option(0, "--batch-size", help="Most targets per forward pass (0 = all)."),
    run_name: str = typer.Option("replay", "--run-name", help="Run name (part of the recording id)."),
) -> None:
    """Replay a log through a model at its recorded rate, into Rerun and/or metrics files."""
    from replay.cli import run_replay

    run_replay(log=log, model=model, rerun=rerun, connect=connect, save=save, rate=rate, device=device,
               targets=targets, split=split, start=start, end=end, memory_limit=memory_limit, bind=bind,
               port=port, jsonl=jsonl, metrics_out=metrics_out, batch_size=batch_size, run_name=run_name)


@app.command("train")
def train_cmd(
    config: Optional[Path] = typer.Option(None, "--config", help="Experiment config YAML (configs/NAME.yaml); "
                                          "with --resume it defaults to the checkpoint's."),
    data: Path = typer.Option(..., "--data", help="Folder of cattraj .mcap logs (one per scene)."),
    train_split: str = typer.Option(..., "--train-split", help="Split to train on, e.g. mini_train or train."),
    val_split: Optional[str] = typer.Option(None, "--val-split", help="Split to validate on after every epoch "
                                            "(picks best.pt by MinADEK_5), e.g. mini_val or train_val."),
    out: Path = typer.Option(..., "--out", help="Run folder: last.pt, best.pt, metrics.csv, tensorboard/."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Epochs (default: the config's train.epochs)."),
    device: str = typer.Option("auto", "--device", help="auto (cuda if available), cpu or cuda."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run from OUT/last.pt."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size",
                                             help="Targets per step and process (default: the config's)."),
    workers: Optional[int] = typer.Option(None, "--workers", help="DataLoader workers (default: the config's)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed (default: the config's train.seed)."),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", help="Stop after this many optimiser steps."),
    train_limit: Optional[int] = typer.Option(None, "--train-limit", help="Only the first N training targets."),
    val_limit: Optional[int] = typer.Option(None, "--val-limit", help="Only the first N validation targets."),
    raster_cache: Optional[Path] = typer.Option(None, "--raster-cache",
                                                help="Raster cache folder (default: OUT/raster_cache)."),
    no_raster_cache: bool = typer.Option(False, "--no-raster-cache", help="Render every raster every time."),
    amp: bool = typer.Option(True, "--amp/--no-amp", help="bf16 autocast on CUDA."),
    progress: Optional[bool] = typer.Option(None, "--progress/--no-progress",
                                            help="Progress bars (default: when stderr is a terminal)."),
    threads: Optional[int] = typer.Option(None, "--threads", help="torch CPU threads (default: torch's)."),
) -> None:
    """Train a model (the paper's recipe by default); multi-GPU with torchrun --nproc_per_node N."""
    from cattraj.training.trainer import run_train

    cache: object = None if no_raster_cache else (raster_cache if raster_cache is not None else "run")
    run_train(config=config, data=data, train_split=train_split, val_split=val_split, out=out, epochs=epochs,
              device=device, resume=resume, batch_size=batch_size, workers=workers, seed=seed,
              max_steps=max_steps, train_limit=train_limit, val_limit=val_limit, raster_cache=cache, amp=amp,
              progress=progress, threads=threads)


@app.command("models")
def models_cmd() -> None:
    """List the registered models (names for ``model.arch`` in a config)."""
    from cattraj.models.registry import list_models

    rows = list_models()
    width = max(len(name) for name, _ in rows)
    for name, description in rows:
        typer.echo(f"{name:<{width}}  {description}")


@app.command("anchors")
def anchors_cmd(
    logs: Path = typer.Argument(..., help="Folder of cattraj .mcap logs (one per scene)."),
    split: Optional[str] = typer.Option(None, "--split", help="Split whose targets' futures are clustered "
                                        "(e.g. train or mini_train)."),
    k: int = typer.Option(16, "--k", help="Number of anchors (Multipath's model.num_modes)."),
    out: Path = typer.Option(..., "--out", help="Anchors file to write (.npz, with its provenance)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the k-means++ initialisation."),
    targets: str = typer.Option("split", "--targets", help="split (the split's challenge targets), moving "
                                "or all (by rule; --split then filters scenes)."),
    limit: Optional[int] = typer.Option(None, "--limit", help="Only the first N targets."),
) -> None:
    """Build Multipath's anchors: k-means of the training futures, saved with their provenance."""
    from cattraj.models.anchors import run_anchors

    run_anchors(logs=logs, split=split, k=k, out=out, seed=seed, targets=targets, limit=limit)


def main() -> None:
    """Console-script entry point."""
    try:
        rv = app(standalone_mode=False)
        if isinstance(rv, int) and not isinstance(rv, bool):  # click returns Exit codes here
            sys.exit(rv)
    except CattrajError as err:
        if _DEBUG["on"]:
            raise
        print(f"error: {err.message}", file=sys.stderr)
        sys.exit(err.exit_code)
    except (typer.Exit, SystemExit) as ex:  # typer/click exits
        code = getattr(ex, "exit_code", getattr(ex, "code", 0))
        sys.exit(code)
    except typer.Abort:
        print("aborted", file=sys.stderr)
        sys.exit(130)
    except Exception as ex:  # click usage errors (typer >= 0.2x vendors click: no `import click`)
        if isinstance(ex, typer.TyperException) and callable(getattr(ex, "show", None)):
            ex.show()
            sys.exit(2)
        raise


if __name__ == "__main__":  # pragma: no cover
    main()
