"""Training: the physics-informed loss, the LightningModule, the command line and a Python API.

``import pinowave.training.loss`` stays free of Lightning; the Lightning-based names below are
imported on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "PINOModule": "pinowave.training.module",
    "WaveReconstructor": "pinowave.training.reconstructor",
    "FitResult": "pinowave.training.cli",
    "PinowaveCLI": "pinowave.training.cli",
    "fit_from_config": "pinowave.training.runner",
    "TrainingConfigError": "pinowave.training.errors",
    "ReconstructionError": "pinowave.training.errors",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
