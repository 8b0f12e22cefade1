"""Prediction: forecasts from reconstructed wave fields and their predictable zone.

The layer above training: it uses a trained reconstructor (``pinowave.training``) and the
HOSM solver (``pinowave.physics``) and writes through ``pinowave.data``.
"""

from pinowave.prediction.errors import ForecastError
from pinowave.prediction.forecast import DEFAULT_STATE_FRACTION, Forecast, forecast_fields, masked_ssp, propagate, state_index
from pinowave.prediction.zone import GroupVelocityBand, energetic_band, zone_bounds

__all__ = [
    "DEFAULT_STATE_FRACTION",
    "Forecast",
    "ForecastError",
    "GroupVelocityBand",
    "energetic_band",
    "forecast_fields",
    "masked_ssp",
    "propagate",
    "state_index",
    "zone_bounds",
]
