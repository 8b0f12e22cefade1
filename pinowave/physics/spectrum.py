"""JONSWAP-TMA wave spectrum and random-phase synthesis of linear long-crested seas.

Conventions (docs/architecture.md): the steepness is epsilon = k_p Hs / 2 with k_p = 2 pi / Lp
the wavenumber of the spectral peak and omega_p = omega(k_p) from the finite-depth dispersion
relation; Hs = 4 sqrt(m0) with m0 the variance of the elevation.
"""

import math
import numbers
from collections.abc import Sequence

import torch

from pinowave.physics.constants import GRAVITY, PhysicsInputError
from pinowave.physics.dispersion import angular_frequency, group_velocity, wavenumber

__all__ = [
    "jonswap_tma",
    "linear_sea_state",
    "peak_angular_frequency",
    "peak_wavenumber",
    "significant_wave_height",
    "tma_depth_factor",
]

# Quadrature of the spectrum in u = omega_p / omega: the integrand is ~u^3 near u = 0 (the
# omega^-5 tail) and dies as exp(-1.25 u^4) (u = 4: e^-320), so [0, 4] is the whole line. A
# node sits at u = 1, where the peak width switches from sigma_a to sigma_b, and the spacing
# 1e-3 resolves the peak (width ~ sigma = 0.07) by 70 nodes: Simpson's error is < 1e-12.
_QUADRATURE_U_MAX = 4.0
_QUADRATURE_INTERVALS = 4000


def tma_depth_factor(omega: torch.Tensor, depth: float, g: float = GRAVITY) -> torch.Tensor:
    """Kitaigorodskii depth factor of the TMA spectrum (Bouws et al. 1985).

    The k^-3 saturation range of the wavenumber spectrum, mapped to frequency through the
    finite-depth dispersion relation, relative to its deep-water form:
    phi(omega, d) = [k^-3 dk/domega] / [k_inf^-3 dk_inf/domega] = tanh^2(kd) / (1 + 2kd / sinh(2kd)),
    with k = k(omega, d) from ``wavenumber`` (exact, no polynomial fit).

    Args:
        omega: Angular frequency [rad/s], any shape.
        depth: Water depth [m], ``math.inf`` gives 1.
        g: Gravitational acceleration [m/s^2].

    Returns:
        The factor in [0, 1], same shape, dtype and device as ``omega`` (0 at omega = 0).
    """
    if math.isinf(depth):
        return torch.ones_like(omega)
    kd = wavenumber(omega, depth, g) * depth
    two_kd = 2.0 * kd
    shoaling = torch.where(two_kd > 0, two_kd / torch.sinh(two_kd), torch.ones_like(two_kd))
    return torch.tanh(kd).square() / (1.0 + shoaling)


def _unnormalised_jonswap_tma(
    omega: torch.Tensor,
    omega_p: torch.Tensor,
    depth: float,
    gamma: float,
    sigma_a: float,
    sigma_b: float,
    g: float,
) -> torch.Tensor:
    """g^2 omega^-5 exp(-5/4 (omega_p/omega)^4) gamma^r phi_TMA, 0 at omega = 0."""
    positive = omega > 0
    safe_omega = torch.where(positive, omega, torch.ones_like(omega))
    sigma = sigma_b + (sigma_a - sigma_b) * (safe_omega <= omega_p).to(omega.dtype)
    peak_enhancement_exponent = torch.exp(-((safe_omega - omega_p) ** 2) / (2.0 * sigma**2 * omega_p**2))
    # The exponent form avoids inf * 0 for omega << omega_p.
    log_shape = (
        2.0 * math.log(g)
        - 5.0 * torch.log(safe_omega)
        - 1.25 * (omega_p / safe_omega) ** 4
        + peak_enhancement_exponent * math.log(gamma)
    )
    shape = torch.exp(log_shape) * tma_depth_factor(safe_omega, depth, g)
    return torch.where(positive, shape, torch.zeros_like(shape))


