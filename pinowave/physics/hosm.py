"""High-order spectral method (HOSM) for long-crested nonlinear potential-flow waves.

The vertical velocity at the free surface, W = Phi_z(x, eta), follows from the surface
quantities (eta, Phi^s) through the perturbation series of Dommermuth & Yue (1987) and
West et al. (1987), paper Eqs. (4)-(7). Fields are periodic along x.
"""

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch

from pinowave.physics.constants import GRAVITY, PhysicsInputError
from pinowave.physics.dispersion import angular_frequency
from pinowave.physics.spectral import spectral_derivative, wavenumbers

__all__ = [
    "SimulationDiverged",
    "SimulationReport",
    "SpectralFilter",
    "default_time_step",
    "simulate",
    "vertical_velocity",
    "wave_energy",
    "zakharov_rhs",
]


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


def _interleaved(multipliers: torch.Tensor) -> torch.Tensor:
    """Real Fourier multipliers ``(..., n_k)`` repeated as ``(..., n_k, 2)`` for ``view_as_real``.

    A real multiplier scales the real and imaginary parts alike; applied to the real view of
    a spectrum with this contiguous layout it is one real product, several times faster
    than the complex product that torch makes of complex x real.
    """
    return multipliers.unsqueeze(-1).expand(multipliers.shape + (2,)).contiguous()


def _scale_spectrum(spectrum: torch.Tensor, multipliers: torch.Tensor) -> torch.Tensor:
    """Complex spectrum ``(..., n_k)`` times real interleaved multipliers ``(L, n_k, 2)`` -> ``(..., L, n_k)``."""
    return torch.view_as_complex(torch.view_as_real(spectrum).unsqueeze(-3) * multipliers)


def _vertical_velocity_orders_last_axis(
    eta: torch.Tensor,
    first_derivatives: torch.Tensor,
    factors: torch.Tensor,
    n: int,
    order: int,
) -> list[torch.Tensor]:
    """W^(1) ... W^(M) on the last axis (paper Eqs. 6-7).

    Args:
        eta: Elevation on the grid, ``(..., n)``.
        first_derivatives: d^l Phi^(1) / dz^l at z = 0 for l = 1 .. M on the same grid,
            ``(..., M, n)`` (the caller may compute them in one FFT with other fields).
        factors: ``_interleaved(vertical_derivative_factors(...))`` with at least ``order``
            derivatives on the grid's rfft modes, ``(>= order + 1, n // 2 + 1, 2)``.
        n: Number of grid points.
        order: M.

    Returns:
        ``[W^(1), ..., W^(M)]``, each ``(..., n)``.
    """
    # eta^l / l! for l = 1 .. M-1 (index 0 unused: the l = 0 factor is 1).
    eta_powers: list[torch.Tensor | None] = [None, eta]
    for power in range(2, order):
        eta_powers.append(eta_powers[-1] * (eta / power))
    w_orders: list[torch.Tensor | None] = [None] * (order + 1)
    # sums[m] = sum_l eta^l / l! d^l Phi^(m-l) / dz^l, so that Phi^(m)(x, 0) = -sums[m]; the
    # sign is applied once, in Fourier space.
    sums: list[torch.Tensor | None] = [None] * (order + 1)
    derivatives = first_derivatives
    for source in range(1, order + 1):
        # derivatives[..., l - 1, :] = d^l Phi^(source) / dz^l at z = 0, l = 1 .. M - source + 1:
        # l <= M - source builds the higher potentials, l = M - source + 1 ends W^(M).
        n_derivatives = order - source + 1
        for power in range(n_derivatives):
            # W^(m) += eta^l / l! * d^(l+1) Phi^(m-l) / dz^(l+1), m = source + l   (Eq. 7)
            target, derivative = source + power, derivatives[..., power, :]
            if w_orders[target] is None:
                w_orders[target] = derivative if power == 0 else eta_powers[power] * derivative
            elif power == 0:
                w_orders[target] = w_orders[target] + derivative
            else:
                w_orders[target] = torch.addcmul(w_orders[target], eta_powers[power], derivative)
        for power in range(1, n_derivatives):
            # Phi^(m) -= eta^l / l! * d^l Phi^(m-l) / dz^l, m = source + l   (Eq. 6)
            target, derivative = source + power, derivatives[..., power - 1, :]
            if sums[target] is None:
                sums[target] = eta_powers[power] * derivative
            else:
                sums[target] = torch.addcmul(sums[target], eta_powers[power], derivative)
        if source < order:
            next_hat = torch.fft.rfft(sums[source + 1], dim=-1, norm="forward")
            derivatives = torch.fft.irfft(
                _scale_spectrum(next_hat, -factors[1:n_derivatives]), n=n, dim=-1, norm="forward"
            )
    return w_orders[1:]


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
    factors = _interleaved(vertical_derivative_factors(k, depth, order))
    phis_hat = torch.fft.rfft(phis_last, dim=-1, norm="forward")
    first_derivatives = torch.fft.irfft(_scale_spectrum(phis_hat, factors[1:]), n=n, dim=-1, norm="forward")
    orders = _vertical_velocity_orders_last_axis(eta_last, first_derivatives, factors, n, order)
    orders = [w.movedim(-1, dim) for w in orders]
    if return_orders:
        return orders
    total = orders[0]
    for w in orders[1:]:
        total = total + w
    return total


# --------------------------------------------------------------------------------------------
# Time integration of the Zakharov equations (paper Eqs. 1-2)
# --------------------------------------------------------------------------------------------

