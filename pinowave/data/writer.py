"""The writer of the HDF5 wave store (:class:`WaveStoreWriter`); the layout is :mod:`pinowave.data.layout`.

Writer contract: samples are written into ``PATH.part`` together with a per-sample status
(pending / written / dropped). ``PATH.part`` itself appears whole: the empty file is built as
``PATH.new.part`` and renamed. An interrupted run leaves the partial file; a new writer with
the same layout (and generator config) resumes it, one with a different layout refuses,
naming the first difference. :meth:`WaveStoreWriter.finalize` removes the progress record,
compacts away dropped samples and renames the file to ``PATH`` in one ``os.replace``, so
``PATH`` only ever exists complete.
"""

from __future__ import annotations

import json
import os
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from pinowave.data.layout import (
    FIELD_DTYPES,
    FIELD_FILL,
    FIELD_INFO,
    METADATA_DTYPES,
    PROGRESS_GROUP,
    SCHEMA_VERSION,
    SPLIT_CODES,
    StoreError,
    StoreLayout,
    describe_shape,
    validate_layout,
)
from pinowave.data.output_files import (
    PART_SUFFIX,
    check_output_path,
    close_quietly,
    disk_size,
    free_bytes,
    fsync,
    io_reason,
    write_failure,
)
from pinowave.data.reader import open_hdf5, read_layout
from pinowave.physics.constants import GRAVITY

_PENDING, _WRITTEN, _DROPPED = 0, 1, 2


