"""`make demo`: the main job end to end on the embedded default data.

Synthetic nuScenes-format world -> MCAP logs -> a picture of one scene -> evaluation of the physics
baselines -> a short training run of the paper's model (small configuration) -> its evaluation ->
a replay of one scene saved to ``demo.rrd``. Every step runs the real ``cattraj`` CLI, so the demo
shows exactly what a user would type. Outputs go to ``demo_out/`` (override with CATTRAJ_DEMO_OUT).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = Path(os.environ.get("CATTRAJ_DEMO_OUT", ROOT / "demo_out"))
CATTRAJ = [sys.executable, "-m", "cattraj"]


def step(title: str, *args: str, ok: tuple[int, ...] = (0,)) -> None:
    """Run one ``cattraj`` command, echoing it; stop the demo on an exit code not in ``ok``."""
    print(f"\n== {title}\n$ cattraj {' '.join(args)}", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run([*CATTRAJ, *args], cwd=ROOT)
    if proc.returncode not in ok:
        sys.exit(f"demo: step '{title}' failed with exit code {proc.returncode}")
    print(f"   ({time.perf_counter() - t0:.1f} s)", flush=True)


def main() -> None:
    t_start = time.perf_counter()
    if OUT.exists():
        shutil.rmtree(OUT)
    OUT.mkdir(parents=True)
    data, logs = OUT / "nuscenes", OUT / "logs"

    step("generate a synthetic nuScenes-format world (10 scenes, mini splits)",
         "synth", str(data), "--scenes", "10", "--seed", "0")
    step("convert it to MCAP logs", "convert", "nuscenes", "--dataroot", str(data),
         "--version", "v1.0-mini", "--out", str(logs), "--jobs", "2")
    first = sorted(logs.glob("*.mcap"))[0]
    step("describe one log", "info", str(first))

    from cattraj.logformat import read_scene
    from viz.scene_plot import render_scene_png

    png = render_scene_png(read_scene(first), OUT / f"{first.stem}.png")

    evals = OUT / "eval"
    for model in ("cv", "oracle"):
        step(f"evaluate the {model} physics baseline on mini_val (devkit-exact metrics)",
             "eval", str(logs), "--model", model, "--split", "mini_val", "--out", str(evals / model))

    run = OUT / "run"
    step("train the paper's model, small configuration, a smoke-sized schedule (CPU)",
         "train", "--config", "configs/cat_small.yaml", "--data", str(logs),
         "--train-split", "mini_train", "--val-split", "mini_val", "--out", str(run),
         "--epochs", os.environ.get("CATTRAJ_DEMO_EPOCHS", "1"),
         "--train-limit", os.environ.get("CATTRAJ_DEMO_TRAIN_LIMIT", "128"),
         "--val-limit", "64", "--device", "cpu", "--no-progress")
    step("evaluate the trained model on mini_val", "eval", str(logs), "--model",
         str(run / "best.pt"), "--split", "mini_val", "--out", str(evals / "cat_small"))
    # Informational: a one-epoch CPU run on 128 targets is a smoke run of the pipeline, not a
    # trained model, so the gate may well say REGRESSED here (exit 1) without stopping the demo.
    step("compare it with constant velocity (lower is better)", "compare",
         str(evals / "cat_small" / "metrics.json"), str(evals / "cv" / "metrics.json"),
         "--metric", "MinADEK_5", "--metric", "MinFDEK_5", ok=(0, 1))

    val_scene = next(p for p in sorted(logs.glob("*.mcap"))
                     if "mini_val" in read_scene(p).splits)
    rrd = OUT / "demo.rrd"
    step("replay one validation scene through the model into a Rerun recording", "replay",
         str(val_scene), "--model", str(run / "best.pt"), "--rate", "0", "--targets", "split",
         "--split", "mini_val", "--save", str(rrd), "--device", "cpu")

    print("\n== artefacts")
    print(f"   dataset      {data}")
    print(f"   logs         {logs} ({len(list(logs.glob('*.mcap')))} files)")
    print(f"   scene image  {png}")
    print(f"   metrics      {evals}/<model>/metrics.json (and predictions.json, samples.csv)")
    print(f"   checkpoint   {run / 'best.pt'} (training curves: {run / 'metrics.csv'})")
    print(f"   recording    {rrd}")
    print(f"\nopen the recording with:  .venv/bin/rerun {rrd}")
    print(f"demo finished in {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
