"""Exceptions of the tuning layer.

Every problem a user can fix (a bad study file, a storage that cannot be reached, a study that
does not exist) is a :class:`TuningError` whose message is one line naming the file, key or URL
and what was expected; the command line prints that line and exits with status 2.
"""

from __future__ import annotations

from pinowave.errors import PinowaveError


class TuningError(PinowaveError):
    """Base class of the user-facing errors of ``pinowave sweep`` and ``pinowave sweep-report``."""


class StudyFileError(TuningError):
    """A study file (``sweeps/*.yaml``) is missing, unreadable or inconsistent."""


class StorageError(TuningError):
    """An Optuna storage URL or journal file cannot be opened, or holds no such study."""
