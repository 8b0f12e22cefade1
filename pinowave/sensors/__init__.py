"""Synthetic measurements from space-time wave fields: buoys (case A) and X-band radar (case B),
and the sensor cases themselves (:mod:`pinowave.sensors.cases`).

Pure, batched torch functions of fields shaped ``(..., nx, nt)``; they import nothing of
pinowave but ``physics``.
"""

from pinowave.sensors.buoys import SensorInputError, buoy_indices, buoy_series
from pinowave.sensors.cases import BUOY, CASE_NAMES, RADAR, SENSOR_CASES, CaseName, SensorCase, sensor_case
from pinowave.sensors.radar import (
    DEFAULT_ANTENNA_HEIGHT,
    DEFAULT_INTERVAL,
    RadarInstrument,
    nominal_incidence_angle,
    radar_image_mismatch,
    radar_intensity,
    radar_snapshots,
    shadow_mask,
    snapshot_stride,
    surface_slope,
    tilt_modulation,
)

__all__ = [
    "BUOY",
    "CASE_NAMES",
    "RADAR",
    "SENSOR_CASES",
    "CaseName",
    "SensorCase",
    "sensor_case",
    "DEFAULT_ANTENNA_HEIGHT",
    "DEFAULT_INTERVAL",
    "RadarInstrument",
    "SensorInputError",
    "buoy_indices",
    "buoy_series",
    "nominal_incidence_angle",
    "radar_image_mismatch",
    "radar_intensity",
    "radar_snapshots",
    "shadow_mask",
    "snapshot_stride",
    "surface_slope",
    "tilt_modulation",
]
