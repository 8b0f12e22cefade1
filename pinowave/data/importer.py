"""Measured buoy records into a wave store: the data side of ``pinowave import``.

A record (:class:`pinowave.data.records.BuoyRecord`, already on the model's time step) is
cut into windows of ``nt`` samples, ``stride`` apart, each inside one gap-free segment; each
window becomes one sample of a wave store without ground truth (README, "Dataset file"):
``buoy_eta`` (gaps filled), ``buoy_valid`` (which samples were measured) and
``window_start``. Unknown sea-state descriptors are NaN, seeds -1.

Splits are contiguous in time: the last ``test_fraction`` of the windows are the test
split, the ``val_fraction`` before them validation, the rest training. With overlapping
windows (``stride < nt``) the windows before a split boundary that would share samples with
the first window after it are left out, so no measured sample is in two splits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pinowave.data.layout import SPLIT_CODES, Grid, SampleMetadata, StoreLayout
from pinowave.data.records import BuoyRecord, RecordError
from pinowave.data.writer import WaveStoreWriter
from pinowave.physics.regions import central_slices

__all__ = ["ImportGrid", "ImportSummary", "buoy_grid_indices", "write_record_windows"]


@dataclass(frozen=True)
class ImportGrid:
    """The grid of the store a record is imported into.

    Attributes:
        nx: Points along x; ``x = arange(nx) * dx`` [m].
        dx: Spacing [m].
        nt: Samples per window.
        dt: Time step [s].
        depth: Water depth [m].
    """

    nx: int
    dx: float
    nt: int
    dt: float
    depth: float

    def check(self, where: object) -> None:
        for name in ("nx", "nt"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 2:
                raise RecordError(f"{where}: grid {name} must be an integer >= 2, got {value!r}")
        for name in ("dx", "dt", "depth"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise RecordError(f"{where}: {name} must be a positive number, got {value!r}")

    @property
    def x(self) -> np.ndarray:
        return np.arange(self.nx) * float(self.dx)


@dataclass
class ImportSummary:
    """What :func:`write_record_windows` wrote.

    Attributes:
        path: The store.
        windows: Samples written, per split name.
        skipped: Windows left out at split boundaries (overlap).
        sparse: Windows left out because a buoy measured less than half of their central
            time region (mostly gap filler: nothing for the sensor loss to fit).
        gap_fraction: Fraction of the written buoy samples that fill gaps.
        segments: Gap-free segments of the record, and how many of them hold a window.
    """

    path: Path
    windows: dict[str, int]
    skipped: int
    sparse: int
    gap_fraction: float
    segments: tuple[int, int]


def buoy_grid_indices(
    positions: Sequence[float] | np.ndarray,
    grid: ImportGrid,
    *,
    tolerance: float,
    where: object,
    expected: Sequence[int] | None = None,
) -> np.ndarray:
    """Grid indices of buoys at ``positions`` [m], checked against the grid and a model.

    Args:
        positions: Buoy positions [m] in the order of the record's series.
        grid: The store's grid.
        tolerance: Largest distance to a grid point, as a fraction of ``dx``.
        where: Name of the record (messages).
        expected: The model's buoy indices, in its order; None for no model.

    Returns:
        int64 indices ``(n_buoys,)``.

    Raises:
        RecordError: A position off the grid (beyond the tolerance or outside it), positions
            that are not increasing (the model's order is west to east), or positions that
            are not the model's.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 1 or positions.size == 0 or not np.isfinite(positions).all():
        raise RecordError(f"{where}: buoy_x must be a list of finite positions in metres, got {positions.tolist()}")
    indices = np.rint(positions / grid.dx).astype(np.int64)
    for buoy, (position, index) in enumerate(zip(positions, indices)):
        if not 0 <= index < grid.nx:
            raise RecordError(
                f"{where}: buoy_x[{buoy}] = {position:g} m is off the grid [0, {grid.x[-1]:g}] m (nx = {grid.nx}, dx = {grid.dx:g} m)"
            )
        offset = abs(position - index * grid.dx)
        if offset > tolerance * grid.dx:
            raise RecordError(
                f"{where}: buoy_x[{buoy}] = {position:g} m is {offset:.3g} m from the nearest grid point "
                f"{index * grid.dx:g} m (dx = {grid.dx:g} m, tolerance {tolerance * grid.dx:.3g} m)"
            )
    if expected is not None:
        expected = np.asarray(expected, dtype=np.int64)
        if indices.size != expected.size:
            raise RecordError(
                f"{where}: {indices.size} buoy series, the model expects {expected.size} at "
                f"{(expected * grid.dx).tolist()} m"
            )
        if not np.array_equal(indices, expected):
            if np.array_equal(np.sort(indices), expected):
                raise RecordError(
                    f"{where}: buoy_x {positions.tolist()} lists the model's buoys in another order; "
                    f"give the series in the model's order {(expected * grid.dx).tolist()} m"
                )
            buoy = int(np.flatnonzero(indices != expected)[0])
            raise RecordError(
                f"{where}: buoy {buoy} is at {positions[buoy]:g} m, the model's buoy {buoy} is at "
                f"{expected[buoy] * grid.dx:g} m (model buoys at {(expected * grid.dx).tolist()} m)"
            )
    if np.any(np.diff(indices) <= 0):
        raise RecordError(
            f"{where}: buoy_x {positions.tolist()} must be increasing on the grid (one buoy per grid point, west to east)"
        )
    return indices


_MIN_MEASURED = 0.5
_WRITE_BATCH = 256


def _enough_measured(valid: np.ndarray, starts: np.ndarray, nt: int) -> np.ndarray:
    """Whether every buoy measured at least ``_MIN_MEASURED`` of the central time region
    (where the sensor loss looks, ``central_slices``) of each window ``(n,)``."""
    _, central = central_slices(2, nt)
    counts = np.concatenate([np.zeros((valid.shape[0], 1), dtype=np.int64), np.cumsum(valid, axis=1)], axis=1)
    measured = counts[:, starts + central.stop] - counts[:, starts + central.start]  # (n_buoys, n)
    return (measured >= _MIN_MEASURED * (central.stop - central.start)).all(axis=0)


def _splits(starts: np.ndarray, nt: int, val_fraction: float, test_fraction: float, where: object) -> np.ndarray:
    """Split code per window (-1: left out), test the latest, validation before it; the
    windows that would overlap a later split's are left out of the earlier one."""
    for name, value in (("val_fraction", val_fraction), ("test_fraction", test_fraction)):
        if not (isinstance(value, (int, float)) and 0 <= value < 1):
            raise RecordError(f"{where}: {name} must be in [0, 1), got {value!r}")
    if val_fraction + test_fraction >= 1:
        raise RecordError(f"{where}: val_fraction + test_fraction must be < 1, got {val_fraction + test_fraction:g}")
    n = starts.size
    split = np.full(n, -1, dtype=np.int8)
    stop = n  # windows [.., stop) are not assigned yet
    for code, fraction in ((SPLIT_CODES["test"], test_fraction), (SPLIT_CODES["val"], val_fraction)):
        count = min(int(round(fraction * n)), stop)
        if count == 0:
            continue
        split[stop - count : stop] = code
        first_start = starts[stop - count]
        stop -= count
        while stop > 0 and starts[stop - 1] + nt > first_start:  # would share samples
            stop -= 1
    split[:stop] = SPLIT_CODES["train"]
    return split


def write_record_windows(
    record: BuoyRecord,
    out: str | Path,
    *,
    grid: ImportGrid,
    buoy_index: np.ndarray,
    stride: int | None = None,
    val_fraction: float = 0.1,
    test_fraction: float = 0.1,
    overwrite: bool = False,
    source: str | None = None,
) -> ImportSummary:
    """Write the windows of a record into a wave store (module docstring).

    Args:
        record: The record on the grid's time step ``grid.dt``.
        out: Store path (HDF5); written atomically.
        grid: The store's grid.
        buoy_index: Grid index of each of the record's buoys ``(n_buoys,)``.
        stride: Samples between window starts (default ``nt``: windows side by side).
        val_fraction, test_fraction: Shares of the windows in the validation and test
            splits (the latest windows).
        overwrite: Replace an existing store.
        source: The store's ``source`` attribute (default: names the record).

    Returns:
        An :class:`ImportSummary`.

    Raises:
        RecordError: A record too short for one window, or settings that do not fit.
        StoreError: The output cannot be written.
    """
    where = record.path
    grid.check(where)
    if not math.isclose(record.dt, grid.dt, rel_tol=1e-9):
        raise RecordError(f"{where}: record step {record.dt:g} s differs from the grid's {grid.dt:g} s")
    if buoy_index.shape != (record.n_buoys,):
        raise RecordError(f"{where}: {record.n_buoys} buoy series but {buoy_index.size} positions")
    stride = grid.nt if stride is None else stride
    if not isinstance(stride, (int, np.integer)) or stride < 1:
        raise RecordError(f"{where}: stride must be a positive number of samples, got {stride!r}")
    starts = record.window_starts(grid.nt, stride)
    sparse = ~_enough_measured(record.valid, starts, grid.nt)
    starts = starts[~sparse]
    if starts.size == 0:
        longest = record.longest_segment()
        if sparse.any():
            raise RecordError(
                f"{where}: every window has a buoy with less than {_MIN_MEASURED:.0%} of its central samples measured"
            )
        raise RecordError(
            f"{where}: too few samples for one window: the longest stretch without a gap over "
            f"{record.max_gap:g} s has {longest} samples ({longest * record.dt:g} s at {record.dt:g} s), "
            f"a window needs nt = {grid.nt} ({grid.nt * grid.dt:g} s)"
        )
    split = _splits(starts, grid.nt, val_fraction, test_fraction, where)
    keep = split >= 0
    starts, split = starts[keep], split[keep]
    if not (split == SPLIT_CODES["train"]).any():
        raise RecordError(
            f"{where}: {keep.size} windows leave none for training with val_fraction {val_fraction:g} and "
            f"test_fraction {test_fraction:g}{' (overlapping windows are left out at split boundaries)' if stride < grid.nt else ''}; "
            "lower them, or raise --stride"
        )
    n = starts.size
    metadata = SampleMetadata(
        peak_wavelength=np.full(n, np.nan),
        steepness=np.full(n, np.nan),
        hs=np.full(n, np.nan),
        seed=np.full(n, -1, dtype=np.int64),
        split=split,
    )
    layout = StoreLayout(
        grid=Grid(x=grid.x, t=np.arange(grid.nt) * float(grid.dt), depth=float(grid.depth)),
        metadata=metadata,
        buoy_index=np.asarray(buoy_index, dtype=np.int64),
        ground_truth=False,
        source=source or f"pinowave import of {Path(record.path).name}",
        measured=True,
        record_start=record.start,
    )
    measured = 0
    with WaveStoreWriter(out, layout, overwrite=overwrite) as writer:
        pending = writer.pending
        for first in range(0, pending.size, _WRITE_BATCH):  # a day of 5 Hz data at stride 1 would not fit at once
            batch = pending[first : first + _WRITE_BATCH]
            windows = np.arange(grid.nt)[None, :] + starts[batch, None]  # (b, nt)
            valid = np.transpose(record.valid[:, windows], (1, 0, 2))  # (b, n_buoys, nt)
            writer.write(
                batch,
                buoy_eta=np.transpose(record.eta[:, windows], (1, 0, 2)),
                buoy_valid=valid.astype(np.int8),
                window_start=record.time[starts[batch]],
            )
        path = writer.finalize()
    for start in starts:
        measured += int(record.valid[:, start : start + grid.nt].sum())
    names = {code: name for name, code in SPLIT_CODES.items()}
    counts = {names[code]: int((split == code).sum()) for code in SPLIT_CODES.values()}
    used = {next(i for i, (a, b) in enumerate(record.segments) if a <= s < b) for s in starts}
    return ImportSummary(
        path=Path(path),
        windows=counts,
        skipped=int((~keep).sum()),
        sparse=int(sparse.sum()),
        gap_fraction=1.0 - measured / (n * record.n_buoys * grid.nt),
        segments=(len(record.segments), len(used)),
    )
