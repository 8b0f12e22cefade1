"""Residuals of the free-surface boundary conditions and the linear surface potential.

These are the physics terms of the PINO loss (paper Sec. II.C.2). The paper's loss equations
(15)-(16) contain typos; the residuals here are those of the Zakharov equations, paper
Eqs. (1)-(2), as corrected in FACTS.md:

    kinematic = eta_t + eta_x Phi^s_x - W (1 + eta_x^2)
    dynamic   = Phi^s_t + g eta + 1/2 (Phi^s_x)^2 - 1/2 W^2 (1 + eta_x^2)

Space-time fields are shaped ``(..., nx, nt)``. A saved window is not periodic, so every
transform along an axis is preceded by a Tukey taper along that axis, as the authors do; the
residuals are therefore meaningful only in the central region (``central_slices``), which the
tapers leave untouched.
"""

import math

import torch

from pinowave.physics.constants import GRAVITY, PhysicsInputError
from pinowave.physics.dispersion import angular_frequency
from pinowave.physics.hosm import vertical_velocity
from pinowave.physics.spectral import spectral_derivative, tukey_window, wavenumbers

__all__ = ["fsbc_residuals", "linear_potential"]


def _check_real_field(
    caller: str, name: str, value: object, min_ndim: int
) -> torch.Tensor:
    if not isinstance(value, torch.Tensor) or value.dtype not in (
        torch.float32,
        torch.float64,
    ):
        got = value.dtype if isinstance(value, torch.Tensor) else type(value).__name__
        raise PhysicsInputError(
            f"{caller}: {name} must be a float32 or float64 tensor, got {got}"
        )
    if value.ndim < min_ndim:
        raise PhysicsInputError(
            f"{caller}: {name} must have at least {min_ndim} dimensions, got shape {tuple(value.shape)}"
        )
    return value


def _check_positive(
    caller: str, name: str, value: object, allow_inf: bool = False
) -> None:
    valid = (
        isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0
    )
    valid = valid and (math.isfinite(value) or (allow_inf and math.isinf(value)))
    if not valid:
        expected = (
            "a positive float or math.inf" if allow_inf else "a positive finite float"
        )
        raise PhysicsInputError(f"{caller}: {name} must be {expected}, got {value!r}")


def linear_potential(
    eta: torch.Tensor,
    *,
    dx: float,
    depth: float,
    dim: int = -2,
    window_alpha: float = 0.05,
    g: float = GRAVITY,
) -> torch.Tensor:
    """Surface potential Phi^s of the linear waves travelling towards +x that make up eta.

    Linear theory mode by mode along x, one time slice at a time (FACTS.md, "Physics loss"):
    ``Phi_hat(k) = -i g / omega(k) eta_hat(k)`` for the rfft along x, with
    ``omega = sqrt(g k tanh(k d))``. For a wave ``eta = a cos(kx - omega t)`` this gives
    ``Phi^s = (a g / omega) sin(kx - omega t)``, which satisfies both linearised surface
    conditions, ``eta_t = Phi^s_z = k tanh(kd) Phi^s`` and ``Phi^s_t = -g eta``. The
    direction matters: a wave travelling towards -x would need ``+i`` instead, so fields
    with energy travelling towards -x get a wrong potential. The mean mode (no potential
    defined) and, for even nx, the Nyquist mode (whose quarter-period shift vanishes on the
    grid) are set to zero. eta is multiplied by a Tukey window along x before the transform
    because the window is not periodic.

    Args:
        eta: Surface elevation [m], shape ``(..., nx, ...)``, usually ``(..., nx, nt)``.
        dx: Grid spacing along x [m].
        depth: Water depth d [m], ``math.inf`` for deep water.
        dim: The x axis of ``eta`` (``-2`` for ``(..., nx, nt)``, ``-1`` for snapshots).
        window_alpha: Tukey parameter in [0, 1] of the taper along x (0: no taper).
        g: Gravitational acceleration [m/s^2].

    Returns:
        Phi^s [m^2/s], same shape, dtype and device as ``eta``; differentiable by autograd.

    Raises:
        PhysicsInputError: If ``eta`` is not a float tensor, ``dim`` is out of range, or
            ``dx``, ``depth``, ``window_alpha`` or ``g`` is invalid.
    """
    caller = "linear_potential"
    _check_real_field(caller, "eta", eta, min_ndim=1)
    if not -eta.ndim <= dim < eta.ndim:
        raise PhysicsInputError(
            f"{caller}: dim {dim} out of range for eta of shape {tuple(eta.shape)}"
        )
    _check_positive(caller, "dx", dx)
    _check_positive(caller, "depth", depth, allow_inf=True)
    _check_positive(caller, "g", g)
    eta_last = eta.movedim(dim, -1)
    nx = eta_last.shape[-1]
    window = tukey_window(nx, window_alpha, dtype=eta.dtype, device=eta.device)
    eta_hat = torch.fft.rfft(eta_last * window, dim=-1)

    k = wavenumbers(nx, dx, dtype=eta.dtype, device=eta.device)
    omega = angular_frequency(k, depth, g)
    has_potential = k > 0
    if nx % 2 == 0:
        has_potential[-1] = False
    gain = torch.where(has_potential, g / torch.where(has_potential, omega, 1.0), 0.0)
    transfer = torch.complex(torch.zeros_like(gain), -gain)  # -i g / omega
    return torch.fft.irfft(eta_hat * transfer, n=nx, dim=-1).movedim(-1, dim)


