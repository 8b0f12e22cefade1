"""HOSM: vertical velocity series (paper Eqs. 4-7) and the Zakharov time integration."""

import itertools
import math

import numpy as np
import pytest
import scipy.optimize
import torch

from pinowave.physics.constants import GRAVITY, PhysicsInputError
from pinowave.physics.dispersion import angular_frequency
from pinowave.physics.hosm import (
    SimulationDiverged,
    SpectralFilter,
    simulate,
    vertical_velocity,
    wave_energy,
    zakharov_rhs,
)
from pinowave.physics.spectral import spectral_derivative
from pinowave.physics.spectrum import linear_sea_state

LENGTH = 400.0


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    # The runs here are small (<= 512 points): one thread is faster than two, and much faster
    # when the cores are shared (OpenMP threads then wait on each other).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _grid(n, dtype=torch.float64):
    return torch.arange(n, dtype=dtype) * (LENGTH / n)


# --------------------------------------------------------------------------------------------
# vertical_velocity
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("depth", [15.0, math.inf])
def test_first_order_is_the_linear_dirichlet_to_neumann_operator(depth):
    n = 64
    phis = torch.randn(3, n, dtype=torch.float64)
    eta = torch.randn(3, n, dtype=torch.float64)
    k = 2 * math.pi * torch.fft.rfftfreq(n, LENGTH / n, dtype=torch.float64)
    depth_factor = torch.ones_like(k) if math.isinf(depth) else torch.tanh(k * depth)
    expected = torch.fft.irfft(k * depth_factor * torch.fft.rfft(phis), n=n)
    torch.testing.assert_close(vertical_velocity(eta, phis, dx=LENGTH / n, depth=depth, order=1), expected)


@pytest.mark.parametrize("depth", [10.0, 40.0, math.inf])
def test_second_order_term_of_a_single_mode(depth):
    # eta = a cos(kx), Phi^s = b sin(kx):  Phi^(2)(x, 0) = -(a b k T1 / 2) sin(2kx) and
    # W^(2) = a b k^2 (1/2 - T1 T2) sin(2kx), T1 = tanh(kd), T2 = tanh(2kd).
    n = 32
    x = _grid(n)
    k, a, b = 2 * math.pi * 3 / LENGTH, 0.7, 4.0
    eta, phis = a * torch.cos(k * x), b * torch.sin(k * x)
    t1 = 1.0 if math.isinf(depth) else math.tanh(k * depth)
    t2 = 1.0 if math.isinf(depth) else math.tanh(2 * k * depth)
    w1, w2 = vertical_velocity(eta, phis, dx=LENGTH / n, depth=depth, order=2, return_orders=True)
    torch.testing.assert_close(w1, b * k * t1 * torch.sin(k * x))
    torch.testing.assert_close(w2, a * b * k**2 * (0.5 - t1 * t2) * torch.sin(2 * k * x))


@pytest.mark.parametrize("depth", [20.0, math.inf])
def test_series_converges_to_the_exact_surface_velocity(depth):
    # Phi = b cosh(k(z+d))/cosh(kd) sin(kx) solves Laplace and the bottom condition exactly;
    # on the surface z = eta(x) it gives Phi^s, and W = Phi_z(x, eta) is known in closed form.
    n = 128
    x = _grid(n)
    k, b = 2 * math.pi * 4 / LENGTH, 3.0
    eta = 0.05 / k * (torch.cos(k * x) + 0.5 * torch.sin(2 * k * x + 1.0))  # k * max|eta| ~ 0.07
    if math.isinf(depth):
        phis = b * torch.exp(k * eta) * torch.sin(k * x)
        exact = k * b * torch.exp(k * eta) * torch.sin(k * x)
    else:
        phis = b * torch.cosh(k * (eta + depth)) / math.cosh(k * depth) * torch.sin(k * x)
        exact = k * b * torch.sinh(k * (eta + depth)) / math.cosh(k * depth) * torch.sin(k * x)
    errors = []
    for order in range(1, 7):
        w = vertical_velocity(eta, phis, dx=LENGTH / n, depth=depth, order=order)
        errors.append(((w - exact).norm() / exact.norm()).item())
    # Each order gains at least a factor ~ 1/(k eta) / 2 ~ 5 until rounding.
    for lower, higher in itertools.pairwise(errors):
        assert higher < lower / 5 or higher < 1e-12
    assert errors[0] > 1e-2 and errors[-1] < 1e-6


