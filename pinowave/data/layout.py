"""The layout of the HDF5 wave store: what a dataset file holds and how it is checked.

One file per dataset (schema in ``README.md, "Dataset file"``, the single documented layout).
:class:`StoreLayout` describes a file completely: the saved grid, the per-sample metadata,
the sensor layout and which optional records it holds. :mod:`pinowave.data.writer` creates
a file from a layout, :mod:`pinowave.data.reader` reads the layout back from a file; both
check it with :func:`validate_layout`, so a file that does not match its own header is
refused with one line naming the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pinowave.errors import PinowaveError
from pinowave.sensors import SENSOR_CASES, RadarInstrument

SCHEMA_VERSION: int = 2
"""Value of the root attribute ``pinowave_schema`` this module writes."""


READABLE_SCHEMA_VERSIONS: tuple[int, ...] = (1, 2)
"""Versions this module reads. Version 2 added the optional future record (``t_future``,
``eta_future``, ``phis_future``), the per-sample stabilisation record
(``stabilization_level``, ``energy_removed``) and the record of imported measurements
(``buoy_valid``, ``window_start``); a version-1 file is a version-2 file without them."""


SPLIT_CODES: dict[str, int] = {"train": 0, "val": 1, "test": 2}
"""Split names and their codes in the ``split`` variable."""


FIELD_NAMES: tuple[str, ...] = (
    "buoy_eta",
    "radar_intensity",
    "calibration_eta",
    "eta",
    "phis",
    "eta_future",
    "phis_future",
    "stabilization_level",
    "energy_removed",
    "energy_drift",
    "buoy_valid",
    "window_start",
)
"""Per-sample arrays a store may hold."""


FUTURE_FIELDS: tuple[str, ...] = ("eta_future", "phis_future")


STABILIZATION_FIELDS: tuple[str, ...] = ("stabilization_level", "energy_removed", "energy_drift")


MEASURED_FIELDS: tuple[str, ...] = ("buoy_valid", "window_start")
"""Fields of imported measurements (``pinowave import``): which buoy samples were measured
(1) and which are gap fillers (0), and where each window starts in the record."""


CASE_FIELDS: dict[str, tuple[str, ...]] = {name: case.fields for name, case in SENSOR_CASES.items()}
"""Fields each reconstruction case needs (paper case A: buoys, case B: radar + calibration);
declared by the cases themselves (:mod:`pinowave.sensors.cases`)."""


PROGRESS_GROUP = "_progress"


UNIFORM_GRID_RTOL = 1e-6


FIELD_INFO: dict[str, tuple[tuple[str, ...], str, str]] = {
    "buoy_eta": (("sample", "buoy", "t"), "m", "buoy surface elevation time series"),
    "radar_intensity": (("sample", "x", "t_radar"), "1", "radar backscatter intensity snapshots"),
    "calibration_eta": (("sample", "t"), "m", "calibration buoy surface elevation time series"),
    "eta": (("sample", "x", "t"), "m", "surface elevation"),
    "phis": (("sample", "x", "t"), "m^2/s", "surface velocity potential"),
    "eta_future": (("sample", "x", "t_future"), "m", "surface elevation after the record (forecast truth)"),
    "phis_future": (("sample", "x", "t_future"), "m^2/s", "surface velocity potential after the record"),
    "stabilization_level": (
        ("sample",),
        "1",
        "HOSM stabilisation level that acted on the sample (0: none, all-mode run)",
    ),
    "energy_removed": (
        ("sample",),
        "1",
        "wave energy removed by the stabilisation filter, relative to the initial energy",
    ),
    "energy_drift": (
        ("sample",),
        "1",
        "largest relative change of the wave energy over the saved record and future",
    ),
    "buoy_valid": (("sample", "buoy", "t"), "1", "1 where buoy_eta was measured, 0 where it fills a gap"),
    "window_start": (("sample",), "s", "start of the window after the first sample of the imported record"),
}


FIELD_DTYPES: dict[str, type] = {
    "stabilization_level": np.int8,
    "energy_removed": np.float64,
    "energy_drift": np.float64,
    "buoy_valid": np.int8,
    "window_start": np.float64,
}
"""Fields that are not float32."""


FIELD_FILL: dict[str, Any] = {
    "stabilization_level": -1,
    "energy_removed": np.nan,
    "energy_drift": np.nan,
    "window_start": np.nan,
}


DIMENSION_SIZE_NAMES = {
    "sample": "n_samples",
    "buoy": "n_buoys",
    "x": "nx",
    "t": "nt",
    "t_radar": "n_snapshots",
    "t_future": "nt_future",
}


class StoreError(PinowaveError):
    """A wave store file is missing, malformed, inconsistent or used wrongly.

    The message is one line that names the file and the field or attribute at fault.
    """


@dataclass(frozen=True)
class Grid:
    """The saved space-time grid of every sample.

    Attributes:
        x: Positions [m], shape ``(nx,)``, uniform and increasing; x = 0 at the radar antenna.
        t: Times [s], shape ``(nt,)``, uniform and increasing; t = 0 at the end of relaxation.
        depth: Water depth [m] (``math.inf`` for deep water).
    """

    x: np.ndarray
    t: np.ndarray
    depth: float

    @property
    def nx(self) -> int:
        return int(self.x.shape[0])

    @property
    def nt(self) -> int:
        return int(self.t.shape[0])

    @property
    def dx(self) -> float:
        """Grid spacing [m]."""
        return float(self.x[1] - self.x[0]) if self.nx > 1 else math.nan

    @property
    def dt(self) -> float:
        """Time step [s]."""
        return float(self.t[1] - self.t[0]) if self.nt > 1 else math.nan


@dataclass(frozen=True)
class RadarSettings(RadarInstrument):
    """How a file's radar snapshots were taken: the instrument (:class:`RadarInstrument`,
    stored as attributes ``radar_<name>``) and the snapshot times.

    Attributes:
        t: Snapshot times [s], shape ``(n_snapshots,)``.
    """

    t: np.ndarray = dataclasses.field(kw_only=True)


@dataclass(frozen=True)
class SampleMetadata:
    """Per-sample descriptors, each an array of shape ``(n_samples,)``.

    Attributes:
        peak_wavelength: Lp [m], float64, NaN where unknown (real data).
        steepness: epsilon = k_p Hs / 2, float64, NaN where unknown.
        hs: Requested significant wave height 2 epsilon / k_p of the initial linear sea [m],
            float64, NaN where unknown.
        seed: Random-phase seed, int64, -1 for real data.
        split: 0 train, 1 val, 2 test, int8 (:data:`SPLIT_CODES`).
    """

    peak_wavelength: np.ndarray
    steepness: np.ndarray
    hs: np.ndarray
    seed: np.ndarray
    split: np.ndarray

    def __len__(self) -> int:
        return int(self.seed.shape[0])

    def subset(self, indices: np.ndarray) -> SampleMetadata:
        """The metadata of the samples ``indices``, in that order."""
        return SampleMetadata(*(getattr(self, name)[indices] for name in METADATA_DTYPES))

    @classmethod
    def unknown(cls, split: Sequence[int] | np.ndarray) -> SampleMetadata:
        """Metadata for real measurements: Lp, epsilon, Hs NaN, seeds -1, the given split codes."""
        split = np.asarray(split, dtype=np.int8)
        nan = np.full(split.shape, np.nan)
        return cls(nan, nan.copy(), nan.copy(), np.full(split.shape, -1, dtype=np.int64), split)


METADATA_DTYPES: dict[str, tuple[type, str, str]] = {
    "peak_wavelength": (np.float64, "m", "peak wavelength Lp of the initial spectrum"),
    "steepness": (np.float64, "1", "steepness epsilon = k_p Hs / 2"),
    "hs": (np.float64, "m", "requested significant wave height 2 epsilon / k_p of the initial linear sea"),
    "seed": (np.int64, "1", "random-phase seed (-1 for real data)"),
    "split": (np.int8, "1", "dataset split"),
}


@dataclass(frozen=True)
class StoreLayout:
    """Everything about a store except the per-sample arrays: what the writer creates.

    Attributes:
        grid: The saved grid.
        metadata: Per-sample descriptors; their length is the number of samples.
        buoy_index: Grid indices of the buoys ``(n_buoys,)``, or None for a file without buoy
            series.
        radar: Radar settings, or None for a file without radar snapshots.
        calibration_index: Grid index of the calibration buoy (required with radar data).
        ground_truth: Whether the file holds ``eta`` and ``phis``.
        source: Free-text provenance ("pinowave HOSM" for generated data).
        generator_config: JSON of the generation config, None for real data.
        t_future: Times [s] of the future record ``(nt_future,)`` (after ``grid.t``, same
            step), or None for a file without ``eta_future`` and ``phis_future``.
        stabilization: Whether the file records ``stabilization_level`` and
            ``energy_removed`` per sample.
        measured: Whether the file holds imported measurements with ``buoy_valid`` and
            ``window_start`` (needs buoy data).
        record_start: ISO 8601 time (UTC) of the first sample of the imported record, if
            known (root attribute ``record_start``).
    """

    grid: Grid
    metadata: SampleMetadata
    buoy_index: np.ndarray | None = None
    radar: RadarSettings | None = None
    calibration_index: int | None = None
    ground_truth: bool = False
    source: str = "pinowave HOSM"
    generator_config: str | None = None
    t_future: np.ndarray | None = None
    stabilization: bool = False
    measured: bool = False
    record_start: str | None = None

    @property
    def n_samples(self) -> int:
        return len(self.metadata)

    @property
    def fields(self) -> tuple[str, ...]:
        """Names of the per-sample arrays of this layout, in schema order."""
        present = set()
        if self.buoy_index is not None:
            present.add("buoy_eta")
        if self.radar is not None:
            present.update(("radar_intensity", "calibration_eta"))
        if self.ground_truth:
            present.update(("eta", "phis"))
        if self.t_future is not None:
            present.update(FUTURE_FIELDS)
        if self.stabilization:
            present.update(STABILIZATION_FIELDS)
        if self.measured:
            present.update(MEASURED_FIELDS)
        return tuple(name for name in FIELD_NAMES if name in present)

    def dimension_sizes(self) -> dict[str, int]:
        sizes = {"sample": self.n_samples, "x": self.grid.nx, "t": self.grid.nt}
        if self.buoy_index is not None:
            sizes["buoy"] = int(self.buoy_index.shape[0])
        if self.radar is not None:
            sizes["t_radar"] = int(self.radar.t.shape[0])
        if self.t_future is not None:
            sizes["t_future"] = int(self.t_future.shape[0])
        return sizes

    def data_bytes(self) -> int:
        """Bytes of all per-sample arrays of the file (its size, less metadata)."""
        return sum(
            math.prod(self.field_shape(name)) * np.dtype(FIELD_DTYPES.get(name, np.float32)).itemsize
            for name in self.fields
        )

    def field_shape(self, name: str) -> tuple[int, ...]:
        sizes = self.dimension_sizes()
        return tuple(sizes[dim] for dim in FIELD_INFO[name][0])


def describe_shape(name: str, sizes: Mapping[str, int]) -> str:
    dims = FIELD_INFO[name][0]
    symbolic = ", ".join(DIMENSION_SIZE_NAMES[dim] for dim in dims)
    numeric = ", ".join(str(sizes[dim]) for dim in dims)
    return f"({symbolic}) = ({numeric})"


def validate_layout(layout: StoreLayout, where: str) -> None:
    """Check a layout for internal consistency; raise :class:`StoreError` naming the problem.

    Args:
        layout: The layout to check.
        where: File name used in messages.
    """
    grid = layout.grid
    for axis_name, axis in (("x", grid.x), ("t", grid.t)):
        if axis.ndim != 1 or axis.shape[0] < 2 or not np.all(np.isfinite(axis)):
            raise StoreError(
                f"{where}: coordinate {axis_name!r} must be 1-D, finite, with >= 2 points, got shape {axis.shape}"
            )
        steps = np.diff(axis)
        if not np.all(steps > 0) or np.ptp(steps) > UNIFORM_GRID_RTOL * abs(steps[0]):
            raise StoreError(f"{where}: coordinate {axis_name!r} must be uniform and increasing")
    if not (grid.depth > 0):
        raise StoreError(f"{where}: attribute 'depth' must be positive, got {grid.depth!r}")
    n = layout.n_samples
    for name, (dtype, _, _) in METADATA_DTYPES.items():
        values = getattr(layout.metadata, name)
        if values.shape != (n,):
            raise StoreError(f"{where}: field {name!r} has shape {values.shape}, expected (n_samples,) = ({n},)")
        if values.dtype != dtype:
            raise StoreError(f"{where}: field {name!r} has dtype {values.dtype}, expected {np.dtype(dtype)}")
    bad_split = ~np.isin(layout.metadata.split, list(SPLIT_CODES.values()))
    if bad_split.any():
        raise StoreError(
            f"{where}: field 'split' holds {int(layout.metadata.split[bad_split][0])}, expected 0 (train), 1 (val) or 2 (test)"
        )
    if layout.buoy_index is not None:
        index = layout.buoy_index
        if index.ndim != 1 or index.shape[0] < 1 or index.dtype != np.int64:
            raise StoreError(
                f"{where}: field 'buoy_index' must be a non-empty 1-D int64 array, got shape {index.shape} {index.dtype}"
            )
        if index.min() < 0 or index.max() >= grid.nx or np.any(np.diff(index) <= 0):
            raise StoreError(
                f"{where}: field 'buoy_index' must be increasing indices in [0, {grid.nx}), got {index.tolist()}"
            )
    if layout.radar is not None:
        if layout.calibration_index is None:
            raise StoreError(f"{where}: radar data needs a calibration buoy (calibration_index)")
        radar_t = layout.radar.t
        if radar_t.ndim != 1 or radar_t.shape[0] < 1 or not np.all(np.diff(radar_t) > 0):
            raise StoreError(f"{where}: coordinate 't_radar' must be 1-D and increasing, got shape {radar_t.shape}")
    if layout.t_future is not None:
        future = layout.t_future
        if not layout.ground_truth:
            raise StoreError(f"{where}: a future record (t_future) needs the ground truth eta and phis")
        if future.ndim != 1 or future.shape[0] < 1 or not np.all(np.isfinite(future)):
            raise StoreError(f"{where}: coordinate 't_future' must be 1-D, finite, non-empty, got shape {future.shape}")
        steps = np.diff(np.concatenate((grid.t[-1:], future)))
        if not np.all(steps > 0) or np.ptp(steps) > UNIFORM_GRID_RTOL * abs(steps[0]) * 10:
            raise StoreError(f"{where}: coordinate 't_future' must continue 't' with the same uniform step")
    if layout.measured and layout.buoy_index is None:
        raise StoreError(f"{where}: imported measurements (buoy_valid) need buoy data (buoy_index)")
    if layout.calibration_index is not None and not 0 <= layout.calibration_index < grid.nx:
        raise StoreError(f"{where}: calibration buoy index {layout.calibration_index} is outside [0, {grid.nx})")
    if layout.generator_config is not None:
        try:
            json.loads(layout.generator_config)
        except json.JSONDecodeError as error:
            raise StoreError(f"{where}: generator_config is not valid JSON ({error})") from None