TRUNCATIONS = ("consistent", "full")
RAMP_EXPONENT = 4
"""Exponent n of the Dommermuth (2000) ramp 1 - exp(-(t / T_a)^n)."""

DIVERGENCE_ENERGY_GROWTH = 10.0
"""A sample whose quadratic wave energy grows by this factor is declared diverged."""

DEFAULT_STEPS_PER_SHORTEST_PERIOD = 20
"""Default time step: this many RK4 steps per period of the shortest resolved wave."""

DIVERGENCE_CHECK_INTERVAL = 8
"""Steps between two divergence checks (each check synchronises a GPU with the host)."""


class SimulationDiverged(ValueError):
    """A HOSM run produced non-finite values or unbounded energy growth.

    Attributes:
        sample_indices: Indices of the diverged samples in the flattened leading (batch)
            dimensions of the initial condition (``[0]`` for a single unbatched sample).
        time: Simulated time [s] at which the divergence was detected.
    """

    def __init__(self, sample_indices: list[int], time: float):
        self.sample_indices = list(sample_indices)
        self.time = float(time)
        super().__init__(
            f"HOSM simulation diverged at t = {self.time:.3f} s for batch index(es) {self.sample_indices} "
            f"(non-finite values or wave energy grown {DIVERGENCE_ENERGY_GROWTH:g}x); drop or soften these samples"
        )


@dataclass(frozen=True)
class SpectralFilter:
    """Smooth high-order exponential filter, sigma(k) = exp(-strength (k / cutoff)^order).

    Hou & Li (2007, J. Comput. Phys. 226, 379-397) use strength 36 and order 36 with the
    cutoff at the grid's largest wavenumber: sigma = 1 - 2e-15 at k = 0.4 k_c, 0.99 at
    0.8 k_c, 0.44 at 0.9 k_c and e^-36 (machine zero in float64) at k_c. ``simulate``
    multiplies every Fourier mode of eta and Phi^s by sigma(k) after each time step, so over
    n steps a mode is damped by sigma^n: the filter leaves the energetic waves alone and
    removes only the shortest waves, where the HOSM series for W diverges first.

    Attributes:
        cutoff: k_c [rad/m], > 0.
        strength: alpha > 0 (36: sigma(k_c) = 2.3e-16).
        order: p >= 2, the sharpness of the roll-off.
    """

    cutoff: float
    strength: float = 36.0
    order: float = 36.0

    def factors(self, k: torch.Tensor) -> torch.Tensor:
        """sigma(k) for wavenumbers ``k`` [rad/m], same shape, dtype and device."""
        return torch.exp(-self.strength * (k / self.cutoff).pow(self.order))


class SimulationReport(NamedTuple):
    """What ``simulate(..., report=True)`` returns: fields and per-sample diagnostics.

    Attributes:
        eta: Elevation [m], ``(..., nx, nt)``; NaN for the outputs of a diverged sample
            from the first output after its divergence on.
        phis: Surface potential [m^2/s], same shape.
        diverged: bool ``(...)``: the sample became non-finite or its energy grew
            ``DIVERGENCE_ENERGY_GROWTH``-fold; it was frozen (set to rest) from then on, so
            the other samples of the batch ran exactly as if it had not diverged.
        divergence_time: float64 ``(...)``: simulated time [s] at which it was detected,
            NaN for the samples that did not diverge.
        energy_removed: float64 ``(...)``: quadratic (linear-theory) energy the spectral
            filter removed over the run, relative to the quadratic energy when the filter
            started acting on the sample (at the start, unless ``filter_start``; 0 without a
            filter).
    """

    eta: torch.Tensor
    phis: torch.Tensor
    diverged: torch.Tensor
    divergence_time: torch.Tensor
    energy_removed: torch.Tensor


FAST_ODD_FACTORS = 225
"""The odd part of a fast FFT length divides this, 3^2 5^2: longer runs of odd radices are
slow. On this project's CPU (MKL, float32 and float64) lengths 1000, 1250, 1350, 1458,
1500, 1944 and 2000 cost 1.3-1.9x per point what 1024-1296 and 1440 do, and the forecast's
M = 4 propagation on the quickstart grid (512 / 1280 points instead of 500 / 1250) takes a
median 0.92x the time on 1 thread and 0.64x on 2 (docs/forecast.md, "Latency")."""


def fft_friendly_size(minimum: int) -> int:
    """Smallest even n >= minimum whose odd part divides ``FAST_ODD_FACTORS`` (n = 2^a 3^b 5^c
    with b, c <= 2): a length the FFT libraries transform fast."""
    n = minimum + minimum % 2
    while True:
        rest = n
        while rest % 2 == 0:
            rest //= 2
        if FAST_ODD_FACTORS % rest == 0:
            return n
        n += 2