def test_deep_water_limit_of_finite_depth():
    n = 64
    eta, phis = 0.3 * torch.randn(2, n, dtype=torch.float64), torch.randn(2, n, dtype=torch.float64)
    # Longest wave 400 m: k d = 2 pi 1e4 / 400 ~ 160, tanh = 1 to rounding.
    deep = vertical_velocity(eta, phis, dx=LENGTH / n, depth=math.inf)
    torch.testing.assert_close(vertical_velocity(eta, phis, dx=LENGTH / n, depth=1e4), deep, rtol=1e-13, atol=1e-13)
    assert (vertical_velocity(eta, phis, dx=LENGTH / n, depth=5.0) - deep).abs().max().item() > 1e-2


def test_batch_shapes_and_space_time_fields_along_dim():
    nx, nt = 32, 5
    eta = 0.2 * torch.randn(2, 3, nx, nt, dtype=torch.float64)
    phis = torch.randn(2, 3, nx, nt, dtype=torch.float64)
    w = vertical_velocity(eta, phis, dx=LENGTH / nx, depth=50.0, dim=-2)
    assert w.shape == eta.shape
    for i in range(2):
        for j in range(nt):
            single = vertical_velocity(eta[i, 1, :, j], phis[i, 1, :, j], dx=LENGTH / nx, depth=50.0)
            torch.testing.assert_close(w[i, 1, :, j], single, rtol=1e-12, atol=1e-14)


def test_float32_agrees_with_float64():
    n = 64
    eta, phis = 0.3 * torch.randn(n, dtype=torch.float64), 5 * torch.randn(n, dtype=torch.float64)
    w64 = vertical_velocity(eta, phis, dx=LENGTH / n, depth=30.0)
    w32 = vertical_velocity(eta.float(), phis.float(), dx=LENGTH / n, depth=30.0)
    assert w32.dtype == torch.float32
    assert ((w32.double() - w64).norm() / w64.norm()).item() < 1e-5


def test_vertical_velocity_is_differentiable():
    n = 16
    eta = (0.1 * torch.randn(n, dtype=torch.float64)).requires_grad_(True)
    phis = torch.randn(n, dtype=torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda e, p: vertical_velocity(e, p, dx=LENGTH / n, depth=30.0), (eta, phis))


def test_vertical_velocity_rejects_bad_input():
    field = torch.zeros(8, dtype=torch.float64)
    with pytest.raises(PhysicsInputError, match="must match in shape"):
        vertical_velocity(field, torch.zeros(9, dtype=torch.float64), dx=1.0, depth=10.0)
    with pytest.raises(PhysicsInputError, match="order must be an int >= 1"):
        vertical_velocity(field, field, dx=1.0, depth=10.0, order=0)
    with pytest.raises(PhysicsInputError, match="depth must be"):
        vertical_velocity(field, field, dx=1.0, depth=-3.0)
    with pytest.raises(PhysicsInputError, match="dim 1 out of range"):
        vertical_velocity(field, field, dx=1.0, depth=10.0, dim=1)


# --------------------------------------------------------------------------------------------
# Zakharov right-hand side and time integration
# --------------------------------------------------------------------------------------------


