"""Measured buoy records: read CSV or netCDF, resample onto a uniform time step, mark gaps.

This is the way real measurements enter pinowave. ``pinowave import`` cuts a record into
windows of a wave store (:mod:`pinowave.data.importer`); ``pinowave stream`` walks it in
sliding windows (:mod:`pinowave.prediction.stream`). Both read it here, so a record that one
of them accepts the other accepts too.

Input conventions (CF, as buoy archives such as CDIP or Datawell's write them):

- **netCDF** is read with xarray (``decode_times``, ``mask_and_scale``): the time coordinate
  carries ``units`` (``seconds since 2026-01-01T00:00:00Z``, or a plain ``s``), every
  elevation variable a length ``units`` (m, cm, mm, ft), and ``_FillValue`` marks gaps. The
  buoys are either one variable with a second dimension (``(time, buoy)`` or
  ``(buoy, time)``), or one 1-D variable per buoy. A coordinate of that second dimension
  with length units gives the buoy positions.
- **CSV** has a header row, a time column (numbers in ``time_units``, or ISO 8601 date
  times) and one column per buoy. A unit may follow a column name in brackets, e.g.
  ``b1 [cm]``; without one the ``units`` option (default m) applies. Empty cells and ``NaN``
  are gaps.

Resampling (:func:`resample_record`): the source is split into *runs* of finite values with
no step longer than 1.5 source steps. Each run is low-passed first when the target step is
longer than the source step (Butterworth, zero phase, at 0.8 of the target Nyquist
frequency, so that downsampling does not alias short waves into the band), then interpolated
with a cubic spline (its error is ``O((omega dt)^4)``: below 1e-3 of the amplitude for a 1.28
Hz buoy and a 10 s wave, where linear interpolation errs by 3 %). A target sample outside
every run is a gap: it is marked ``valid = False`` and filled by linear interpolation between
its measured neighbours, so that the network never sees a NaN; the sensor loss ignores it
(``PINOLoss(valid=...)``). A gap longer than ``max_gap`` seconds on any buoy *splits* the
record: no window spans it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pinowave.data.layout import StoreError

__all__ = [
    "LENGTH_UNITS",
    "BuoyRecord",
    "RawRecord",
    "RecordError",
    "read_record",
    "resample_record",
]

LENGTH_UNITS: dict[str, float] = {
    "m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0,
    "cm": 0.01, "centimeter": 0.01, "centimeters": 0.01, "centimetre": 0.01, "centimetres": 0.01,
    "mm": 0.001, "millimeter": 0.001, "millimeters": 0.001, "millimetre": 0.001, "millimetres": 0.001,
    "ft": 0.3048, "foot": 0.3048, "feet": 0.3048,
}
"""Units of elevation a record may use, and their size in metres."""

TIME_UNITS: dict[str, float] = {
    "s": 1.0, "sec": 1.0, "secs": 1.0, "second": 1.0, "seconds": 1.0,
    "ms": 1e-3, "millisecond": 1e-3, "milliseconds": 1e-3,
    "min": 60.0, "minute": 60.0, "minutes": 60.0,
    "h": 3600.0, "hr": 3600.0, "hour": 3600.0, "hours": 3600.0,
    "d": 86400.0, "day": 86400.0, "days": 86400.0,
}
"""Units of a numeric time axis (without a reference date), and their size in seconds."""

NETCDF_SUFFIXES = (".nc", ".nc4", ".netcdf", ".cdf")
CSV_SUFFIXES = (".csv", ".txt", ".dat")

# A step longer than this many median source steps is a hole in the time axis.
_TIME_GAP_FACTOR = 1.5
# Anti-alias filter of downsampling: cut-off as a fraction of the target Nyquist frequency.
_ANTI_ALIAS_FRACTION = 0.8
_ANTI_ALIAS_ORDER = 8
# A cubic spline needs four points; shorter runs are gaps.
_MIN_RUN = 4


class RecordError(StoreError):
    """A measurement record that cannot be read as buoy series (one line naming the file,
    the variable and the value at fault); a StoreError, so every command reports it as bad
    input."""


@dataclass(frozen=True)
class RawRecord:
    """Buoy series as read, before resampling.

    Attributes:
        path: The file.
        time: Seconds after the first sample ``(n,)`` float64, strictly increasing.
        start: ISO 8601 time (UTC) of the first sample, if the file had calendar times.
        eta: Elevation [m] ``(n_buoys, n)`` float64; NaN where nothing was measured.
        names: Name of each buoy's series (variable or column, ``var[i]`` for a 2-D variable).
        positions: Buoy positions [m] ``(n_buoys,)`` if the file gives them, else None.
        time_name: Name of the time variable (for messages).
    """

    path: Path
    time: np.ndarray
    start: str | None
    eta: np.ndarray
    names: tuple[str, ...]
    positions: np.ndarray | None = None
    time_name: str = "time"

    @property
    def n_buoys(self) -> int:
        return int(self.eta.shape[0])


@dataclass(frozen=True)
class BuoyRecord:
    """Buoy series on a uniform time axis, gaps marked.

    Attributes:
        path, start, names, positions: As in :class:`RawRecord`.
        time: ``time[k] = k * dt`` [s] after the first source sample ``(n,)`` float64.
        dt: Time step [s].
        eta: Elevation [m] ``(n_buoys, n)`` float64, finite: gaps are filled by linear
            interpolation between measured neighbours.
        valid: ``(n_buoys, n)`` bool, False where the value is a gap filler.
        segments: ``(first, stop)`` index ranges without a gap longer than ``max_gap``
            on any buoy, in time order.
        max_gap: The longest gap [s] a segment may contain.
    """

    path: Path
    time: np.ndarray
    dt: float
    start: str | None
    eta: np.ndarray
    valid: np.ndarray
    names: tuple[str, ...]
    segments: tuple[tuple[int, int], ...]
    max_gap: float
    positions: np.ndarray | None = None

    @property
    def n_buoys(self) -> int:
        return int(self.eta.shape[0])

    def window_starts(self, nt: int, stride: int) -> np.ndarray:
        """First indices of the windows of ``nt`` samples, ``stride`` apart, that lie inside
        one segment each (int64, increasing)."""
        starts = [np.arange(first, stop - nt + 1, stride) for first, stop in self.segments if stop - first >= nt]
        return np.concatenate(starts).astype(np.int64) if starts else np.zeros(0, dtype=np.int64)

    def longest_segment(self) -> int:
        """Samples of the longest segment."""
        return max((stop - first for first, stop in self.segments), default=0)


# ----------------------------------------------------------------------------- reading


def read_record(
    path: str | Path,
    *,
    time: str | None = None,
    variables: Sequence[str] | None = None,
    units: str | None = None,
    time_units: str = "s",
) -> RawRecord:
    """Read buoy elevation series from a netCDF or CSV file (module docstring).

    Args:
        path: ``.nc`` (also ``.nc4``, ``.netcdf``, ``.cdf``) or ``.csv`` (``.txt``, ``.dat``).
        time: Name of the time variable or column (default: netCDF, the coordinate with
            ``axis = "T"`` or ``standard_name = "time"``, or named ``time``; CSV, the column
            named ``time``).
        variables: Names of the elevation series, one per buoy in the model's buoy order,
            or one 2-D variable (default: every numeric series with length units, in file
            order; for CSV every column but the time).
        units: Elevation units where the file gives none (CSV columns without a bracketed
            unit, netCDF variables without ``units``); a file that names other units is
            refused.
        time_units: Units of a numeric CSV time column (``s``, ``ms``, ``min``, ``h`` or
            ``<unit> since <date>``).

    Returns:
        The :class:`RawRecord`.

    Raises:
        RecordError: One line naming the file, the variable and the value at fault.
    """
    path = Path(path)
    if not path.is_file():
        raise RecordError(f"{path}: no such file")
    if units is not None and _length_factor(units) is None:
        raise RecordError(f"{path}: units {units!r} are not a length, expected one of m, cm, mm, ft")
    suffix = path.suffix.lower()
    if suffix in NETCDF_SUFFIXES:
        record = _read_netcdf(path, time, variables, units)
    elif suffix in CSV_SUFFIXES:
        record = _read_csv(path, time, variables, units, time_units)
    else:
        raise RecordError(
            f"{path}: unknown record format {suffix!r}, expected netCDF ({', '.join(NETCDF_SUFFIXES)}) "
            f"or CSV ({', '.join(CSV_SUFFIXES)})"
        )
    _check_time_axis(record)
    return record


def _length_factor(units: str) -> float | None:
    return LENGTH_UNITS.get(units.strip().lower())


def _check_time_axis(record: RawRecord) -> None:
    where, name, time = record.path, record.time_name, record.time
    if time.size < 2:
        raise RecordError(f"{where}: time axis {name!r} has {time.size} sample(s), a record needs many")
    if not np.isfinite(time).all():
        row = int(np.flatnonzero(~np.isfinite(time))[0])
        raise RecordError(f"{where}: time axis {name!r} has no value at index {row}")
    steps = np.diff(time)
    if (steps == 0).any():
        row = int(np.flatnonzero(steps == 0)[0])
        raise RecordError(
            f"{where}: time axis {name!r} is duplicated: {time[row]:.6g} s at indices {row} and {row + 1}"
        )
    if (steps < 0).any():
        row = int(np.flatnonzero(steps < 0)[0])
        raise RecordError(
            f"{where}: time axis {name!r} is not increasing: {time[row + 1]:.6g} s at index {row + 1} "
            f"after {time[row]:.6g} s"
        )


def _seconds_from_datetimes(values: np.ndarray) -> tuple[np.ndarray, str]:
    """datetime64 values -> (seconds after the first, ISO time of the first)."""
    values = values.astype("datetime64[ns]")
    if values.size == 0:
        return np.zeros(0), None
    if np.isnat(values).any():
        seconds = np.full(values.shape, np.nan)
        good = ~np.isnat(values)
        if good.any():
            first = values[good][0]
            seconds[good] = (values[good] - first).astype(np.int64) * 1e-9
        return seconds, "unknown"
    first = values[0]
    return (values - first).astype(np.int64) * 1e-9, np.datetime_as_string(first, unit="ms") + "Z"


def _seconds_from_units(values: np.ndarray, units: str, where: Path, name: str) -> tuple[np.ndarray, str | None]:
    """Numeric times in ``units`` (``s`` or ``<unit> since <date>``) -> seconds after the first."""
    match = re.fullmatch(r"\s*(\w+)\s+since\s+(.+?)\s*", units)
    unit = match.group(1) if match else units.strip()
    factor = TIME_UNITS.get(unit.lower())
    if factor is None:
        raise RecordError(
            f"{where}: time axis {name!r} has units {units!r}, expected s, ms, min, h or '<unit> since <date>'"
        )
    seconds = np.asarray(values, dtype=np.float64) * factor
    if seconds.size == 0:
        return seconds, None
    start = None
    if match:
        try:
            reference = np.datetime64(match.group(2).replace(" ", "T").rstrip("Zz"), "ms")
        except ValueError:
            raise RecordError(f"{where}: time axis {name!r} has units {units!r} with an unreadable date") from None
        if np.isfinite(seconds[0]):
            start = np.datetime_as_string(reference + np.timedelta64(int(round(seconds[0] * 1e3)), "ms"), unit="ms") + "Z"
    return seconds - seconds[0], start


def _read_netcdf(path: Path, time_name: str | None, variables: Sequence[str] | None, units: str | None) -> RawRecord:
    try:
        import xarray as xr
    except ImportError:  # pragma: no cover - xarray is a dependency
        raise RecordError(f"{path}: reading netCDF needs xarray (pip install xarray h5netcdf)") from None
    try:
        dataset = xr.open_dataset(path, decode_times=True, mask_and_scale=True)
    except Exception as error:  # noqa: BLE001 - any reader failure means "not readable netCDF"
        raise RecordError(f"{path}: not a readable netCDF file ({type(error).__name__}: {error})") from None
    with dataset:
        if time_name is None and variables:
            time_name = _time_of_variable(dataset, str(list(variables)[0]), path)
        time_name = time_name or _netcdf_time_name(dataset, path)
        if time_name not in dataset.variables:
            raise RecordError(f"{path}: no time variable {time_name!r}, the file has {sorted(map(str, dataset.variables))}")
        time_variable = dataset[time_name]
        if time_variable.ndim != 1:
            raise RecordError(f"{path}: time variable {time_name!r} has dims {time_variable.dims}, expected one")
        time_dim = time_variable.dims[0]
        values = np.asarray(time_variable.values)
        if np.issubdtype(values.dtype, np.datetime64):
            seconds, start = _seconds_from_datetimes(values)
        elif np.issubdtype(values.dtype, np.timedelta64):
            deltas = values.astype("timedelta64[ns]")
            seconds = np.where(np.isnat(deltas), np.nan, deltas.astype(np.int64) * 1e-9)
            seconds, start = (seconds - seconds[0] if seconds.size else seconds), None
        elif np.issubdtype(values.dtype, np.number):
            time_units = time_variable.attrs.get("units", time_variable.encoding.get("units"))
            if time_units is None:
                raise RecordError(
                    f"{path}: time variable {time_name!r} has no units attribute (CF: e.g. 'seconds since 2026-01-01')"
                )
            seconds, start = _seconds_from_units(values, str(time_units), path, time_name)
        else:
            raise RecordError(f"{path}: time variable {time_name!r} holds {values.dtype}, expected times or numbers")

        names = list(variables) if variables else _netcdf_elevation_names(dataset, time_dim, time_name, path)
        series, labels, positions = [], [], None
        for name in names:
            if name not in dataset.variables:
                raise RecordError(f"{path}: no variable {name!r}, the file has {sorted(map(str, dataset.data_vars))}")
            variable = dataset[name]
            if time_dim not in variable.dims or variable.ndim > 2:
                raise RecordError(
                    f"{path}: variable {name!r} has dims {variable.dims}, expected ({time_dim},) or ({time_dim}, buoy)"
                )
            if not np.issubdtype(variable.dtype, np.number):
                raise RecordError(f"{path}: variable {name!r} holds {variable.dtype}, expected numbers (elevation)")
            factor = _variable_factor(variable.attrs.get("units"), units, path, name)
            if variable.ndim == 1:
                series.append(np.asarray(variable.values, dtype=np.float64) * factor)
                labels.append(name)
                continue
            if len(names) > 1:
                raise RecordError(f"{path}: variable {name!r} is 2-D; give one 2-D variable or one 1-D variable per buoy")
            other = next(dim for dim in variable.dims if dim != time_dim)
            block = np.asarray(variable.transpose(other, time_dim).values, dtype=np.float64) * factor
            series.extend(block)
            labels.extend(f"{name}[{i}]" for i in range(block.shape[0]))
            if other in dataset.coords and _length_factor(str(dataset[other].attrs.get("units", ""))) is not None:
                coordinate = dataset[other]
                positions = np.asarray(coordinate.values, dtype=np.float64) * _length_factor(str(coordinate.attrs["units"]))
    return RawRecord(
        path=path,
        time=seconds,
        start=start,
        eta=np.stack(series),
        names=tuple(labels),
        positions=positions,
        time_name=time_name,
    )


def _time_of_variable(dataset, name: str, path: Path) -> str | None:
    """The time coordinate along which variable ``name`` runs (None: let the search decide)."""
    if name not in dataset.variables:
        raise RecordError(f"{path}: no variable {name!r}, the file has {sorted(map(str, dataset.data_vars))}")
    for dim in dataset[name].dims:
        if dim in dataset.variables:
            coordinate = dataset[dim]
            if (
                np.issubdtype(coordinate.dtype, np.datetime64)
                or coordinate.attrs.get("axis") == "T"
                or coordinate.attrs.get("standard_name") == "time"
            ):
                return str(dim)
    return None


def _netcdf_time_name(dataset, path: Path) -> str:
    for name, variable in dataset.variables.items():
        if variable.attrs.get("axis") == "T" or variable.attrs.get("standard_name") == "time":
            return str(name)
    for name, variable in dataset.variables.items():
        if np.issubdtype(variable.dtype, np.datetime64):
            return str(name)
    if "time" in dataset.variables:
        return "time"
    raise RecordError(
        f"{path}: no time coordinate (axis = 'T', standard_name = 'time' or named 'time'); "
        f"name it with --time, the file has {sorted(map(str, dataset.variables))}"
    )


def _netcdf_elevation_names(dataset, time_dim: str, time_name: str, path: Path) -> list[str]:
    candidates = [
        str(name)
        for name, variable in dataset.data_vars.items()
        if time_dim in variable.dims
        and str(name) != time_name
        and np.issubdtype(variable.dtype, np.number)
        and _length_factor(str(variable.attrs.get("units", ""))) is not None
    ]
    if not candidates:
        raise RecordError(
            f"{path}: no elevation variable along {time_dim!r} with length units (m, cm, mm, ft); "
            f"name them with --variables, the file has {sorted(map(str, dataset.data_vars))}"
        )
    two_dimensional = [name for name in candidates if dataset[name].ndim == 2]
    if two_dimensional:
        if len(candidates) > 1:
            raise RecordError(
                f"{path}: several elevation variables {candidates}; choose with --variables"
            )
        return two_dimensional
    return candidates


def _variable_factor(file_units: object, given: str | None, path: Path, name: str, kind: str = "variable") -> float:
    """Metres per unit of a series, from the file's units or, without any, the given ones."""
    if file_units is None or str(file_units).strip() == "":
        if given is None:
            raise RecordError(f"{path}: {kind} {name!r} has no units attribute; give them with --units")
        return _length_factor(given)  # type: ignore[return-value]
    factor = _length_factor(str(file_units))
    if factor is None:
        raise RecordError(
            f"{path}: {kind} {name!r} has units {str(file_units)!r}, expected a length (m, cm, mm, ft)"
        )
    if given is not None and _length_factor(given) != factor:
        raise RecordError(f"{path}: {kind} {name!r} has units {str(file_units)!r}, but --units says {given!r}")
    return factor


