"""Errors of the training commands, and the set of pinowave errors they report as one line."""

from __future__ import annotations

from pinowave.errors import one_line

__all__ = ["CheckpointError", "ReconstructionError", "TrainingConfigError", "one_line", "user_errors"]


class TrainingConfigError(ValueError):
    """A training config or override that cannot be used (unknown key, wrong type, ...).

    The message is one line naming the key or file at fault.
    """


class CheckpointError(ValueError):
    """A file that is not a readable pinowave checkpoint (one line naming the file)."""


class ReconstructionError(ValueError):
    """``pinowave reconstruct`` cannot work on its inputs (one line naming the file or value)."""


def user_errors() -> tuple[type[BaseException], ...]:
    """The error classes that mean "bad input", printed as ``pinowave: error: ...``, exit 2.

    Each of them carries a one-line message naming the file, key or field at fault; anything
    else is a bug and keeps its traceback.
    """
    from pinowave.configs import ConfigNotFound
    from pinowave.data.config import ConfigError as DataGenerationConfigError
    from pinowave.data.datamodule import DataConfigError
    from pinowave.data.store import StoreError
    from pinowave.metrics import MetricInputError
    from pinowave.models import PINOError
    from pinowave.physics.constants import PhysicsInputError
    from pinowave.tracking.models import ModelLoadError
    from pinowave.tracking.settings import TrackingUnavailable
    from pinowave.training.loss import LossInputError

    return (
        TrainingConfigError,
        ConfigNotFound,
        CheckpointError,
        ReconstructionError,
        StoreError,
        DataConfigError,
        DataGenerationConfigError,
        PINOError,
        LossInputError,
        MetricInputError,
        PhysicsInputError,
        ModelLoadError,
        TrackingUnavailable,
    )
