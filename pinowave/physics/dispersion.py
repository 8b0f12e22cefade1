"""Linear dispersion relation of surface gravity waves, omega^2 = g k tanh(k d).

Both directions accept a Python float or a tensor (any shape, float32 or float64, any device)
and return the same kind; ``depth`` may be ``math.inf`` for deep water (omega^2 = g k).
"""

import math

import torch

from pinowave.physics.constants import GRAVITY, PhysicsInputError

__all__ = ["angular_frequency", "group_velocity", "wavenumber"]

_MAX_NEWTON_ITERATIONS = 60


def _check_depth_and_gravity(caller: str, depth: float, g: float) -> None:
    if not isinstance(depth, (int, float)) or math.isnan(depth) or depth <= 0:
        raise PhysicsInputError(f"{caller}: depth must be a positive float or math.inf, got {depth!r}")
    if not isinstance(g, (int, float)) or not math.isfinite(g) or g <= 0:
        raise PhysicsInputError(f"{caller}: g must be a positive finite float, got {g!r}")


def angular_frequency(k: torch.Tensor | float, depth: float, g: float = GRAVITY) -> torch.Tensor | float:
    """Angular frequency of a linear gravity wave, omega = sqrt(g |k| tanh(|k| d)).

    Args:
        k: Wavenumber [rad/m], any shape; the sign (direction) is ignored.
        depth: Water depth d [m], positive, ``math.inf`` for deep water.
        g: Gravitational acceleration [m/s^2].

    Returns:
        omega [rad/s], same shape, dtype and device as ``k`` (a float for a float input).

    Raises:
        PhysicsInputError: If ``depth`` or ``g`` is not positive.
    """
    _check_depth_and_gravity("angular_frequency", depth, g)
    if not isinstance(k, torch.Tensor):
        k_abs = abs(float(k))
        depth_factor = 1.0 if math.isinf(depth) else math.tanh(k_abs * depth)
        return math.sqrt(g * k_abs * depth_factor)
    k_abs = k.abs()
    if math.isinf(depth):
        return torch.sqrt(g * k_abs)
    return torch.sqrt(g * k_abs * torch.tanh(k_abs * depth))


def wavenumber(omega: torch.Tensor | float, depth: float, g: float = GRAVITY) -> torch.Tensor | float:
    """Wavenumber of a linear gravity wave of angular frequency omega (inverse dispersion).

    Deep water is explicit, k = omega^2 / g. In finite depth the dimensionless problem
    x tanh(x) = y with x = k d, y = omega^2 d / g is solved by Newton iterations from Eckart's
    (1952) approximation x0 = y / sqrt(tanh(y)); x tanh(x) is convex for x > 0, so after the
    first step the iterates decrease monotonically onto the root. They stop when no element
    moves by more than a few ulps (machine precision in float64 and float32). The last iteration is taken with
    autograd enabled, which gives the implicit-function derivative dk/domega exactly.

    Args:
        omega: Angular frequency [rad/s], any shape; the sign is ignored.
        depth: Water depth d [m], positive, ``math.inf`` for deep water.
        g: Gravitational acceleration [m/s^2].

    Returns:
        k [rad/m], non-negative, same shape, dtype and device as ``omega`` (a float for a float
        input).

    Raises:
        PhysicsInputError: If ``depth`` or ``g`` is not positive, or ``omega`` is not a
            floating-point tensor.
    """
    _check_depth_and_gravity("wavenumber", depth, g)
    if not isinstance(omega, torch.Tensor):
        return float(wavenumber(torch.tensor(float(omega), dtype=torch.float64), depth, g))
    if not omega.is_floating_point():
        raise PhysicsInputError(f"wavenumber: omega must be a floating-point tensor, got dtype {omega.dtype}")
    if math.isinf(depth):
        return omega * omega / g
    y = omega * omega * (depth / g)
    with torch.no_grad():
        x = _solve_x_tanh_x(y.detach())
    # One Newton step with gradients: at the root it moves x by rounding only, and its
    # derivative with respect to y is the implicit one, dx/dy = 1 / f'(x).
    tanh_x = torch.tanh(x)
    x = x - (x * tanh_x - y) / (tanh_x + x * (1.0 - tanh_x * tanh_x)).clamp_min(torch.finfo(x.dtype).tiny)
    return x / depth


def _solve_x_tanh_x(y: torch.Tensor) -> torch.Tensor:
    """Root x >= 0 of x tanh(x) = y, elementwise, by Newton iterations (no autograd)."""
    tiny = torch.finfo(y.dtype).tiny
    eps = torch.finfo(y.dtype).eps
    # Eckart's approximation is within 5 % everywhere and exact in both limits.
    x = y / torch.sqrt(torch.tanh(y)).clamp_min(tiny)
    x = torch.where(y > 0, x, torch.zeros_like(y))
    for _ in range(_MAX_NEWTON_ITERATIONS):
        tanh_x = torch.tanh(x)
        slope = (tanh_x + x * (1.0 - tanh_x * tanh_x)).clamp_min(tiny)
        step = (x * tanh_x - y) / slope
        x = x - step
        if not bool((step.abs() > 4.0 * eps * x.abs()).any()):
            break
    return x


def group_velocity(k: torch.Tensor, depth: float, g: float = GRAVITY) -> torch.Tensor:
    """Group velocity c_g = d omega / dk = (omega / 2k) (1 + 2kd / sinh(2kd)).

    Args:
        k: Wavenumber [rad/m], any shape; the sign is ignored.
        depth: Water depth d [m], positive, ``math.inf`` for deep water.
        g: Gravitational acceleration [m/s^2].

    Returns:
        c_g [m/s], same shape, dtype and device as ``k``; at k = 0 the shallow-water limit
        sqrt(g d) (infinite in deep water).

    Raises:
        PhysicsInputError: If ``depth`` or ``g`` is not positive.
    """
    _check_depth_and_gravity("group_velocity", depth, g)
    k_abs = k.abs()
    if math.isinf(depth):
        return 0.5 * torch.sqrt(g / k_abs)
    two_kd = 2.0 * k_abs * depth
    # 2kd / sinh(2kd) -> 1 as k -> 0 and -> 0 (sinh overflows to inf) in deep water.
    shoaling = torch.where(two_kd > 0, two_kd / torch.sinh(two_kd), torch.ones_like(two_kd))
    phase_speed = torch.where(
        k_abs > 0, angular_frequency(k_abs, depth, g) / k_abs.clamp_min(torch.finfo(k.dtype).tiny), math.sqrt(g * depth)
    )
    return 0.5 * phase_speed * (1.0 + shoaling)
