"""One-line messages for pinowave's errors.

Every command reports bad input as one line (``pinowave: error: ...``), while the libraries
below it (HDF5, MLflow, torch, jsonargparse) often raise messages that span several lines.
These two helpers are the only place that shortens them. The module imports nothing of
pinowave, so every layer may use it.
"""

from __future__ import annotations

__all__ = ["first_line", "one_line"]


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
