"""``pinowave stream``: walk a long buoy record in sliding windows, forecasting after each.

::

    pinowave stream --model runs:/<run_id>/model --input buoys.nc --buoy_x 640,960,1280,1600,1920 \\
        --out stream.h5 --horizon 60 --every 10 --at 2200

This is how pinowave runs on board. Every ``--every`` seconds of record the latest window of
the model's length is reconstructed and its state is forecast over ``--horizon`` (HOSM of
order ``--order``, as ``pinowave forecast``). The record is read and put on the model's grid
as by ``pinowave import`` (:mod:`pinowave.data.records`). A window that spans a gap longer than
``--max_gap`` is skipped (status 0), one with shorter gaps uses the filled values.

**Output.** Each update is appended to ``--out``, an HDF5 file in SWMR mode. A reader can
open it at any time with ``h5py.File(path, "r", swmr=True)`` (or :func:`read_stream`) and sees
every finished update. ``window_end`` is written last and is the count of finished updates.
Per update, the file holds:

- ``window_end`` (update) [s]: time of the window's last sample after the record start ("now");
- ``status`` (update): 1 forecast, 0 skipped (gap), 2 the HOSM run diverged;
- ``point_eta`` (update, point, lead) [m]: the forecast at the buoys and the ``--at`` points
  (``point_x``), at leads ``lead`` [s] after now;
- ``point_zone`` (update, point, lead): 1 inside the predictable zone;
- ``buoy_measured`` (update, buoy, lead) [m]: what the buoys measured at those times (NaN
  where the record has no measurement), the truth of the skill;
- ``ssp`` (update): SSP of the forecast against the measurements at the buoys inside the
  zone (NaN if the zone holds no measured sample), and ``skill_sums`` (update, bin, 4): the
  sums behind the SSP per lead bin (``bin_edges``) [sum (f - m)^2, sum f^2, sum m^2, count],
  from which the skill over any set of updates follows exactly;
- ``zone_x_low``, ``zone_x_high`` (update, lead) [m]; ``reconstruction_s``, ``propagation_s``
  (update): the latency of the update, network and solver;
- with ``--fields true``, ``eta`` (update, x, lead) [m].

**Interruption.** A stopped stream (Ctrl-C, a crash, ``kill -9``) resumes when the same command
runs again. The finished updates are copied into a fresh file, which replaces the old one
(a crashed SWMR writer leaves flags that only a copy clears), and the walk goes on at the
first unfinished update. No update is lost or written twice. Other settings are refused,
naming the first difference.

**Tracking.** With ``--experiment``, an MLflow run gets ``stream/latency_s`` and
``stream/ssp`` per update (step = update number) and, at the end, the skill per lead
(``stream/ssp_lead``, step = lead in seconds). A resumed stream continues the same run.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time as clock
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Optional, Union

import h5py
import numpy as np
import torch
from jsonargparse.typing import NonNegativeInt, PositiveFloat

from pinowave.prediction.errors import ForecastError
from pinowave.prediction.forecast import DEFAULT_FORECAST_ORDER, forecast_fields

if TYPE_CHECKING:
    from pinowave.data.records import BuoyRecord

__all__ = ["StreamSummary", "main", "pooled_ssp", "read_stream", "stream"]

STREAM_FORMAT = 1
_COMMIT = "window_end"  # written last: its length counts the finished updates
_STATUS_SKIPPED, _STATUS_DONE, _STATUS_DIVERGED = 0, 1, 2


@dataclass
class StreamSummary:
    """What :func:`stream` did.

    Attributes:
        path: The stream file.
        updates: Finished updates in the file (all of them once the walk is complete).
        resumed_at: Update the walk started at in this call (0 for a fresh stream).
        skipped: Updates of the file skipped for a gap.
        diverged: Updates of the file whose HOSM run diverged.
        latency_s: Mean time of one update in this call (reconstruction + forecast) [s].
        reconstruction_s, propagation_s: Its split [s].
        skill: ``lead_s`` (bin centres) and ``ssp`` pooled over all updates of the file.
        run_id: MLflow run, if tracking.
    """

    path: Path
    updates: int
    resumed_at: int
    skipped: int = 0
    diverged: int = 0
    latency_s: float = math.nan
    reconstruction_s: float = math.nan
    propagation_s: float = math.nan
    skill: dict[str, np.ndarray] = field(default_factory=dict)
    run_id: str | None = None


def pooled_ssp(sums: np.ndarray) -> np.ndarray:
    """SSP from ``skill_sums`` summed over updates, ``(..., 4)`` -> ``(...)``; NaN without data."""
    sums = np.asarray(sums, dtype=np.float64)
    error, forecast, measured = np.sqrt(sums[..., 0]), np.sqrt(sums[..., 1]), np.sqrt(sums[..., 2])
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(sums[..., 3] > 0, error / (forecast + measured), np.nan)


def read_stream(path: str | Path) -> dict[str, np.ndarray]:
    """The finished updates of a stream file (also while it is being written).

    Returns:
        Dict of arrays cut to the finished updates, plus the static ``point_x``, ``lead``,
        ``bin_edges``, ``x`` and the attributes under ``"attrs"``.
    """
    with h5py.File(path, "r", swmr=True) as file:
        n = file[_COMMIT].shape[0]
        arrays: dict = {name: file[name][:n] for name in file if file[name].maxshape[0] is None}
        arrays.update({name: file[name][()] for name in file if file[name].maxshape[0] is not None})
        arrays["attrs"] = dict(file.attrs)
    return arrays


def stream(
    model: str,
    input: str,
    out: str,
    horizon: float = 60.0,
    every: float = 10.0,
    order: int = DEFAULT_FORECAST_ORDER,
    at: Union[list[float], str, None] = None,
    start: float = 0.0,
    stop: Optional[float] = None,
    fields: bool = False,
    skill_bin: float = 5.0,
    realtime_factor: float = 0.0,
    buoy_x: Union[list[float], str, None] = None,
    time: Optional[str] = None,
    variables: Union[list[str], str, None] = None,
    units: Optional[str] = None,
    time_units: str = "s",
    max_gap: float = 2.0,
    tolerance: float = 0.1,
    state_time: Optional[float] = None,
    energy_fraction: float = 0.9,
    max_wavenumber: Optional[float] = None,
    time_step: Optional[float] = None,
    refine_steps: NonNegativeInt = 0,
    refine_lr: PositiveFloat = 1e-3,
    device: Optional[str] = None,
    tracking_uri: Optional[str] = None,
    experiment: Optional[str] = None,
    overwrite: bool = False,
    progress: bool = True,
) -> StreamSummary:
    """Stream a buoy record through a model and forecast after every window (module docstring).

    Args:
        model: A pinowave checkpoint file or MLflow model URI of a buoy model.
        input: The record: netCDF (.nc) or CSV (.csv), as for ``pinowave import``.
        out: The stream file (HDF5); an existing one of the same settings is resumed.
        horizon: Forecast length after each window [s].
        every: Record time between updates [s], a multiple of the record step.
        order: HOSM order of the forecast (1: linear).
        at: Extra forecast positions [m] besides the buoys, e.g. 2200,2400.
        start: Record time [s] where the first window starts.
        stop: Record time [s] after which no window ends (default: the record's end).
        fields: Also store the forecast field over x of every update.
        skill_bin: Width [s] of the lead bins of the skill sums.
        realtime_factor: Pace the walk at this multiple of real time (1: as the record was
            measured, 0: as fast as possible).
        buoy_x: Buoy positions [m] in the order of the series (else from the file).
        time: Name of the record's time variable or column.
        variables: Its elevation series, one per buoy (or one 2-D variable).
        units: Elevation units where the file names none.
        time_units: Units of a numeric CSV time column.
        max_gap: Longest gap [s] a window may contain; a window over a longer one is skipped.
        tolerance: Largest distance of a buoy from its grid point, as a fraction of dx.
        state_time: Time [s] in the window of the propagated snapshot (default 0.7 of it).
        energy_fraction: Variance fraction of the energetic band (predictable zone).
        max_wavenumber: Largest wavenumber [rad/m] of the propagation (default as forecast).
        time_step: Largest HOSM step [s] (default: the model's time step).
        refine_steps: Instance-wise refinement of each window's reconstruction before it is
            propagated (0: off), as ``pinowave forecast --refine_steps``: Adam steps on the
            window's own loss (its buoys and the physics). Each step costs about a training
            step of one sample, so the update takes longer; ``reconstruction_s`` includes it.
        refine_lr: Adam's learning rate of the refinement.
        device: cpu, cuda, ... (default: cuda if available).
        tracking_uri: MLflow tracking URI (model URIs, and the run with ``experiment``).
        experiment: Log latency and skill to an MLflow run in this experiment.
        overwrite: Start afresh even if ``out`` holds a stream.
        progress: Show a progress bar.

    Returns:
        A :class:`StreamSummary`.
    """
    from pinowave.data.output_files import check_output_path
    from pinowave.prediction.command import point_indices, propagation_settings, requested_state_index
    from pinowave.prediction.importing import prepare_record

    out_path = Path(out)
    _check_settings(horizon, every, order, skill_bin, realtime_factor, energy_fraction, start, stop)
    resume = out_path.exists() and not overwrite
    if not resume:
        check_output_path(out_path, overwrite=overwrite)
    if Path(input).exists() and out_path.exists() and out_path.resolve() == Path(input).resolve():
        raise ForecastError(f"{out_path}: the output would overwrite the input")
    setup, reconstructor = prepare_record(
        input, model=model, tracking_uri=tracking_uri, buoy_x=buoy_x, depth=None, nx=None, dx=None, nt=None,
        dt=None, time=time, variables=variables, units=units, time_units=time_units, max_gap=max_gap,
        tolerance=tolerance,
    )
    record, layout = setup.record, setup.model_layout
    t_stride = int(layout.get("t_stride", 1))
    dx, dt = float(layout["dx"]), float(layout["dt"])
    x = np.arange(int(layout["nx"])) * dx
    t = np.arange(int(layout["nt"])) * dt
    # The model reads every t_stride-th record sample: a window spans (nt - 1) t_stride + 1
    # samples, and its last one is "now".
    span = (int(layout["nt"]) - 1) * t_stride + 1
    every_steps = int(round(every / record.dt))
    if every_steps < 1 or abs(every_steps * record.dt - every) > 1e-6 * max(every, 1.0):
        raise ForecastError(f"--every {every:g} s is not a multiple of the record step {record.dt:g} s")
    first = int(round(start / record.dt))
    last_end = record.time.size - 1 if stop is None else min(record.time.size - 1, int(math.floor(stop / record.dt + 1e-9)))
    window_starts = np.arange(first, last_end - span + 2, every_steps)
    if window_starts.size == 0:
        raise ForecastError(
            f"{input}: the record from {start:g} s to {record.time[last_end]:g} s is shorter than one window "
            f"({span * record.dt:g} s)"
        )
    state = requested_state_index(state_time, t, Path(input))
    buoys_on_model = setup.buoy_index // int(layout.get("x_stride", 1))
    sensor_x = (float(x[buoys_on_model[0]]), float(x[buoys_on_model[-1]]))
    extra = point_indices(at, x, Path(input))
    points = np.concatenate([buoys_on_model, extra]).astype(np.int64)
    n_lead = math.ceil(horizon / dt - 1e-9)
    lead = dt * np.arange(1, n_lead + 1)
    bin_edges = np.arange(0.0, horizon + skill_bin, skill_bin)
    bin_edges[-1] = max(bin_edges[-1], horizon)
    lead_bin = np.clip(np.searchsorted(bin_edges, lead, side="left") - 1, 0, bin_edges.size - 2)
    propagation = propagation_settings(reconstructor, dx, dt, max_wavenumber, time_step)

    settings = {
        "model": str(Path(model).resolve()) if Path(model).is_file() else model, "input": str(Path(input).resolve()),
        "time": time, "variables": variables, "units": units, "time_units": time_units, "tolerance": tolerance, "horizon": horizon, "every": every, "order": order,
        "points": points.tolist(), "start": start, "stop": stop, "fields": fields, "skill_bin": skill_bin,
        "max_gap": max_gap, "state": state, "energy_fraction": energy_fraction, **propagation,
        "refine_steps": refine_steps, "refine_lr": refine_lr,
        "buoy_index": setup.buoy_index.tolist(), "names": list(record.names),
    }
    static = {
        "point_x": (x[points], "m", "position of the forecast series (the buoys first)"),
        "point_is_buoy": (np.r_[np.ones(buoys_on_model.size), np.zeros(extra.size)].astype(np.int8), "1", "1 for a buoy"),
        "lead": (lead, "s", "time after the window's last sample"),
        "bin_edges": (bin_edges, "s", "lead bins of skill_sums"),
        "x": (x, "m", "grid positions of the model"),
    }
    n_buoys, n_points = buoys_on_model.size, points.size
    growing = {
        "status": ((), np.int8, "1", "1 forecast, 0 skipped (gap), 2 HOSM diverged"),
        "point_eta": ((n_points, n_lead), np.float32, "m", "forecast elevation at point_x"),
        "point_zone": ((n_points, n_lead), np.int8, "1", "1 inside the predictable zone"),
        "buoy_measured": ((n_buoys, n_lead), np.float32, "m", "measured elevation at the buoys (NaN: none)"),
        "ssp": ((), np.float64, "1", "SSP of forecast vs measurement at the buoys inside the zone"),
        "skill_sums": ((bin_edges.size - 1, 4), np.float64, "1", "sum (f-m)^2, sum f^2, sum m^2, count per lead bin"),
        "zone_x_low": ((n_lead,), np.float64, "m", "west edge of the predictable zone"),
        "zone_x_high": ((n_lead,), np.float64, "m", "east edge of the predictable zone"),
        "reconstruction_s": ((), np.float64, "s", "network time of the update"),
        "propagation_s": ((), np.float64, "s", "HOSM time of the update"),
    }
    if fields:
        growing["eta"] = ((x.size, n_lead), np.float32, "m", "forecast elevation over x")
    growing[_COMMIT] = ((), np.float64, "s", "time of the window's last sample after the record start")
    from pinowave.tracking.forecasts import StreamRun, start_stream_run

    done, run_id = 0, None
    part = out_path.with_name(out_path.name + ".part")
    if resume:
        expected_ends = record.time[window_starts + span - 1]
        done, run_id = _recover(out_path, part, settings, growing, expected_ends)
    else:
        if experiment is not None:
            run_id = start_stream_run(tracking_uri, experiment, settings)
        _create(part, settings, static, growing, record.start, run_id)
    try:
        tracker = StreamRun(tracking_uri, run_id) if run_id else None
    except BaseException:
        part.unlink(missing_ok=True)  # the stream file at out_path stays as it was
        raise
    file = _publish(part, out_path)
    target = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    from pinowave.workflows.reconstruct import fields_function

    fields_of = fields_function(
        reconstructor.to(target).eval(), model, tracking_uri, dt=dt, refine_steps=refine_steps, refine_lr=refine_lr,
        device=target,
    )
    walk = _Walk(
        record=record, t_stride=t_stride, fields_of=fields_of, sensor_index=buoys_on_model, x=x, t=t, sensor_x=sensor_x,
        depth=float(layout["depth"]), horizon=horizon, state=state, order=order, energy_fraction=energy_fraction,
        propagation=propagation, points=points, n_buoys=n_buoys, lead=lead, lead_bin=lead_bin, bin_edges=bin_edges,
        fields=fields,
    )
    summary = StreamSummary(path=out_path, updates=done, resumed_at=done, run_id=run_id)
    timing = np.zeros(2)
    walked = 0
    try:
        running = file["skill_sums"][:done].sum(axis=(0, 1))
        began = clock.perf_counter()
        with _Progress(progress, window_starts.size, done) as bar:
            for update in range(done, window_starts.size):
                begin = int(window_starts[update])
                end = begin + span - 1
                if realtime_factor > 0:  # wait until "now" has come at the requested pace
                    due = (record.time[end] - record.time[int(window_starts[done]) + span - 1]) / realtime_factor
                    clock.sleep(max(0.0, due - (clock.perf_counter() - began)))
                row = walk.update(begin, end)
                try:
                    _append(file, row, growing)
                except OSError as error:  # a full disk, typically: the finished updates stay readable
                    from pinowave.data.output_files import write_failure

                    raise write_failure(
                        out_path, f"writing update {update}", error,
                        f"the {update} finished updates are kept: free space and rerun the same command to resume",
                    ) from None
                timing += (row["reconstruction_s"], row["propagation_s"])
                walked += row["status"] != _STATUS_SKIPPED
                summary.updates = update + 1
                if tracker is not None:
                    tracker.update(update, row)
                running = running + row["skill_sums"].sum(axis=0)
                bar.advance(row, float(pooled_ssp(running)))
    except BaseException as error:
        if tracker is not None:
            tracker.stop(error)
        try:
            file.close()
        except OSError:
            pass  # a full disk fails the close too; the error being raised is the one to report
        raise
    file.close()
    if walked:
        summary.reconstruction_s, summary.propagation_s = timing / walked
        summary.latency_s = float(timing.sum() / walked)
    result = read_stream(out_path)
    summary.skipped = int((result["status"] == _STATUS_SKIPPED).sum())  # over the whole file, resumed or not
    summary.diverged = int((result["status"] == _STATUS_DIVERGED).sum())
    centres = 0.5 * (bin_edges[1:] + bin_edges[:-1])
    summary.skill = {"lead_s": centres, "ssp": pooled_ssp(result["skill_sums"].sum(axis=0))}
    if tracker is not None:
        tracker.finish(summary.skill)
    return summary


def _check_settings(horizon, every, order, skill_bin, realtime_factor, energy_fraction, start, stop) -> None:
    for name, value in (("horizon", horizon), ("every", every), ("skill_bin", skill_bin)):
        if not (math.isfinite(value) and value > 0):
            raise ForecastError(f"--{name} must be a positive number of seconds, got {value!r}")
    if order < 1:
        raise ForecastError(f"--order must be >= 1 (1: linear propagation), got {order}")
    if not (math.isfinite(realtime_factor) and realtime_factor >= 0):
        raise ForecastError(f"--realtime_factor must be >= 0 (0: as fast as possible), got {realtime_factor!r}")
    if not 0.0 < energy_fraction < 1.0:
        raise ForecastError(f"--energy_fraction must lie in (0, 1), got {energy_fraction!r}")
    if not (math.isfinite(start) and start >= 0):
        raise ForecastError(f"--start must be >= 0 seconds, got {start!r}")
    if stop is not None and not (math.isfinite(stop) and stop > start):
        raise ForecastError(f"--stop must be after --start ({start:g} s), got {stop!r}")


@dataclass(frozen=True)
class _Walk:
    """What every update of one stream shares: the record, the network, the model's grid
    (``x`` [m], ``t`` [s]), the propagation settings and where the skill is scored."""

    record: "BuoyRecord"
    t_stride: int
    fields_of: Callable[[dict], tuple[torch.Tensor, torch.Tensor]]  # batch -> (eta, phis), refined or not
    sensor_index: np.ndarray  # grid indices of the buoys of the window
    x: np.ndarray
    t: np.ndarray
    sensor_x: tuple[float, float]
    depth: float
    horizon: float
    state: int
    order: int
    energy_fraction: float
    propagation: dict
    points: np.ndarray  # grid indices of the forecast series, the buoys first
    n_buoys: int
    lead: np.ndarray
    lead_bin: np.ndarray
    bin_edges: np.ndarray
    fields: bool

    def update(self, begin: int, end: int) -> dict:
        """One update: reconstruct the window of record samples [begin, end], forecast, score
        against the record; a row of the growing datasets."""
        n_lead = self.lead.size
        future = end + self.t_stride * np.arange(1, n_lead + 1)
        in_record = future < self.record.time.size
        measured = np.full((self.n_buoys, n_lead), np.nan)
        take = future[in_record]
        measured[:, in_record] = np.where(self.record.valid[:, take], self.record.eta[:, take], np.nan)
        row = {
            "window_end": float(self.record.time[end]),
            "status": _STATUS_SKIPPED,
            "point_eta": np.full((self.points.size, n_lead), np.nan, np.float32),
            "point_zone": np.zeros((self.points.size, n_lead), np.int8),
            "buoy_measured": measured.astype(np.float32),
            "ssp": math.nan,
            "skill_sums": np.zeros((self.bin_edges.size - 1, 4)),
            "zone_x_low": np.full(n_lead, np.nan),
            "zone_x_high": np.full(n_lead, np.nan),
            "reconstruction_s": 0.0,
            "propagation_s": 0.0,
        }
        if self.fields:
            row["eta"] = np.full((self.x.size, n_lead), np.nan, np.float32)
        if not any(first <= begin and end < stop for first, stop in self.record.segments):
            return row  # the window spans a gap longer than max_gap
        taken = slice(begin, end + 1, self.t_stride)
        window = torch.from_numpy(self.record.eta[None, :, taken].astype(np.float32))
        # The batch of one window as the data module gives it, for the loss of a refinement;
        # filled gaps are left out of its sensor term, as in training on an imported record.
        batch = {
            "input": window,
            "eta_cal": window,
            "eta_cal_valid": torch.from_numpy(np.ascontiguousarray(self.record.valid[None, :, taken])),
            "sensor_index": torch.from_numpy(self.sensor_index[None].astype(np.int64)),
        }
        started = clock.perf_counter()
        with torch.no_grad():
            eta, phis = self.fields_of(batch)
            eta, phis = eta.double().cpu(), phis.double().cpu()
        reconstructed = clock.perf_counter()
        result = forecast_fields(
            eta, phis, x=self.x, t=self.t, sensor_x=self.sensor_x, depth=self.depth, horizon=self.horizon,
            state=self.state, order=self.order, energy_fraction=self.energy_fraction, **self.propagation,
        )
        row["reconstruction_s"] = reconstructed - started
        row["propagation_s"] = clock.perf_counter() - reconstructed
        if bool(result.diverged[0]):
            row["status"] = _STATUS_DIVERGED
            return row
        predicted = result.eta[0, :, :n_lead]
        zone = result.zone[0, :, :n_lead]
        row.update(
            status=_STATUS_DONE,
            point_eta=predicted[self.points].astype(np.float32),
            point_zone=zone[self.points].astype(np.int8),
            zone_x_low=result.zone_x_low[0, :n_lead],
            zone_x_high=result.zone_x_high[0, :n_lead],
        )
        if self.fields:
            row["eta"] = predicted.astype(np.float32)
        forecast_at_buoys = predicted[self.points[: self.n_buoys]]
        scored = zone[self.points[: self.n_buoys]] & np.isfinite(measured)
        sums = np.zeros((self.bin_edges.size - 1, 4))
        for column, values in enumerate(
            ((forecast_at_buoys - measured) ** 2, forecast_at_buoys**2, np.nan_to_num(measured) ** 2, np.ones_like(measured))
        ):
            weighted = np.where(scored, values, 0.0).sum(axis=0)  # per lead
            sums[:, column] = np.bincount(self.lead_bin, weights=weighted, minlength=self.bin_edges.size - 1)
        row["skill_sums"] = sums
        row["ssp"] = float(pooled_ssp(sums.sum(axis=0)))
        return row


# ----------------------------------------------------------------------------- the file


def _create(path: Path, settings: dict, static: dict, growing: dict, record_start: str | None, run_id: str | None) -> None:
    """Write an empty stream file at ``path`` (the ``.part`` that :func:`_publish` renames)."""
    from pinowave import __version__

    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w", libver="latest") as file:
        file.attrs["pinowave_stream"] = STREAM_FORMAT
        file.attrs["pinowave_version"] = __version__
        file.attrs["settings"] = json.dumps(settings, sort_keys=True)
        file.attrs["record_start"] = record_start or ""
        file.attrs["mlflow_run_id"] = run_id or ""
        for name, (values, units, long_name) in static.items():
            dataset = file.create_dataset(name, data=values)
            dataset.attrs.update(units=units, long_name=long_name)
        for name, (shape, dtype, units, long_name) in growing.items():
            dataset = file.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype, chunks=(1, *shape))
            dataset.attrs.update(units=units, long_name=long_name)


def _append(file: h5py.File, row: dict, growing: dict) -> None:
    """Append one update; ``window_end`` last, then flush, so a reader sees it whole or not."""
    n = file[_COMMIT].shape[0]
    for name in growing:
        if name == _COMMIT:
            continue
        dataset = file[name]
        dataset.resize(n + 1, axis=0)
        dataset[n] = row[name]
    file.flush()
    commit = file[_COMMIT]
    commit.resize(n + 1, axis=0)
    commit[n] = row[_COMMIT]
    file.flush()


def _publish(part: Path, path: Path) -> h5py.File:
    """Open ``part`` for appending in SWMR mode, then rename it to ``path``; returns the open file.

    A reader polls ``path`` at any moment. Were the file created there and reopened for
    writing, a reader that slipped in between would hold its lock and the writer's open
    would fail (errno 11). Renamed only once it is in SWMR mode, the file a reader finds
    is always one it may open beside the writer; the open handle follows the rename."""
    try:
        file = h5py.File(part, "a", libver="latest")
        file.swmr_mode = True
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    os.replace(part, path)
    return file


def _recover(path: Path, part: Path, settings: dict, growing: dict, expected_ends: np.ndarray) -> tuple[int, str | None]:
    """Check an existing stream's settings; copy its finished updates into ``part``, which
    :func:`_publish` then puts in its place. Returns the number of finished updates and the MLflow run id.

    An update counts as finished only if its ``window_end`` is the one this walk computes
    (``expected_ends``): a row of a changed record, or one resized but never written before
    a crash, is done again."""
    try:
        old = h5py.File(path, "r", swmr=True)
    except OSError as error:
        raise ForecastError(f"{path}: exists but is not a readable stream file ({error}); pass --overwrite true") from None
    try:
        return _copy_finished(old, path, part, settings, growing, expected_ends)
    except BaseException as error:
        part.unlink(missing_ok=True)
        if isinstance(error, (OSError, KeyError)):
            raise ForecastError(
                f"{path}: cannot resume the stream ({type(error).__name__}: {error}); pass --overwrite true"
            ) from None
        raise


def _copy_finished(old, path: Path, part: Path, settings: dict, growing: dict, expected_ends: np.ndarray) -> tuple[int, str | None]:
    with old:
        if "pinowave_stream" not in old.attrs:
            raise ForecastError(f"{path}: exists and is not a pinowave stream file; pass --overwrite true to replace it")
        stored = json.loads(old.attrs["settings"])
        for key in sorted(set(stored) | set(settings)):
            if stored.get(key) != json.loads(json.dumps(settings.get(key))):
                raise ForecastError(
                    f"{path}: holds a stream with {key} = {stored.get(key)!r}, now {settings.get(key)!r}; "
                    "pass --overwrite true to start afresh, or another --out"
                )
        stored_ends = old[_COMMIT][()]
        done = min(stored_ends.size, expected_ends.size)
        matching = np.isclose(stored_ends[:done], expected_ends[:done], rtol=0, atol=1e-6)
        if not matching.all():
            done = int(np.flatnonzero(~matching)[0])
        run_id = str(old.attrs.get("mlflow_run_id", "")) or None
        with h5py.File(part, "w", libver="latest") as new:
            for key, value in old.attrs.items():
                new.attrs[key] = value
            for name in old:
                source = old[name]
                if source.maxshape[0] is None:
                    data = source[:done]
                    target = new.create_dataset(
                        name, data=data, maxshape=source.maxshape, chunks=source.chunks, dtype=source.dtype
                    )
                else:
                    target = new.create_dataset(name, data=source[()])
                target.attrs.update(dict(source.attrs))
            missing = set(growing) - set(new)
            if missing:
                raise ForecastError(f"{path}: stream file lacks {sorted(missing)[0]!r}; pass --overwrite true")
    with open(part, "rb+") as handle:
        os.fsync(handle.fileno())
    return done, run_id


# ----------------------------------------------------------------------------- progress, tracking


class _Progress:
    def __init__(self, enabled: bool, total: int, done: int) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self._bar = Progress(
            TextColumn("[bold]stream[/]"), BarColumn(), MofNCompleteColumn(), TextColumn("updates"),
            TextColumn("latency {task.fields[latency]}"), TextColumn("SSP at the buoys {task.fields[ssp]}"),
            TimeElapsedColumn(), console=Console(file=sys.stderr, highlight=False), disable=not enabled,
        )
        self._total, self._done = total, done

    def __enter__(self):
        self._bar.__enter__()
        self._task = self._bar.add_task("stream", total=self._total, completed=self._done, latency="-", ssp="-")
        return self

    def advance(self, row: dict, ssp: float) -> None:
        latency = row["reconstruction_s"] + row["propagation_s"]
        self._bar.update(
            self._task, advance=1, latency=f"{latency:.2f} s" if row["status"] else "gap",
            ssp=f"{ssp:.3f}" if math.isfinite(ssp) else "-",
        )

    def __exit__(self, *exc_info):
        return self._bar.__exit__(*exc_info)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``pinowave stream``; ``argv`` excludes the subcommand."""
    from pinowave.commands import run_command

    return run_command(
        stream, argv, prog="pinowave stream", description=__doc__.split("\n\n")[0], report=_report, skip={"progress"}
    )


def _report(summary: StreamSummary, options: dict) -> None:
    resumed = f", resumed at update {summary.resumed_at}" if summary.resumed_at else ""
    print(
        f"pinowave stream: {summary.updates} updates in {summary.path}{resumed} "
        f"({summary.skipped} skipped for gaps, {summary.diverged} diverged); latency per update "
        f"{summary.latency_s:.3f} s (network {summary.reconstruction_s:.3f} s, HOSM {summary.propagation_s:.3f} s)"
    )
    skill = summary.skill
    shown = [f"{lead:.0f} s: {value:.3f}" for lead, value in zip(skill.get("lead_s", []), skill.get("ssp", [])) if math.isfinite(value)]
    if shown:
        print("  SSP of forecast vs buoys inside the zone, by lead: " + ", ".join(shown))
