"""Fourier-space helpers: rfft wavenumbers, the Tukey taper and spectral derivatives.

Derivatives are periodic (Fourier) derivatives along one axis of a real field. Data that is
not periodic (a saved window of a larger domain, real measurements) is first tapered by a
Tukey window along that axis, as the paper does for its physics loss (Sec. II.C.2).
"""

import math

import torch

from pinowave.physics.constants import PhysicsInputError

__all__ = ["spectral_derivative", "tukey_window", "wavenumbers"]


def _check_positive_int(caller: str, name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise PhysicsInputError(f"{caller}: {name} must be a positive int, got {value!r}")


def _check_spacing(caller: str, spacing: float) -> None:
    if not isinstance(spacing, (int, float)) or not math.isfinite(spacing) or spacing <= 0:
        raise PhysicsInputError(f"{caller}: spacing must be a positive finite float, got {spacing!r}")


def wavenumbers(
    n: int,
    spacing: float,
    *,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Angular wavenumbers of ``torch.fft.rfft`` of ``n`` samples ``spacing`` apart.

    Args:
        n: Number of samples along the axis.
        spacing: Sample spacing (dx [m] or dt [s]).
        dtype: Real dtype of the result (default: torch's default dtype).
        device: Device of the result.

    Returns:
        ``2 pi j / (n spacing)`` for ``j = 0 .. n // 2``, shape ``(n // 2 + 1,)``, in rad per
        unit of ``spacing`` (rad/m or rad/s).

    Raises:
        PhysicsInputError: If ``n`` is not a positive int or ``spacing`` is not positive.
    """
    _check_positive_int("wavenumbers", "n", n)
    _check_spacing("wavenumbers", spacing)
    dtype = dtype or torch.get_default_dtype()
    return torch.arange(n // 2 + 1, dtype=dtype, device=device) * (2.0 * math.pi / (n * spacing))


def tukey_window(
    n: int,
    alpha: float,
    *,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Symmetric Tukey (tapered cosine) window, as ``scipy.signal.windows.tukey(n, alpha)``.

    Args:
        n: Window length.
        alpha: Fraction of the window inside the two cosine tapers, in [0, 1]; 0 gives a
            rectangular window (ones), 1 a Hann window.
        dtype: Real dtype of the result (default: torch's default dtype).
        device: Device of the result.

    Returns:
        Window of shape ``(n,)``, 0 at both ends (for alpha > 0) and 1 in the flat middle.

    Raises:
        PhysicsInputError: If ``n`` is not a positive int or ``alpha`` is outside [0, 1].
    """
    _check_positive_int("tukey_window", "n", n)
    if not isinstance(alpha, (int, float)) or not 0.0 <= alpha <= 1.0:
        raise PhysicsInputError(f"tukey_window: alpha must be in [0, 1], got {alpha!r}")
    dtype = dtype or torch.get_default_dtype()
    if alpha == 0.0 or n == 1:
        return torch.ones(n, dtype=dtype, device=device)
    index = torch.arange(n, dtype=torch.float64, device=device)
    distance_to_edge = torch.minimum(index, (n - 1) - index)
    # Position inside the taper: 0 at the edge, 1 where the flat part starts.
    taper_position = (2.0 * distance_to_edge / (alpha * (n - 1))).clamp(max=1.0)
    window = 0.5 * (1.0 + torch.cos(math.pi * (taper_position - 1.0)))
    return window.to(dtype)


def _broadcast_along(vector: torch.Tensor, dim: int, ndim: int) -> torch.Tensor:
    """View a 1-D tensor so that it broadcasts along axis ``dim`` of an ``ndim``-D tensor."""
    shape = [1] * ndim
    shape[dim] = vector.shape[0]
    return vector.reshape(shape)


def spectral_derivative(
    f: torch.Tensor,
    spacing: float,
    *,
    dim: int = -1,
    order: int = 1,
    window_alpha: float = 0.0,
) -> torch.Tensor:
    """Periodic spectral derivative d^order f / ds^order of a real field along one axis.

    The derivative is ``irfft((i k)^order * rfft(w * f))`` with ``w`` the Tukey window of
    parameter ``window_alpha`` along ``dim`` (``w = 1`` for ``window_alpha = 0``). For odd
    orders the Nyquist mode (even ``n``) is zeroed: its derivative is not real.

    Args:
        f: Real field, any shape ``(..., n, ...)``, float32 or float64, any device.
        spacing: Sample spacing along ``dim`` (dx [m] or dt [s]).
        dim: Axis to differentiate along (``-1`` for snapshots ``(..., nx)``; ``-2`` for x and
            ``-1`` for t in space-time fields ``(..., nx, nt)``).
        order: Derivative order, a non-negative int (0 returns the tapered field).
        window_alpha: Tukey parameter in [0, 1] of the taper applied before the transform.

    Returns:
        The derivative, same shape, dtype and device as ``f``, in units of f per
        ``spacing^order``. Differentiable by autograd.

    Raises:
        PhysicsInputError: If ``f`` is not a real floating tensor, ``dim`` is out of range,
            ``order`` is negative or ``spacing`` / ``window_alpha`` are invalid.
    """
    if not isinstance(f, torch.Tensor) or not f.is_floating_point():
        got = f.dtype if isinstance(f, torch.Tensor) else type(f).__name__
        raise PhysicsInputError(f"spectral_derivative: f must be a real floating tensor, got {got}")
    if f.ndim == 0 or not -f.ndim <= dim < f.ndim:
        raise PhysicsInputError(f"spectral_derivative: dim {dim} out of range for f of shape {tuple(f.shape)}")
    if isinstance(order, bool) or not isinstance(order, int) or order < 0:
        raise PhysicsInputError(f"spectral_derivative: order must be a non-negative int, got {order!r}")
    _check_spacing("spectral_derivative", spacing)
    n = f.shape[dim]
    dim = dim % f.ndim
    if window_alpha != 0.0:
        window = tukey_window(n, window_alpha, dtype=f.dtype, device=f.device)
        f = f * _broadcast_along(window, dim, f.ndim)
    if order == 0:
        return f
    k = wavenumbers(n, spacing, dtype=f.dtype, device=f.device)
    multiplier = k.pow(order) * (1j**order)
    if order % 2 == 1 and n % 2 == 0:
        multiplier[-1] = 0.0
    f_hat = torch.fft.rfft(f, dim=dim)
    return torch.fft.irfft(f_hat * _broadcast_along(multiplier, dim, f.ndim), n=n, dim=dim)
