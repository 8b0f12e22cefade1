"""High-order spectral method (HOSM) for long-crested nonlinear potential-flow waves.

The vertical velocity at the free surface, W = Phi_z(x, eta), follows from the surface
quantities (eta, Phi^s) through the perturbation series of Dommermuth & Yue (1987) and
West et al. (1987), paper Eqs. (4)-(7). Fields are periodic along x.
"""

import math

import torch

from pinowave.physics.constants import PhysicsInputError
from pinowave.physics.spectral import wavenumbers


def _check_field(caller: str, name: str, value: object) -> torch.Tensor:
    if not isinstance(value, torch.Tensor) or value.dtype not in (torch.float32, torch.float64):
        got = value.dtype if isinstance(value, torch.Tensor) else type(value).__name__
        raise PhysicsInputError(f"{caller}: {name} must be a float32 or float64 tensor, got {got}")
    return value


def _check_common(caller: str, eta: torch.Tensor, phis: torch.Tensor, dx: float, depth: float, order: int) -> None:
    _check_field(caller, "eta", eta)
    _check_field(caller, "phis", phis)
    if eta.shape != phis.shape or eta.dtype != phis.dtype or eta.device != phis.device:
        raise PhysicsInputError(
            f"{caller}: eta and phis must match in shape, dtype and device, got "
            f"{tuple(eta.shape)} {eta.dtype} {eta.device} and {tuple(phis.shape)} {phis.dtype} {phis.device}"
        )
    if eta.ndim == 0:
        raise PhysicsInputError(f"{caller}: eta must have at least one (x) axis, got a 0-d tensor")
    if not isinstance(dx, (int, float)) or not math.isfinite(dx) or dx <= 0:
        raise PhysicsInputError(f"{caller}: dx must be a positive finite float, got {dx!r}")
    if not isinstance(depth, (int, float)) or math.isnan(depth) or depth <= 0:
        raise PhysicsInputError(f"{caller}: depth must be a positive float or math.inf, got {depth!r}")
    if isinstance(order, bool) or not isinstance(order, int) or order < 1:
        raise PhysicsInputError(f"{caller}: order must be an int >= 1, got {order!r}")


def vertical_derivative_factors(k: torch.Tensor, depth: float, max_derivative: int) -> torch.Tensor:
    """Fourier multipliers of the z-derivatives at z = 0 of a potential mode.

    A mode of the potential that satisfies the bottom condition, cosh(k (z + d)) / cosh(k d)
    e^{ikx}, has its l-th z-derivative at z = 0 equal to k^l tanh(k d) for odd l and k^l
    for even l (FACTS.md); in deep water (d = inf) both are k^l.

    Args:
        k: Non-negative wavenumbers [rad/m], shape ``(n_k,)``.
        depth: Water depth [m] or ``math.inf``.
        max_derivative: Highest derivative order L.

    Returns:
        Tensor ``(L + 1, n_k)`` whose row l is the multiplier of d^l / dz^l (row 0 is ones),
        dtype and device of ``k``.
    """
    tanh_kd = torch.ones_like(k) if math.isinf(depth) else torch.tanh(k * depth)
    rows = [torch.ones_like(k)]
    for derivative in range(1, max_derivative + 1):
        depth_factor = tanh_kd if derivative % 2 == 1 else 1.0
        rows.append(k.pow(derivative) * depth_factor)
    return torch.stack(rows)


