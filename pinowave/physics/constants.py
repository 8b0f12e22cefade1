"""Physical constants and the error type shared by the physics modules."""

from pinowave.errors import PinowaveError

__all__ = ["GRAVITY", "PhysicsInputError"]

GRAVITY: float = 9.81
"""Gravitational acceleration g [m/s^2] used throughout pinowave (FACTS.md)."""


class PhysicsInputError(PinowaveError):
    """Invalid argument passed to a physics function (wrong shape, sign, range or type).

    The message is one line naming the argument, what was expected and what was received.
    """
