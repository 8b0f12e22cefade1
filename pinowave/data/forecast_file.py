"""The forecast file that ``pinowave forecast`` writes (HDF5; README, "Forecast file").

One file holds the forecasts of several samples on one grid:

=====================  ===========================  ======================================
name                   shape, dtype                 meaning
=====================  ===========================  ======================================
``x``                  (nx,) float64                positions [m]
``t``                  (nt,) float64                forecast times [s], after the record
``t_record``           (nt_record,) float64         times of the record [s]
``sample``             (n,) int64                   sample index in the input file
``eta``, ``phis``      (n, nx, nt) float32          predicted elevation [m], potential [m^2/s]
``zone``               (n, nx, nt) uint8            1 inside the predictable zone
``zone_x_low``,        (n, nt) float64              its bounds [m] at each time (empty
``zone_x_high``                                     where low > high)
``band``               (n, 4) float64               omega_low, omega_high [rad/s],
                                                    c_slow, c_fast [m/s] of the zone
``diverged``           (n,) uint8                   1 if the HOSM run of the sample diverged
``point_x``            (n_points,) float64          positions of the point series [m]
``point_eta``          (n, n_points, nt) float32    predicted series at those points [m]
``point_in_zone``      (n, n_points, nt) uint8      whether each value lies in the zone
``point_eta_record``   (n, n_points, nt_record)     the reconstruction at the points [m]
=====================  ===========================  ======================================

Root attributes: ``pinowave_forecast`` (format version), ``source``, ``input``, ``order``,
``state_time`` [s], ``depth`` [m]. The file appears complete or not at all: it is written to
``<path>.part``, read back against CRC-32 checksums, fsynced and renamed.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from pinowave.data.layout import StoreError
from pinowave.data.output_files import (
    PART_SUFFIX,
    check_output_path,
    disk_size,
    free_bytes,
    fsync,
    io_reason,
    write_failure,
)

__all__ = ["FORECAST_FORMAT_VERSION", "FORECAST_FIELDS", "read_forecast_file", "write_forecast_file"]

FORECAST_FORMAT_VERSION = 1
FORECAST_FIELDS: dict[str, type] = {
    "x": np.float64,
    "t": np.float64,
    "t_record": np.float64,
    "sample": np.int64,
    "eta": np.float32,
    "phis": np.float32,
    "zone": np.uint8,
    "zone_x_low": np.float64,
    "zone_x_high": np.float64,
    "band": np.float64,
    "diverged": np.uint8,
    "point_x": np.float64,
    "point_eta": np.float32,
    "point_in_zone": np.uint8,
    "point_eta_record": np.float32,
}


def write_forecast_file(
    path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray], attributes: Mapping[str, Any], *, overwrite: bool
) -> Path:
    """Write a forecast file atomically (module docstring).

    Args:
        path: Final path.
        arrays: Every name of :data:`FORECAST_FIELDS`, with the shapes of the table.
        attributes: Root attributes (str, int or float values).
        overwrite: Replace an existing file (only once the new one is complete).

    Raises:
        StoreError: One line naming the file: bad path, missing field, not enough space, or
            an I/O error (then neither ``path`` nor a partial file is left behind).
    """
    path = Path(path)
    check_output_path(path, overwrite=overwrite)
    missing = sorted(set(FORECAST_FIELDS) - set(arrays))
    if missing:
        raise StoreError(f"{path}: forecast field {missing[0]!r} is missing")
    values = {name: np.ascontiguousarray(arrays[name], dtype=dtype) for name, dtype in FORECAST_FIELDS.items()}
    part = path.with_name(path.name + PART_SUFFIX)
    path.parent.mkdir(parents=True, exist_ok=True)
    needed = sum(array.nbytes for array in values.values()) + 2**20
    free = free_bytes(path.parent)
    if 0 <= free < needed:
        raise StoreError(f"{path}: needs about {disk_size(needed)} on disk, {path.parent} has {disk_size(free)} free")
    checksums = {name: zlib.crc32(array.tobytes()) for name, array in values.items()}
    try:
        with h5py.File(part, "w") as file:
            file.attrs["pinowave_forecast"] = FORECAST_FORMAT_VERSION
            for name, value in attributes.items():
                file.attrs[name] = value
            for name, array in values.items():
                file.create_dataset(name, data=array)
        with h5py.File(part, "r") as file:  # what reached the file, through a fresh handle
            for name, checksum in checksums.items():
                if zlib.crc32(np.ascontiguousarray(file[name][()]).tobytes()) != checksum:
                    raise OSError(f"field {name!r} differs when read back")
    except OSError as error:
        part.unlink(missing_ok=True)
        raise write_failure(path, "writing the forecast", error, "nothing was written") from None
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    fsync(part)
    os.replace(part, path)
    fsync(path.parent)
    return path


def read_forecast_file(path: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """``(arrays, attributes)`` of a forecast file; StoreError (one line) if it is none."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as file:
            if "pinowave_forecast" not in file.attrs:
                raise StoreError(f"{path}: not a pinowave forecast file (no 'pinowave_forecast' attribute)")
            missing = sorted(set(FORECAST_FIELDS) - set(file))
            if missing:
                raise StoreError(f"{path}: forecast field {missing[0]!r} is missing")
            arrays = {name: file[name][()] for name in FORECAST_FIELDS}
            attributes = {name: value for name, value in file.attrs.items()}
    except OSError as error:
        raise StoreError(f"{path}: cannot read the forecast file ({io_reason(error)})") from None
    return arrays, attributes