def _vertical_velocity_orders_last_axis(
    eta: torch.Tensor,
    phis_hat: torch.Tensor,
    factors: torch.Tensor,
    n: int,
    order: int,
) -> list[torch.Tensor]:
    """W^(1) ... W^(M) on the last axis (paper Eqs. 6-7), from physical eta and rfft(phis).

    Args:
        eta: Elevation on the grid, ``(..., n)``.
        phis_hat: ``rfft(phis, norm="forward")`` on the same grid, ``(..., n // 2 + 1)``.
        factors: ``vertical_derivative_factors`` with at least ``order`` derivatives,
            ``(>= order + 1, n // 2 + 1)``.
        n: Number of grid points.
        order: M.

    Returns:
        ``[W^(1), ..., W^(M)]``, each ``(..., n)``.
    """
    # eta^l / l! for l = 0 .. M-1; l = 0 is the scalar 1 (kept as a Python number).
    eta_powers: list[torch.Tensor | float] = [1.0]
    for power in range(1, order):
        eta_powers.append(eta if power == 1 else eta_powers[-1] * eta / power)
    w_orders: list[torch.Tensor | None] = [None] * (order + 1)
    potential_orders: list[torch.Tensor | None] = [None] * (order + 1)
    source_hat = phis_hat
    for source in range(1, order + 1):
        # d^l Phi^(source) / dz^l at z = 0 for l = 1 .. M - source + 1, in one inverse FFT:
        # l <= M - source builds the higher potentials, l = M - source + 1 ends W^(M).
        n_derivatives = order - source + 1
        derivatives = torch.fft.irfft(
            factors[1 : n_derivatives + 1] * source_hat.unsqueeze(-2), n=n, dim=-1, norm="forward"
        )
        for power in range(n_derivatives):
            # W^(m) += eta^l / l! * d^(l+1) Phi^(m-l) / dz^(l+1), m = source + l   (Eq. 7)
            target = source + power
            term = eta_powers[power] * derivatives[..., power, :]
            w_orders[target] = term if w_orders[target] is None else w_orders[target] + term
        for power in range(1, n_derivatives):
            # Phi^(m) -= eta^l / l! * d^l Phi^(m-l) / dz^l, m = source + l   (Eq. 6)
            target = source + power
            term = eta_powers[power] * derivatives[..., power - 1, :]
            potential_orders[target] = -term if potential_orders[target] is None else potential_orders[target] - term
        if source < order:
            source_hat = torch.fft.rfft(potential_orders[source + 1], dim=-1, norm="forward")
    return [w for w in w_orders[1:]]


def vertical_velocity(
    eta: torch.Tensor,
    phis: torch.Tensor,
    *,
    dx: float,
    depth: float,
    order: int = 4,
    dim: int = -1,
    return_orders: bool = False,
) -> torch.Tensor | list[torch.Tensor]:
    """Vertical velocity W = Phi_z at the free surface from the HOSM series (paper Eqs. 4-7).

    Phi is expanded as Phi^(1) + ... + Phi^(M) with Phi^(1)(x, 0) = Phi^s and
    Phi^(m)(x, 0) = -sum_{l=1}^{m-1} eta^l / l! d^l Phi^(m-l) / dz^l (Eq. 6), and
    W^(m) = sum_{l=0}^{m-1} eta^l / l! d^(l+1) Phi^(m-l) / dz^(l+1) (Eq. 7), all at z = 0.
    The z-derivatives are Fourier multipliers (see ``vertical_derivative_factors``); the
    products are taken on the given grid, without dealiasing (``simulate`` dealiases).

    Args:
        eta: Surface elevation [m], shape ``(..., nx, ...)``, periodic along ``dim``.
        phis: Surface potential Phi^s [m^2/s], same shape, dtype and device as ``eta``.
        dx: Grid spacing along ``dim`` [m].
        depth: Water depth [m], ``math.inf`` for deep water.
        order: Order M of the series (M = 1 is linear theory).
        dim: The x axis (``-1`` for snapshots, ``-2`` for ``(..., nx, nt)`` fields).
        return_orders: Return the list of the M terms instead of their sum.

    Returns:
        W [m/s] shaped like ``eta``, or ``[W^(1), ..., W^(M)]`` if ``return_orders``.
        Differentiable by autograd with respect to ``eta`` and ``phis``.

    Raises:
        PhysicsInputError: On mismatched or non-float fields, ``dim`` out of range, or
            non-positive ``dx``, ``depth`` or ``order``.
    """
    _check_common("vertical_velocity", eta, phis, dx, depth, order)
    if not -eta.ndim <= dim < eta.ndim:
        raise PhysicsInputError(f"vertical_velocity: dim {dim} out of range for eta of shape {tuple(eta.shape)}")
    eta_last = eta.movedim(dim, -1)
    phis_last = phis.movedim(dim, -1)
    n = eta_last.shape[-1]
    k = wavenumbers(n, dx, dtype=eta.dtype, device=eta.device)
    factors = vertical_derivative_factors(k, depth, order)
    phis_hat = torch.fft.rfft(phis_last, dim=-1, norm="forward")
    orders = _vertical_velocity_orders_last_axis(eta_last, phis_hat, factors, n, order)
    orders = [w.movedim(-1, dim) for w in orders]
    if return_orders:
        return orders
    total = orders[0]
    for w in orders[1:]:
        total = total + w
    return total
