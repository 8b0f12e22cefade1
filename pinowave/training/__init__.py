"""Training: the physics-informed loss, the LightningModule and the reconstructor.

``import pinowave.training.loss`` stays free of Lightning; the Lightning-based names below are
imported on first use. The commands that train and test (LightningCLI with MLflow tracking)
and their Python API live one layer up, in :mod:`pinowave.workflows`, so that this package
imports nothing of ``tracking``.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "PINOModule": "pinowave.training.module",
    "WaveReconstructor": "pinowave.training.reconstructor",
    "TrainingConfigError": "pinowave.training.errors",
    "ReconstructionError": "pinowave.training.errors",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
