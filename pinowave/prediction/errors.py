"""The error of the prediction layer."""

from __future__ import annotations

from pinowave.training.errors import ReconstructionError

__all__ = ["ForecastError"]


class ForecastError(ReconstructionError):
    """A forecast setting or input that cannot work (one line naming it); a
    ReconstructionError, so every command reports it as bad input."""
