"""Wave physics: pure, batched, device-agnostic torch (no Lightning, no I/O).

Potential-flow free-surface waves in Zakharov form (paper Eqs. 1-2), the HOSM series for the
vertical velocity (Eqs. 4-7), its time integration, the JONSWAP-TMA spectrum, spectral
derivatives and the free-surface residuals that the PINO loss is assembled from.
Space-time fields are shaped ``(..., nx, nt)``; snapshots ``(..., nx)``.
"""

from pinowave.physics.constants import GRAVITY, PhysicsInputError
from pinowave.physics.dispersion import angular_frequency, group_velocity, wavenumber
from pinowave.physics.hosm import (
    SimulationDiverged,
    SimulationReport,
    SpectralFilter,
    default_time_step,
    simulate,
    vertical_velocity,
    wave_energy,
    zakharov_rhs,
)
from pinowave.physics.regions import central_slices
from pinowave.physics.residuals import fsbc_residuals, linear_potential
from pinowave.physics.spectral import spectral_derivative, tukey_window, wavenumbers
from pinowave.physics.spectrum import (
    jonswap_tma,
    linear_sea_state,
    peak_angular_frequency,
    peak_wavenumber,
    significant_wave_height,
    tma_depth_factor,
)

__all__ = [
    "GRAVITY",
    "PhysicsInputError",
    "SimulationDiverged",
    "SimulationReport",
    "SpectralFilter",
    "angular_frequency",
    "central_slices",
    "default_time_step",
    "fsbc_residuals",
    "group_velocity",
    "jonswap_tma",
    "linear_potential",
    "linear_sea_state",
    "peak_angular_frequency",
    "peak_wavenumber",
    "significant_wave_height",
    "simulate",
    "spectral_derivative",
    "tma_depth_factor",
    "tukey_window",
    "vertical_velocity",
    "wave_energy",
    "wavenumber",
    "wavenumbers",
]
