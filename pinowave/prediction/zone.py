"""The predictable zone: where and until when the measured waves determine the sea.

A long-crested sea travelling to +x is a sum of wave groups that each move at the group
velocity c_g(omega) of their frequency. A group that is at position x at time t passed a
sensor at x_j at time t - (x - x_j) / c_g, so it was observed if that time lies inside the
measurement window [t_a, t_b] for some sensor. Demanding this for every frequency of the
energetic band [omega_low, omega_high] (group velocities c_slow = c_g(omega_high) to
c_fast = c_g(omega_low)), for an array of sensors spanning [x_first, x_last] closely enough
that the sensors' intervals overlap (spacing / c_g shorter than the window), gives the zone

    t >= t_a + (x - x_last) / c_slow       (x >= x_last; t_a + (x - x_last) / c_fast upstream)
    t <= t_b + (x - x_first) / c_fast      (x >= x_first; t_b + (x - x_first) / c_slow upstream)

(Wu 2004; Naaijen, Trulsen & Blondel-Couprie 2014, Eqs. 9-10 for one probe; Qi, Wu, Liu &
Yue 2018 for arrays). After the window, t = t_b + tau, it is the interval

    x_first + c_fast tau  <=  x  <=  x_last + c_slow (t_b - t_a + tau),

which moves downstream and closes at tau = (x_last - x_first + c_slow T) / (c_fast - c_slow)
with T = t_b - t_a: information about the fast groups leaves the downstream end first.

A forecast propagates one snapshot of the reconstruction, taken at t_0, and that snapshot is
trusted only on part of the stretch, [x_0, x_1] (the central region, where the PINO's loss
acts). Its information travels with the same group velocities, so the forecast is also
bounded by

    x_0 + c_fast (t - t_0)  <=  x  <=  x_1 + c_slow (t - t_0),

and the predictable zone of a forecast is the intersection of both (``state`` argument of
:func:`zone_bounds`).

The band is read off the measured sea, not a model spectrum: :func:`energetic_band` keeps
the frequencies between the quantiles of the cumulative frequency spectrum that hold the
chosen fraction of the variance.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from pinowave.physics import group_velocity, wavenumber
from pinowave.prediction.errors import ForecastError

__all__ = ["GroupVelocityBand", "energetic_band", "zone_bounds"]


class GroupVelocityBand(tuple):
    """``(omega_low, omega_high, c_slow, c_fast)``: the energetic band [rad/s] and the group
    velocities [m/s] of its edges (c_slow of omega_high, c_fast of omega_low)."""

    __slots__ = ()

    def __new__(cls, omega_low: float, omega_high: float, c_slow: float, c_fast: float) -> GroupVelocityBand:
        return super().__new__(cls, (float(omega_low), float(omega_high), float(c_slow), float(c_fast)))

    omega_low = property(lambda self: self[0])
    omega_high = property(lambda self: self[1])
    c_slow = property(lambda self: self[2])
    c_fast = property(lambda self: self[3])


def energetic_band(series: np.ndarray, dt: float, depth: float, energy_fraction: float = 0.9) -> GroupVelocityBand:
    """The frequency band holding ``energy_fraction`` of the variance of time series.

    Args:
        series: Elevation time series [m], ``(..., nt)``, e.g. buoy records or the columns of
            a reconstruction; their periodograms are averaged (each series detrended by its
            mean and tapered by a Hann window to limit leakage).
        dt: Time step [s].
        depth: Water depth [m] (``math.inf`` for deep water).
        energy_fraction: Fraction of the variance inside the band, in (0, 1); the same
            share (1 - fraction) / 2 is cut off on each side.

    Returns:
        The band and its group velocities.

    Raises:
        ForecastError: If the series are too short, flat or not finite, or the fraction is out
            of range.
    """
    if not 0.0 < energy_fraction < 1.0:
        raise ForecastError(f"energy_fraction must lie in (0, 1), got {energy_fraction!r}")
    values = np.asarray(series, dtype=np.float64)
    values = values.reshape(-1, values.shape[-1])
    if values.shape[-1] < 8 or not np.all(np.isfinite(values)):
        raise ForecastError(f"energetic_band needs finite series of at least 8 samples, got shape {values.shape}")
    window = np.hanning(values.shape[-1])
    spectrum = (np.abs(np.fft.rfft((values - values.mean(-1, keepdims=True)) * window, axis=-1)) ** 2).mean(0)
    spectrum[0] = 0.0  # the mean is no wave
    omega = 2.0 * math.pi * np.fft.rfftfreq(values.shape[-1], dt)
    cumulative = np.cumsum(spectrum)
    if cumulative[-1] <= 0.0:
        raise ForecastError("energetic_band: the series carry no wave energy (all constant)")
    cumulative /= cumulative[-1]
    cut = 0.5 * (1.0 - energy_fraction)
    low = max(int(np.searchsorted(cumulative, cut)), 1)
    high = max(int(np.searchsorted(cumulative, 1.0 - cut)), low)
    omega_low, omega_high = float(omega[low]), float(omega[high])
    k = wavenumber(torch.tensor([omega_low, omega_high], dtype=torch.float64), depth)
    c_fast, c_slow = (float(value) for value in group_velocity(k, depth))
    return GroupVelocityBand(omega_low, omega_high, c_slow, c_fast)


def zone_bounds(
    t: np.ndarray,
    *,
    sensor_x: tuple[float, float],
    window: tuple[float, float],
    band: GroupVelocityBand,
    state: tuple[float, tuple[float, float]] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The predictable interval ``[x_low(t), x_high(t)]`` [m] at each time (module docstring).

    Args:
        t: Times [s], any shape.
        sensor_x: ``(x_first, x_last)`` [m], the upstream and downstream ends of the array
            (equal for one sensor).
        window: ``(t_a, t_b)`` [s], the measurement window.
        band: The energetic band (:func:`energetic_band`).
        state: ``(t_0, (x_0, x_1))``: the time [s] of the propagated snapshot and the stretch
            [m] where it is trusted; the bounds then also hold that information's travel
            (module docstring), for ``t >= t_0``. None: the sensors' bounds alone.

    Returns:
        ``(x_low, x_high)`` shaped like ``t``; empty where ``x_low > x_high``. Inside the
        window the interval holds every x whose time bounds include t; it is unbounded
        upstream only in the limit of an infinitely long window.
    """
    x_first, x_last = (float(value) for value in sensor_x)
    t_a, t_b = (float(value) for value in window)
    if x_last < x_first or t_b <= t_a:
        raise ForecastError(f"zone_bounds needs x_first <= x_last and t_a < t_b, got {sensor_x} and {window}")
    c_slow, c_fast = band.c_slow, band.c_fast
    t = np.asarray(t, dtype=np.float64)
    # t <= t_b + (x - x_first) / c  for c in [c_slow, c_fast]  <=>  x >= x_low(t)
    late = t - t_b
    x_low = np.where(late >= 0.0, x_first + c_fast * late, x_first + c_slow * late)
    # t >= t_a + (x - x_last) / c  for every c  <=>  x <= x_high(t)
    early = t - t_a
    x_high = np.where(early >= 0.0, x_last + c_slow * early, x_last + c_fast * early)
    if state is not None:
        t_0, (x_0, x_1) = float(state[0]), (float(value) for value in state[1])
        lead = np.maximum(t - t_0, 0.0)
        x_low = np.maximum(x_low, x_0 + c_fast * lead)
        x_high = np.minimum(x_high, x_1 + c_slow * lead)
    return x_low, x_high
