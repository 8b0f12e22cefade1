"""``pinowave import``: real buoy records (CSV, netCDF) into a wave store a model can read.

::

    pinowave import --input buoys.nc --out buoys.h5 --model runs:/<run_id>/model --buoy_x 640,960,1280,1600,1920
    pinowave import --config layout.yaml --input buoys.csv --out buoys.h5

The record is read and resampled by :mod:`pinowave.data.records` (CF conventions, gaps
marked and filled, long gaps split the record) and cut into windows by
:mod:`pinowave.data.importer`. The grid (``nx``, ``dx``, ``nt``, ``dt``, ``depth``) comes from
``--model`` (the grid it was trained on: the file is then written at the model's resolution
before its strides, so ``pinowave reconstruct`` and ``forecast`` accept it as is) or from the
options, typically a small YAML file given with ``--config``::

    # layout.yaml: where the buoys are and the grid of the reconstruction
    buoy_x: [640.0, 960.0, 1280.0, 1600.0, 1920.0]   # m, in the order of the series
    depth: 500.0                                     # m
    nx: 512
    dx: 5.0                                          # m
    nt: 250
    dt: 0.2                                          # s

The buoy positions come from ``--buoy_x``, else from a coordinate of the file (a netCDF
buoy dimension with length units). Every position must lie on a grid point (within
``--tolerance`` of ``dx``) and, with a model, be the model's buoy at that rank.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np

from pinowave.data.importer import ImportGrid, ImportSummary, buoy_grid_indices, write_record_windows
from pinowave.data.records import BuoyRecord, RecordError, read_record, resample_record
from pinowave.sensors import BUOY

__all__ = ["RecordSetup", "import_record", "main", "prepare_record"]


@dataclass(frozen=True)
class RecordSetup:
    """A record on a model's (or the given) grid.

    Attributes:
        record: The resampled record.
        grid: The grid of the file (before the model's strides).
        buoy_index: Grid index of each buoy series ``(n_buoys,)``.
        model_layout: The model's data layout (``WaveDataModule.layout``), None without one.
    """

    record: BuoyRecord
    grid: ImportGrid
    buoy_index: np.ndarray
    model_layout: dict | None


def _as_list(value: Union[list, str, None], cast) -> list | None:
    if value is None:
        return None
    if isinstance(value, str):
        value = [part for part in value.split(",") if part.strip()]
    try:
        return [cast(part.strip() if isinstance(part, str) else part) for part in value]
    except (TypeError, ValueError):
        raise RecordError(f"cannot read {value!r} as a comma-separated list") from None


def model_grid(layout: dict, model: str) -> tuple[ImportGrid, np.ndarray]:
    """The file grid a model's layout implies (its strides undone) and its buoy indices."""
    if layout.get("case") != BUOY.name:
        raise RecordError(
            f"{model}: a {layout.get('case')!r} model (paper case B) reconstructs from radar images; "
            "pinowave import and stream read buoy records, which need a buoy model (case A)"
        )
    x_stride, t_stride = int(layout.get("x_stride", 1)), int(layout.get("t_stride", 1))
    grid = ImportGrid(
        nx=int(layout["nx"]) * x_stride,
        dx=float(layout["dx"]) / x_stride,
        nt=int(layout["nt"]) * t_stride,
        dt=float(layout["dt"]) / t_stride,
        depth=float(layout["depth"]),
    )
    return grid, np.asarray(layout["sensor_index"], dtype=np.int64) * x_stride


def prepare_record(
    input: str,
    *,
    model: str | None,
    tracking_uri: str | None,
    buoy_x: Union[list[float], str, None],
    depth: float | None,
    nx: int | None,
    dx: float | None,
    nt: int | None,
    dt: float | None,
    time: str | None,
    variables: Union[list[str], str, None],
    units: str | None,
    time_units: str,
    max_gap: float,
    tolerance: float,
) -> tuple[RecordSetup, object | None]:
    """Read a record and place it on a grid (module docstring); shared by import and stream.

    Returns:
        The :class:`RecordSetup` and the model's reconstructor (None without ``model``).
    """
    given = {"nx": nx, "dx": dx, "nt": nt, "dt": dt, "depth": depth}
    reconstructor, layout = None, None
    if model is not None:
        from pinowave.workflows.reconstruct import load_reconstructor

        reconstructor, layout, _ = load_reconstructor(model, tracking_uri)
        grid, expected = model_grid(layout, model)
        for name, value in given.items():
            ours = getattr(grid, name)
            if value is not None and not math.isclose(float(value), float(ours), rel_tol=1e-6):
                raise RecordError(f"{input}: {name} = {value:g}, but the model {model} works on {name} = {ours:g}")
    else:
        missing = [name for name, value in given.items() if value is None]
        if missing:
            raise RecordError(
                f"{input}: the grid needs {', '.join(missing)} (from --model, the options, or a --config YAML)"
            )
        grid, expected = ImportGrid(nx=nx, dx=dx, nt=nt, dt=dt, depth=depth), None  # type: ignore[arg-type]
    grid.check(input)
    if not (math.isfinite(tolerance) and 0 <= tolerance < 0.5):
        raise RecordError(f"{input}: tolerance must be in [0, 0.5) of dx, got {tolerance!r}")
    raw = read_record(input, time=time, variables=_as_list(variables, str), units=units, time_units=time_units)
    positions = _as_list(buoy_x, float)
    if positions is None:
        if raw.positions is None:
            raise RecordError(f"{input}: the buoy positions are not in the file; give them with --buoy_x (m)")
        positions = raw.positions.tolist()
    if len(positions) != raw.n_buoys:
        raise RecordError(f"{input}: {raw.n_buoys} buoy series {list(raw.names)} but {len(positions)} positions in buoy_x")
    index = buoy_grid_indices(positions, grid, tolerance=tolerance, where=input, expected=expected)
    record = resample_record(raw, grid.dt, max_gap=max_gap)
    return RecordSetup(record=record, grid=grid, buoy_index=index, model_layout=layout), reconstructor


def import_record(
    input: str,
    out: str,
    model: Optional[str] = None,
    buoy_x: Union[list[float], str, None] = None,
    depth: Optional[float] = None,
    nx: Optional[int] = None,
    dx: Optional[float] = None,
    nt: Optional[int] = None,
    dt: Optional[float] = None,
    time: Optional[str] = None,
    variables: Union[list[str], str, None] = None,
    units: Optional[str] = None,
    time_units: str = "s",
    max_gap: float = 2.0,
    stride: Optional[int] = None,
    val_fraction: float = 0.1,
    test_fraction: float = 0.1,
    tolerance: float = 0.1,
    tracking_uri: Optional[str] = None,
    overwrite: bool = False,
) -> ImportSummary:
    """Import a buoy record into a wave store (module docstring).

    Args:
        input: The record: netCDF (.nc) or CSV (.csv).
        out: The wave store to write (HDF5, without ground truth).
        model: A pinowave checkpoint or MLflow model URI whose grid and buoys to use.
        buoy_x: Buoy positions [m] in the order of the series, e.g. 640,960,1280.
        depth: Water depth [m] (without a model).
        nx: Grid points along x (without a model).
        dx: Grid spacing [m] (without a model).
        nt: Samples per window (without a model).
        dt: Time step [s] the record is resampled to (without a model).
        time: Name of the time variable or column (default: found by CF attributes, or
            "time").
        variables: Elevation series, one per buoy (or one 2-D variable), e.g. z1,z2,z3.
        units: Elevation units where the file names none (m, cm, mm, ft).
        time_units: Units of a numeric CSV time column (s, ms, min, h, or "s since <date>").
        max_gap: Longest gap [s] a window may contain (masked); longer gaps split the record.
        stride: Samples between the starts of consecutive windows (default nt).
        val_fraction: Share of the windows for validation (before the test windows).
        test_fraction: Share of the windows for testing (the latest).
        tolerance: Largest distance of a buoy from its grid point, as a fraction of dx.
        tracking_uri: MLflow tracking URI (for model URIs).
        overwrite: Replace an existing output file.

    Returns:
        An :class:`pinowave.data.importer.ImportSummary`.
    """
    from pinowave.data.output_files import check_output_path

    out_path = Path(out)
    check_output_path(out_path, overwrite=overwrite)
    if Path(input).exists() and out_path.exists() and out_path.resolve() == Path(input).resolve():
        raise RecordError(f"{out_path}: the output would overwrite the input")
    setup, _ = prepare_record(
        input, model=model, tracking_uri=tracking_uri, buoy_x=buoy_x, depth=depth, nx=nx, dx=dx, nt=nt, dt=dt,
        time=time, variables=variables, units=units, time_units=time_units, max_gap=max_gap, tolerance=tolerance,
    )
    return write_record_windows(
        setup.record,
        out_path,
        grid=setup.grid,
        buoy_index=setup.buoy_index,
        stride=stride,
        val_fraction=val_fraction,
        test_fraction=test_fraction,
        overwrite=overwrite,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``pinowave import``; ``argv`` excludes the subcommand."""
    from pinowave.commands import run_command

    return run_command(
        import_record, argv, prog="pinowave import", description=__doc__.split("\n\n")[0], report=_report
    )


def _report(summary: ImportSummary, options: dict) -> None:
    windows = summary.windows
    print(
        f"pinowave import: wrote {sum(windows.values())} windows to {summary.path} "
        f"(train {windows['train']}, val {windows['val']}, test {windows['test']}; "
        f"{100 * summary.gap_fraction:.2f} % of the buoy samples fill gaps; "
        f"{summary.segments[1]} of {summary.segments[0]} gap-free segments used"
        + (f"; {summary.skipped} overlapping windows left out at split boundaries" if summary.skipped else "")
        + (f"; {summary.sparse} windows left out, mostly gaps" if summary.sparse else "")
        + ")"
    )
