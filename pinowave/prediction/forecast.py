"""Phase-resolved forecasts: the reconstructed sea state propagated by HOSM past the record.

The PINO reconstructs eta(x, t) over the measurement window on a stretch of sea that is not
periodic, while :func:`pinowave.physics.simulate` evolves a periodic domain. A state snapshot
is therefore tapered towards both ends of the stretch (Tukey window) and set into a zero
sea ``pad_factor`` times as long: waves that leave the stretch run into calm water instead of
re-entering it, and no jump at the seam radiates short waves. Only the original stretch is
returned.

Which snapshot: the reconstruction is most accurate in the middle of the window and worst
at its ends (on the paper test set with the CPU preset, SSP(eta) over the central x region is
0.13 at t = 50 s, 0.21 at the end of the central time region and 0.39 at the last step: waves
that arrive at the end have passed only the upstream sensors). An earlier snapshot is a better
initial condition, but its trusted part (the central x region, where the loss and the metrics
act) must travel further, which shrinks the predictable zone (``zone_bounds``' ``state``
argument). :data:`DEFAULT_STATE_FRACTION` = 0.7 of the window is the measured compromise
(docs/forecast.md: at 30 s horizon within 5 % of the best SSP, with a 10 % larger zone than
the best state at 0.6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from pinowave.physics import central_slices, simulate, tukey_window
from pinowave.physics.hosm import fft_friendly_size
from pinowave.prediction.errors import ForecastError
from pinowave.prediction.zone import GroupVelocityBand, energetic_band, zone_bounds

__all__ = [
    "DEFAULT_FORECAST_ORDER",
    "DEFAULT_STATE_FRACTION",
    "Forecast",
    "forecast_fields",
    "masked_ssp",
    "propagate",
    "state_index",
]


DEFAULT_STATE_FRACTION = 0.7
"""Default state time as a fraction of the window (module docstring)."""

DEFAULT_FORECAST_ORDER = 3
"""HOSM order of a forecast unless told otherwise. M = 3 is the lowest order that holds the
third-order dynamics (amplitude dispersion, four-wave interactions); M = 2 holds only bound
second-order waves, and forecasts the true state as badly as linear theory. From a
reconstruction, M = 3 forecasts as well as M = 4 (SSP 0.1558 against 0.1560 at 30 s on 40
paper test samples) in 0.60-0.83 of the HOSM time (docs/forecast.md, "HOSM order" and "Latency")."""


def state_index(nt: int) -> int:
    """Index of the default state time on a record of ``nt`` steps (module docstring)."""
    return int(round(DEFAULT_STATE_FRACTION * (nt - 1)))


def propagate(
    eta: Tensor,
    phis: Tensor,
    *,
    dx: float,
    depth: float,
    t_out: Tensor | list[float],
    order: int = 4,
    pad_factor: float = 2.0,
    taper_alpha: float = 0.1,
    max_wavenumber: float | None = None,
    ramp_time: float = 0.0,
    time_step: float | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Evolve snapshots of a non-periodic stretch of sea by HOSM (module docstring).

    Args:
        eta: Elevation [m], ``(batch, nx)``.
        phis: Surface potential [m^2/s], ``(batch, nx)``.
        dx: Grid spacing [m].
        depth: Water depth [m].
        t_out: Times [s] after the snapshot, increasing, >= 0.
        order: HOSM order M (1: linear propagation).
        pad_factor: Length of the periodic domain in units of the stretch, >= 1.
        taper_alpha: Tukey window parameter applied along x before padding, in [0, 1].
        max_wavenumber: Modes above it [rad/m] are dropped (None: all).
        ramp_time: Dommermuth ramp of the nonlinear terms [s] (0: none).
        time_step: Largest RK4 step [s] (None: ``simulate``'s default for the kept modes).

    Returns:
        ``(eta, phis, diverged)``: fields ``(batch, nx, len(t_out))`` on the stretch (NaN
        after a sample diverged) and a bool ``(batch,)`` flag per sample.
    """
    if pad_factor < 1.0 or not math.isfinite(pad_factor):
        raise ForecastError(f"pad_factor must be >= 1, got {pad_factor!r}")
    if not 0.0 <= taper_alpha <= 1.0:
        raise ForecastError(f"taper_alpha must lie in [0, 1], got {taper_alpha!r}")
    nx = eta.shape[-1]
    n_domain = fft_friendly_size(math.ceil(pad_factor * nx))
    window = tukey_window(nx, taper_alpha, dtype=eta.dtype, device=eta.device)
    padding = (0, n_domain - nx)
    eta0 = torch.nn.functional.pad(eta * window, padding)
    phis0 = torch.nn.functional.pad(phis * window, padding)
    result = simulate(
        eta0,
        phis0,
        dx=dx,
        depth=depth,
        order=order,
        t_out=t_out,
        max_wavenumber=max_wavenumber,
        ramp_time=ramp_time,
        dt=time_step,
        report=True,
    )
    return result.eta[..., :nx, :], result.phis[..., :nx, :], result.diverged


