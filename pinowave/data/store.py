"""The HDF5 wave store: one file per dataset, written by :class:`WaveStoreWriter`, read by
:class:`WaveStore` (schema in ``README.md, "Dataset file"``, the single documented layout).

Reader contract (stable; the DataModule is built on it)::

    store = WaveStore("data.h5")         # validates the header, keeps no file handle open
    len(store)                           # number of samples
    store.cases                          # frozenset of {"buoy", "radar"} the file supports
    store.require("buoy")                # StoreError if a case's fields are missing
    store.has_ground_truth               # eta and phis present
    store.indices("train")               # int64 sample indices of a split ("train"/"val"/"test")
    store.metadata.peak_wavelength       # (n_samples,) float64 [m]; also .steepness, .hs, .seed, .split
    store.grid.x, .t, .dx, .dt, .depth   # saved grid [m], [s]
    store.buoy_index, store.buoy_x       # (n_buoys,) grid indices and positions [m]
    store.calibration_index, .calibration_x
    store.radar                          # RadarSettings (snapshot times, antenna, c1, c2) or None
    store.read(i, ("buoy_eta", "eta"))   # {"buoy_eta": (n_buoys, nt) float32, "eta": (nx, nt) float32}

The h5py handle is opened on the first :meth:`WaveStore.read` in the process that reads,
and reopened after a fork or unpickling, so one ``WaveStore`` can be handed to DataLoader
workers.

Writer contract: samples are written into ``PATH.part`` together with a per-sample status
(pending / written / dropped). An interrupted run leaves the partial file; a new writer with
the same layout (and generator config) resumes it, one with a different layout refuses,
naming the first difference. :meth:`WaveStoreWriter.finalize` removes the progress record,
compacts away dropped samples and renames the file to ``PATH`` in one ``os.replace``, so
``PATH`` only ever exists complete.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from pinowave.errors import PinowaveError, first_line

SCHEMA_VERSION: int = 2
"""Value of the root attribute ``pinowave_schema`` this module writes."""

READABLE_SCHEMA_VERSIONS: tuple[int, ...] = (1, 2)
"""Versions this module reads. Version 2 added the optional future record (``t_future``,
``eta_future``, ``phis_future``), the per-sample stabilisation record
(``stabilization_level``, ``energy_removed``) and the record of imported measurements
(``buoy_valid``, ``window_start``); a version-1 file is a version-2 file without them."""

GRAVITY_ATTRIBUTE: float = 9.81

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

CASE_FIELDS: dict[str, tuple[str, ...]] = {
    "buoy": ("buoy_eta",),
    "radar": ("radar_intensity", "calibration_eta"),
}
"""Fields each reconstruction case needs (paper case A: buoys, case B: radar + calibration)."""

PART_SUFFIX = ".part"
_PROGRESS_GROUP = "_progress"
_PENDING, _WRITTEN, _DROPPED = 0, 1, 2
# No raw-data chunk cache in the writer: a chunk (one sample of a field) then goes to the
# disk inside the assignment, where a full disk raises; from HDF5's cache it would be
# written when an object is freed, where h5py can only print the error (and, on a full
# disk, the process may crash at exit).
_WRITE_THROUGH: dict[str, Any] = {"rdcc_nbytes": 0}
_UNIFORM_GRID_RTOL = 1e-6

_FIELD_INFO: dict[str, tuple[tuple[str, ...], str, str]] = {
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
_FIELD_DTYPES: dict[str, type] = {
    "stabilization_level": np.int8,
    "energy_removed": np.float64,
    "energy_drift": np.float64,
    "buoy_valid": np.int8,
    "window_start": np.float64,
}
"""Fields that are not float32."""
_FIELD_FILL: dict[str, Any] = {
    "stabilization_level": -1,
    "energy_removed": np.nan,
    "energy_drift": np.nan,
    "window_start": np.nan,
}
_DIMENSION_SIZE_NAMES = {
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
class RadarSettings:
    """How the radar snapshots were taken.

    Attributes:
        t: Snapshot times [s], shape ``(n_snapshots,)``.
        antenna_height: Antenna height above still water [m].
        c1: Tilt-modulation scale (calibration constant).
        c2: Tilt-modulation offset (calibration constant).
        interval: Rotation period between snapshots [s].
        noise_std: Standard deviation of the additive intensity noise (0 if none or unknown).
    """

    t: np.ndarray
    antenna_height: float
    c1: float
    c2: float
    interval: float
    noise_std: float = 0.0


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
        return SampleMetadata(*(getattr(self, name)[indices] for name in _METADATA_DTYPES))

    @classmethod
    def unknown(cls, split: Sequence[int] | np.ndarray) -> SampleMetadata:
        """Metadata for real measurements: Lp, epsilon, Hs NaN, seeds -1, the given split codes."""
        split = np.asarray(split, dtype=np.int8)
        nan = np.full(split.shape, np.nan)
        return cls(nan, nan.copy(), nan.copy(), np.full(split.shape, -1, dtype=np.int64), split)


_METADATA_DTYPES: dict[str, tuple[type, str, str]] = {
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
            math.prod(self.field_shape(name)) * np.dtype(_FIELD_DTYPES.get(name, np.float32)).itemsize
            for name in self.fields
        )

    def field_shape(self, name: str) -> tuple[int, ...]:
        sizes = self.dimension_sizes()
        return tuple(sizes[dim] for dim in _FIELD_INFO[name][0])


def _describe_shape(name: str, sizes: Mapping[str, int]) -> str:
    dims = _FIELD_INFO[name][0]
    symbolic = ", ".join(_DIMENSION_SIZE_NAMES[dim] for dim in dims)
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
        if not np.all(steps > 0) or np.ptp(steps) > _UNIFORM_GRID_RTOL * abs(steps[0]):
            raise StoreError(f"{where}: coordinate {axis_name!r} must be uniform and increasing")
    if not (grid.depth > 0):
        raise StoreError(f"{where}: attribute 'depth' must be positive, got {grid.depth!r}")
    n = layout.n_samples
    for name, (dtype, _, _) in _METADATA_DTYPES.items():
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
        if not np.all(steps > 0) or np.ptp(steps) > _UNIFORM_GRID_RTOL * abs(steps[0]) * 10:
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


# ----------------------------------------------------------------------------- file layout


def _set_variable_attributes(dataset: h5py.Dataset, units: str, long_name: str) -> None:
    dataset.attrs["units"] = units
    dataset.attrs["long_name"] = long_name


def _create_file(file: h5py.File, layout: StoreLayout) -> None:
    """Create every dataset and attribute of ``layout``; per-sample fields are left unfilled."""
    from pinowave import __version__

    grid = layout.grid
    sizes = layout.dimension_sizes()
    scales: dict[str, h5py.Dataset] = {}

    def scale(name: str, values: np.ndarray, units: str, long_name: str) -> None:
        dataset = file.create_dataset(name, data=values)
        _set_variable_attributes(dataset, units, long_name)
        dataset.make_scale(name)
        scales[name] = dataset

    scale("sample", np.arange(sizes["sample"], dtype=np.int64), "1", "sample number")
    scale("x", grid.x.astype(np.float64), "m", "distance from the radar antenna")
    scale("t", grid.t.astype(np.float64), "s", "time after relaxation")
    if layout.buoy_index is not None:
        scale("buoy", np.arange(sizes["buoy"], dtype=np.int64), "1", "buoy number")
    if layout.radar is not None:
        scale("t_radar", layout.radar.t.astype(np.float64), "s", "time of radar snapshot")
    if layout.t_future is not None:
        scale("t_future", layout.t_future.astype(np.float64), "s", "time after relaxation, after the record")

    def attach(dataset: h5py.Dataset, dims: Sequence[str]) -> None:
        for axis, dim in enumerate(dims):
            dataset.dims[axis].attach_scale(scales[dim])

    if layout.buoy_index is not None:
        buoy_x = file.create_dataset("buoy_x", data=grid.x[layout.buoy_index].astype(np.float64))
        _set_variable_attributes(buoy_x, "m", "buoy position")
        attach(buoy_x, ("buoy",))
        buoy_index = file.create_dataset("buoy_index", data=layout.buoy_index.astype(np.int64))
        _set_variable_attributes(buoy_index, "1", "buoy position as index into x")
        attach(buoy_index, ("buoy",))

    for name, (dtype, units, long_name) in _METADATA_DTYPES.items():
        dataset = file.create_dataset(name, data=getattr(layout.metadata, name).astype(dtype))
        _set_variable_attributes(dataset, units, long_name)
        attach(dataset, ("sample",))
    file["split"].attrs["flag_values"] = np.array(list(SPLIT_CODES.values()), dtype=np.int8)
    file["split"].attrs["flag_meanings"] = " ".join(SPLIT_CODES)

    for name in layout.fields:
        dims, units, long_name = _FIELD_INFO[name]
        shape = layout.field_shape(name)
        if len(shape) == 1:  # one number per sample: a small contiguous vector
            dataset = file.create_dataset(
                name, shape=shape, dtype=_FIELD_DTYPES.get(name, np.float32), fillvalue=_FIELD_FILL.get(name)
            )
        else:
            # Every chunk gets its place when the file is created, none when a sample is
            # written: a run killed mid-sample then leaves no orphaned chunk behind, and a
            # resumed file equals an uninterrupted one byte for byte. No fill value is
            # written, so the file stays sparse until the samples arrive.
            allocate_early = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
            allocate_early.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
            dataset = file.create_dataset(
                name,
                shape=shape,
                dtype=_FIELD_DTYPES.get(name, np.float32),
                chunks=(1, *shape[1:]),
                dcpl=allocate_early,
            )
        _set_variable_attributes(dataset, units, long_name)
        attach(dataset, dims)
    if layout.radar is not None:
        calibration = file["calibration_eta"]
        calibration.attrs["x"] = float(grid.x[layout.calibration_index])
        calibration.attrs["x_index"] = np.int64(layout.calibration_index)

    file.attrs["pinowave_schema"] = np.int64(SCHEMA_VERSION)
    file.attrs["pinowave_version"] = __version__
    file.attrs["depth"] = float(grid.depth)
    file.attrs["gravity"] = GRAVITY_ATTRIBUTE
    file.attrs["source"] = layout.source
    if layout.generator_config is not None:
        file.attrs["generator_config"] = layout.generator_config
    if layout.record_start is not None:
        file.attrs["record_start"] = layout.record_start
    if layout.radar is not None:
        file.attrs["radar_antenna_height"] = float(layout.radar.antenna_height)
        file.attrs["radar_c1"] = float(layout.radar.c1)
        file.attrs["radar_c2"] = float(layout.radar.c2)
        file.attrs["radar_interval"] = float(layout.radar.interval)
        file.attrs["radar_noise_std"] = float(layout.radar.noise_std)


def _dataset(file: h5py.File, name: str, where: str) -> h5py.Dataset:
    item = file.get(name)
    if not isinstance(item, h5py.Dataset):
        raise StoreError(f"{where}: field {name!r} is missing")
    return item


def _attribute(file: h5py.File, name: str, where: str) -> Any:
    if name not in file.attrs:
        raise StoreError(f"{where}: root attribute {name!r} is missing")
    value = file.attrs[name]
    return value.decode() if isinstance(value, bytes) else value


def _read_layout(file: h5py.File, where: str) -> StoreLayout:
    """Read and validate the header (everything but the per-sample fields) of an open file."""
    if "pinowave_schema" not in file.attrs:
        raise StoreError(f"{where}: not a pinowave wave store (root attribute 'pinowave_schema' is missing)")
    version = int(file.attrs["pinowave_schema"])
    if version not in READABLE_SCHEMA_VERSIONS:
        readable = ", ".join(str(v) for v in READABLE_SCHEMA_VERSIONS)
        raise StoreError(f"{where}: schema version {version}, this pinowave reads versions {readable}")
    grid = Grid(
        x=np.asarray(_dataset(file, "x", where)[()], dtype=np.float64),
        t=np.asarray(_dataset(file, "t", where)[()], dtype=np.float64),
        depth=float(_attribute(file, "depth", where)),
    )
    metadata_arrays = {}
    for name, (dtype, _, _) in _METADATA_DTYPES.items():
        dataset = _dataset(file, name, where)
        if not np.can_cast(dataset.dtype, dtype, casting="same_kind"):
            raise StoreError(f"{where}: field {name!r} has dtype {dataset.dtype}, expected {np.dtype(dtype)}")
        metadata_arrays[name] = np.asarray(dataset[()]).astype(dtype)
    metadata = SampleMetadata(**metadata_arrays)
    n = len(metadata)
    sample = _dataset(file, "sample", where)
    if sample.shape != (n,):
        raise StoreError(f"{where}: field 'sample' has shape {sample.shape}, expected (n_samples,) = ({n},)")

    buoy_index = None
    if "buoy_index" in file:
        buoy_index = np.asarray(file["buoy_index"][()]).astype(np.int64)
    radar = None
    calibration_index = None
    if "calibration_eta" in file:
        if "x_index" not in file["calibration_eta"].attrs:
            raise StoreError(f"{where}: field 'calibration_eta' lacks its attribute 'x_index'")
        calibration_index = int(file["calibration_eta"].attrs["x_index"])
    if "radar_intensity" in file:
        radar = RadarSettings(
            t=np.asarray(_dataset(file, "t_radar", where)[()], dtype=np.float64),
            antenna_height=float(_attribute(file, "radar_antenna_height", where)),
            c1=float(_attribute(file, "radar_c1", where)),
            c2=float(_attribute(file, "radar_c2", where)),
            interval=float(_attribute(file, "radar_interval", where)),
            noise_std=float(file.attrs.get("radar_noise_std", 0.0)),
        )
    has_eta, has_phis = "eta" in file, "phis" in file
    if has_eta != has_phis:
        missing = "phis" if has_eta else "eta"
        raise StoreError(f"{where}: field {missing!r} is missing (ground truth needs both eta and phis)")
    t_future = None
    present_future = [name for name in FUTURE_FIELDS if name in file]
    if present_future:
        if len(present_future) != len(FUTURE_FIELDS):
            missing = next(name for name in FUTURE_FIELDS if name not in file)
            raise StoreError(f"{where}: field {missing!r} is missing (the future record needs both)")
        t_future = np.asarray(_dataset(file, "t_future", where)[()], dtype=np.float64)
    present_stabilization = [name for name in STABILIZATION_FIELDS if name in file]
    if present_stabilization and len(present_stabilization) != len(STABILIZATION_FIELDS):
        missing = next(name for name in STABILIZATION_FIELDS if name not in file)
        raise StoreError(f"{where}: field {missing!r} is missing (the stabilisation record needs both)")
    present_measured = [name for name in MEASURED_FIELDS if name in file]
    if present_measured and len(present_measured) != len(MEASURED_FIELDS):
        missing = next(name for name in MEASURED_FIELDS if name not in file)
        raise StoreError(f"{where}: field {missing!r} is missing (imported measurements need both)")
    layout = StoreLayout(
        grid=grid,
        metadata=metadata,
        buoy_index=buoy_index,
        radar=radar,
        calibration_index=calibration_index,
        ground_truth=has_eta,
        source=str(_attribute(file, "source", where)),
        generator_config=_attribute(file, "generator_config", where) if "generator_config" in file.attrs else None,
        t_future=t_future,
        stabilization=bool(present_stabilization),
        measured=bool(present_measured),
        record_start=_attribute(file, "record_start", where) if "record_start" in file.attrs else None,
    )
    if "calibration_eta" in file and radar is None:
        raise StoreError(f"{where}: field 'radar_intensity' is missing (calibration_eta without radar data)")
    validate_layout(layout, where)
    sizes = layout.dimension_sizes()
    for name in layout.fields:
        dataset = _dataset(file, name, where)
        expected = layout.field_shape(name)
        if dataset.shape != expected:
            raise StoreError(
                f"{where}: field {name!r} has shape {dataset.shape}, expected {_describe_shape(name, sizes)}"
            )
    return layout


def _open_hdf5(path: Path, mode: str, where: str, **options: Any) -> h5py.File:
    if not path.exists():
        raise StoreError(f"{where}: no such file")
    if not path.is_file() or not h5py.is_hdf5(path):
        raise StoreError(f"{where}: not an HDF5 file")
    try:
        return h5py.File(path, mode, **options)
    except OSError as error:
        raise StoreError(f"{where}: cannot be opened ({_io_reason(error)})") from None


# ----------------------------------------------------------------------------- reader


class WaveStore:
    """Lazy, fork-safe reader of a complete wave store file.

    The constructor reads and validates the header (grid, metadata, sensor layout, field
    shapes) and closes the file again; :meth:`read` opens it on first use in the current
    process. Pickling (DataLoader workers with the spawn method) and forking (the default on
    Linux) both lead to a fresh handle in the new process.

    Args:
        path: File written by :class:`WaveStoreWriter`.

    Raises:
        StoreError: If the file is missing, not HDF5, not a complete pinowave store, of
            another schema version, or inconsistent (one line naming the field).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._where = str(path)
        with _open_hdf5(self.path, "r", self._where) as file:
            if _PROGRESS_GROUP in file:
                raise StoreError(f"{self._where}: unfinished partial file (resume the generator to complete it)")
            self.layout = _read_layout(file, self._where)
        self._file: h5py.File | None = None
        self._file_pid: int | None = None

    # ------------------------------------------------------------------ header
    def __len__(self) -> int:
        return self.layout.n_samples

    def __repr__(self) -> str:
        return (
            f"WaveStore({self._where!r}, n_samples={len(self)}, cases={sorted(self.cases)}, "
            f"ground_truth={self.has_ground_truth}, nx={self.grid.nx}, nt={self.grid.nt})"
        )

    @property
    def grid(self) -> Grid:
        """Saved grid (x [m], t [s], dx, dt, depth)."""
        return self.layout.grid

    @property
    def metadata(self) -> SampleMetadata:
        """Per-sample Lp, steepness, hs, seed, split as numpy arrays."""
        return self.layout.metadata

    @property
    def fields(self) -> tuple[str, ...]:
        """Per-sample arrays present in the file."""
        return self.layout.fields

    @property
    def has_ground_truth(self) -> bool:
        """Whether ``eta`` and ``phis`` are stored (synthetic data)."""
        return self.layout.ground_truth

    @property
    def cases(self) -> frozenset[str]:
        """Reconstruction cases whose inputs are all present: a subset of {"buoy", "radar"}."""
        return frozenset(case for case, needed in CASE_FIELDS.items() if set(needed) <= set(self.fields))

    def supports(self, case: str) -> bool:
        """Whether the file holds every field of ``case`` ("buoy" or "radar")."""
        self._known_case(case)
        return case in self.cases

    def require(self, case: str) -> None:
        """Raise :class:`StoreError` unless the file supports ``case``."""
        self._known_case(case)
        missing = [name for name in CASE_FIELDS[case] if name not in self.fields]
        if missing:
            raise StoreError(f"{self._where}: field {missing[0]!r} is missing, needed for case {case!r}")

    def _known_case(self, case: str) -> None:
        if case not in CASE_FIELDS:
            raise StoreError(f"{self._where}: unknown case {case!r}, expected one of {sorted(CASE_FIELDS)}")

    @property
    def buoy_index(self) -> np.ndarray:
        """Grid indices of the buoys, int64 ``(n_buoys,)`` (empty without buoy data)."""
        index = self.layout.buoy_index
        return np.zeros(0, dtype=np.int64) if index is None else index

    @property
    def buoy_x(self) -> np.ndarray:
        """Buoy positions [m], ``(n_buoys,)``."""
        return self.grid.x[self.buoy_index]

    @property
    def calibration_index(self) -> int | None:
        """Grid index of the calibration buoy of the radar case (None without radar data)."""
        return self.layout.calibration_index

    @property
    def calibration_x(self) -> float | None:
        """Position of the calibration buoy [m] (None without radar data)."""
        index = self.layout.calibration_index
        return None if index is None else float(self.grid.x[index])

    @property
    def radar(self) -> RadarSettings | None:
        """Radar snapshot times and settings, or None without radar data."""
        return self.layout.radar

    @property
    def t_future(self) -> np.ndarray | None:
        """Times [s] of the future record (``eta_future``, ``phis_future``), None without one."""
        return self.layout.t_future

    @property
    def has_future(self) -> bool:
        """Whether the ground truth continues after the record (``eta_future``, ``phis_future``)."""
        return self.layout.t_future is not None

    @property
    def stabilization_level(self) -> np.ndarray | None:
        """Stabilisation level per sample, int8 ``(n_samples,)`` (0: none acted), None if not recorded."""
        return self._whole_vector("stabilization_level")

    @property
    def energy_removed(self) -> np.ndarray | None:
        """Energy the stabilisation removed per sample relative to its initial energy, float64
        ``(n_samples,)``, None if not recorded."""
        return self._whole_vector("energy_removed")

    @property
    def energy_drift(self) -> np.ndarray | None:
        """Largest relative change of each sample's wave energy over the saved record (and
        future), float64 ``(n_samples,)``, None if not recorded."""
        return self._whole_vector("energy_drift")

    @property
    def buoy_measured(self) -> bool:
        """Whether the buoy series are imported measurements with a gap mask (``buoy_valid``)."""
        return self.layout.measured

    @property
    def window_start(self) -> np.ndarray | None:
        """Start of each window after the first sample of the imported record [s], float64
        ``(n_samples,)``, None for a file that was not imported."""
        return self._whole_vector("window_start")

    @property
    def record_start(self) -> str | None:
        """ISO 8601 time (UTC) of the first sample of the imported record, if known."""
        return self.layout.record_start

    def _whole_vector(self, name: str) -> np.ndarray | None:
        if name not in self.fields:
            return None
        return np.asarray(self._handle()[name][()])

    @property
    def generator_config(self) -> dict[str, Any] | None:
        """The generation config as a dict, None for real data."""
        config = self.layout.generator_config
        return None if config is None else json.loads(config)

    def indices(self, split: str | int) -> np.ndarray:
        """Sample indices of one split, int64, increasing.

        Args:
            split: "train", "val", "test" or their codes 0, 1, 2.
        """
        if isinstance(split, str):
            if split not in SPLIT_CODES:
                raise StoreError(f"{self._where}: unknown split {split!r}, expected one of {list(SPLIT_CODES)}")
            code = SPLIT_CODES[split]
        else:
            code = int(split)
            if code not in SPLIT_CODES.values():
                raise StoreError(f"{self._where}: unknown split code {split!r}, expected 0, 1 or 2")
        return np.flatnonzero(self.metadata.split == code).astype(np.int64)

    # ------------------------------------------------------------------ data
    def _handle(self) -> h5py.File:
        if self._file is None or self._file_pid != os.getpid():
            # A handle inherited through fork belongs to the parent: leave it alone, open ours.
            self._file = _open_hdf5(self.path, "r", self._where)
            self._file_pid = os.getpid()
        return self._file

    def _check_fields(self, fields: Iterable[str]) -> tuple[str, ...]:
        fields = (fields,) if isinstance(fields, str) else tuple(fields)
        for name in fields:
            if name not in FIELD_NAMES:
                raise StoreError(f"{self._where}: unknown field {name!r}, expected one of {list(FIELD_NAMES)}")
            if name not in self.fields:
                raise StoreError(f"{self._where}: field {name!r} is missing")
        return fields

    def read(
        self, index: int, fields: Iterable[str] | str | None = None, *, check_finite: bool = False
    ) -> dict[str, np.ndarray]:
        """Arrays of one sample.

        Args:
            index: Sample index in ``[0, len(self))`` (negative counts from the end).
            fields: Names from :data:`FIELD_NAMES`; all present fields if None.
            check_finite: Raise :class:`StoreError` if a returned array holds NaN or inf.

        Returns:
            Dict of float32 arrays: ``buoy_eta`` ``(n_buoys, nt)`` [m], ``radar_intensity``
            ``(nx, n_snapshots)`` [1], ``calibration_eta`` ``(nt,)`` [m], ``eta`` ``(nx, nt)``
            [m], ``phis`` ``(nx, nt)`` [m^2/s], ``eta_future`` and ``phis_future``
            ``(nx, nt_future)``, ``buoy_valid`` ``(n_buoys, nt)`` (int8), and 0-d
            ``stabilization_level`` (int8), ``energy_removed``, ``energy_drift`` and
            ``window_start`` (float64).
        """
        fields = self.fields if fields is None else self._check_fields(fields)
        n = len(self)
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not -n <= index < n:
            raise StoreError(f"{self._where}: sample index {index!r} is outside [0, {n})")
        index = int(index) % n
        file = self._handle()
        arrays = {name: np.asarray(file[name][index]) for name in fields}
        if check_finite:
            for name, values in arrays.items():
                if not np.isfinite(values).all():
                    raise StoreError(f"{self._where}: field {name!r} of sample {index} contains NaN or inf")
        return arrays

    def read_many(
        self, indices: Sequence[int] | np.ndarray, fields: Iterable[str] | str | None = None
    ) -> dict[str, np.ndarray]:
        """Arrays of several samples stacked along a first axis, in the order given."""
        indices = np.asarray(indices, dtype=np.int64)
        fields = self.fields if fields is None else self._check_fields(fields)
        stacked = {
            name: np.empty((indices.size, *self.layout.field_shape(name)[1:]), _FIELD_DTYPES.get(name, np.float32))
            for name in fields
        }
        for row, index in enumerate(indices):
            for name, values in self.read(int(index), fields).items():
                stacked[name][row] = values
        return stacked

    def check_finite(self, fields: Iterable[str] | str | None = None) -> None:
        """Scan whole fields for NaN or inf; raise :class:`StoreError` naming the first bad sample."""
        fields = self.fields if fields is None else self._check_fields(fields)
        file = self._handle()
        for name in fields:
            dataset = file[name]
            block = max(1, int(2**25 // max(1, np.prod(dataset.shape[1:]) * 4)))
            for start in range(0, dataset.shape[0], block):
                finite = (
                    np.isfinite(dataset[start : start + block])
                    .reshape(min(block, dataset.shape[0] - start), -1)
                    .all(axis=1)
                )
                if not finite.all():
                    raise StoreError(
                        f"{self._where}: field {name!r} of sample {start + int(np.argmin(finite))} contains NaN or inf"
                    )

    def close(self) -> None:
        """Close the handle of this process (reopened by the next read)."""
        if self._file is not None and self._file_pid == os.getpid():
            self._file.close()
        self._file = None
        self._file_pid = None

    def __enter__(self) -> WaveStore:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_file"] = None
        state["_file_pid"] = None
        return state


# ----------------------------------------------------------------------------- writer


@dataclass
class DroppedSample:
    """A sample that was planned but not saved."""

    index: int
    reason: str


@dataclass
class _Progress:
    status: np.ndarray
    reasons: dict[int, str] = field(default_factory=dict)
    # CRC-32 of each written sample's arrays; None for a partial file of an older pinowave
    checksums: np.ndarray | None = None


def _sample_checksum(arrays: Mapping[str, np.ndarray], row: int, names: Sequence[str]) -> int:
    """CRC-32 over the bytes of one sample's arrays, in the layout's field order."""
    checksum = 0
    for name in names:
        checksum = zlib.crc32(np.ascontiguousarray(arrays[name][row]).tobytes(), checksum)
    return checksum


def _close_quietly(file: h5py.File) -> None:
    try:
        file.close()
    except Exception:  # noqa: BLE001 - an earlier error is the one to report
        pass


def _fsync(path: Path) -> None:
    """Flush a file (or a folder's entry list) to the disk before a rename is relied on."""
    try:
        descriptor = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass  # some file systems cannot fsync a folder
    finally:
        os.close(descriptor)


def _free_bytes(folder: Path) -> int:
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return -1


def _disk_size(n_bytes: float) -> str:
    """A byte count as people read it on a disk: 512 B, 88 kB, 17 MB, 4.2 GB (binary units)."""
    for unit, scale in (("GB", 2**30), ("MB", 2**20), ("kB", 2**10)):
        if n_bytes >= scale:
            value = n_bytes / scale
            return f"{value:.1f} {unit}" if value < 10 else f"{value:.0f} {unit}"
    return f"{n_bytes:.0f} B"


def _io_reason(error: BaseException) -> str:
    """The first line of an I/O error's message (HDF5's run over several)."""
    return first_line(error)


def write_failure(path: Path, action: str, error: BaseException, then: str) -> StoreError:
    """The one-line error of a failed write: what failed and why, the free space left in the
    file's folder (a full disk is the usual cause), and what happens now (``then``)."""
    path = Path(path)
    free = _free_bytes(path.parent)
    space = f"; {path.parent} has {_disk_size(free)} free" if free >= 0 else ""
    return StoreError(f"{path}: {action} failed ({_io_reason(error)}){space}; {then}")


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, dict):
        flat: dict[str, Any] = {}
        for key, item in value.items():
            flat.update(_flatten(item, f"{prefix}.{key}" if prefix else str(key)))
        return flat or {prefix: {}}
    return {prefix: value}


def _first_config_difference(stored: str, requested: str) -> str | None:
    old, new = _flatten(json.loads(stored)), _flatten(json.loads(requested))
    for key in sorted(set(old) | set(new)):
        if old.get(key, "<absent>") != new.get(key, "<absent>"):
            return f"{key} is {json.dumps(old.get(key, '<absent>'))} there, {json.dumps(new.get(key, '<absent>'))} now"
    return None


def _first_layout_difference(stored: StoreLayout, requested: StoreLayout) -> str | None:
    if (stored.generator_config is None) != (requested.generator_config is None):
        return "generator config present in only one of them"
    if stored.generator_config is not None:
        difference = _first_config_difference(stored.generator_config, requested.generator_config)
        if difference:
            return f"generator config key {difference}"
    checks: list[tuple[str, Any, Any]] = [
        ("x", stored.grid.x, requested.grid.x),
        ("t", stored.grid.t, requested.grid.t),
        ("depth", stored.grid.depth, requested.grid.depth),
        ("buoy_index", stored.buoy_index, requested.buoy_index),
        ("calibration_index", stored.calibration_index, requested.calibration_index),
        ("ground_truth", stored.ground_truth, requested.ground_truth),
        ("source", stored.source, requested.source),
        ("radar", stored.radar is None, requested.radar is None),
        ("t_future", stored.t_future, requested.t_future),
        ("stabilization", stored.stabilization, requested.stabilization),
        ("measured", stored.measured, requested.measured),
        ("record_start", stored.record_start, requested.record_start),
    ]
    if stored.radar is not None and requested.radar is not None:
        for name in ("t", "antenna_height", "c1", "c2", "interval", "noise_std"):
            checks.append((f"radar.{name}", getattr(stored.radar, name), getattr(requested.radar, name)))
    for name in _METADATA_DTYPES:
        checks.append((name, getattr(stored.metadata, name), getattr(requested.metadata, name)))
    for name, old, new in checks:
        if isinstance(old, np.ndarray) or isinstance(new, np.ndarray):
            same = (
                old is not None
                and new is not None
                and np.shape(old) == np.shape(new)
                and np.array_equal(old, new, equal_nan=True)
            )
        else:
            same = old == new
        if not same:
            return f"{name} differs"
    return None


def check_output_path(path: Path, *, overwrite: bool) -> None:
    """StoreError unless ``path`` can become a new output file: not a folder, not existing
    (unless ``overwrite``), below a writable folder (missing folders are created later).

    Every writer calls it before any work is done, so a bad path costs nothing.
    """
    path = Path(path)
    if path.is_dir():
        raise StoreError(f"{path}: is a folder, expected a file path")
    if path.exists() and not overwrite:
        raise StoreError(f"{path}: already exists; pass --overwrite (overwrite=True) to replace it")
    check_output_folder(path.parent, str(path))


def check_output_folder(folder: Path, label: str) -> None:
    """StoreError (message starting with ``label``) unless ``folder`` is, or can be created
    as, a writable folder: its nearest existing ancestor must be a writable folder."""
    folder = Path(folder)
    existing = next((p for p in (folder, *folder.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise StoreError(f"{label}: {existing} is a file, not a folder")
    if existing is None:
        return
    try:  # a real probe: os.access says yes to root even on /proc or a read-only mount
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as error:
        raise StoreError(f"{label}: folder {existing} is not writable ({error.strerror or error})") from None


class WaveStoreWriter:
    """Atomic, resumable writer of a wave store.

    Use as a context manager::

        with WaveStoreWriter("data.h5", layout) as writer:
            for batch in plan:
                if writer.is_pending(batch).all():
                    writer.write(batch, buoy_eta=..., eta=..., ...)
            writer.finalize()

    Samples go into ``PATH.part`` with a status per sample; each :meth:`write` or
    :meth:`drop` is flushed before it returns, so after an interruption (exception, Ctrl-C,
    killed process) a writer opened with the same layout resumes where the last one stopped.
    Leaving the ``with`` block without :meth:`finalize` keeps the partial file.

    Args:
        path: Final file path. ``PATH.part`` is the partial file next to it.
        layout: Grid, metadata, sensors, provenance of the file (see :class:`StoreLayout`).
        overwrite: Replace an existing complete ``PATH`` (only at :meth:`finalize`, so the old
            file survives a failed run) and discard a partial file written with other
            settings instead of refusing it (one with the same settings is resumed: its
            samples are those a new run computes, so rerunning a failed ``--overwrite``
            command resumes it).
        resumable: Whether a failed write may be resumed by rerunning the command (the
            message says so); ``False`` for writers that delete their partial file on error.

    Raises:
        StoreError: If ``PATH`` exists and ``overwrite`` is false, if the layout is
            inconsistent, or if an existing partial file was written with a different layout
            or generator config (naming the first difference) or cannot be read.
    """

    def __init__(
        self, path: str | os.PathLike[str], layout: StoreLayout, *, overwrite: bool = False, resumable: bool = True
    ) -> None:
        self.path = Path(path)
        self.part_path = self.path.with_name(self.path.name + PART_SUFFIX)
        self.layout = layout
        self.overwrite = overwrite
        self.resumable = resumable
        self.resumed = False
        self._file: h5py.File | None = None
        self._progress: _Progress | None = None
        validate_layout(layout, str(self.path))
        check_output_path(self.path, overwrite=overwrite)  # before any work is done

    # ------------------------------------------------------------------ open / close
    def open(self) -> WaveStoreWriter:
        """Create or resume the partial file (called by ``__enter__``)."""
        if self._file is not None:
            return self
        where = str(self.part_path)
        if self.part_path.exists() and self.overwrite and not self._partial_file_matches():
            self.part_path.unlink()
        if self.part_path.exists():
            file = _open_hdf5(self.part_path, "r+", where, **_WRITE_THROUGH)
            try:
                if _PROGRESS_GROUP not in file or "status" not in file[_PROGRESS_GROUP]:
                    raise StoreError(f"{where}: partial file has no progress record; delete it or pass --overwrite")
                try:
                    stored = _read_layout(file, where)
                except StoreError as error:
                    raise StoreError(f"{error}; delete it or pass --overwrite") from None
                difference = _first_layout_difference(stored, self.layout)
                if difference:
                    raise StoreError(
                        f"{where}: existing partial file was written with different settings ({difference}); "
                        "delete it or pass --overwrite"
                    )
                status = np.asarray(file[_PROGRESS_GROUP]["status"][()], dtype=np.int8)
                reasons = {
                    int(k): v for k, v in json.loads(file[_PROGRESS_GROUP].attrs.get("drop_reasons", "{}")).items()
                }
                checksums = None
                if "checksum" in file[_PROGRESS_GROUP]:
                    checksums = np.asarray(file[_PROGRESS_GROUP]["checksum"][()], dtype=np.uint32)
            except BaseException:
                file.close()
                raise
            self._progress = _Progress(status=status, reasons=reasons, checksums=checksums)
            self._file = file
            self.resumed = True
            # samples an earlier run marked written but whose data never reached the disk
            # (a full disk, a killed writer) are simulated again
            self._reopen_and_verify()
            # the file is sparse (its chunks are placed, not written): count the written blocks
            self._check_free_space(self.layout.data_bytes() - self.part_path.stat().st_blocks * 512)
        else:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as error:
                raise StoreError(f"{self.path}: cannot create its folder ({_io_reason(error)})") from None
            self._check_free_space(self.layout.data_bytes())
            try:
                file = h5py.File(self.part_path, "w", **_WRITE_THROUGH)
            except OSError as error:
                raise StoreError(f"{where}: cannot be created ({_io_reason(error)})") from None
            try:
                _create_file(file, self.layout)
                progress = file.create_group(_PROGRESS_GROUP)
                progress.create_dataset("status", data=np.zeros(self.layout.n_samples, dtype=np.int8))
                progress.create_dataset("checksum", data=np.zeros(self.layout.n_samples, dtype=np.uint32))
                progress.attrs["drop_reasons"] = "{}"
                # Start the samples from the file as it is on disk, exactly as a resumed run
                # does: HDF5 forgets the free space of a session when the file closes, so a
                # run that kept the creating session open would place later metadata elsewhere
                # than one resumed after a kill, and the two files would differ in their bytes.
                file.close()
                file = _open_hdf5(self.part_path, "r+", where, **_WRITE_THROUGH)
            except BaseException as error:
                _close_quietly(file)
                self.part_path.unlink(missing_ok=True)
                if isinstance(error, OSError):
                    raise StoreError(f"{where}: cannot be written ({_io_reason(error)})") from None
                raise
            self._progress = _Progress(
                status=np.zeros(self.layout.n_samples, dtype=np.int8),
                checksums=np.zeros(self.layout.n_samples, dtype=np.uint32),
            )
            self._file = file
        return self

    def _partial_file_matches(self) -> bool:
        """Whether PATH.part was written with this layout (then even ``overwrite`` resumes it:
        the samples it holds are those a new run would compute)."""
        try:
            with h5py.File(self.part_path, "r") as file:
                if _PROGRESS_GROUP not in file or "status" not in file[_PROGRESS_GROUP]:
                    return False
                return not _first_layout_difference(_read_layout(file, str(self.part_path)), self.layout)
        except (OSError, StoreError):
            return False

    def _check_free_space(self, needed: int) -> None:
        """StoreError before any work if the output's folder cannot hold what is left to write."""
        free = _free_bytes(self.part_path.parent)
        if free >= 0 and needed > free:
            raise StoreError(
                f"{self.path}: needs about {_disk_size(needed)} more on disk, "
                f"{self.part_path.parent} has {_disk_size(free)} free"
            )

    def _io_error(self, error: BaseException, action: str) -> StoreError:
        then = (
            "the finished samples are kept: free space and rerun the same command to resume"
            if self.resumable
            else f"nothing was written at {self.path}"
        )
        return write_failure(self.part_path, action, error, then)

    def _reopen_and_verify(self) -> np.ndarray:
        """Close, reopen and re-read every written sample against its checksum.

        Reading through a fresh handle reads what reached the file, not HDF5's caches.
        Samples whose data differ are marked pending again (and so rewritten by a resumed
        run). Returns their indices.
        """
        file, progress = self._require_open()
        where = str(self.part_path)
        self._file = None
        try:
            file.close()
        except OSError as error:
            raise self._io_error(error, "closing the file") from None
        self._file = file = _open_hdf5(self.part_path, "r+", where, **_WRITE_THROUGH)
        if progress.checksums is None:
            return np.zeros(0, dtype=np.int64)
        names = self.layout.fields
        lost = []
        for sample in np.flatnonzero(progress.status == _WRITTEN):
            try:
                arrays = {name: file[name][int(sample)][None] for name in names}
            except OSError:
                lost.append(int(sample))
                continue
            if _sample_checksum(arrays, 0, names) != int(progress.checksums[sample]):
                lost.append(int(sample))
        lost = np.asarray(lost, dtype=np.int64)
        if lost.size:
            try:
                self._set_status(lost, _PENDING)
            except StoreError:
                pass  # the record stays "written", but the next verification finds them again
        return lost

    def close(self) -> None:
        """Close the partial file, keeping it for a later resume."""
        if self._file is not None:
            file, self._file = self._file, None
            try:
                file.close()
            except OSError as error:
                raise self._io_error(error, "closing the file") from None

    def __enter__(self) -> WaveStoreWriter:
        return self.open()

    def __exit__(self, exc_type: object, *exc_info: object) -> None:
        if exc_type is None:
            self.close()
        elif self._file is not None:
            # an error is already on its way: closing must not replace it (or crash)
            file, self._file = self._file, None
            _close_quietly(file)

    # ------------------------------------------------------------------ progress
    def _require_open(self) -> tuple[h5py.File, _Progress]:
        if self._file is None or self._progress is None:
            raise StoreError(f"{self.part_path}: writer is not open (use it as a context manager)")
        return self._file, self._progress

    def _as_indices(self, indices: Sequence[int] | np.ndarray | int) -> np.ndarray:
        indices = np.atleast_1d(np.asarray(indices, dtype=np.int64))
        n = self.layout.n_samples
        if indices.ndim != 1 or (indices.size and (indices.min() < 0 or indices.max() >= n)):
            raise StoreError(f"{self.part_path}: sample indices must lie in [0, {n}), got {indices.tolist()}")
        if np.unique(indices).size != indices.size:
            raise StoreError(f"{self.part_path}: repeated sample indices {indices.tolist()}")
        return indices

    def is_pending(self, indices: Sequence[int] | np.ndarray | int) -> np.ndarray:
        """Boolean array: which of ``indices`` are neither written nor dropped yet."""
        _, progress = self._require_open()
        return progress.status[self._as_indices(indices)] == _PENDING

    @property
    def pending(self) -> np.ndarray:
        """Indices of the samples still to be written or dropped."""
        _, progress = self._require_open()
        return np.flatnonzero(progress.status == _PENDING)

    @property
    def n_written(self) -> int:
        _, progress = self._require_open()
        return int(np.count_nonzero(progress.status == _WRITTEN))

    @property
    def dropped(self) -> list[DroppedSample]:
        """Samples dropped so far (in this run or a resumed one), by index."""
        _, progress = self._require_open()
        return [
            DroppedSample(int(i), progress.reasons.get(int(i), "")) for i in np.flatnonzero(progress.status == _DROPPED)
        ]

    def _set_status(self, indices: np.ndarray, value: int, reasons: Mapping[int, str] | None = None) -> None:
        file, progress = self._require_open()
        progress.status[indices] = value
        if reasons:
            progress.reasons.update(reasons)
            file[_PROGRESS_GROUP].attrs["drop_reasons"] = json.dumps(
                {str(k): v for k, v in sorted(progress.reasons.items())}
            )
        # rewriting the whole small vectors keeps the record consistent after any interruption
        try:
            file[_PROGRESS_GROUP]["status"][...] = progress.status
            if progress.checksums is not None:
                file[_PROGRESS_GROUP]["checksum"][...] = progress.checksums
            file.flush()
        except OSError as error:
            raise self._io_error(error, "recording the progress") from None

    # ------------------------------------------------------------------ writing
    def write(self, indices: Sequence[int] | np.ndarray | int, **fields: np.ndarray) -> None:
        """Write the arrays of some samples and mark them done.

        Args:
            indices: Sample indices ``(b,)``, each still pending.
            **fields: Every field of the layout (:attr:`StoreLayout.fields`), each an array
                ``(b, ...)`` with the per-sample shape of the schema; cast to float32
                (``stabilization_level``, ``buoy_valid`` to int8, ``energy_removed``,
                ``energy_drift``, ``window_start`` to float64).

        Raises:
            StoreError: On a missing, unexpected or misshapen field, or a sample already done.
        """
        file, progress = self._require_open()
        indices = self._as_indices(indices)
        where = str(self.part_path)
        expected = set(self.layout.fields)
        unexpected = sorted(set(fields) - expected)
        if unexpected:
            raise StoreError(f"{where}: field {unexpected[0]!r} is not part of this store's layout {sorted(expected)}")
        missing = sorted(expected - set(fields))
        if missing:
            raise StoreError(f"{where}: field {missing[0]!r} is missing from write()")
        done = indices[progress.status[indices] != _PENDING]
        if done.size:
            raise StoreError(f"{where}: sample {int(done[0])} is already written or dropped")
        arrays = {}
        sizes = self.layout.dimension_sizes()
        for name, values in fields.items():
            values = np.asarray(values, dtype=_FIELD_DTYPES.get(name, np.float32))
            expected_shape = (indices.size, *self.layout.field_shape(name)[1:])
            if values.shape != expected_shape:
                raise StoreError(
                    f"{where}: field {name!r} has shape {values.shape}, expected "
                    f"{_describe_shape(name, {**sizes, 'sample': indices.size})}"
                )
            arrays[name] = values
        order = np.argsort(indices)
        sorted_indices = indices[order]
        contiguous = sorted_indices.size and sorted_indices[-1] - sorted_indices[0] + 1 == sorted_indices.size
        needed = sum(values.nbytes for values in arrays.values())
        free = _free_bytes(self.part_path.parent)
        if 0 <= free < needed:
            raise self._io_error(OSError(28, f"No space left on device: {needed} bytes to write"), "writing samples")
        try:
            for name, values in arrays.items():
                if contiguous:
                    file[name][int(sorted_indices[0]) : int(sorted_indices[-1]) + 1] = values[order]
                else:
                    for row, sample in zip(order, sorted_indices):
                        file[name][int(sample)] = values[row]
        except OSError as error:
            raise self._io_error(error, f"writing samples {sorted_indices.tolist()[:3]}...") from None
        if progress.checksums is not None:
            for row, sample in enumerate(indices):
                progress.checksums[sample] = _sample_checksum(arrays, row, self.layout.fields)
        self._set_status(indices, _WRITTEN)

    def drop(self, indices: Sequence[int] | np.ndarray | int, reason: str) -> None:
        """Mark pending samples as dropped (they will be absent from the final file).

        Args:
            indices: Sample indices to drop.
            reason: One line recorded for the report (e.g. where the simulation diverged).
        """
        _, progress = self._require_open()
        indices = self._as_indices(indices)
        done = indices[progress.status[indices] != _PENDING]
        if done.size:
            raise StoreError(f"{self.part_path}: sample {int(done[0])} is already written or dropped")
        self._set_status(indices, _DROPPED, {int(i): reason for i in indices})

    # ------------------------------------------------------------------ finishing
    def finalize(self) -> Path:
        """Complete the file: drop the progress record, compact dropped samples, rename.

        The root attribute ``dropped_samples`` lists the dropped samples (JSON: Lp, epsilon,
        seed, reason). Afterwards the writer is closed.

        Returns:
            The final path.

        Before anything is renamed, the file is closed, reopened and every sample read back
        against the CRC-32 recorded when it was written; the file and its folder are fsynced
        before and after the rename. A sample that did not reach the disk (a full disk) is
        marked pending again, and ``PATH``, if it exists, is left untouched.

        Raises:
            StoreError: If samples are still pending or did not reach the disk, on an I/O
                error (one line naming the file and the free space), or if ``PATH``
                appeared meanwhile and ``overwrite`` is false.
        """
        file, progress = self._require_open()
        pending = np.flatnonzero(progress.status == _PENDING)
        if pending.size:
            raise StoreError(f"{self.part_path}: {pending.size} samples are still pending (first: {int(pending[0])})")
        if self.path.exists() and not self.overwrite:
            raise StoreError(f"{self.path}: already exists; pass --overwrite (overwrite=True) to replace it")
        dropped = np.flatnonzero(progress.status == _DROPPED)
        metadata = self.layout.metadata
        dropped_record = json.dumps(
            [
                {
                    "peak_wavelength": float(metadata.peak_wavelength[i]),
                    "steepness": float(metadata.steepness[i]),
                    "seed": int(metadata.seed[i]),
                    "reason": progress.reasons.get(int(i), ""),
                }
                for i in dropped
            ]
        )
        if self.path.is_dir():
            raise StoreError(f"{self.path}: is a folder; the finished samples are in {self.part_path}")
        # nothing becomes PATH unless every written sample reads back as it was written
        lost = self._reopen_and_verify()
        if lost.size:
            free = _free_bytes(self.part_path.parent)
            space = f" ({self.part_path.parent} has {_disk_size(free)} free)" if free >= 0 else ""
            raise StoreError(
                f"{self.part_path}: {lost.size} samples did not reach the disk{space} (first: {int(lost[0])}); "
                f"{self.path} is untouched: free space and rerun the same command to resume"
            )
        file = self._file
        if dropped.size == 0:
            try:
                del file[_PROGRESS_GROUP]
                file.attrs["dropped_samples"] = dropped_record
            except OSError as error:
                raise self._io_error(error, "finishing the file") from None
            self.close()
            _fsync(self.part_path)
            os.replace(self.part_path, self.path)
            _fsync(self.path.parent)
            return self.path
        kept = np.flatnonzero(progress.status == _WRITTEN)
        compact_layout = replace(self.layout, metadata=metadata.subset(kept))
        compact_path = self.path.with_name(self.path.name + ".compact" + PART_SUFFIX)
        free = _free_bytes(self.part_path.parent)
        if 0 <= free < compact_layout.data_bytes():
            raise StoreError(
                f"{self.path}: leaving out the {dropped.size} dropped samples needs about "
                f"{_disk_size(compact_layout.data_bytes())} on disk, {self.part_path.parent} has {_disk_size(free)} "
                f"free; the finished samples are in {self.part_path}"
            )
        try:
            with h5py.File(compact_path, "w") as compact:
                _create_file(compact, compact_layout)
                compact.attrs["dropped_samples"] = dropped_record
                for name in self.layout.fields:
                    source = file[name]
                    for new_index, old_index in enumerate(kept):
                        compact[name][new_index] = source[int(old_index)]
            # the compact copy, read back through a fresh handle, must match the checksums
            with h5py.File(compact_path, "r") as compact:
                names = self.layout.fields
                for new_index, old_index in enumerate(kept):
                    arrays = {name: compact[name][new_index][None] for name in names}
                    if (
                        progress.checksums is not None
                        and _sample_checksum(arrays, 0, names) != int(progress.checksums[old_index])
                    ):
                        raise OSError(f"sample {int(old_index)} differs after the copy")
        except OSError as error:
            compact_path.unlink(missing_ok=True)
            raise self._io_error(error, "leaving out the dropped samples") from None
        self.close()
        _fsync(compact_path)
        os.replace(compact_path, self.path)
        _fsync(self.path.parent)
        self.part_path.unlink()
        return self.path