class _ZakharovSpectralOperator:
    """Precomputed Fourier operators of the Zakharov equations on one grid.

    The state holds the rfft coefficients (``norm="forward"``) of eta and Phi^s on the kept
    modes j = 0 .. n_modes - 1 as a real tensor ``(..., 2, n_modes, 2)`` (field, mode, real
    and imaginary part: ``torch.view_as_real`` of the complex coefficients), so that the
    time stepping is all real arithmetic. Without ``max_wavenumber`` the kept modes are all
    those below Nyquist (the Nyquist mode of even grids has no well-defined derivative);
    with it, only k <= max_wavenumber (a sharp low-pass filter).
    Nonlinear products are evaluated on a grid of ``n_pad >= (P + 1) n_modes`` points
    (``(P + 1) nx / 2`` without filter), P the largest number of factors in a product
    (Orszag's 3/2 rule generalised), so every kept mode is free of aliasing.
    """

    def __init__(
        self,
        nx: int,
        dx: float,
        depth: float,
        order: int,
        truncation: str,
        dtype: torch.dtype,
        device: torch.device,
        max_wavenumber: float | None = None,
    ):
        self.nx, self.order, self.truncation = nx, order, truncation
        length = nx * dx
        resolved_modes = (nx + 1) // 2
        if max_wavenumber is None:
            self.n_modes = resolved_modes
        else:
            self.n_modes = min(resolved_modes, math.floor(max_wavenumber * length / (2.0 * math.pi) + 1e-9) + 1)
        # Consistent truncation: products of at most P = M factors (e.g. eta^(M-1) d^M Phi^(1)
        # in W^(M), eta_x^2 W^(M-2), W^(i) W^(j) with i + j <= M); full products go up to
        # eta_x^2 W^(M) W^(M): P = 2M + 2.
        # A product of P fields with modes j < n_modes has modes up to P (n_modes - 1); on
        # n_pad >= (P + 1) n_modes points its aliases fold back above every kept mode.
        factors_in_products = order if truncation == "consistent" else 2 * order + 2
        self.n_pad = fft_friendly_size(max(2 * self.n_modes, (factors_in_products + 1) * self.n_modes))
        k_pad = wavenumbers(self.n_pad, length / self.n_pad, dtype=dtype, device=device)
        factors = vertical_derivative_factors(k_pad, depth, order)
        self.vertical_factors = _interleaved(factors)
        self.k = k_pad[: self.n_modes]
        self.omega = torch.sqrt(GRAVITY * factors[1, : self.n_modes])
        self.ik = (1j * self.k).to(torch.complex64 if dtype == torch.float32 else torch.complex128)
        # d^l / dz^l of Phi^(1) for l = 1 .. M on the kept modes (the first inverse FFT).
        self.first_vertical_factors = self.vertical_factors[1:, : self.n_modes].contiguous()
        # Linear part eta_t = (omega^2 / g) phi for linear_rhs.
        self.linear_factor = _interleaved(self.omega.square() / GRAVITY)
        # Output scaling of (N_eta, 2 N_phi) -> (N_eta, N_phi), per field row.
        self.half_for_phi = torch.tensor([1.0, 0.5], dtype=dtype, device=device).reshape(2, 1, 1)
        weights = torch.full_like(self.k, 2.0)  # each kept mode j > 0 stands for j and -j
        weights[0] = 1.0
        self.energy_weights = 0.5 * weights
        self.is_linear = order == 1 and truncation == "consistent"
        self._spectra_buffers: dict[tuple, torch.Tensor] = {}

    def to_state(self, eta: torch.Tensor, phis: torch.Tensor) -> torch.Tensor:
        """Physical ``(..., nx)`` fields -> state ``(..., 2, n_modes, 2)``."""
        spectrum = torch.fft.rfft(torch.stack((eta, phis), dim=-2), dim=-1, norm="forward")[..., : self.n_modes]
        return torch.view_as_real(spectrum).contiguous()

    def to_fields(self, state: torch.Tensor, n: int | None = None) -> torch.Tensor:
        """State ``(..., 2, n_modes, 2)`` -> physical ``(..., 2, n)`` on ``n`` points (default nx)."""
        return torch.fft.irfft(torch.view_as_complex(state), n=n or self.nx, dim=-1, norm="forward")

    def quadratic_energy(self, state: torch.Tensor) -> torch.Tensor:
        """Linear-theory energy / rho per unit area, sum_j w_j (g |eta_j|^2 + k tanh(kd) |phi_j|^2) / 2."""
        power = state.square().sum(-1)  # |coefficient|^2, (..., 2, n_modes)
        density = GRAVITY * power[..., 0, :] + self.omega.square() / GRAVITY * power[..., 1, :]
        return (self.energy_weights * density).sum(-1)

    def propagator(self, tau: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Exact linear evolution over tau: (cos, eta<-phi, phi<-eta) coefficients per mode.

        eta_j(tau) = cos(w tau) eta_j + (w / g) sin(w tau) phi_j,
        phi_j(tau) = cos(w tau) phi_j - (g / w) sin(w tau) eta_j,
        which solve eta_t = k tanh(kd) phi, phi_t = -g eta; the mean mode (w = 0) keeps eta
        and gains -g tau eta in phi. Each coefficient is real, interleaved ``(n_modes, 2)``.
        """
        phase = self.omega * tau
        cosine = torch.cos(phase)
        sine = torch.sin(phase)
        safe_omega = torch.where(self.omega > 0, self.omega, torch.ones_like(self.omega))
        eta_from_phi = torch.where(self.omega > 0, safe_omega / GRAVITY * sine, torch.zeros_like(sine))
        phi_from_eta = torch.where(self.omega > 0, -GRAVITY / safe_omega * sine, torch.full_like(sine, -GRAVITY * tau))
        return _interleaved(cosine), _interleaved(eta_from_phi), _interleaved(phi_from_eta)

    @staticmethod
    def propagate(state: torch.Tensor, coefficients: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> torch.Tensor:
        """Apply ``propagator`` coefficients to a state ``(..., 2, n_modes, 2)`` (a new tensor)."""
        cosine, eta_from_phi, phi_from_eta = coefficients
        result = state * cosine
        result[..., 0, :, :].addcmul_(state[..., 1, :, :], eta_from_phi)
        result[..., 1, :, :].addcmul_(state[..., 0, :, :], phi_from_eta)
        return result

    def linear_rhs(self, state: torch.Tensor) -> torch.Tensor:
        """Linear part (eta_t, phi_t) = (k tanh(kd) phi, -g eta) in Fourier space."""
        return torch.stack((self.linear_factor * state[..., 1, :, :], -GRAVITY * state[..., 0, :, :]), dim=-3)

    def nonlinear_rhs(self, state: torch.Tensor, ramp: float = 1.0) -> torch.Tensor:
        """Nonlinear part of (eta_t, Phi^s_t) of Eqs. (1)-(2), in Fourier space ``(..., 2, n_modes, 2)``.

        eta_t = W^(1) + N_eta, Phi^s_t = -g eta + N_phi with, for the consistent truncation
        (West et al. 1987), W_{<=p} = W^(1) + ... + W^(p) and [W^2]_{<=p} = sum_{i+j<=p} W^(i) W^(j):
            N_eta = -eta_x Phi^s_x + (W_{<=M} - W^(1)) + eta_x^2 W_{<=M-2}
            N_phi = -1/2 (Phi^s_x)^2 + 1/2 [W^2]_{<=M} + 1/2 eta_x^2 [W^2]_{<=M-2}
        (the quadratic terms -eta_x Phi^s_x and -1/2 (Phi^s_x)^2 are of order 2 and enter for
        M >= 2), and for ``"full"`` products with W = W_{<=M}:
            N_eta = -eta_x Phi^s_x + (W - W^(1)) + eta_x^2 W
            N_phi = -1/2 (Phi^s_x)^2 + 1/2 W^2 (1 + eta_x^2).
        Both are multiplied by ``ramp``. Not differentiable (writes into buffers).
        """
        order, n_pad, n_modes = self.order, self.n_pad, self.n_modes
        if self.is_linear or ramp == 0.0:
            return torch.zeros_like(state)
        # One inverse FFT for eta, eta_x, Phi^s_x and d^l Phi^(1) / dz^l, l = 1 .. M, from a
        # buffer whose modes above n_modes stay zero (the padding) from one call to the next.
        spectra = self._padded_spectra(state.shape[:-3], state.dtype)
        spectra_real = torch.view_as_real(spectra)
        spectra_real[..., 0, :n_modes, :].copy_(state[..., 0, :, :])
        torch.mul(torch.view_as_complex(state), self.ik, out=spectra[..., 1:3, :n_modes])
        torch.mul(state[..., 1:2, :, :], self.first_vertical_factors, out=spectra_real[..., 3:, :n_modes, :])
        fields = torch.fft.irfft(spectra, n=n_pad, dim=-1, norm="forward")
        eta, eta_x, phi_x = fields[..., 0, :], fields[..., 1, :], fields[..., 2, :]
        w = _vertical_velocity_orders_last_axis(eta, fields[..., 3:, :], self.vertical_factors, n_pad, order)
        slope_squared = eta_x * eta_x
        products = fields.new_empty(fields.shape[:-2] + (2, n_pad))
        n_eta, twice_n_phi = products[..., 0, :], products[..., 1, :]
        if self.truncation == "full":
            w_total = w[0]
            for term in w[1:]:
                w_total = w_total + term
            torch.addcmul(w_total - w[0], w_total, slope_squared, out=n_eta)
            n_eta.addcmul_(eta_x, phi_x, value=-1.0)
            w_squared = w_total * w_total
            torch.addcmul(w_squared, w_squared, slope_squared, out=twice_n_phi)
            twice_n_phi.addcmul_(phi_x, phi_x, value=-1.0)
        else:
            # prefix[p] = W_{<=p}; [W^2]_{<=p} = sum_{i=1}^{p-1} W^(i) W_{<=p-i}.
            prefix = [None, w[0]]
            for term in w[1:]:
                prefix.append(prefix[-1] + term)

            def w_squared_up_to(p: int) -> torch.Tensor:
                total = w[0] * prefix[p - 1]
                for i in range(2, p):
                    total = torch.addcmul(total, w[i - 1], prefix[p - i])
                return total

            nonlinear_w = w[1]
            for term in w[2:]:
                nonlinear_w = nonlinear_w + term
            torch.addcmul(nonlinear_w, eta_x, phi_x, value=-1.0, out=n_eta)
            if order >= 3:
                n_eta.addcmul_(slope_squared, prefix[order - 2])
            torch.addcmul(w_squared_up_to(order), phi_x, phi_x, value=-1.0, out=twice_n_phi)
            if order >= 4:
                twice_n_phi.addcmul_(slope_squared, w_squared_up_to(order - 2))
        nonlinear = torch.view_as_real(torch.fft.rfft(products, dim=-1, norm="forward"))[..., :n_modes, :]
        return nonlinear * (ramp * self.half_for_phi)

    def _padded_spectra(self, batch_shape: torch.Size, dtype: torch.dtype) -> torch.Tensor:
        """Complex zero buffer ``(*batch_shape, 3 + M, n_pad // 2 + 1)``, one per batch shape, reused."""
        key = tuple(batch_shape)
        if key not in self._spectra_buffers:
            complex_dtype = torch.complex64 if dtype == torch.float32 else torch.complex128
            self._spectra_buffers[key] = torch.zeros(
                batch_shape + (3 + self.order, self.n_pad // 2 + 1), dtype=complex_dtype, device=self.k.device
            )
        return self._spectra_buffers[key]


def _ramp(time: float, ramp_time: float) -> float:
    """Dommermuth (2000) ramp of the nonlinear terms, 1 - exp(-(t / T_a)^n), n = 4."""
    if ramp_time <= 0:
        return 1.0
    return 1.0 - math.exp(-((time / ramp_time) ** RAMP_EXPONENT))


def _lawson_rk4_step(
    operator: _ZakharovSpectralOperator,
    state: torch.Tensor,
    time: float,
    step: float,
    half: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    full: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    ramp_time: float,
) -> torch.Tensor:
    """One integrating-factor ("Lawson") RK4 step: classical RK4 on v = L(-t) U.

    The linear part is exact for any step (no CFL limit from the fast short waves); the
    nonlinear part has the fourth-order error of RK4.
    """
    propagate = operator.propagate
    if operator.is_linear:
        return propagate(state, full)

    def nonlinear(u: torch.Tensor, t: float) -> torch.Tensor:
        return operator.nonlinear_rhs(u, _ramp(t, ramp_time))

    half_time, end_time = time + 0.5 * step, time + step
    state_half = propagate(state, half)
    k1 = nonlinear(state, time)
    k2 = nonlinear(propagate(torch.add(state, k1, alpha=0.5 * step), half), half_time)
    k3 = nonlinear(torch.add(state_half, k2, alpha=0.5 * step), half_time)
    state_full = propagate(state_half, half)
    k4 = nonlinear(torch.add(state_full, propagate(k3, half), alpha=step), end_time)
    increment = torch.add(propagate(k1, full), propagate(k2 + k3, half), alpha=2.0).add_(k4)
    return increment.mul_(step / 6.0).add_(state_full)


def default_time_step(max_wavenumber: float, depth: float) -> float:
    """Default RK4 step [s]: 1/20 of the period of the shortest wave kept (omega_max dt = 0.31).

    The integrating factor removes the stability limit of the linear part; what is left is
    the accuracy of the nonlinear terms, which in the rotating frame of the integrating
    factor oscillate at up to the frequency omega_max of the shortest kept wave. On the paper
    grid (512 points over 2000 m, omega_max = 2.8 rad/s) this gives 0.11 s (0.1 s between
    outputs 0.2 s apart), whose time-stepping error we measured as SSP 2e-4 after 300 s at
    steepness 0.13, against 4.6e-3 at twice the step (docs/physics.md).

    Args:
        max_wavenumber: Largest wavenumber in the simulation [rad/m] (pi / dx without cutoff).
        depth: Water depth [m].

    Returns:
        The step [s].
    """
    shortest_period = 2.0 * math.pi / angular_frequency(max_wavenumber, depth)
    return shortest_period / DEFAULT_STEPS_PER_SHORTEST_PERIOD


def _check_simulation_arguments(
    eta0: torch.Tensor,
    phis0: torch.Tensor,
    dx: float,
    depth: float,
    order: int,
    t_out: object,
    ramp_time: float,
    truncation: str,
    dt: float | None,
    max_wavenumber: float | None,
    spectral_filter: SpectralFilter | None = None,
    start_time: float = 0.0,
    filter_start: torch.Tensor | None = None,
) -> list[float]:
    _check_common("simulate", eta0, phis0, dx, depth, order)
    if filter_start is not None and (
        spectral_filter is None
        or not isinstance(filter_start, torch.Tensor)
        or filter_start.shape != eta0.shape[:-1]
        or not bool(torch.isfinite(filter_start).all())
    ):
        raise PhysicsInputError(
            "simulate: filter_start needs a spectral_filter and must be a finite tensor of the batch shape "
            f"{tuple(eta0.shape[:-1])} [s], got "
            f"{tuple(filter_start.shape) if isinstance(filter_start, torch.Tensor) else type(filter_start).__name__}"
        )
    if (
        isinstance(start_time, bool)
        or not isinstance(start_time, (int, float))
        or not math.isfinite(start_time)
        or start_time < 0
    ):
        raise PhysicsInputError(f"simulate: start_time must be a finite float >= 0 [s], got {start_time!r}")
    if spectral_filter is not None:
        if not isinstance(spectral_filter, SpectralFilter):
            raise PhysicsInputError(
                f"simulate: spectral_filter must be a SpectralFilter or None, got {type(spectral_filter).__name__}"
            )
        for name, minimum in (("cutoff", 0.0), ("strength", 0.0), ("order", 2.0)):
            value = getattr(spectral_filter, name)
            if (
                not isinstance(value, (int, float))
                or not math.isfinite(value)
                or (value <= minimum if minimum == 0.0 else value < minimum)
            ):
                bound = "> 0" if minimum == 0.0 else f">= {minimum:g}"
                raise PhysicsInputError(
                    f"simulate: spectral_filter.{name} must be a finite number {bound}, got {value!r}"
                )
    if eta0.shape[-1] < 4:
        raise PhysicsInputError(f"simulate: need at least 4 grid points along x, got {eta0.shape[-1]}")
    if truncation not in TRUNCATIONS:
        raise PhysicsInputError(f"simulate: truncation must be one of {TRUNCATIONS}, got {truncation!r}")
    if not isinstance(ramp_time, (int, float)) or not math.isfinite(ramp_time) or ramp_time < 0:
        raise PhysicsInputError(f"simulate: ramp_time must be a finite float >= 0, got {ramp_time!r}")
    if dt is not None and (not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0):
        raise PhysicsInputError(f"simulate: dt must be a positive float or None, got {dt!r}")
    if max_wavenumber is not None and (
        not isinstance(max_wavenumber, (int, float)) or not math.isfinite(max_wavenumber) or max_wavenumber <= 0
    ):
        raise PhysicsInputError(
            f"simulate: max_wavenumber must be a positive float [rad/m] or None, got {max_wavenumber!r}"
        )
    if isinstance(t_out, torch.Tensor):
        times = t_out.detach().double().reshape(-1).tolist() if t_out.ndim <= 1 else None
    else:
        try:
            times = [float(t) for t in t_out]  # type: ignore[union-attr]
        except (TypeError, ValueError):
            times = None
    if not times:
        raise PhysicsInputError(f"simulate: t_out must be a non-empty 1-D sequence of times, got {t_out!r}")
    if (
        not all(math.isfinite(t) for t in times)
        or times[0] < start_time
        or any(b <= a for a, b in itertools.pairwise(times))
    ):
        raise PhysicsInputError(
            f"simulate: t_out must be finite, start at t >= start_time = {start_time:g} s and increase strictly, "
            f"got {times[:3]}...{times[-1:]}"
        )
    return times


def simulate(
    eta0: torch.Tensor,
    phis0: torch.Tensor,
    *,
    dx: float,
    depth: float,
    order: int = 4,
    t_out: torch.Tensor | list[float],
    ramp_time: float = 0.0,
    truncation: str = "consistent",
    dt: float | None = None,
    on_step: Callable[[float], None] | None = None,
    max_wavenumber: float | None = None,
    spectral_filter: SpectralFilter | None = None,
    report: bool = False,
    start_time: float = 0.0,
    filter_start: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor] | SimulationReport:
    """Evolve (eta, Phi^s) by the HOSM Zakharov equations (paper Eqs. 1-2), periodic in x.

    The linear part is integrated exactly per Fourier mode (integrating factor, rotation at
    omega(k) = sqrt(g k tanh(kd))) and the nonlinear part with classical RK4 at a fixed step
    (integrating-factor "Lawson" RK4), fourth order in the step. The step is ``dt`` (default
    ``default_time_step``) shortened so that it divides every interval between outputs. W
    follows from the series of order M (``vertical_velocity``), nonlinear products are
    dealiased by zero-padding (see ``nonlinear_rhs`` of the operator) and truncated
    consistently (West et al. 1987, as HOS-ocean) or as full products. With ``ramp_time`` T_a
    > 0 the nonlinear terms are multiplied by 1 - exp(-(t / T_a)^4) (Dommermuth 2000), so a
    linear initial condition adjusts smoothly to the nonlinear dynamics.

    Args:
        eta0: Initial elevation [m], ``(..., nx)``, float32 or float64, CPU or CUDA.
        phis0: Initial surface potential [m^2/s], same shape, dtype and device.
        dx: Grid spacing [m]; the domain is nx dx long.
        depth: Water depth [m], ``math.inf`` for deep water.
        order: HOSM order M (1 = linear theory with the consistent truncation).
        t_out: Output times [s], strictly increasing, from ``start_time`` on; a time ``start_time``
            returns the initial state.
        ramp_time: T_a [s] of the nonlinear ramp, 0 for none.
        truncation: ``"consistent"`` (default) or ``"full"``.
        dt: Largest time step [s] (default ``default_time_step`` of the largest kept
            wavenumber: 0.11 s on the paper grid).
        on_step: Called with the simulated time [s] after each time step (progress).
        max_wavenumber: Keep only the modes k <= max_wavenumber [rad/m] (default: all modes
            below Nyquist). The others are removed from the initial condition and are never
            excited, and the products are computed on a grid sized for the kept modes only.
            HOSM practice for steep broadband seas, whose short waves riding on the long
            ones make the series for W diverge: on the paper grid at steepness 0.13, 7 of 8
            samples with Lp = 200 m diverge with all modes and none with 8 k_p
            (docs/physics.md).
        spectral_filter: A :class:`SpectralFilter` applied to every mode after each time
            step (None: no filter). The generator uses it only to stabilise a sample that
            diverges without it (docs/physics.md, "Steep seas").
        report: Return a :class:`SimulationReport` instead of raising on divergence: a
            diverged sample is frozen and flagged, the others go on unchanged.
        start_time: Simulated time [s] of ``eta0`` and ``phis0``, so that a run can go on
            from a state of an earlier one: the ramp is evaluated at the absolute time and
            ``t_out`` starts at ``start_time`` or later.
        filter_start: Simulated time [s] from which ``spectral_filter`` acts, per sample
            (float64, the batch shape of ``eta0``): the steps that start before it are
            unfiltered, so a sample is its unfiltered run up to then. Default: from
            ``start_time`` on, for every sample.

    Returns:
        ``(eta, phis)``, each ``(..., nx, len(t_out))``, dtype and device of ``eta0``, or a
        :class:`SimulationReport` with ``report=True``. The Nyquist mode of even grids is
        not resolved and is absent from the outputs.

    Raises:
        PhysicsInputError: On invalid arguments.
        SimulationDiverged: Without ``report``, if a sample becomes non-finite or its energy
            grows ``DIVERGENCE_ENERGY_GROWTH``-fold; ``.sample_indices`` lists the flattened
            batch indices and the message names them and the time.
    """
    times = _check_simulation_arguments(
        eta0, phis0, dx, depth, order, t_out, ramp_time, truncation, dt, max_wavenumber, spectral_filter, start_time,
        filter_start,
    )
    nx = eta0.shape[-1]
    batch_shape = eta0.shape[:-1]
    operator = _ZakharovSpectralOperator(nx, dx, depth, order, truncation, eta0.dtype, eta0.device, max_wavenumber)
    state = operator.to_state(eta0.reshape(-1, nx), phis0.reshape(-1, nx))
    initial_energy = operator.quadratic_energy(state)
    max_step = dt if dt is not None else default_time_step(float(operator.k[-1]), depth)
    propagators: dict[float, tuple] = {}
    # (batch, 2, nx, nt), filled column by column: no second copy of the outputs.
    fields = eta0.new_empty((state.shape[0], 2, nx, len(times)))
    n_samples = state.shape[0]
    diverged = torch.zeros(n_samples, dtype=torch.bool, device=state.device)
    divergence_time = torch.full((n_samples,), math.nan, dtype=torch.float64)
    energy_removed = torch.zeros(n_samples, dtype=state.dtype, device=state.device)
    if spectral_filter is not None:
        sigma = spectral_filter.factors(operator.k)
        filter_factors = _interleaved(sigma)
        # energy of mode j scales with sigma_j^2: this fraction of it goes per step
        removed_fraction = 1.0 - sigma.square()

    def filter_mask(filtered_on_host: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        # the mask on the device, and the factor of each row: sigma where filtered, 1 (which
        # leaves a row bit for bit) elsewhere; rebuilt only when the mask changes, so that a
        # step on a GPU never waits to read the mask
        filtered = filtered_on_host.to(state.device)
        if spectral_filter is None:
            return filtered, None
        return filtered, torch.where(filtered.view((-1,) + (1,) * (state.dim() - 1)), filter_factors, 1.0)

    # per sample: when its filter starts (None: at once), and its energy then (energy_removed)
    filter_times = None if filter_start is None else filter_start.reshape(-1).to("cpu", torch.float64)
    filtered_on_host = torch.full((n_samples,), filter_start is None, dtype=torch.bool)
    filtered, row_factors = filter_mask(filtered_on_host)
    filtered_from_energy = initial_energy.clone()
    time = float(start_time)
    steps_taken = 0
    for output_index, target in enumerate(times):
        interval = target - time
        n_steps = math.ceil(interval / max_step - 1e-9) if interval > 0 else 0
        if n_steps:
            step = interval / n_steps
            if step not in propagators:
                propagators[step] = (operator.propagator(0.5 * step), operator.propagator(step))
            half, full = propagators[step]
            start = time
            for index in range(n_steps):
                step_start = start + index * step
                if filter_times is not None and not bool(filtered_on_host.all()):
                    # 1e-9 s: a start on an output time is reached by sums of steps, not exactly
                    newly_on_host = (filter_times <= step_start + 1e-9) & ~filtered_on_host
                    if bool(newly_on_host.any()):
                        newly = newly_on_host.to(state.device)
                        filtered_from_energy[newly] = operator.quadratic_energy(state)[newly]
                        filtered_on_host |= newly_on_host
                        filtered, row_factors = filter_mask(filtered_on_host)
                state = _lawson_rk4_step(operator, state, step_start, step, half, full, ramp_time)
                if spectral_filter is not None and bool(filtered_on_host.any()):
                    power = state.square().sum(-1)  # (batch, 2, n_modes)
                    density = GRAVITY * power[:, 0] + operator.omega.square() / GRAVITY * power[:, 1]
                    removed = (operator.energy_weights * removed_fraction * density).sum(-1)
                    energy_removed += torch.where(filtered, removed, 0.0)
                    state.mul_(row_factors)
                time = start + (index + 1) * step if index + 1 < n_steps else target
                steps_taken += 1
                if steps_taken % DIVERGENCE_CHECK_INTERVAL == 0 or index + 1 == n_steps:
                    newly = _newly_diverged(operator, state, initial_energy) & ~diverged
                    if bool(newly.any()):
                        if not report:
                            raise SimulationDiverged(torch.nonzero(newly).flatten().tolist(), time)
                        # Freeze: a state at rest stays at rest (zero nonlinear terms), and
                        # every batched operation acts row by row, so the other samples are
                        # bit for bit what they would be without this one diverging.
                        state[newly] = 0.0
                        diverged |= newly
                        divergence_time[newly.cpu()] = time
                if on_step is not None:
                    on_step(time)
        fields[..., output_index] = operator.to_fields(state)
        if report and bool(diverged.any()):
            fields[diverged, ..., output_index] = math.nan
    eta = fields[:, 0].reshape(batch_shape + (nx, len(times)))
    phis = fields[:, 1].reshape(batch_shape + (nx, len(times)))
    if not report:
        return eta, phis
    return SimulationReport(
        eta,
        phis,
        diverged.cpu().reshape(batch_shape),
        divergence_time.reshape(batch_shape),
        (energy_removed / filtered_from_energy).to(torch.float64).cpu().reshape(batch_shape),
    )


def _newly_diverged(
    operator: _ZakharovSpectralOperator, state: torch.Tensor, initial_energy: torch.Tensor
) -> torch.Tensor:
    """bool ``(batch,)``: non-finite state or quadratic energy grown ``DIVERGENCE_ENERGY_GROWTH``-fold."""
    energy = operator.quadratic_energy(state)
    return ~torch.isfinite(energy) | (energy > DIVERGENCE_ENERGY_GROWTH * initial_energy)


def zakharov_rhs(
    eta: torch.Tensor,
    phis: torch.Tensor,
    *,
    dx: float,
    depth: float,
    order: int = 4,
    truncation: str = "consistent",
    ramp: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Time derivatives (eta_t, Phi^s_t) of the Zakharov equations (paper Eqs. 1-2).

    The same operator that ``simulate`` integrates: eta_t = W^(1) + N_eta and
    Phi^s_t = -g eta + N_phi with the nonlinear terms dealiased and truncated as documented in
    ``simulate``, here evaluated once and returned in physical space.

    Args:
        eta: Elevation [m], ``(..., nx)``, periodic along the last axis.
        phis: Surface potential [m^2/s], same shape, dtype and device.
        dx: Grid spacing [m].
        depth: Water depth [m], ``math.inf`` for deep water.
        order: HOSM order M.
        truncation: ``"consistent"`` or ``"full"``.
        ramp: Factor on the nonlinear terms (the ramp value; 1 for the full equations).

    Returns:
        ``(eta_t [m/s], phis_t [m^2/s^2])``, each shaped like ``eta``, without the Nyquist
        mode of even grids. Not differentiable (use ``vertical_velocity`` under autograd).

    Raises:
        PhysicsInputError: On invalid arguments.
    """
    _check_common("zakharov_rhs", eta, phis, dx, depth, order)
    if truncation not in TRUNCATIONS:
        raise PhysicsInputError(f"zakharov_rhs: truncation must be one of {TRUNCATIONS}, got {truncation!r}")
    nx = eta.shape[-1]
    operator = _ZakharovSpectralOperator(nx, dx, depth, order, truncation, eta.dtype, eta.device)
    state = operator.to_state(eta, phis)
    rhs = operator.linear_rhs(state) + operator.nonlinear_rhs(state, ramp)
    fields = operator.to_fields(rhs)
    return fields[..., 0, :], fields[..., 1, :]


def wave_energy(
    eta: torch.Tensor,
    phis: torch.Tensor,
    *,
    dx: float,
    depth: float,
    order: int = 4,
    dim: int = -1,
    dealias: bool = False,
) -> torch.Tensor:
    """Wave energy per unit horizontal area divided by the water density, E / rho [m^3/s^2].

    E / rho = 1/2 <Phi^s G(eta) Phi^s> + 1/2 g <eta^2>, <.> the mean over the periodic domain.
    The kinetic part is Green's identity, 1/2 int |grad Phi|^2 dV = 1/2 oint Phi dPhi/dn dS,
    where only the free surface contributes (no flux through the bottom, periodic sides) and
    dPhi/dn dS = (Phi_z - eta_x Phi_x)|_{z=eta} dx. With Phi_x|_eta = Phi^s_x - eta_x W this is
    the Dirichlet-Neumann operator G(eta) Phi^s = W (1 + eta_x^2) - eta_x Phi^s_x, which is
    also eta_t by the kinematic condition (Eq. 1); W comes from the HOSM series of order M.

    Args:
        eta: Elevation [m], ``(..., nx, ...)``, periodic along ``dim``.
        phis: Surface potential [m^2/s], same shape, dtype and device.
        dx: Grid spacing [m].
        depth: Water depth [m], ``math.inf`` for deep water.
        order: Order M of the series for W.
        dim: The x axis (``-2`` for ``(..., nx, nt)`` fields gives one energy per time).
        dealias: Evaluate the products on a zero-padded grid of n_pad >= (M + 4) nx / 2
            points (the integrand has up to M + 3 factors), so E is exact for the series
            of order M. Without it the products alias on the given grid, which is harmless
            for fields whose spectrum fills a small part of the grid but falsifies E by up
            to 1e-2 for steep seas resolved up to the grid's Nyquist wavenumber.

    Returns:
        E / rho with axis ``dim`` removed.
    """
    if dealias:
        nx = eta.shape[dim]
        n_pad = fft_friendly_size((order + 4) * ((nx + 1) // 2))
        eta = _zero_pad(eta.movedim(dim, -1), n_pad)
        phis = _zero_pad(phis.movedim(dim, -1), n_pad)
        dx, dim = dx * nx / n_pad, -1
    w = vertical_velocity(eta, phis, dx=dx, depth=depth, order=order, dim=dim)
    eta_x = spectral_derivative(eta, dx, dim=dim)
    phis_x = spectral_derivative(phis, dx, dim=dim)
    normal_velocity = w * (1.0 + eta_x.square()) - eta_x * phis_x
    kinetic = 0.5 * (phis * normal_velocity).mean(dim)
    potential = 0.5 * GRAVITY * eta.square().mean(dim)
    return kinetic + potential


def _zero_pad(field: torch.Tensor, n_pad: int) -> torch.Tensor:
    """Spectral interpolation of a periodic field ``(..., n)`` onto ``n_pad >= n`` points
    (the Nyquist mode of an even n is dropped, as in ``simulate``)."""
    n = field.shape[-1]
    spectrum = torch.fft.rfft(field, dim=-1, norm="forward")[..., : (n + 1) // 2]
    return torch.fft.irfft(spectrum, n=n_pad, dim=-1, norm="forward")
