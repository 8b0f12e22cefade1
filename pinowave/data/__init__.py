"""Datasets: the HDF5 wave store, the generation config and the synthetic-data generator.

``import pinowave.data`` stays free of Lightning; the DataModule lives in
``pinowave.data.datamodule`` and is imported from there.
"""

from pinowave.data.config import ConfigError, GenerationConfig
from pinowave.data.layout import (
    CASE_FIELDS,
    FIELD_NAMES,
    SPLIT_CODES,
    Grid,
    RadarSettings,
    SampleMetadata,
    StoreError,
    StoreLayout,
)
from pinowave.data.reader import WaveStore
from pinowave.data.writer import WaveStoreWriter

__all__ = [
    "CASE_FIELDS",
    "FIELD_NAMES",
    "SPLIT_CODES",
    "ConfigError",
    "GenerationConfig",
    "Grid",
    "RadarSettings",
    "SampleMetadata",
    "StoreError",
    "StoreLayout",
    "WaveStore",
    "WaveStoreWriter",
]