# No raw-data chunk cache in the writer: a chunk (one sample of a field) then goes to the
# disk inside the assignment, where a full disk raises; from HDF5's cache it would be
# written when an object is freed, where h5py can only print the error (and, on a full
# disk, the process may crash at exit).
_WRITE_THROUGH: dict[str, Any] = {"rdcc_nbytes": 0}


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

    for name, (dtype, units, long_name) in METADATA_DTYPES.items():
        dataset = file.create_dataset(name, data=getattr(layout.metadata, name).astype(dtype))
        _set_variable_attributes(dataset, units, long_name)
        attach(dataset, ("sample",))
    file["split"].attrs["flag_values"] = np.array(list(SPLIT_CODES.values()), dtype=np.int8)
    file["split"].attrs["flag_meanings"] = " ".join(SPLIT_CODES)

    for name in layout.fields:
        dims, units, long_name = FIELD_INFO[name]
        shape = layout.field_shape(name)
        if len(shape) == 1:  # one number per sample: a small contiguous vector
            dataset = file.create_dataset(
                name, shape=shape, dtype=FIELD_DTYPES.get(name, np.float32), fillvalue=FIELD_FILL.get(name)
            )
        else:
            # Every chunk gets its place when the file is created, none when a sample is
            # written: a run killed mid-sample then leaves no orphaned chunk behind, and a
            # resumed file equals an uninterrupted one byte for byte. The file therefore
            # takes its whole size on disk when it is created (du: 4.1 of 4.1 GB for the
            # paper design a minute in), which the free-space check asks for up front.
            allocate_early = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
            allocate_early.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
            dataset = file.create_dataset(
                name,
                shape=shape,
                dtype=FIELD_DTYPES.get(name, np.float32),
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
    file.attrs["gravity"] = GRAVITY  # the simulator's, recorded for readers of the file
    file.attrs["source"] = layout.source
    if layout.generator_config is not None:
        file.attrs["generator_config"] = layout.generator_config
    if layout.record_start is not None:
        file.attrs["record_start"] = layout.record_start
    if layout.radar is not None:
        for name, value in layout.radar.instrument().items():
            file.attrs[f"radar_{name}"] = value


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
        for name in ("t", *stored.radar.instrument()):
            checks.append((f"radar.{name}", getattr(stored.radar, name), getattr(requested.radar, name)))
    for name in METADATA_DTYPES:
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
        # where the empty partial file is built before it becomes PATH.part
        self.skeleton_path = self.path.with_name(self.path.name + ".new" + PART_SUFFIX)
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
        # a skeleton left by a run killed while creating it holds no samples
        self.skeleton_path.unlink(missing_ok=True)
        if self.part_path.exists() and self.overwrite and not self._partial_file_matches():
            self.part_path.unlink()
        if self.part_path.exists():
            try:
                file = open_hdf5(self.part_path, "r+", where, **_WRITE_THROUGH)
            except StoreError as error:
                raise StoreError(f"{error}; it cannot be resumed: delete it or pass --overwrite") from None
            try:
                if PROGRESS_GROUP not in file or "status" not in file[PROGRESS_GROUP]:
                    raise StoreError(f"{where}: partial file has no progress record; delete it or pass --overwrite")
                try:
                    stored = read_layout(file, where)
                except StoreError as error:
                    raise StoreError(f"{error}; delete it or pass --overwrite") from None
                difference = _first_layout_difference(stored, self.layout)
                if difference:
                    raise StoreError(
                        f"{where}: existing partial file was written with different settings ({difference}); "
                        "delete it or pass --overwrite"
                    )
                status = np.asarray(file[PROGRESS_GROUP]["status"][()], dtype=np.int8)
                reasons = {
                    int(k): v for k, v in json.loads(file[PROGRESS_GROUP].attrs.get("drop_reasons", "{}")).items()
                }
                checksums = None
                if "checksum" in file[PROGRESS_GROUP]:
                    checksums = np.asarray(file[PROGRESS_GROUP]["checksum"][()], dtype=np.uint32)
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
                raise StoreError(f"{self.path}: cannot create its folder ({io_reason(error)})") from None
            self._check_free_space(self.layout.data_bytes())
            skeleton = self.skeleton_path
            try:
                file = h5py.File(skeleton, "w", **_WRITE_THROUGH)
            except OSError as error:
                raise StoreError(f"{skeleton}: cannot be created ({io_reason(error)})") from None
            try:
                _create_file(file, self.layout)
                progress = file.create_group(PROGRESS_GROUP)
                progress.create_dataset("status", data=np.zeros(self.layout.n_samples, dtype=np.int8))
                progress.create_dataset("checksum", data=np.zeros(self.layout.n_samples, dtype=np.uint32))
                progress.attrs["drop_reasons"] = "{}"
                # Start the samples from the file as it is on disk, exactly as a resumed run
                # does: HDF5 forgets the free space of a session when the file closes, so a
                # run that kept the creating session open would place later metadata elsewhere
                # than one resumed after a kill, and the two files would differ in their bytes.
                file.close()
                # HDF5 writes its metadata over the whole creation: a kill in the middle
                # leaves a file it cannot open again. PATH.part therefore only ever appears
                # whole, by rename.
                fsync(skeleton)
                os.replace(skeleton, self.part_path)
                fsync(self.part_path.parent)
                file = open_hdf5(self.part_path, "r+", where, **_WRITE_THROUGH)
            except BaseException as error:
                close_quietly(file)
                skeleton.unlink(missing_ok=True)
                self.part_path.unlink(missing_ok=True)
                if isinstance(error, OSError):
                    raise StoreError(f"{where}: cannot be written ({io_reason(error)})") from None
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
                if PROGRESS_GROUP not in file or "status" not in file[PROGRESS_GROUP]:
                    return False
                return not _first_layout_difference(read_layout(file, str(self.part_path)), self.layout)
        except (OSError, StoreError):
            return False

    def _check_free_space(self, needed: int) -> None:
        """StoreError before any work if the output's folder cannot hold what is left to write."""
        free = free_bytes(self.part_path.parent)
        if free >= 0 and needed > free:
            raise StoreError(
                f"{self.path}: needs about {disk_size(needed)} more on disk, "
                f"{self.part_path.parent} has {disk_size(free)} free"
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
        self._file = file = open_hdf5(self.part_path, "r+", where, **_WRITE_THROUGH)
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
            close_quietly(file)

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
            file[PROGRESS_GROUP].attrs["drop_reasons"] = json.dumps(
                {str(k): v for k, v in sorted(progress.reasons.items())}
            )
        # rewriting the whole small vectors keeps the record consistent after any interruption
        try:
            file[PROGRESS_GROUP]["status"][...] = progress.status
            if progress.checksums is not None:
                file[PROGRESS_GROUP]["checksum"][...] = progress.checksums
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
            values = np.asarray(values, dtype=FIELD_DTYPES.get(name, np.float32))
            expected_shape = (indices.size, *self.layout.field_shape(name)[1:])
            if values.shape != expected_shape:
                raise StoreError(
                    f"{where}: field {name!r} has shape {values.shape}, expected "
                    f"{describe_shape(name, {**sizes, 'sample': indices.size})}"
                )
            arrays[name] = values
        order = np.argsort(indices)
        sorted_indices = indices[order]
        contiguous = sorted_indices.size and sorted_indices[-1] - sorted_indices[0] + 1 == sorted_indices.size
        needed = sum(values.nbytes for values in arrays.values())
        free = free_bytes(self.part_path.parent)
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
            free = free_bytes(self.part_path.parent)
            space = f" ({self.part_path.parent} has {disk_size(free)} free)" if free >= 0 else ""
            raise StoreError(
                f"{self.part_path}: {lost.size} samples did not reach the disk{space} (first: {int(lost[0])}); "
                f"{self.path} is untouched: free space and rerun the same command to resume"
            )
        file = self._file
        if dropped.size == 0:
            try:
                del file[PROGRESS_GROUP]
                file.attrs["dropped_samples"] = dropped_record
            except OSError as error:
                raise self._io_error(error, "finishing the file") from None
            self.close()
            fsync(self.part_path)
            os.replace(self.part_path, self.path)
            fsync(self.path.parent)
            return self.path
        kept = np.flatnonzero(progress.status == _WRITTEN)
        compact_layout = replace(self.layout, metadata=metadata.subset(kept))
        compact_path = self.path.with_name(self.path.name + ".compact" + PART_SUFFIX)
        free = free_bytes(self.part_path.parent)
        if 0 <= free < compact_layout.data_bytes():
            raise StoreError(
                f"{self.path}: leaving out the {dropped.size} dropped samples needs about "
                f"{disk_size(compact_layout.data_bytes())} on disk, {self.part_path.parent} has {disk_size(free)} "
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
        fsync(compact_path)
        os.replace(compact_path, self.path)
        fsync(self.path.parent)
        self.part_path.unlink()
        return self.path
