"""Neural operators: the PINO of the paper (Fig. 2) and its Fourier layers."""

from pinowave.models.errors import PINOError
from pinowave.models.pino import CASES, PINO, count_weights
from pinowave.models.spectral import FourierLayer, SpectralConv2d, truncated_rfft

__all__ = [
    "CASES",
    "PINO",
    "FourierLayer",
    "PINOError",
    "SpectralConv2d",
    "count_weights",
    "truncated_rfft",
]
