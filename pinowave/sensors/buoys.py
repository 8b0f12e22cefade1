"""Point measurements of the surface elevation: wave buoys (paper Sec. II.B, case A).

A buoy records eta(x_b, t) at a fixed grid point. The positions follow the authors' layout:
equidistant inside the region that the Tukey tapering of the loss leaves untouched
(``pinowave.physics.central_slices``).

This module also holds :class:`SensorInputError`, the error type of the whole ``sensors``
package.
"""

from __future__ import annotations

import torch

from pinowave.physics.constants import PhysicsInputError
from pinowave.physics.regions import CENTRAL_PERCENT_X

__all__ = ["SensorInputError", "buoy_indices", "buoy_series"]


class SensorInputError(PhysicsInputError):
    """Invalid argument passed to a sensor function (shape, range, type).

    The message is one line naming the argument, what was expected and what was received.
    """


def buoy_indices(nx: int, n_buoys: int = 5, *, device: torch.device | str | None = None) -> torch.Tensor:
    """Grid indices of ``n_buoys`` equidistant buoys inside the central region.

    ``floor(linspace(floor(0.25 nx), nx - floor(0.25 nx) - 1, n_buoys))``, the authors'
    layout (FACTS.md). For the paper grid (nx = 500) these are 125, 187, 249, 311, 374; with
    dx = 2000 m / 512 that is x = 488.3, 730.5, 972.7, 1214.8, 1460.9 m (the paper quotes
    488.76 ... 1462.37 m, the same indices on its slightly larger spacing of 3.910 m).

    Args:
        nx: Number of saved grid points along x.
        n_buoys: Number of buoys, at least 1 and at most the width of the central region.
        device: Device of the returned tensor.

    Returns:
        int64 tensor of shape ``(n_buoys,)``, strictly increasing. A single buoy sits at the
        start of the central region.

    Raises:
        SensorInputError: If ``nx`` or ``n_buoys`` is not a positive int, or the buoys do not
            fit on distinct grid points of the central region.
    """
    for name, value in (("nx", nx), ("n_buoys", n_buoys)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise SensorInputError(f"buoy_indices: {name} must be a positive int, got {value!r}")
    first = nx * CENTRAL_PERCENT_X // 100
    last = nx - first - 1
    if n_buoys > last - first + 1:
        raise SensorInputError(
            f"buoy_indices: n_buoys = {n_buoys} does not fit on distinct points of the central "
            f"region [{first}, {last}] of nx = {nx}"
        )
    # Integer arithmetic: floor(first + i (last - first) / (n - 1)) exactly, with no
    # float rounding that could turn 187.0 into 186.999... and floor it to 186.
    steps = torch.arange(n_buoys, dtype=torch.int64, device=device)
    return first + torch.div(steps * (last - first), max(n_buoys - 1, 1), rounding_mode="floor")


def buoy_series(eta: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """Time series of the surface elevation at the buoy positions.

    Args:
        eta: Surface elevation [m], shape ``(..., nx, nt)``.
        indices: Grid indices of the buoys, int tensor of shape ``(n_buoys,)`` with values in
            ``[0, nx)`` (e.g. from :func:`buoy_indices`).

    Returns:
        Buoy elevations [m], shape ``(..., n_buoys, nt)``, dtype and device of ``eta``;
        differentiable with respect to ``eta``.

    Raises:
        SensorInputError: If ``eta`` has fewer than 2 dimensions, or ``indices`` is not a 1-D
            integer tensor inside ``[0, nx)``.
    """
    if eta.dim() < 2:
        raise SensorInputError(f"buoy_series: eta must be shaped (..., nx, nt), got shape {tuple(eta.shape)}")
    if indices.dim() != 1 or indices.is_floating_point() or indices.is_complex():
        raise SensorInputError(
            f"buoy_series: indices must be a 1-D integer tensor, got shape {tuple(indices.shape)} dtype {indices.dtype}"
        )
    nx = eta.shape[-2]
    if indices.numel() and (int(indices.min()) < 0 or int(indices.max()) >= nx):
        raise SensorInputError(f"buoy_series: indices must lie in [0, {nx}), got {indices.tolist()}")
    return eta.index_select(-2, indices.to(device=eta.device, dtype=torch.int64))
