"""Errors of the training commands (all :class:`pinowave.errors.PinowaveError`)."""

from __future__ import annotations

from pinowave.errors import PinowaveError, one_line

__all__ = ["CheckpointError", "ReconstructionError", "TrainingConfigError", "one_line"]


class TrainingConfigError(PinowaveError):
    """A training config or override that cannot be used (unknown key, wrong type, ...).

    The message is one line naming the key or file at fault.
    """


class CheckpointError(PinowaveError):
    """A file that is not a readable pinowave checkpoint (one line naming the file)."""


class ReconstructionError(PinowaveError):
    """``pinowave reconstruct`` cannot work on its inputs (one line naming the file or value)."""

