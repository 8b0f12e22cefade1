"""The exception raised for bad configurations and bad inputs of the models."""

from __future__ import annotations

from numbers import Integral

from pinowave.errors import PinowaveError


class PINOError(PinowaveError):
    """A model was configured or called with values it cannot work with.

    The message is one line naming the parameter, what was expected and what was given.
    """


def require_int(owner: str, name: str, value: object, *, minimum: int) -> int:
    """Return ``value`` as an ``int`` after checking that it is an integer ``>= minimum``.

    Parameters
    ----------
    owner : str
        Name of the class being configured, used in the message (e.g. ``"PINO"``).
    name : str
        Name of the parameter, used in the message.
    value : object
        The value given by the caller.
    minimum : int
        Smallest accepted value.

    Raises
    ------
    PINOError
        If ``value`` is not an integer (``bool`` counts as not an integer) or is below ``minimum``.
    """
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise PINOError(
            f"{owner} {name} must be an integer >= {minimum}, got {value!r}"
        )
    if value < minimum:
        raise PINOError(f"{owner} {name} must be an integer >= {minimum}, got {value}")
    return int(value)
