"""Device and log-folder resolution shared by ``eval``, ``replay`` and ``train`` (one rule, one message)."""

from __future__ import annotations

from pathlib import Path

import torch

from cattraj.errors import CattrajError


def resolve_device(spec: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> ``cuda:LOCAL_RANK`` when a GPU is available, else cpu; ``cpu``; ``cuda`` / ``cuda:N``.

    ``cuda`` without an index means ``cuda:local_rank`` (0 outside torchrun).

    Raises:
        CattrajError: an unknown spec, or cuda without a (that) GPU.
    """
    if spec == "cpu":
        return torch.device("cpu")
    if spec == "auto":
        if not torch.cuda.is_available():
            return torch.device("cpu")
        spec = "cuda"
    if spec == "cuda" or spec.startswith("cuda:"):
        if not torch.cuda.is_available():
            raise CattrajError(f"--device {spec}: no CUDA GPU is available here (use --device cpu or auto)")
        try:
            dev = torch.device(spec)
        except RuntimeError:
            raise CattrajError(f"--device {spec!r}: not a device name (cuda or cuda:N)") from None
        index = dev.index if dev.index is not None else local_rank
        if index >= torch.cuda.device_count():
            raise CattrajError(f"--device {spec}: GPU {index} asked for, {torch.cuda.device_count()} here")
        return torch.device("cuda", index)
    raise CattrajError(f"--device {spec!r}: expected auto, cpu or cuda")


def log_paths(logs_dir: Path | str) -> list[Path]:
    """The ``*.mcap`` logs of a folder, sorted; CattrajError for a missing folder or one without logs."""
    root = Path(logs_dir)
    if not root.is_dir():
        raise CattrajError(f"log folder {root} does not exist or is not a folder")
    paths = sorted(root.glob("*.mcap"))
    if not paths:
        raise CattrajError(f"no logs (*.mcap) in {root}")
    return paths