_BRACKETED_UNIT = re.compile(r"^(.*?)\s*[\[(]\s*([^\])]+?)\s*[\])]\s*$")


def _read_csv(
    path: Path, time_name: str | None, variables: Sequence[str] | None, units: str | None, time_units: str
) -> RawRecord:
    import pandas as pd

    try:
        table = pd.read_csv(path, comment="#", skipinitialspace=True)
    except Exception as error:  # noqa: BLE001 - any parser failure means "not readable CSV"
        raise RecordError(f"{path}: not a readable CSV file ({type(error).__name__}: {error})") from None
    if len(table) < 2:
        raise RecordError(f"{path}: {len(table)} data row(s), a record needs many")
    columns: dict[str, tuple[str, str | None]] = {}  # bare name -> (column, unit)
    for column in table.columns:
        match = _BRACKETED_UNIT.match(str(column))
        bare, unit = (match.group(1), match.group(2)) if match else (str(column).strip(), None)
        if bare in columns:
            raise RecordError(f"{path}: two columns are named {bare!r}")
        columns[bare] = (column, unit)
    header_order = list(columns)
    for bare, (column, unit) in list(columns.items()):  # the header as written names a column too
        columns.setdefault(str(column).strip(), (column, unit))
    time_name = time_name or next((bare for bare in columns if bare.lower() == "time"), None)
    if time_name is None or time_name not in columns:
        raise RecordError(f"{path}: no time column {time_name or 'time'!r}, the columns are {list(columns)}; name it with --time")
    time_column, time_unit = columns[time_name]
    values = table[time_column]
    if pd.api.types.is_numeric_dtype(values):
        seconds, start = _seconds_from_units(values.to_numpy(np.float64), time_unit or time_units, path, time_name)
    else:
        try:
            stamps = pd.to_datetime(values, utc=True, format="ISO8601")
        except (ValueError, TypeError):
            bad = next((v for v in values if _not_a_time(pd, v)), values.iloc[0])
            raise RecordError(
                f"{path}: time column {time_name!r} holds {bad!r}, expected numbers or ISO 8601 times"
            ) from None
        seconds, start = _seconds_from_datetimes(stamps.dt.tz_localize(None).to_numpy("datetime64[ns]"))
    names = list(variables) if variables else [bare for bare in header_order if columns[bare][0] != time_column]
    if not names:
        raise RecordError(f"{path}: no elevation column besides {time_name!r}")
    series = []
    for name in names:
        if name not in columns:
            raise RecordError(f"{path}: no column {name!r}, the columns are {list(columns)}")
        column, unit = columns[name]
        numbers = pd.to_numeric(table[column], errors="coerce")
        text = table[column].astype(str).str.strip()
        unreadable = numbers.isna() & ~(table[column].isna() | text.str.lower().isin(["nan", "", "na", "null"]))
        if unreadable.any():
            row = int(np.flatnonzero(unreadable.to_numpy())[0])
            raise RecordError(
                f"{path}: column {name!r} holds {table[column].iloc[row]!r} in data row {row + 1}, expected a number"
            )
        factor = _variable_factor(unit, units, path, name, "column") if unit is not None else _length_factor(units or "m")
        series.append(numbers.to_numpy(np.float64) * factor)
    return RawRecord(path=path, time=seconds, start=start, eta=np.stack(series), names=tuple(names), time_name=time_name)


