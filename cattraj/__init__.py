"""cattraj: class-aware attention for multimodal trajectory prediction.

The core package: the log format, scenes, samples, raster, kinematics, models, losses, metrics,
training, evaluation and the CLI. It imports nothing of ``converters``, ``replay`` or ``viz``
(the CLI imports them lazily).
"""

__version__ = "0.1.0"
