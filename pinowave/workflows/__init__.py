"""Workflows: ``pinowave fit|validate|test|predict`` (LightningCLI), ``pinowave reconstruct``
and ``fit_from_config``, their Python API.

They join training (``pinowave.training``) and tracking (``pinowave.tracking``): this package
sits above both, so that neither imports the other's way round. Names are imported on first
use (Lightning and MLflow are slow to import).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "FitResult": "pinowave.workflows.fit",
    "PinowaveCLI": "pinowave.workflows.fit",
    "fit_from_config": "pinowave.workflows.runner",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
