"""Models: the paper's class-aware attention model, its baselines, and the registry that builds them.

``build_model(config)`` builds the model a config names (``model.arch``); ``list_models()`` lists them.
"""

from cattraj.models.registry import build_model, get_model_builder, list_models, register_model

__all__ = ["build_model", "get_model_builder", "list_models", "register_model"]
