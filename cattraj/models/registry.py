"""The model registry: names -> builders ``(ModelConfig, **kwargs) -> nn.Module``.

A config names its model by ``model.arch``; :func:`build_model` looks the name up and calls the
builder. Builders register with :func:`register_model` (a duplicate name is refused). The
built-in models register when their modules are imported; :func:`_load_builtins` imports them on
first use, so importing this module stays cheap and free of import cycles.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Callable

from torch import nn

from cattraj.config import ExperimentConfig, ModelConfig
from cattraj.errors import CattrajError

Builder = Callable[..., nn.Module]

#: Modules whose import registers the built-in models.
_BUILTIN_MODULES = ("cattraj.models.cat", "cattraj.models.mtp", "cattraj.models.covernet",
                    "cattraj.models.physics_entries", "cattraj.models.multipath", "cattraj.models.mha_jam",
                    "cattraj.models.trajectron")


@dataclass(frozen=True)
class _Entry:
    builder: Builder
    description: str


_REGISTRY: dict[str, _Entry] = {}
_loaded = {"builtins": False}


def register_model(name: str, description: str = "") -> Callable[[Builder], Builder]:
    """Decorator: register ``builder(cfg: ModelConfig, **kwargs) -> nn.Module`` under ``name``.

    Raises:
        ValueError: if ``name`` is already registered (a programming error, not bad input).
    """

    def wrap(builder: Builder) -> Builder:
        if name in _REGISTRY:
            raise ValueError(f"model {name!r} is already registered (by {_REGISTRY[name].builder.__module__})")
        _REGISTRY[name] = _Entry(builder, description or (builder.__doc__ or "").strip().split("\n")[0])
        return builder

    return wrap


def _load_builtins() -> None:
    if not _loaded["builtins"]:
        for module in _BUILTIN_MODULES:  # a module imported before is not run (nor registered) again
            importlib.import_module(module)
        _loaded["builtins"] = True


def get_model_builder(name: str) -> Builder:
    """The builder registered under ``name``; CattrajError naming the known ones otherwise."""
    _load_builtins()
    if name not in _REGISTRY:
        raise CattrajError(f"model.arch: unknown model {name!r} (known: {', '.join(sorted(_REGISTRY))})")
    return _REGISTRY[name].builder


def build_model(config: ExperimentConfig | ModelConfig, **kwargs: Any) -> nn.Module:
    """Build the model a config names (``config.model.arch``); ``kwargs`` go to its builder."""
    model_cfg = config.model if isinstance(config, ExperimentConfig) else config
    return get_model_builder(model_cfg.arch)(model_cfg, **kwargs)


def list_models() -> list[tuple[str, str]]:
    """``(name, description)`` of every registered model, sorted by name."""
    _load_builtins()
    return [(name, _REGISTRY[name].description) for name in sorted(_REGISTRY)]
