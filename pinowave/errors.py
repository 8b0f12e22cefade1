"""pinowave's error family and its one-line messages.

Every command reports bad input as one line (``pinowave: error: ...``, exit status 2). All
such errors derive from :class:`PinowaveError`, so a command catches that one class; a
subclass exists only where some caller tells it apart (e.g. the sweep fails a trial on a
config error but stops the study on unreadable data). The libraries below pinowave (HDF5,
MLflow, torch, jsonargparse) often raise messages that span several lines; the two helpers
here are the only place that shortens them. The module imports nothing of pinowave, so
every layer may use it.
"""

from __future__ import annotations

__all__ = ["PinowaveError", "first_line", "one_line"]


class PinowaveError(ValueError):
    """Bad input or environment: a file, key, field or service the user can fix.

    The message is one line naming it (expected vs got where that applies); the commands
    print it as ``pinowave[ COMMAND]: error: <message>`` and exit with status 2. Anything
    else that escapes a command is a bug and keeps its traceback.
    """


def first_line(message: BaseException | str, fallback: str | None = None) -> str:
    """The first non-empty line of an error or message.

    Args:
        message: An exception or its text.
        fallback: What to return for an empty message (default: the exception's class name,
            or ``""`` for text).
    """
    text = str(message).strip()
    if text:
        return text.splitlines()[0].strip()
    if fallback is not None:
        return fallback
    return type(message).__name__ if isinstance(message, BaseException) else ""


def one_line(error: BaseException) -> str:
    """An error message with its lines joined into one (jsonargparse's span several)."""
    text = " ".join(part.strip() for part in str(error).splitlines() if part.strip())
    return text or type(error).__name__