def _spectrum_integral(
    omega_p: torch.Tensor, depth: float, gamma: float, sigma_a: float, sigma_b: float, g: float
) -> torch.Tensor:
    """Integral over omega in (0, inf) of the unnormalised spectrum, one per omega_p."""
    u = torch.linspace(0.0, _QUADRATURE_U_MAX, _QUADRATURE_INTERVALS + 1, dtype=torch.float64, device=omega_p.device)
    omega_p = omega_p.to(torch.float64).unsqueeze(-1)
    safe_u = u.clamp_min(1e-3 * (u[1] - u[0]))
    omega = omega_p / safe_u
    # d omega = omega_p / u^2 du; the integrand vanishes like u^3 at u = 0.
    integrand = _unnormalised_jonswap_tma(omega, omega_p, depth, gamma, sigma_a, sigma_b, g) * omega_p / safe_u**2
    integrand = torch.where(u > 0, integrand, torch.zeros_like(integrand))
    simpson = torch.ones(_QUADRATURE_INTERVALS + 1, dtype=torch.float64, device=omega_p.device)
    simpson[1:-1:2] = 4.0
    simpson[2:-1:2] = 2.0
    return (integrand * simpson).sum(-1) * (u[1] - u[0]) / 3.0


def _as_positive_tensor(caller: str, name: str, value: torch.Tensor | float, like: torch.Tensor) -> torch.Tensor:
    tensor = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    if not bool(torch.isfinite(tensor).all()) or not bool((tensor > 0).all()):
        raise PhysicsInputError(f"{caller}: {name} must be positive and finite, got {value!r}")
    return tensor


def jonswap_tma(
    omega: torch.Tensor,
    *,
    hs: torch.Tensor | float,
    omega_p: torch.Tensor | float,
    depth: float,
    gamma: float = 3.3,
    sigma_a: float = 0.07,
    sigma_b: float = 0.09,
    g: float = GRAVITY,
) -> torch.Tensor:
    """JONSWAP spectrum with the TMA depth factor, S(omega) in m^2 s (Bouws et al. 1985).

    S(omega) = C g^2 omega^-5 exp(-5/4 (omega_p / omega)^4) gamma^r phi_TMA(omega, d), with
    r = exp(-(omega - omega_p)^2 / (2 sigma^2 omega_p^2)), sigma = sigma_a for omega <= omega_p
    and sigma_b above (Hasselmann et al. 1973). The constant C (Phillips' alpha) is set so that
    the whole spectrum, depth factor included, integrates to m0 = (Hs / 4)^2: Hs is then the
    significant wave height of the sea in that depth.

    Args:
        omega: Angular frequencies [rad/s], any shape, float32 or float64.
        hs: Significant wave height [m], a float or a tensor broadcastable with ``omega``.
        omega_p: Peak angular frequency [rad/s], a float or a tensor broadcastable with
            ``omega`` (e.g. shape ``(batch, 1)`` against ``omega`` of shape ``(n,)``).
        depth: Water depth [m], ``math.inf`` for deep water (no depth factor).
        gamma: Peak enhancement factor (1 gives Pierson-Moskowitz).
        sigma_a: Peak width below omega_p.
        sigma_b: Peak width above omega_p.
        g: Gravitational acceleration [m/s^2].

    Returns:
        S(omega) [m^2 s], the broadcast shape of ``omega``, ``hs`` and ``omega_p``, dtype and
        device of ``omega``; 0 at omega <= 0.

    Raises:
        PhysicsInputError: If ``omega`` is not a float tensor or a parameter is not positive.
    """
    if not isinstance(omega, torch.Tensor) or not omega.is_floating_point():
        got = omega.dtype if isinstance(omega, torch.Tensor) else type(omega).__name__
        raise PhysicsInputError(f"jonswap_tma: omega must be a floating-point tensor, got {got}")
    hs_t = _as_positive_tensor("jonswap_tma", "hs", hs, omega)
    omega_p_t = _as_positive_tensor("jonswap_tma", "omega_p", omega_p, omega)
    for name, value in (("gamma", gamma), ("sigma_a", sigma_a), ("sigma_b", sigma_b)):
        if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise PhysicsInputError(f"jonswap_tma: {name} must be a positive float, got {value!r}")
    if not isinstance(depth, (int, float)) or math.isnan(depth) or depth <= 0:
        raise PhysicsInputError(f"jonswap_tma: depth must be a positive float or math.inf, got {depth!r}")
    integral = _spectrum_integral(omega_p_t, depth, gamma, sigma_a, sigma_b, g).to(omega.dtype)
    shape = _unnormalised_jonswap_tma(omega, omega_p_t, depth, gamma, sigma_a, sigma_b, g)
    return shape * (hs_t**2 / 16.0) / integral