@dataclass
class Forecast:
    """Forecast of a batch of samples.

    Attributes:
        t: Forecast times [s], ``(nt_f,)``, after the last time of the record.
        eta: Predicted elevation [m], ``(batch, nx, nt_f)``.
        phis: Predicted surface potential [m^2/s], same shape.
        zone: Predictable zone, bool ``(batch, nx, nt_f)``.
        zone_x_low, zone_x_high: Its bounds [m] per sample and time, ``(batch, nt_f)``.
        bands: Energetic band of each sample.
        state_time: Time of the propagated snapshot [s].
        diverged: bool ``(batch,)``: the HOSM run of the sample diverged (its fields are NaN).
    """

    t: np.ndarray
    eta: np.ndarray
    phis: np.ndarray
    zone: np.ndarray
    zone_x_low: np.ndarray
    zone_x_high: np.ndarray
    bands: list[GroupVelocityBand]
    state_time: float
    diverged: np.ndarray


def forecast_fields(
    eta: Tensor,
    phis: Tensor,
    *,
    x: np.ndarray,
    t: np.ndarray,
    sensor_x: tuple[float, float],
    depth: float,
    horizon: float,
    state: int | None = None,
    order: int = DEFAULT_FORECAST_ORDER,
    energy_fraction: float = 0.9,
    **propagation: Any,
) -> Forecast:
    """Forecast from reconstructed (or any) fields over a record.

    Args:
        eta: Elevation over the record [m], ``(batch, nx, nt)``.
        phis: Surface potential over the record [m^2/s], same shape.
        x: Positions [m], ``(nx,)``, uniform.
        t: Times of the record [s], ``(nt,)``, uniform.
        sensor_x: ``(x_first, x_last)`` [m] of the sensors that observed the record.
        depth: Water depth [m].
        horizon: Forecast length after the last record time [s], > 0.
        state: Time index of the propagated snapshot (default :func:`state_index`).
        order: HOSM order (1: linear).
        energy_fraction: Variance fraction of the energetic band of the zone.
        **propagation: The other options of :func:`propagate` (``pad_factor``, ``taper_alpha``,
            ``max_wavenumber``, ``ramp_time``, ``time_step``), passed on unchanged.

    Returns:
        The :class:`Forecast` on the record's time step.
    """
    if not (isinstance(horizon, (int, float)) and math.isfinite(horizon) and horizon > 0):
        raise ForecastError(f"horizon must be a positive number of seconds, got {horizon!r}")
    nx, nt = eta.shape[-2:]
    if x.shape != (nx,) or t.shape != (nt,):
        raise ForecastError(f"grid of ({x.shape[0]}, {t.shape[0]}) points does not match fields of shape {tuple(eta.shape)}")
    dt = float(t[1] - t[0])
    dx = float(x[1] - x[0])
    state = state_index(nt) if state is None else int(state)
    if not 0 <= state < nt:
        raise ForecastError(f"state index {state} is outside the record of {nt} time steps")
    n_future = math.ceil(horizon / dt - 1e-9)
    t_forecast = t[-1] + dt * np.arange(1, n_future + 1)
    lead = torch.as_tensor(t_forecast - t[state], dtype=eta.dtype)
    eta_f, phis_f, diverged = propagate(
        eta[..., state], phis[..., state], dx=dx, depth=depth, t_out=lead, order=order, **propagation
    )
    rows, columns = central_slices(nx, nt)
    central = eta[:, rows, columns].detach().cpu().numpy()
    try:
        bands = [energetic_band(sample, dt, depth, energy_fraction) for sample in central]
    except ValueError as error:
        raise ForecastError(f"predictable zone: {error}") from None
    window = (float(t[0]), float(t[-1]))
    state_region = (float(x[rows.start]), float(x[rows.stop - 1]))  # where the snapshot is trusted
    bounds = [
        zone_bounds(t_forecast, sensor_x=sensor_x, window=window, band=band, state=(float(t[state]), state_region))
        for band in bands
    ]
    zone_x_low = np.stack([low for low, _ in bounds])
    zone_x_high = np.stack([high for _, high in bounds])
    zone = (x[None, :, None] >= zone_x_low[:, None, :]) & (x[None, :, None] <= zone_x_high[:, None, :])
    return Forecast(
        t=t_forecast,
        eta=eta_f.cpu().numpy(),
        phis=phis_f.cpu().numpy(),
        zone=zone,
        zone_x_low=zone_x_low,
        zone_x_high=zone_x_high,
        bands=bands,
        state_time=float(t[state]),
        diverged=diverged.cpu().numpy(),
    )


def masked_ssp(pred: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """SSP over x inside a mask, per time: ``(batch, nx, nt)`` -> ``(batch, nt)``; NaN where
    the mask is empty at that time (paper Eq. 17 restricted to the masked points)."""
    pred = np.where(mask, pred, 0.0)
    ref = np.where(mask, ref, 0.0)
    difference = np.sqrt(np.square(pred - ref).sum(-2))
    scale = np.sqrt(np.square(pred).sum(-2)) + np.sqrt(np.square(ref).sum(-2))
    with np.errstate(invalid="ignore", divide="ignore"):
        value = np.where(scale > 0, difference / np.where(scale > 0, scale, 1.0), 0.0)
    return np.where(mask.any(-2), value, np.nan)