def fsbc_residuals(
    eta: torch.Tensor,
    phis: torch.Tensor,
    *,
    dx: float,
    dt: float,
    depth: float,
    order: int = 4,
    window_alpha: float = 0.05,
    g: float = GRAVITY,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Residuals of the kinematic and dynamic free-surface conditions (paper Eqs. 1-2).

    ``kinematic = eta_t + eta_x Phi^s_x - W (1 + eta_x^2)`` [m/s] and
    ``dynamic = Phi^s_t + g eta + 1/2 (Phi^s_x)^2 - 1/2 W^2 (1 + eta_x^2)`` [m^2/s^2],
    the corrected forms of the paper's loss Eqs. (15)-(16) (FACTS.md). Derivatives are
    spectral; before the transforms along x the fields are tapered by a Tukey window along x,
    before those along t by one along t. W is the HOSM series of order M (paper Eqs. 4-7)
    on the x-tapered fields. The tapers make the residuals meaningful only in the central
    region (``pinowave.physics.central_slices``); outside it they are returned but large.

    Cost: eta and Phi^s are tapered once per axis and differentiated together (one transform
    pair per axis); W adds the M-th order HOSM series (4 forward and 10 inverse transforms
    along x for M = 4).

    Args:
        eta: Surface elevation [m], shape ``(..., nx, nt)``, float32 or float64.
        phis: Surface potential Phi^s [m^2/s], same shape, dtype and device.
        dx: Grid spacing along x [m].
        dt: Time step [s].
        depth: Water depth d [m], ``math.inf`` for deep water.
        order: Order M of the HOSM series for W (paper: 4).
        window_alpha: Tukey parameter in [0, 1] of both tapers (paper: 0.05).
        g: Gravitational acceleration [m/s^2].

    Returns:
        ``(kinematic, dynamic)``, each shaped like ``eta``; differentiable by autograd with
        respect to both fields.

    Raises:
        PhysicsInputError: If the fields are not matching float tensors of at least 2
            dimensions, or a scalar argument is invalid.
    """
    caller = "fsbc_residuals"
    _check_real_field(caller, "eta", eta, min_ndim=2)
    _check_real_field(caller, "phis", phis, min_ndim=2)
    if eta.shape != phis.shape or eta.dtype != phis.dtype or eta.device != phis.device:
        raise PhysicsInputError(
            f"{caller}: eta and phis must match in shape, dtype and device, got "
            f"{tuple(eta.shape)} {eta.dtype} {eta.device} and {tuple(phis.shape)} {phis.dtype} {phis.device}"
        )
    _check_positive(caller, "dx", dx)
    _check_positive(caller, "dt", dt)
    _check_positive(caller, "depth", depth, allow_inf=True)
    _check_positive(caller, "g", g)
    nx = eta.shape[-2]
    # One stacked tensor: both fields share each taper and each transform call.
    fields = torch.stack((eta, phis))
    window_x = tukey_window(nx, window_alpha, dtype=eta.dtype, device=eta.device)
    fields_tapered_x = fields * window_x.unsqueeze(-1)
    eta_x, phis_x = spectral_derivative(fields_tapered_x, dx, dim=-2).unbind(0)
    eta_t, phis_t = spectral_derivative(
        fields, dt, dim=-1, window_alpha=window_alpha
    ).unbind(0)
    eta_tapered_x, phis_tapered_x = fields_tapered_x.unbind(0)
    w = vertical_velocity(
        eta_tapered_x, phis_tapered_x, dx=dx, depth=depth, order=order, dim=-2
    )

    slope_factor = 1.0 + eta_x.square()
    kinematic = eta_t + eta_x * phis_x - w * slope_factor
    dynamic = phis_t + g * eta + 0.5 * phis_x.square() - 0.5 * w.square() * slope_factor
    return kinematic, dynamic