def peak_wavenumber(peak_wavelength: torch.Tensor | float) -> torch.Tensor | float:
    """Wavenumber of the spectral peak, k_p = 2 pi / Lp [rad/m]."""
    return 2.0 * math.pi / peak_wavelength


def peak_angular_frequency(
    peak_wavelength: torch.Tensor | float, depth: float, g: float = GRAVITY
) -> torch.Tensor | float:
    """Peak angular frequency omega_p = omega(2 pi / Lp) from the finite-depth dispersion relation [rad/s]."""
    return angular_frequency(peak_wavenumber(peak_wavelength), depth, g)


def significant_wave_height(eta: torch.Tensor, dim: int | tuple[int, ...] = -1) -> torch.Tensor:
    """Significant wave height Hs = 4 sqrt(m0) = 4 std(eta) [m] (population std, about the mean).

    Args:
        eta: Surface elevation [m], any shape.
        dim: Axis or axes over which m0 is taken (``-1`` for snapshots, ``(-2, -1)`` for a
            whole ``(..., nx, nt)`` field).

    Returns:
        Hs with the reduced axes removed.
    """
    return 4.0 * eta.std(dim=dim, correction=0)


def _as_batch(name: str, value: float | Sequence[float] | torch.Tensor) -> list:
    if isinstance(value, torch.Tensor):
        if value.ndim > 1:
            raise PhysicsInputError(f"linear_sea_state: {name} must be a scalar or 1-D, got shape {tuple(value.shape)}")
        return value.tolist() if value.ndim == 1 else [value.item()]
    if isinstance(value, Sequence) and not isinstance(value, str):
        return list(value)
    return [value]