def _not_a_time(pd, value) -> bool:
    try:
        pd.to_datetime(value, utc=True, format="ISO8601")
    except (ValueError, TypeError):
        return True
    return False


# ----------------------------------------------------------------------------- resampling


def resample_record(raw: RawRecord, dt: float, *, max_gap: float = 2.0) -> BuoyRecord:
    """Put a raw record on the uniform step ``dt``, mark and fill its gaps (module docstring).

    Args:
        raw: The record as read.
        dt: Target time step [s] (the model's).
        max_gap: Longest gap [s] a window may contain; a longer one splits the record.

    Returns:
        The :class:`BuoyRecord`; its time axis starts at the first source sample.

    Raises:
        RecordError: On a non-positive ``dt`` or ``max_gap``, or a buoy with no run of at
            least four measured samples.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise RecordError(f"{raw.path}: time step must be positive, got {dt!r}")
    if not (math.isfinite(max_gap) and max_gap >= 0):
        raise RecordError(f"{raw.path}: max_gap must be >= 0 seconds, got {max_gap!r}")
    source_step = float(np.median(np.diff(raw.time)))
    n = int(math.floor(raw.time[-1] / dt + 1e-9)) + 1
    time = np.arange(n) * dt
    eta = np.zeros((raw.n_buoys, n))
    valid = np.zeros((raw.n_buoys, n), dtype=bool)
    holes = np.flatnonzero(np.diff(raw.time) > _TIME_GAP_FACTOR * source_step)
    for buoy in range(raw.n_buoys):
        for first, stop in _runs(np.isfinite(raw.eta[buoy]), holes):
            if stop - first < _MIN_RUN:
                continue
            run_time, run_eta = raw.time[first:stop], raw.eta[buoy, first:stop]
            if dt > source_step * 1.05:
                run_eta = _anti_alias(run_eta, source_step, dt)
            inside = (time >= run_time[0] - 1e-9) & (time <= run_time[-1] + 1e-9)
            if inside.any():
                from scipy.interpolate import CubicSpline

                eta[buoy, inside] = CubicSpline(run_time, run_eta)(time[inside])
                valid[buoy, inside] = True
        if not valid[buoy].any():
            raise RecordError(f"{raw.path}: series {raw.names[buoy]!r} has no run of {_MIN_RUN} measured samples")
        measured = np.flatnonzero(valid[buoy])
        eta[buoy, ~valid[buoy]] = np.interp(time[~valid[buoy]], time[measured], eta[buoy, measured])
    segments = _segments(valid, int(math.floor(max_gap / dt + 1e-9)))
    return BuoyRecord(
        path=raw.path,
        time=time,
        dt=float(dt),
        start=raw.start,
        eta=eta,
        valid=valid,
        names=raw.names,
        segments=segments,
        max_gap=float(max_gap),
        positions=raw.positions,
    )


def _runs(mask: np.ndarray, holes: np.ndarray) -> list[tuple[int, int]]:
    """``(first, stop)`` ranges where ``mask`` holds, also broken after each index of ``holes``."""
    mask = np.asarray(mask, dtype=bool)
    broken = np.zeros(mask.size, dtype=bool)
    broken[np.asarray(holes, dtype=np.int64) + 1] = True
    starts = np.flatnonzero(mask & (np.r_[True, ~mask[:-1]] | broken))
    stops = np.flatnonzero(mask & np.r_[~mask[1:] | broken[1:], True]) + 1
    return [(int(first), int(stop)) for first, stop in zip(starts, stops)]


def _anti_alias(values: np.ndarray, source_step: float, dt: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    cutoff = _ANTI_ALIAS_FRACTION * 0.5 / dt  # Hz
    sos = butter(_ANTI_ALIAS_ORDER, cutoff, fs=1.0 / source_step, output="sos")
    padlen = min(3 * (2 * len(sos) + 1), values.size - 1)
    return sosfiltfilt(sos, values, padlen=padlen)


def _segments(valid: np.ndarray, max_gap_samples: int) -> tuple[tuple[int, int], ...]:
    """Index ranges between the gaps of more than ``max_gap_samples`` on any buoy; leading
    and trailing gaps of any length are cut off (nothing measured on one side)."""
    n = valid.shape[1]
    usable = np.ones(n, dtype=bool)
    for row in valid:
        measured = np.flatnonzero(row)
        usable[: measured[0]] = False
        usable[measured[-1] + 1 :] = False
        for first, stop in _runs(~row, np.zeros(0, dtype=np.int64)):
            if stop - first > max_gap_samples:
                usable[first:stop] = False
    return tuple(_runs(usable, np.zeros(0, dtype=np.int64)))
