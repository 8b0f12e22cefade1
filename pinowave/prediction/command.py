"""``pinowave forecast``: reconstruct the record, then predict the sea after it.

::

    pinowave forecast --model runs:/<run_id>/model --input buoys.h5 --out forecast.h5 --horizon 60 --at 1500,1700
    pinowave forecast --model best.ckpt --input data/paper.h5 --split test --out skill.h5 --horizon 100 --score true

For each sample of ``--input`` the model reconstructs eta (and Phi^s by linear theory), the
snapshot at the state time (default 0.7 of the window, ``pinowave.prediction.forecast``) is
propagated by HOSM of order ``--order`` (1: linear) over the horizon, and the predictable zone
is computed from the group velocities of the energetic band of the reconstructed sea
(``pinowave.prediction.zone``). The output is a forecast file (``pinowave.data.forecast_file``).

The propagation keeps the modes up to twice the largest wavenumber of the network's Fourier
layers (the bound waves of what it reconstructs; shorter waves it cannot know) and steps at
the record's time step: on the paper test set this gives the SSP of an all-mode run at the
default step to 4 digits, 7.5 times faster (docs/forecast.md).

``--score true`` needs an input with the recorded future (``eta_future``, schema 2): it also
runs the baselines (linear propagation and persistence of the reconstructed snapshot, and
HOSM from the true snapshot, which isolates the error of the propagation itself), writes the
SSP inside the zone per horizon to ``<out>.skill.csv`` with a figure, and logs both to MLflow
when ``--experiment`` names an experiment.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional, Union

import numpy as np
import torch
from jsonargparse.typing import NonNegativeInt, PositiveFloat

from pinowave.commands import sample_progress
from pinowave.prediction.errors import ForecastError
from pinowave.prediction.forecast import (
    DEFAULT_FORECAST_ORDER,
    Forecast,
    forecast_fields,
    masked_ssp,
    propagate,
    state_index,
)

__all__ = ["ForecastSummary", "forecast", "main", "point_indices", "propagation_settings", "requested_state_index"]

Split = Literal["all", "train", "val", "test"]


@dataclass
class ForecastSummary:
    """What :func:`forecast` did.

    Attributes:
        samples: Number of samples forecast.
        reconstruction_s: Mean reconstruction time per sample [s].
        propagation_s: Mean HOSM propagation time per sample [s].
        diverged: Samples whose HOSM run diverged.
        skill: With scoring, the table written to ``<out>.skill.csv`` (column -> values).
        reconstruction_ssp: With scoring, mean SSP(eta) of the reconstruction of the same
            samples on the central region (the test metric).
        run_id: MLflow run of the scores, if one was logged.
    """

    samples: int
    reconstruction_s: float
    propagation_s: float
    diverged: int
    skill: dict[str, np.ndarray] = field(default_factory=dict)
    reconstruction_ssp: float = math.nan
    run_id: str | None = None


def forecast(
    model: str,
    input: str,
    out: str,
    horizon: float = 60.0,
    order: int = DEFAULT_FORECAST_ORDER,
    at: Union[list[float], str, None] = None,
    state_time: Optional[float] = None,
    split: Split = "all",
    score: bool = False,
    energy_fraction: float = 0.9,
    max_wavenumber: Optional[float] = None,
    time_step: Optional[float] = None,
    batch_size: int = 8,
    device: Optional[str] = None,
    tracking_uri: Optional[str] = None,
    experiment: Optional[str] = None,
    overwrite: bool = False,
    progress: bool = True,
    refine_steps: NonNegativeInt = 0,
    refine_lr: PositiveFloat = 1e-3,
) -> ForecastSummary:
    """Forecast every sample of a split of a measurement file (module docstring).

    Args:
        model: A pinowave checkpoint file or an MLflow model URI (runs:/<run_id>/model,
            models:/<name>/<version>, models:/<name>@<alias>).
        input: Wave store (HDF5) with the measurements of the model's case.
        out: Output forecast file (HDF5).
        horizon: Forecast length after the end of the record [s].
        order: HOSM order M of the propagation (1: linear theory).
        at: Positions [m] of the predicted time series, e.g. 1500,1700 (nearest grid point).
        state_time: Time [s] of the propagated snapshot (default: 0.7 of the window).
        split: Samples to forecast: a split stored in the file, or all.
        score: Score against the recorded future truth and the baselines.
        energy_fraction: Variance fraction of the energetic band that defines the
            predictable zone, in (0, 1).
        max_wavenumber: Largest wavenumber [rad/m] of the propagation (default: twice the
            largest of the network's Fourier layers; 0 or less: all modes of the grid).
        time_step: Largest HOSM time step [s] (default: the record's time step; 0 or less:
            the solver's default, 1/20 of the shortest kept period).
        batch_size: Samples per reconstruction and HOSM batch.
        device: cpu, cuda, ... (default: cuda if available).
        tracking_uri: MLflow tracking URI (model URIs and scores).
        experiment: Log the scores to an MLflow run in this experiment (with score).
        overwrite: Replace an existing output file.
        progress: Show a progress bar.
        refine_steps: Instance-wise refinement of each reconstruction before it is propagated
            (0: off), as ``pinowave reconstruct --refine_steps``.
        refine_lr: Adam's learning rate of the refinement.

    Returns:
        A :class:`ForecastSummary`.

    Raises:
        ForecastError, StoreError, CheckpointError, ModelLoadError: one line, nothing written.
    """
    from pinowave.data.output_files import check_output_path
    from pinowave.workflows.reconstruct import fields_function, load_model_and_data

    out_path, input_path = Path(out), Path(input)
    _check_settings(horizon, order, batch_size, energy_fraction, score, experiment, max_wavenumber, time_step)
    check_output_path(out_path, overwrite=overwrite)
    if score:  # the skill files beside it are written at the end: refuse them before any work
        _check_skill_paths(out_path, overwrite)
    if input_path.exists() and out_path.exists() and out_path.resolve() == input_path.resolve():
        raise ForecastError(f"{out_path}: the output would overwrite the input")
    if experiment is not None:  # the scores are logged at the end: a dead server is found first
        from pinowave.tracking.settings import check_tracking_server, resolve_tracking_uri

        check_tracking_server(resolve_tracking_uri(tracking_uri))
    reconstructor, data, source = load_model_and_data(model, input_path, tracking_uri, batch_size=batch_size, split=split)
    samples = data.dataset("predict").indices
    if len(samples) == 0:
        raise ForecastError(f"{input_path}: split {split!r} holds no samples")
    x, t = data.x, data.t
    points = point_indices(at, x, input_path)
    state = requested_state_index(state_time, t, input_path)
    sensor_x = (float(x[data.sensor_index].min()), float(x[data.sensor_index].max()))
    if data.sensor_case.sparse_axis == "t":  # snapshots (radar images) cover the whole grid
        sensor_x = (float(x[0]), float(x[-1]))
    truth = _future_truth(data, samples, t, horizon, input_path) if score else None
    propagation = propagation_settings(reconstructor, data.dx, data.dt, max_wavenumber, time_step)
    target = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    reconstructor = reconstructor.to(target).eval()
    fields_of = fields_function(reconstructor, model, tracking_uri, dt=data.dt, refine_steps=refine_steps, refine_lr=refine_lr, device=target)

    parts: list[dict[str, np.ndarray]] = []
    scores: list[dict[str, np.ndarray]] = []
    timing = {"reconstruction": 0.0, "propagation": 0.0}
    with sample_progress("forecast", len(samples), enabled=progress) as advance:
        for batch in data.predict_dataloader():
            started = time.perf_counter()
            eta, phis = fields_of(batch)
            eta, phis = eta.double().cpu(), phis.double().cpu()
            reconstructed = time.perf_counter()
            result = forecast_fields(
                eta, phis, x=x, t=t, sensor_x=sensor_x, depth=data.depth, horizon=horizon,
                state=state, order=order, energy_fraction=energy_fraction, **propagation,
            )
            timing["reconstruction"] += reconstructed - started
            timing["propagation"] += time.perf_counter() - reconstructed
            parts.append(_arrays(result, eta, points, batch["sample"].numpy()))
            if truth is not None:
                scores.append(_score(result, eta, phis, batch, truth, state, order, data))
            advance(eta.shape[0])

    arrays = {name: np.concatenate([part[name] for part in parts]) for name in parts[0]}
    if not np.isfinite(arrays["eta"][arrays["diverged"] == 0]).all():
        raise ForecastError(f"{model}: the forecast of {input_path} is not finite (NaN/inf); nothing written")
    arrays.update(x=x, t=result.t, t_record=t, point_x=x[points])
    summary = ForecastSummary(
        samples=len(samples),
        reconstruction_s=timing["reconstruction"] / len(samples),
        propagation_s=timing["propagation"] / len(samples),
        diverged=int(arrays["diverged"].sum()),
    )
    attributes = {
        "source": source.replace("pinowave reconstruct", "pinowave forecast"),
        "input": str(input_path.resolve()),
        "order": order,
        "state_time": float(t[state]),
        "depth": float(data.depth),
        "energy_fraction": energy_fraction,
        "max_wavenumber": propagation["max_wavenumber"] or 0.0,
        "time_step": propagation["time_step"] or 0.0,
    }
    from pinowave.data.forecast_file import write_forecast_file

    if truth is None:
        write_forecast_file(out_path, arrays, attributes, overwrite=overwrite)
        return summary
    summary.skill = _skill_table(scores, result.t - t[-1])
    summary.reconstruction_ssp = float(np.concatenate([s["reconstruction"] for s in scores]).mean())
    _write_scores(out_path, summary, arrays, scores[0]["first_future"], overwrite)
    write_forecast_file(out_path, arrays, attributes, overwrite=overwrite)
    if experiment is not None:
        from pinowave.tracking.forecasts import log_forecast_scores

        summary.run_id = log_forecast_scores(
            tracking_uri,
            experiment,
            params={"model": model, "input": str(input_path), "split": split, "horizon_s": horizon, "order": order,
                    "state_time_s": float(t[state]), "energy_fraction": energy_fraction, "samples": len(samples),
                    "max_wavenumber": attributes["max_wavenumber"], "time_step_s": attributes["time_step"]},
            skill=summary.skill,
            reconstruction_ssp=summary.reconstruction_ssp,
            artifacts=[_skill_paths(out_path)[0], *_skill_paths(out_path)[1:]],
        )
    return summary


def _check_settings(horizon, order, batch_size, energy_fraction, score, experiment, max_wavenumber, time_step) -> None:
    for name, value in (("max_wavenumber", max_wavenumber), ("time_step", time_step)):
        if value is not None and not math.isfinite(value):
            raise ForecastError(f"--{name} must be a finite number, got {value!r}")
    if not (math.isfinite(horizon) and horizon > 0):
        raise ForecastError(f"--horizon must be a positive number of seconds, got {horizon!r}")
    if order < 1:
        raise ForecastError(f"--order must be >= 1 (1: linear propagation), got {order}")
    if batch_size < 1:
        raise ForecastError(f"--batch_size must be a positive integer, got {batch_size}")
    if not 0.0 < energy_fraction < 1.0:
        raise ForecastError(f"--energy_fraction must lie in (0, 1), got {energy_fraction!r}")
    if experiment is not None and not score:
        raise ForecastError("--experiment logs the forecast scores: pass --score true with it")


def propagation_settings(reconstructor, dx: float, dt: float, max_wavenumber, time_step) -> dict[str, float | None]:
    """The propagation's wavenumber cutoff and step (see ``forecast``) on the model's grid of
    spacing ``dx`` [m] and step ``dt`` [s]: None means all modes or the solver's default step."""
    network = reconstructor.network
    if max_wavenumber is None:
        max_wavenumber = 2.0 * 2.0 * math.pi * network.modes / ((network.nx + network.padding) * dx)
    if time_step is None:
        time_step = dt
    return {
        "max_wavenumber": float(max_wavenumber) if max_wavenumber > 0 else None,
        "time_step": float(time_step) if time_step > 0 else None,
    }


def point_indices(at: Union[list[float], str, None], x: np.ndarray, where: Path) -> np.ndarray:
    """Grid indices of the ``--at`` positions (nearest point); an error for one off the grid."""
    if at is None:
        return np.zeros(0, dtype=np.int64)
    if isinstance(at, str):
        try:
            at = [float(value) for value in at.split(",") if value.strip()]
        except ValueError:
            raise ForecastError(f"--at must be comma-separated positions in metres, got {at!r}") from None
    positions = np.asarray(at, dtype=np.float64)
    dx = float(x[1] - x[0])
    outside = positions[(positions < x[0] - 0.5 * dx) | (positions > x[-1] + 0.5 * dx) | ~np.isfinite(positions)]
    if outside.size:
        raise ForecastError(
            f"--at {outside[0]:g} m is off the grid of {where} ({x[0]:g} to {x[-1]:g} m)"
        )
    return np.rint((positions - x[0]) / dx).astype(np.int64)


def requested_state_index(state_time: float | None, t: np.ndarray, where: Path) -> int:
    """Index into ``t`` [s] of the ``--state_time`` the propagation starts from; None: the
    default of :func:`pinowave.prediction.forecast.state_index`. An error for a time off the grid."""
    if state_time is None:
        return state_index(t.size)
    index = int(np.rint((state_time - t[0]) / (t[1] - t[0])))
    if not 0 <= index < t.size or abs(t[index] - state_time) > 1e-6 * max(1.0, abs(state_time)) + 1e-3 * (t[1] - t[0]):
        raise ForecastError(
            f"--state_time {state_time:g} s is not a time of the model's grid of {where} "
            f"({t[0]:g} to {t[-1]:g} s every {t[1] - t[0]:g} s)"
        )
    return index


def _future_truth(data, samples: np.ndarray, t: np.ndarray, horizon: float, where: Path) -> dict:
    """Indices into the stored future that match the forecast times, checked up front."""
    store = data.store
    if not store.has_future:
        raise ForecastError(f"{where}: --score needs the recorded future (fields 'eta_future', 'phis_future'; schema 2)")
    if not store.has_ground_truth:
        raise ForecastError(f"{where}: --score needs the ground truth 'eta' and 'phis'")
    dt = float(t[1] - t[0])
    n_future = math.ceil(horizon / dt - 1e-9)
    forecast_t = t[-1] + dt * np.arange(1, n_future + 1)
    t_future = store.t_future
    step = float(t_future[1] - t_future[0]) if t_future.size > 1 else dt
    index = np.rint((forecast_t - t_future[0]) / step).astype(np.int64)
    available = (index >= 0) & (index < t_future.size)
    if not available.any():
        raise ForecastError(f"{where}: the recorded future ({t_future[0]:g} to {t_future[-1]:g} s) does not cover the forecast")
    if np.abs(t_future[index[available]] - forecast_t[available]).max() > 1e-3 * dt:
        raise ForecastError(f"{where}: the forecast times (step {dt:g} s) miss the times of the recorded future")
    return {"index": index, "available": available}


def _arrays(result: Forecast, eta: torch.Tensor, points: np.ndarray, samples: np.ndarray) -> dict[str, np.ndarray]:
    return {
        "sample": samples.astype(np.int64),
        "eta": result.eta.astype(np.float32),
        "phis": result.phis.astype(np.float32),
        "zone": result.zone.astype(np.uint8),
        "zone_x_low": result.zone_x_low,
        "zone_x_high": result.zone_x_high,
        "band": np.array([tuple(band) for band in result.bands], dtype=np.float64).reshape(-1, 4),
        "diverged": result.diverged.astype(np.uint8),
        "point_eta": result.eta[:, points, :].astype(np.float32),
        "point_in_zone": result.zone[:, points, :].astype(np.uint8),
        "point_eta_record": eta[:, points, :].numpy().astype(np.float32),
    }


def _score(result: Forecast, eta: torch.Tensor, phis: torch.Tensor, batch, truth: dict, state: int, order: int, data) -> dict:
    """Per-sample SSP inside the zone per forecast time, ``(b, nt_f)`` per method, NaN where
    the zone is empty or the future is not recorded."""
    from pinowave.metrics import ssp
    from pinowave.physics import central_slices

    store = data.store
    rows = store.read_many(batch["sample"].numpy(), ["eta_future"])["eta_future"]
    available, index = truth["available"], truth["index"]
    future = np.zeros(result.eta.shape)  # masked out where the record ends
    future[..., available] = rows[:, :: data.x_stride][..., index[available]]
    zone = result.zone & available[None, None, :]
    lead = torch.as_tensor(result.t - data.t[state], dtype=eta.dtype)
    dx = float(data.x[1] - data.x[0])
    linear, _, _ = propagate(eta[..., state], phis[..., state], dx=dx, depth=data.depth, t_out=lead, order=1)
    true_eta, true_phis = batch["eta"].double(), batch["phis"].double()
    from_truth, _, _ = propagate(true_eta[..., state], true_phis[..., state], dx=dx, depth=data.depth, t_out=lead, order=order)
    persistence = np.repeat(eta[..., state].numpy()[..., None], result.t.size, axis=-1)
    rows_c, columns_c = central_slices(*eta.shape[-2:])
    reconstruction = ssp(eta[:, rows_c, columns_c], true_eta[:, rows_c, columns_c]).numpy()
    return {
        "forecast": masked_ssp(result.eta, future, zone),
        "linear": masked_ssp(linear.numpy(), future, zone),
        "persistence": masked_ssp(persistence, future, zone),
        "true_state": masked_ssp(from_truth.numpy(), future, zone),
        "reconstruction": reconstruction,
        "first_future": future[0],
    }


SKILL_METHODS = ("forecast", "linear", "persistence", "true_state")


def _skill_table(scores: list[dict], horizon: np.ndarray) -> dict[str, np.ndarray]:
    """Mean SSP over the samples whose zone is not empty, per horizon, per method."""
    table: dict[str, np.ndarray] = {"horizon_s": np.round(horizon, 6)}
    for method in SKILL_METHODS:
        values = np.concatenate([s[method] for s in scores])
        with warnings.catch_warnings():  # "mean of empty slice" where no sample has a zone
            warnings.simplefilter("ignore", RuntimeWarning)
            table[f"ssp_{method}"] = np.nanmean(values, axis=0)
    table["samples_in_zone"] = np.isfinite(np.concatenate([s["forecast"] for s in scores])).sum(0)
    return table


def _skill_paths(out: Path) -> tuple[Path, Path, Path]:
    return (
        out.with_name(out.name + ".skill.csv"),
        out.with_name(out.name + ".skill.png"),
        out.with_name(out.name + ".panel.png"),
    )


def _check_skill_paths(out: Path, overwrite: bool) -> None:
    for path in _skill_paths(out):
        if path.exists() and not overwrite:
            raise ForecastError(f"{path}: already exists; pass --overwrite true to replace it")


def _write_scores(out: Path, summary: ForecastSummary, arrays: dict, first_future: np.ndarray, overwrite: bool) -> None:
    """The skill table and its two figures next to the forecast file (whose folder may not exist yet)."""
    from pinowave.tracking.callback import write_table
    from pinowave.tracking.figures import forecast_panel, forecast_skill_curves

    _check_skill_paths(out, overwrite)
    table_path, curves_path, panel_path = _skill_paths(out)
    table_path.parent.mkdir(parents=True, exist_ok=True)
    write_table(summary.skill, table_path)
    forecast_skill_curves(summary.skill, summary.reconstruction_ssp, curves_path)
    forecast_panel(
        x=arrays["x"], t=arrays["t"], eta=arrays["eta"][0], zone=arrays["zone"][0].astype(bool), eta_true=first_future,
        point_x=arrays["point_x"], path=panel_path, title=f"sample {int(arrays['sample'][0])}",
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``pinowave forecast``; ``argv`` excludes the subcommand."""
    from pinowave.commands import run_command

    return run_command(
        forecast, argv, prog="pinowave forecast", description=__doc__.split("\n\n")[0], report=_report,
        skip={"progress"},
    )


def _report(summary: ForecastSummary, options: dict) -> None:
    out = options["out"]
    line = (
        f"pinowave forecast: wrote {summary.samples} forecasts to {out} (per sample: reconstruction "
        f"{summary.reconstruction_s:.3f} s, HOSM {summary.propagation_s:.3f} s"
        + (f"; {summary.diverged} diverged" if summary.diverged else "")
        + ")"
    )
    print(line)
    if summary.skill:
        horizon = summary.skill["horizon_s"]
        for seconds in (10.0, 30.0, 60.0, 100.0):
            near = np.flatnonzero(np.isclose(horizon, seconds, atol=0.5 * (horizon[1] - horizon[0] if horizon.size > 1 else 1)))
            if near.size:
                row = near[0]
                print(
                    f"  SSP in the zone at {horizon[row]:.0f} s: forecast {summary.skill['ssp_forecast'][row]:.3f}, "
                    f"linear {summary.skill['ssp_linear'][row]:.3f}, persistence {summary.skill['ssp_persistence'][row]:.3f}, "
                    f"from the true state {summary.skill['ssp_true_state'][row]:.3f}"
                )
        print(f"  reconstruction SSP(eta) of the same samples: {summary.reconstruction_ssp:.3f}; table in {_skill_paths(Path(out))[0]}")