def linear_sea_state(
    peak_wavelength: float | Sequence[float] | torch.Tensor,
    steepness: float | Sequence[float] | torch.Tensor,
    *,
    nx: int,
    dx: float,
    depth: float,
    seed: int | Sequence[int] | torch.Tensor,
    gamma: float = 3.3,
    sigma_a: float = 0.07,
    sigma_b: float = 0.09,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Random-phase linear long-crested sea travelling towards +x on a periodic grid.

    eta(x) = sum_n a_n cos(k_n x + theta_n) over the grid's wavenumbers k_n = 2 pi n / (nx dx),
    n = 1 .. ceil(nx / 2) - 1 (the mean and Nyquist modes are left out), with
    a_n = sqrt(2 S(omega_n) d omega_n), S the JONSWAP-TMA spectrum (``jonswap_tma``),
    omega_n = omega(k_n) and d omega_n = c_g(k_n) dk (the interval of frequencies that mode n
    represents). The amplitudes are then rescaled so that 4 sqrt(sum a_n^2 / 2) = Hs exactly,
    with Hs = 2 epsilon / k_p, k_p = 2 pi / Lp, so the field has exactly the requested Hs and
    steepness. The matching linear surface potential of waves travelling towards +x is
    Phi^s = sum_n (g a_n / omega_n) sin(k_n x + theta_n), i.e. Phi^s_hat = -i g / omega eta_hat
    for ``torch.fft.rfft`` (linear kinematic condition eta_t = W, dynamic Phi^s_t = -g eta).

    The phases theta_n are uniform in [0, 2 pi), drawn in float64 on the CPU by a
    ``torch.Generator`` seeded with the sample's seed, so a sample depends only on its own
    (Lp, epsilon, seed) and grid: not on the batch it is in, the dtype or the device.

    Args:
        peak_wavelength: Lp [m], a scalar or a sequence (one per sample).
        steepness: epsilon = k_p Hs / 2, a scalar or a sequence.
        nx: Number of grid points.
        dx: Grid spacing [m]; the periodic domain is nx dx long.
        depth: Water depth [m], ``math.inf`` for deep water.
        seed: Non-negative int seed of the phases, a scalar or a sequence.
        gamma: JONSWAP peak enhancement factor.
        sigma_a: JONSWAP peak width below omega_p.
        sigma_b: JONSWAP peak width above omega_p.
        dtype: Real dtype of the result.
        device: Device of the result.

    Returns:
        ``(eta [m], phis [m^2/s])``, each ``(nx,)`` if all three of ``peak_wavelength``,
        ``steepness``, ``seed`` are scalars, else ``(batch, nx)`` (scalars are broadcast over
        the sequences, which must share one length).

    Raises:
        PhysicsInputError: On sequences of different lengths, non-positive wavelengths or
            steepness, negative or non-integer seeds, or a peak the grid cannot resolve.
    """
    batched = any(
        isinstance(v, torch.Tensor) and v.ndim == 1 or (isinstance(v, Sequence) and not isinstance(v, str))
        for v in (peak_wavelength, steepness, seed)
    )
    columns = {
        name: _as_batch(name, v)
        for name, v in (("peak_wavelength", peak_wavelength), ("steepness", steepness), ("seed", seed))
    }
    lengths = {len(v) for v in columns.values() if len(v) != 1}
    if len(lengths) > 1:
        sizes = ", ".join(f"{name} {len(v)}" for name, v in columns.items())
        raise PhysicsInputError(f"linear_sea_state: sequences must have equal lengths, got {sizes}")
    batch = lengths.pop() if lengths else 1
    columns = {name: v * batch if len(v) == 1 else v for name, v in columns.items()}
    if isinstance(nx, bool) or not isinstance(nx, int) or nx < 4:
        raise PhysicsInputError(f"linear_sea_state: nx must be an int >= 4, got {nx!r}")
    if not isinstance(dx, (int, float)) or not math.isfinite(dx) or dx <= 0:
        raise PhysicsInputError(f"linear_sea_state: dx must be a positive finite float, got {dx!r}")
    for s in columns["seed"]:
        if isinstance(s, bool) or not isinstance(s, numbers.Integral) or s < 0:
            raise PhysicsInputError(f"linear_sea_state: seed must be a non-negative int, got {s!r}")
    domain_length = nx * dx
    for wavelength in columns["peak_wavelength"]:
        if not isinstance(wavelength, numbers.Real) or not 2 * dx < wavelength <= domain_length:
            raise PhysicsInputError(
                f"linear_sea_state: peak_wavelength must lie in (2 dx, nx dx] = ({2 * dx}, {domain_length}] m, got {wavelength!r}"
            )
    for value in columns["steepness"]:
        if not isinstance(value, numbers.Real) or not math.isfinite(value) or value <= 0:
            raise PhysicsInputError(f"linear_sea_state: steepness must be positive, got {value!r}")

    n_modes = (nx + 1) // 2 - 1  # excludes the mean and, for even nx, the Nyquist mode
    k = torch.arange(1, n_modes + 1, dtype=torch.float64) * (2.0 * math.pi / domain_length)
    omega = angular_frequency(k, depth)
    d_omega = group_velocity(k, depth) * (2.0 * math.pi / domain_length)
    wavelength = torch.tensor(columns["peak_wavelength"], dtype=torch.float64)
    hs = 2.0 * torch.tensor(columns["steepness"], dtype=torch.float64) / peak_wavenumber(wavelength)
    omega_p = peak_angular_frequency(wavelength, depth)
    density = jonswap_tma(
        omega, hs=hs[:, None], omega_p=omega_p[:, None], depth=depth, gamma=gamma, sigma_a=sigma_a, sigma_b=sigma_b
    )
    amplitude = torch.sqrt(2.0 * density * d_omega)
    amplitude = amplitude * (hs / (4.0 * torch.sqrt((amplitude**2).sum(-1) / 2.0)))[:, None]
    phases = torch.stack(
        [
            torch.rand(n_modes, generator=torch.Generator().manual_seed(int(s)), dtype=torch.float64) * (2.0 * math.pi)
            for s in columns["seed"]
        ]
    )
    # With norm="forward", rfft coefficient c_n of a cos(k_n x + theta) is (a / 2) e^{i theta}.
    eta_hat = torch.zeros(batch, nx // 2 + 1, dtype=torch.complex128)
    eta_hat[:, 1 : n_modes + 1] = 0.5 * amplitude * torch.exp(1j * phases)
    phis_hat = torch.zeros_like(eta_hat)
    phis_hat[:, 1 : n_modes + 1] = -1j * GRAVITY / omega * eta_hat[:, 1 : n_modes + 1]
    eta = torch.fft.irfft(eta_hat, n=nx, norm="forward").to(dtype=dtype, device=device)
    phis = torch.fft.irfft(phis_hat, n=nx, norm="forward").to(dtype=dtype, device=device)
    if not batched:
        return eta[0], phis[0]
    return eta, phis
