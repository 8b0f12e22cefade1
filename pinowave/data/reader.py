"""The reader of the HDF5 wave store (:class:`WaveStore`); the layout is :mod:`pinowave.data.layout`.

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
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from pinowave.data.layout import (
    CASE_FIELDS,
    FIELD_DTYPES,
    FIELD_NAMES,
    FUTURE_FIELDS,
    MEASURED_FIELDS,
    METADATA_DTYPES,
    PROGRESS_GROUP,
    READABLE_SCHEMA_VERSIONS,
    SPLIT_CODES,
    STABILIZATION_FIELDS,
    Grid,
    RadarSettings,
    SampleMetadata,
    StoreError,
    StoreLayout,
    describe_shape,
    validate_layout,
)
from pinowave.data.output_files import io_reason
from pinowave.sensors import RadarInstrument


def _field_group(file: h5py.File, names: tuple[str, ...], where: str, why: str) -> bool:
    """Whether the fields ``names``, which only make sense together, are in ``file``.

    Raises:
        StoreError: If some of them are there and others not (naming the first missing one).
    """
    present = [name in file for name in names]
    if any(present) and not all(present):
        missing = names[present.index(False)]
        raise StoreError(f"{where}: field {missing!r} is missing ({why})")
    return all(present)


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


def read_layout(file: h5py.File, where: str) -> StoreLayout:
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
    for name, (dtype, _, _) in METADATA_DTYPES.items():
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
        # files written before the noise was recorded have none: 0
        instrument = {"noise_std": 0.0} if "radar_noise_std" not in file.attrs else {}
        for name in (item.name for item in dataclasses.fields(RadarInstrument)):
            if name not in instrument:
                instrument[name] = float(_attribute(file, f"radar_{name}", where))
        radar = RadarSettings(t=np.asarray(_dataset(file, "t_radar", where)[()], dtype=np.float64), **instrument)
    has_eta = _field_group(file, ("eta", "phis"), where, "ground truth needs both eta and phis")
    t_future = None
    if _field_group(file, FUTURE_FIELDS, where, "the future record needs both"):
        t_future = np.asarray(_dataset(file, "t_future", where)[()], dtype=np.float64)
    present_stabilization = _field_group(file, STABILIZATION_FIELDS, where, "the stabilisation record needs all three")
    present_measured = _field_group(file, MEASURED_FIELDS, where, "imported measurements need both")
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
        stabilization=present_stabilization,
        measured=present_measured,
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
                f"{where}: field {name!r} has shape {dataset.shape}, expected {describe_shape(name, sizes)}"
            )
    return layout


def open_hdf5(path: Path, mode: str, where: str, **options: Any) -> h5py.File:
    if not path.exists():
        raise StoreError(f"{where}: no such file")
    if not path.is_file() or not h5py.is_hdf5(path):
        raise StoreError(f"{where}: not an HDF5 file")
    try:
        return h5py.File(path, mode, **options)
    except OSError as error:
        raise StoreError(f"{where}: cannot be opened ({io_reason(error)})") from None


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
        with open_hdf5(self.path, "r", self._where) as file:
            if PROGRESS_GROUP in file:
                raise StoreError(f"{self._where}: unfinished partial file (resume the generator to complete it)")
            self.layout = read_layout(file, self._where)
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
            self._file = open_hdf5(self.path, "r", self._where)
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
            name: np.empty((indices.size, *self.layout.field_shape(name)[1:]), FIELD_DTYPES.get(name, np.float32))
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