def _upsample(field, n_fine):
    """Spectral interpolation of a periodic field onto n_fine points (Nyquist mode dropped)."""
    n = field.shape[-1]
    return torch.fft.irfft(torch.fft.rfft(field, norm="forward")[..., : (n + 1) // 2], n=n_fine, norm="forward")


def _downsample(field, n):
    return torch.fft.irfft(torch.fft.rfft(field, norm="forward")[..., : (n + 1) // 2], n=n, norm="forward")


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("truncation", ["consistent", "full"])
def test_rhs_equals_the_zakharov_equations_evaluated_without_aliasing(order, truncation):
    # Brute force: evaluate Eqs. (1)-(2) term by term on a grid 16 times finer (no aliasing
    # reaches the resolved modes) and project back.
    nx, length, depth = 64, 1000.0, 40.0
    eta, phis = linear_sea_state(150.0, 0.1, nx=nx, dx=length / nx, depth=depth, seed=3)
    n_fine = 16 * nx
    eta_f, phis_f = _upsample(eta, n_fine), _upsample(phis, n_fine)
    w = vertical_velocity(eta_f, phis_f, dx=length / n_fine, depth=depth, order=order, return_orders=True)
    eta_x = spectral_derivative(eta_f, length / n_fine)
    phis_x = spectral_derivative(phis_f, length / n_fine)
    w_total = sum(w)
    if truncation == "full":
        eta_t = -eta_x * phis_x + w_total * (1 + eta_x**2)
        phis_t = -GRAVITY * eta_f - 0.5 * phis_x**2 + 0.5 * w_total**2 * (1 + eta_x**2)
    else:
        # Every retained term is of order <= M in the steepness (West et al. 1987).
        def products(max_order):
            return sum(
                (w[i] * w[j] for i in range(order) for j in range(order) if i + j + 2 <= max_order),
                torch.zeros_like(eta_f),
            )

        quadratic = 1.0 if order >= 2 else 0.0
        w_low = sum(w[: order - 2], torch.zeros_like(eta_f))
        eta_t = -quadratic * eta_x * phis_x + w_total + eta_x**2 * w_low
        phis_t = (
            -GRAVITY * eta_f
            - quadratic * 0.5 * phis_x**2
            + 0.5 * products(order)
            + 0.5 * eta_x**2 * products(order - 2)
        )
    result_eta_t, result_phis_t = zakharov_rhs(
        eta, phis, dx=length / nx, depth=depth, order=order, truncation=truncation
    )
    for result, expected in ((result_eta_t, _downsample(eta_t, nx)), (result_phis_t, _downsample(phis_t, nx))):
        torch.testing.assert_close(result, expected, rtol=0, atol=1e-13 * expected.abs().max().item())


def _single_mode(nx, length, depth, amplitude, mode=3, dtype=torch.float64):
    x = torch.arange(nx, dtype=dtype) * (length / nx)
    k = 2 * math.pi * mode / length
    omega = angular_frequency(k, depth)
    return x, k, omega, amplitude * torch.cos(k * x), GRAVITY * amplitude / omega * torch.sin(k * x)


def _first_harmonic_phase_speed(eta, t, k, length, mode):
    """Phase speed from the phase of one Fourier mode over the recorded times (unwrapped)."""
    phase = torch.angle(torch.fft.rfft(eta, dim=-2)[..., mode, :]).numpy()
    phase = np.unwrap(phase)
    return -float(np.polyfit(np.asarray(t), phase, 1)[0]) / k


@pytest.mark.parametrize("depth", [8.0, 40.0, math.inf])
def test_linear_wave_travels_at_the_linear_phase_speed(depth):
    nx, length = 32, 200.0
    x, k, omega, eta0, phis0 = _single_mode(nx, length, depth, amplitude=0.01)
    period = 2 * math.pi / omega
    t_out = [0.0, 2.5 * period, 10.3 * period]
    eta, _phis = simulate(eta0, phis0, dx=length / nx, depth=depth, order=1, t_out=t_out)
    # Order 1 is linear theory, integrated exactly: a cos(k x - omega t) at any time.
    for index, t in enumerate(t_out):
        torch.testing.assert_close(eta[:, index], 0.01 * torch.cos(k * x - omega * t), rtol=0, atol=1e-14)
    # Order 4 at k a = 1e-4: the nonlinear correction to the speed is (k a)^2 / 2 ~ 5e-9.
    amplitude = 1e-4 / k
    x, k, omega, eta0, phis0 = _single_mode(nx, length, depth, amplitude)
    t_out = torch.linspace(0.0, 10 * period, 41, dtype=torch.float64).tolist()
    eta, _ = simulate(eta0, phis0, dx=length / nx, depth=depth, order=4, t_out=t_out)
    speed = _first_harmonic_phase_speed(eta, t_out, k, length, mode=3)
    assert speed == pytest.approx(omega / k, rel=1e-7)


def _steady_deep_water_wave(wavelength, wave_height, n_modes=24):
    """Rienecker & Fenton (1981) Fourier solution of a steady deep-water wave, by Newton.

    In the frame moving with the crest at speed c the stream function is
    psi = -c z + sum_j B_j exp(jkz) cos(jkX); the surface eta(X) is a streamline (psi = -Q)
    with constant Bernoulli head R. Unknowns: eta at n + 1 points over half a wavelength,
    B_1..B_n, c, Q, R; equations: both surface conditions at each point, zero mean level and
    the crest-to-trough height.

    Returns:
        (k, c, eta_coefficients, B): cosine coefficients of eta (modes 0..n) and the
        potential coefficients, such that in the lab frame at t = 0
        eta = sum_j eta_j cos(jkx) and Phi = sum_j B_j exp(jkz) sin(jkx).
    """
    k = 2 * np.pi / wavelength
    points = np.arange(n_modes + 1) * (wavelength / 2) / n_modes
    j = np.arange(1, n_modes + 1)
    speed0 = np.sqrt(GRAVITY / k)
    guess = np.concatenate(
        [
            wave_height / 2 * np.cos(k * points),
            [wave_height / 2 * speed0],
            np.zeros(n_modes - 1),
            [speed0, 0.0, 0.5 * speed0**2],
        ]
    )

    def residual(unknowns):
        eta = unknowns[: n_modes + 1]
        b = unknowns[n_modes + 1 : 2 * n_modes + 1]
        speed, flux, head = unknowns[2 * n_modes + 1 :]
        growth = np.exp(np.outer(eta, j * k))
        cos, sin = np.cos(np.outer(points, j * k)), np.sin(np.outer(points, j * k))
        psi = -speed * eta + (growth * cos) @ b
        u = -speed + (growth * cos) @ (j * k * b)
        w = (growth * sin) @ (j * k * b)
        mean_level = (eta[0] / 2 + eta[1:-1].sum() + eta[-1] / 2) / n_modes
        return np.concatenate(
            [psi + flux, 0.5 * (u**2 + w**2) + GRAVITY * eta - head, [mean_level, eta[0] - eta[-1] - wave_height]]
        )

    solution = scipy.optimize.fsolve(residual, guess, xtol=1e-13)
    assert np.abs(residual(solution)).max() < 1e-10
    eta_points = solution[: n_modes + 1]
    # Cosine coefficients from the n + 1 samples over half a wavelength (trapezoidal rule).
    weights = np.ones(n_modes + 1)
    weights[[0, -1]] = 0.5
    m = np.arange(n_modes + 1)
    coefficients = np.array(
        [2 / n_modes * np.sum(weights * eta_points * np.cos(jj * np.pi * m / n_modes)) for jj in range(n_modes + 1)]
    )
    coefficients[[0, -1]] /= 2
    return k, solution[2 * n_modes + 1], coefficients, solution[n_modes + 1 : 2 * n_modes + 1]


STOKES_WAVELENGTH, STOKES_NX = 100.0, 32


@pytest.fixture(scope="module")
def stokes_wave():
    """A steady wave of first-harmonic steepness k a = 0.1 on one wavelength, 32 points."""
    k = 2 * np.pi / STOKES_WAVELENGTH
    # Third-order Stokes: H = 2 a (1 + 3/8 (ka)^2) for first-harmonic amplitude a.
    k, speed, coefficients, b = _steady_deep_water_wave(STOKES_WAVELENGTH, 2 * 0.1 / k * (1 + 3 / 8 * 0.1**2))
    x = np.arange(STOKES_NX) * STOKES_WAVELENGTH / STOKES_NX
    eta = sum(c * np.cos(jj * k * x) for jj, c in enumerate(coefficients))
    phis = sum(bj * np.exp(jj * k * eta) * np.sin(jj * k * x) for jj, bj in enumerate(b, start=1))
    return {"k": k, "speed": speed, "ka": k * coefficients[1], "eta": torch.tensor(eta), "phis": torch.tensor(phis)}


def _translated(field, distance, length):
    k = 2 * math.pi * torch.fft.rfftfreq(field.shape[-1], length / field.shape[-1], dtype=torch.float64)
    return torch.fft.irfft(torch.fft.rfft(field) * torch.exp(-1j * k * distance), n=field.shape[-1])


def _ssp(a, b):
    """Surface similarity parameter (Perlin & Bustamante 2016) of two fields, any shape."""
    fa, fb = np.fft.fftn(np.asarray(a)), np.fft.fftn(np.asarray(b))
    return float(np.linalg.norm(fa - fb) / (np.linalg.norm(fa) + np.linalg.norm(fb)))


def _simulate_stokes(wave, periods, *, order=4, steps_per_period=25, truncation="consistent", dtype=torch.float64):
    period = STOKES_WAVELENGTH / wave["speed"]
    eta, _ = simulate(
        wave["eta"].to(dtype),
        wave["phis"].to(dtype),
        dx=STOKES_WAVELENGTH / STOKES_NX,
        depth=math.inf,
        order=order,
        t_out=[periods * period],
        dt=period / steps_per_period,
        truncation=truncation,
    )
    return eta[:, -1].double(), _translated(wave["eta"], wave["speed"] * periods * period, STOKES_WAVELENGTH)


def test_stokes_wave_keeps_its_shape_and_nonlinear_speed(stokes_wave):
    # The steady wave's speed is c0 (1 + (ka)^2 / 2) up to O((ka)^4) (Stokes 1847).
    c0 = math.sqrt(GRAVITY / stokes_wave["k"])
    assert stokes_wave["speed"] / c0 == pytest.approx(1 + stokes_wave["ka"] ** 2 / 2, abs=1e-4)
    simulated, exact = _simulate_stokes(stokes_wave, periods=50)
    ssp = _ssp(simulated, exact)
    print(f"Stokes ka=0.1, M=4 consistent, 50 periods: SSP = {ssp:.2e}")
    # HOS-ocean reaches 7e-4 on this test (FACTS.md); a linear-speed wave would be 0.7 off.
    assert ssp < 2e-3


def test_error_falls_with_the_hosm_order(stokes_wave):
    errors = [
        _ssp(*_simulate_stokes(stokes_wave, periods=5, order=order, steps_per_period=40)) for order in range(1, 6)
    ]
    print("Stokes ka=0.1, 5 periods, SSP for M = 1..5:", ", ".join(f"{e:.1e}" for e in errors))
    # Odd orders add the phase-speed corrections, so the big gains are at M = 3 and 5.
    assert all(higher < lower for lower, higher in itertools.pairwise(errors))
    assert errors[2] < errors[0] / 100 and errors[4] < errors[2] / 30


def test_error_falls_at_fourth_order_with_the_time_step(stokes_wave):
    reference, _ = _simulate_stokes(stokes_wave, periods=5, steps_per_period=128)
    errors = [
        (_simulate_stokes(stokes_wave, periods=5, steps_per_period=n)[0] - reference).abs().max().item()
        for n in (8, 16, 32)
    ]
    observed_orders = [math.log2(coarse / fine) for coarse, fine in itertools.pairwise(errors)]
    print("time-step errors [m]:", errors, "observed orders:", observed_orders)
    assert all(3.6 < p < 4.4 for p in observed_orders)


def test_consistent_and_full_truncations_agree_to_the_truncation_order(stokes_wave):
    consistent, exact = _simulate_stokes(stokes_wave, periods=10, truncation="consistent")
    full, _ = _simulate_stokes(stokes_wave, periods=10, truncation="full")
    # Both run and stay close to the exact wave; they differ by terms of order 5 and above,
    # and the consistent form is the more accurate one (FACTS.md: 2.5x at M = 4).
    assert _ssp(full, consistent) < 2e-3
    assert _ssp(consistent, exact) < _ssp(full, exact) < 3e-3


def test_linear_wave_energy_is_equipartitioned():
    # eta = a cos(kx): potential and kinetic energy are each g a^2 / 4 (per unit area / rho).
    for depth in (5.0, math.inf):
        _, _, _, eta, phis = _single_mode(64, 300.0, depth, amplitude=1e-3)
        energy = wave_energy(eta, phis, dx=300.0 / 64, depth=depth, order=1)
        assert energy.item() == pytest.approx(GRAVITY * 1e-6 / 2, rel=1e-12)


def _irregular_sea(steepness=0.13, seed=4, dtype=torch.float64):
    nx, length = 512, 2000.0
    eta, phis = linear_sea_state(150.0, steepness, nx=nx, dx=length / nx, depth=500.0, seed=seed, dtype=dtype)
    return eta, phis, length / nx


def _energy_deviation(duration, max_wavenumber=None):
    """Max |E(t) - E(0)| / E(0) and the end drift over a run, E from a 6th-order W.

    The 6th-order series measures the energy of a state better than the 4th-order one that
    drives the run: for steep broadband seas the series converges slowly at high k.
    """
    eta0, phis0, dx = _irregular_sea()
    t_out = torch.arange(0.0, duration + 1e-9, 10.0).tolist()
    eta, phis = simulate(eta0, phis0, dx=dx, depth=500.0, t_out=t_out, max_wavenumber=max_wavenumber)
    energy = wave_energy(eta, phis, dx=dx, depth=500.0, dim=-2, order=6)
    deviation = ((energy - energy[0]) / energy[0]).abs()
    return deviation.max().item(), deviation[-1].item()


PEAK_WAVENUMBER = 2 * math.pi / 150.0


def test_energy_is_conserved_in_a_steep_irregular_sea_40_s():
    largest, _ = _energy_deviation(40.0, max_wavenumber=8 * PEAK_WAVENUMBER)
    print(f"irregular sea eps=0.13, k <= 8 k_p, 40 s: max |dE/E| = {largest:.1e}")
    assert largest < 1e-4


@pytest.mark.slow
def test_energy_is_conserved_in_a_steep_irregular_sea_300_s():
    largest, _ = _energy_deviation(300.0, max_wavenumber=8 * PEAK_WAVENUMBER)
    print(f"irregular sea eps=0.13, k <= 8 k_p, 300 s: max |dE/E| = {largest:.1e}")
    assert largest < 1e-3
    # Without the cutoff (all 256 modes, k_max = 25 k_p) the short waves ride on 2 m waves,
    # k_max eta > 1, and the series converges poorly: the energy wanders by a few percent
    # while a steep group passes but returns (docs/physics.md).
    largest, end = _energy_deviation(300.0)
    print(f"irregular sea eps=0.13, all modes, 300 s: max |dE/E| = {largest:.1e}, end {end:.1e}")
    assert largest < 6e-2 and end < 5e-3


def test_absurdly_steep_wave_raises_simulation_diverged_naming_the_sample():
    nx, length = 64, 200.0
    _, k, _, eta_gentle, phis_gentle = _single_mode(nx, length, math.inf, amplitude=0.01)
    # k a = 0.9 is twice the breaking limit: the series for W diverges and so does the run.
    steep = 0.9 / 0.01 / k
    eta = torch.stack([eta_gentle, steep * eta_gentle, eta_gentle])
    phis = torch.stack([phis_gentle, steep * phis_gentle, phis_gentle])
    with pytest.raises(SimulationDiverged, match=r"batch index\(es\) \[1\]") as error:
        simulate(eta, phis, dx=length / nx, depth=math.inf, t_out=[60.0])
    assert error.value.sample_indices == [1]
    assert 0 < error.value.time <= 60.0
    assert isinstance(error.value, ValueError)


def test_batch_of_three_equals_three_single_runs():
    eta0, phis0 = linear_sea_state([100.0, 150.0, 120.0], [0.1, 0.05, 0.12], nx=128, dx=8.0, depth=60.0, seed=[1, 2, 3])
    t_out = [0.0, 3.0, 10.0]
    eta, phis = simulate(eta0, phis0, dx=8.0, depth=60.0, t_out=t_out, ramp_time=5.0)
    assert eta.shape == phis.shape == (3, 128, 3)
    for index in range(3):
        single_eta, single_phis = simulate(eta0[index], phis0[index], dx=8.0, depth=60.0, t_out=t_out, ramp_time=5.0)
        assert single_eta.shape == (128, 3)
        torch.testing.assert_close(eta[index], single_eta, rtol=0, atol=1e-12)
        torch.testing.assert_close(phis[index], single_phis, rtol=0, atol=1e-11)


def test_leading_dimensions_are_kept():
    eta0, phis0 = linear_sea_state([100.0] * 6, 0.05, nx=64, dx=8.0, depth=60.0, seed=list(range(6)))
    eta, _phis = simulate(eta0.reshape(2, 3, 64), phis0.reshape(2, 3, 64), dx=8.0, depth=60.0, t_out=[1.0, 2.0])
    assert eta.shape == (2, 3, 64, 2)
    flat, _ = simulate(eta0, phis0, dx=8.0, depth=60.0, t_out=[1.0, 2.0])
    torch.testing.assert_close(eta.reshape(6, 64, 2), flat, rtol=0, atol=1e-13)


def test_float32_run_agrees_with_float64(stokes_wave):
    single, exact = _simulate_stokes(stokes_wave, periods=10, dtype=torch.float32)
    double, _ = _simulate_stokes(stokes_wave, periods=10)
    # Rounding (6e-8 per step) stays far below the HOSM truncation error (2.5e-4).
    assert _ssp(single, double) < 1e-5
    assert abs(_ssp(single, exact) - _ssp(double, exact)) < 1e-5


def test_output_times_initial_state_and_progress_callback():
    eta0, phis0 = linear_sea_state(100.0, 0.08, nx=64, dx=8.0, depth=60.0, seed=0)
    calls = []
    t_out = [0.0, 0.35, 1.0, 2.5]
    eta, phis = simulate(eta0, phis0, dx=8.0, depth=60.0, t_out=t_out, dt=0.2, on_step=calls.append)
    torch.testing.assert_close(eta[:, 0], eta0, rtol=0, atol=1e-15)
    torch.testing.assert_close(phis[:, 0], phis0, rtol=0, atol=1e-13)
    # Steps never straddle an output time and the callback ends on the last one.
    assert calls == sorted(calls) and calls[-1] == 2.5
    assert all(any(abs(c - t) < 1e-12 for c in calls) for t in t_out[1:])
    # Output times need not start at 0: a run to [0.35, 1.0] gives the same states.
    later, _ = simulate(eta0, phis0, dx=8.0, depth=60.0, t_out=[0.35, 1.0], dt=0.2)
    torch.testing.assert_close(later, eta[:, 1:3], rtol=0, atol=1e-12)


def test_ramp_starts_linear_and_reaches_the_full_equations():
    eta0, phis0 = linear_sea_state(100.0, 0.1, nx=64, dx=8.0, depth=60.0, seed=5)
    linear, _ = simulate(eta0, phis0, dx=8.0, depth=60.0, order=1, t_out=[4.0])
    nonlinear, _ = simulate(eta0, phis0, dx=8.0, depth=60.0, t_out=[4.0])
    nonlinear_effect = (nonlinear - linear).norm()
    assert nonlinear_effect > 1e-3 * linear.norm()
    # T_a = 40 s: the ramp factor stays below (4/40)^4 = 1e-4 until t = 4 s, nearly linear.
    slow_ramp, _ = simulate(eta0, phis0, dx=8.0, depth=60.0, t_out=[4.0], ramp_time=40.0)
    assert (slow_ramp - linear).norm() < 1e-3 * nonlinear_effect
    # T_a = 0.5 s: the nonlinear terms are fully on after ~1 s, close to the unramped run.
    fast_ramp, _ = simulate(eta0, phis0, dx=8.0, depth=60.0, t_out=[4.0], ramp_time=0.5)
    assert (fast_ramp - nonlinear).norm() < 0.3 * nonlinear_effect


def test_a_run_goes_on_from_a_saved_state_at_its_absolute_time():
    # The generator re-runs a sample from the start of its record: the continued run must be
    # the uninterrupted one, ramp included (T_a = 4 s, still ramping at t = 3 s).
    eta0, phis0 = linear_sea_state(100.0, 0.1, nx=64, dx=8.0, depth=60.0, seed=5)
    common = {"dx": 8.0, "depth": 60.0, "ramp_time": 4.0, "dt": 0.1}
    whole_eta, whole_phis = simulate(eta0, phis0, t_out=[3.0, 6.0], **common)
    continued, _ = simulate(whole_eta[:, 0], whole_phis[:, 0], t_out=[3.0, 6.0], start_time=3.0, **common)
    torch.testing.assert_close(continued, whole_eta, rtol=0, atol=1e-12)
    # restarting the clock instead would ramp the nonlinear terms in a second time
    restarted, _ = simulate(whole_eta[:, 0], whole_phis[:, 0], t_out=[0.0, 3.0], **common)
    nonlinear_effect = (whole_eta[:, 1] - simulate(eta0, phis0, order=1, t_out=[6.0], **common)[0][:, 0]).norm()
    assert (restarted[:, 1] - whole_eta[:, 1]).norm() > 0.3 * nonlinear_effect


def test_a_filter_that_starts_later_leaves_the_sample_unfiltered_until_then():
    # The generator's re-run of a stabilised sample: several samples in one run, each filtered
    # only from its own time on, must be the unfiltered run up to then and the filtered run
    # from that state afterwards.
    eta0, phis0 = linear_sea_state([100.0, 100.0], [0.1, 0.1], nx=64, dx=8.0, depth=60.0, seed=[5, 6])
    common = {"dx": 8.0, "depth": 60.0, "ramp_time": 4.0, "dt": 0.1, "report": True}
    # a cutoff inside the spectrum, so that the filter visibly acts within seconds
    strong = SpectralFilter(cutoff=0.5 * math.pi / 8.0)
    t_out = [0.0, 3.0, 6.0]
    unfiltered = simulate(eta0, phis0, t_out=t_out, **common)
    late = simulate(
        eta0, phis0, t_out=t_out, spectral_filter=strong, filter_start=torch.tensor([0.0, 3.0]), **common
    )
    always = simulate(eta0, phis0, t_out=t_out, spectral_filter=strong, **common)
    torch.testing.assert_close(late.eta[0], always.eta[0], rtol=0, atol=1e-12)
    assert float(late.energy_removed[0]) == pytest.approx(float(always.energy_removed[0]), rel=1e-12)
    torch.testing.assert_close(late.eta[1, :, :2], unfiltered.eta[1, :, :2], rtol=0, atol=1e-12)
    from_there = simulate(
        unfiltered.eta[1:, :, 1], unfiltered.phis[1:, :, 1], t_out=[3.0, 6.0], start_time=3.0,
        spectral_filter=strong, **common,
    )
    torch.testing.assert_close(late.eta[1, :, 1:], from_there.eta[0], rtol=0, atol=1e-12)
    # energy_removed is relative to the energy when the filter started
    assert float(late.energy_removed[1]) == pytest.approx(float(from_there.energy_removed[0]), rel=1e-9)
    assert late.energy_removed[1] > 0
    assert (late.eta[1, :, 2] - unfiltered.eta[1, :, 2]).abs().max() > 1e-3 * unfiltered.eta[1].abs().max()


def test_wavenumber_cutoff_equals_a_coarser_grid():
    # Modes above max_wavenumber are dropped, so the run equals one on a grid that resolves
    # exactly the kept modes, spectrally interpolated.
    length, depth = 1000.0, 50.0
    coarse_eta, coarse_phis = linear_sea_state(125.0, 0.1, nx=64, dx=length / 64, depth=depth, seed=9)
    fine_eta, fine_phis = _upsample(coarse_eta, 128), _upsample(coarse_phis, 128)
    kept_wavenumber = 2 * math.pi * 31 / length
    fine, _ = simulate(fine_eta, fine_phis, dx=length / 128, depth=depth, t_out=[5.0], max_wavenumber=kept_wavenumber)
    coarse, _ = simulate(coarse_eta, coarse_phis, dx=length / 64, depth=depth, t_out=[5.0], dt=None)
    torch.testing.assert_close(_downsample(fine[:, 0], 64), coarse[:, 0], rtol=0, atol=1e-12)
    spectrum = torch.fft.rfft(fine[:, 0])
    assert spectrum[32:].abs().max().item() < 1e-13 * spectrum.abs().max().item()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"t_out": [1.0, 0.5]}, "increase strictly"),
        ({"t_out": [-1.0]}, "start at t >= start_time = 0 s"),
        ({"t_out": [1.0], "start_time": 2.0}, "start at t >= start_time = 2 s"),
        ({"t_out": [1.0], "start_time": -1.0}, "start_time must be a finite float >= 0"),
        ({"t_out": []}, "non-empty"),
        ({"t_out": [1.0], "truncation": "partial"}, "truncation must be one of"),
        ({"t_out": [1.0], "ramp_time": -2.0}, "ramp_time must be"),
        ({"t_out": [1.0], "dt": 0.0}, "dt must be a positive"),
        ({"t_out": [1.0], "max_wavenumber": -1.0}, "max_wavenumber must be"),
        ({"t_out": [1.0], "filter_start": torch.tensor(0.5)}, "filter_start needs a spectral_filter"),
        (
            {"t_out": [1.0], "filter_start": torch.tensor([0.5]), "spectral_filter": SpectralFilter(cutoff=1.0)},
            r"filter_start .* batch shape \(\) \[s\], got \(1,\)",
        ),
    ],
)
def test_simulate_rejects_bad_arguments(kwargs, message):
    field = torch.zeros(16, dtype=torch.float64)
    with pytest.raises(PhysicsInputError, match=message):
        simulate(field, field, dx=1.0, depth=10.0, **kwargs)


def test_fft_sizes_are_even_fast_lengths_at_least_the_minimum():
    from pinowave.physics.hosm import FAST_ODD_FACTORS, fft_friendly_size

    for minimum in range(1, 3000):
        n = fft_friendly_size(minimum)
        odd = n
        while odd % 2 == 0:
            odd //= 2
        assert n >= minimum and n % 2 == 0 and FAST_ODD_FACTORS % odd == 0, (minimum, n)
        assert n <= 1.2 * minimum + 2  # never much longer than asked
    # the paper grid's dealiased lengths at M = 4 and 6 are already fast; 1250 and 500 are not
    assert [fft_friendly_size(m) for m in (1280, 1792, 1250, 1000, 500)] == [1280, 1800, 1280, 1024, 512]
