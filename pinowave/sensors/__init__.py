"""Synthetic measurements from space-time wave fields: buoys (case A) and X-band radar (case B),
and the sensor cases themselves (:mod:`pinowave.sensors.cases`).

Pure, batched torch functions of fields shaped ``(..., nx, nt)``; they import nothing of
pinowave but ``physics``.
"""

# Each module declares its public names once, in its __all__; the package re-exports them.
from pinowave.sensors import buoys, cases, radar
from pinowave.sensors.buoys import *  # noqa: F403
from pinowave.sensors.cases import *  # noqa: F403
from pinowave.sensors.radar import *  # noqa: F403

__all__ = [name for module in (cases, buoys, radar) for name in module.__all__]
