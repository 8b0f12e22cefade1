"""JONSWAP-TMA spectrum and linear random-phase sea states."""

import math

import pytest
import scipy.integrate
import torch

from pinowave.physics.constants import GRAVITY, PhysicsInputError
from pinowave.physics.dispersion import angular_frequency
from pinowave.physics.hosm import vertical_velocity
from pinowave.physics.spectral import spectral_derivative
from pinowave.physics.spectrum import (
    jonswap_tma,
    linear_sea_state,
    peak_angular_frequency,
    peak_wavenumber,
    significant_wave_height,
    tma_depth_factor,
)

NX, DX, DEPTH = 512, 2000.0 / 512, 500.0


def _integral(hs, omega_p, depth, **kwargs):
    """Simpson in omega on [0, 30 omega_p] plus the omega^-5 tail beyond, S(W) W / 4."""
    omega = torch.linspace(0.0, 30.0 * omega_p, 300001, dtype=torch.float64)
    density = jonswap_tma(omega, hs=hs, omega_p=omega_p, depth=depth, **kwargs)
    tail = density[-1].item() * omega[-1].item() / 4
    return scipy.integrate.simpson(density.numpy(), x=omega.numpy()) + tail


@pytest.mark.parametrize("depth", [math.inf, 500.0, 30.0, 8.0])
@pytest.mark.parametrize("gamma", [1.0, 3.3, 7.0])
def test_spectrum_integrates_to_the_variance_of_hs(depth, gamma):
    hs, omega_p = 2.5, 0.6
    assert _integral(hs, omega_p, depth, gamma=gamma) == pytest.approx((hs / 4) ** 2, rel=1e-9)


def test_pierson_moskowitz_shape_in_deep_water():
    # gamma = 1: S = alpha g^2 omega^-5 exp(-5/4 (omega_p/omega)^4) with m0 = alpha g^2 / (5 omega_p^4).
    hs, omega_p = 3.0, 0.5
    omega = torch.linspace(0.2, 3.0, 300, dtype=torch.float64)
    alpha = (hs / 4) ** 2 * 5 * omega_p**4 / GRAVITY**2
    expected = alpha * GRAVITY**2 * omega**-5 * torch.exp(-1.25 * (omega_p / omega) ** 4)
    result = jonswap_tma(omega, hs=hs, omega_p=omega_p, depth=math.inf, gamma=1.0)
    torch.testing.assert_close(result, expected, rtol=1e-10, atol=0)


@pytest.mark.parametrize("depth", [math.inf, 500.0])
def test_peak_is_at_omega_p(depth):
    omega_p = peak_angular_frequency(150.0, depth)
    omega = torch.linspace(0.5 * omega_p, 1.5 * omega_p, 100001, dtype=torch.float64)
    density = jonswap_tma(omega, hs=2.0, omega_p=omega_p, depth=depth)
    assert omega[density.argmax()].item() == pytest.approx(omega_p, abs=2e-5 * omega_p)


def test_tma_factor_limits():
    omega = torch.linspace(0.05, 3.0, 200, dtype=torch.float64)
    # Deep water: factor 1 (k d >= 0.05^2 / g * 1e5 ~ 25 for d = 1e5 m).
    torch.testing.assert_close(tma_depth_factor(omega, 1e5), torch.ones_like(omega), rtol=1e-14, atol=0)
    assert torch.equal(tma_depth_factor(omega, math.inf), torch.ones_like(omega))
    # Shallow water: k = omega / sqrt(g d), factor -> (k d)^2 / 2 = omega^2 d / (2 g).
    depth = 1e-3
    torch.testing.assert_close(tma_depth_factor(omega, depth), omega**2 * depth / (2 * GRAVITY), rtol=1e-3, atol=0)
    # In between it rises monotonically from 0 to 1.
    factor = tma_depth_factor(omega, 10.0)
    assert (factor.diff() > 0).all() and factor[0] > 0 and factor[-1] < 1


def test_spectrum_broadcasts_over_a_batch_of_peaks():
    omega = torch.linspace(0.1, 3.0, 50, dtype=torch.float64)
    omega_p = torch.tensor([[0.5], [0.7]], dtype=torch.float64)
    batch = jonswap_tma(omega, hs=torch.tensor([[1.0], [2.0]]), omega_p=omega_p, depth=20.0)
    assert batch.shape == (2, 50)
    torch.testing.assert_close(batch[1], jonswap_tma(omega, hs=2.0, omega_p=0.7, depth=20.0))


def test_spectrum_rejects_bad_parameters():
    omega = torch.linspace(0.1, 1.0, 5, dtype=torch.float64)
    with pytest.raises(PhysicsInputError, match="hs must be positive"):
        jonswap_tma(omega, hs=-1.0, omega_p=0.5, depth=10.0)
    with pytest.raises(PhysicsInputError, match="omega must be a floating-point tensor"):
        jonswap_tma([0.1, 0.2], hs=1.0, omega_p=0.5, depth=10.0)


@pytest.mark.parametrize("depth", [DEPTH, 25.0, math.inf])
def test_generated_sea_has_the_requested_hs_and_steepness(depth):
    wavelengths = [100.0, 150.0, 200.0]
    steepness = [0.02, 0.07, 0.13]
    eta, phis = linear_sea_state(wavelengths, steepness, nx=NX, dx=DX, depth=depth, seed=[0, 1, 2])
    assert eta.shape == phis.shape == (3, NX) and eta.dtype == torch.float64
    hs = significant_wave_height(eta)
    expected_hs = (
        2
        * torch.tensor(steepness, dtype=torch.float64)
        / peak_wavenumber(torch.tensor(wavelengths, dtype=torch.float64))
    )
    torch.testing.assert_close(hs, expected_hs, rtol=1e-12, atol=0)
    epsilon = peak_wavenumber(torch.tensor(wavelengths, dtype=torch.float64)) * hs / 2
    torch.testing.assert_close(epsilon, torch.tensor(steepness, dtype=torch.float64), rtol=1e-12, atol=0)


def test_generated_spectrum_peaks_at_the_requested_wavelength():
    # Average the periodogram over seeds: the energy peak sits at k_p = 2 pi / Lp.
    eta, _ = linear_sea_state(125.0, 0.05, nx=NX, dx=DX, depth=DEPTH, seed=list(range(8)))
    power = torch.fft.rfft(eta).abs().square().mean(0)
    k = 2 * math.pi * torch.fft.rfftfreq(NX, DX, dtype=torch.float64)
    # Lp = 125 m is 16 modes over 2000 m, exactly on the grid.
    assert k[power.argmax()].item() == pytest.approx(2 * math.pi / 125.0, rel=1e-12)


@pytest.mark.parametrize("depth", [DEPTH, 20.0])
def test_potential_satisfies_linear_free_surface_conditions(depth):
    # Travelling to +x: eta_t = W^(1) and Phi^s_t = -g eta; with every mode moving at its own
    # phase speed, eta_t = -c * eta_x mode by mode, i.e. the linear field at t is a rotation
    # of phases by -omega t. Check the two conditions at t = 0 in Fourier space.
    eta, phis = linear_sea_state(150.0, 0.05, nx=NX, dx=DX, depth=depth, seed=7)
    k = 2 * math.pi * torch.fft.rfftfreq(NX, DX, dtype=torch.float64)
    omega = angular_frequency(k, depth)
    eta_hat = torch.fft.rfft(eta)
    # Travelling to +x: eta_hat(t) = eta_hat(0) exp(-i omega t) so eta_t_hat = -i omega eta_hat.
    eta_t = torch.fft.irfft(-1j * omega * eta_hat, n=NX)
    w = vertical_velocity(eta, phis, dx=DX, depth=depth, order=1)
    torch.testing.assert_close(eta_t, w, rtol=0, atol=1e-12 * w.abs().max().item())
    phis_t = torch.fft.irfft(-1j * omega * torch.fft.rfft(phis), n=NX)
    torch.testing.assert_close(phis_t, -GRAVITY * eta, rtol=0, atol=1e-12 * GRAVITY * eta.abs().max().item())
    # The sea moves towards +x: a crest at x0 is found at x0 + c dt an instant later, so
    # eta_t and eta_x have opposite signs on average (negative correlation).
    eta_x = spectral_derivative(eta, DX)
    assert (eta_t * eta_x).mean().item() < 0


def test_phases_are_deterministic_and_independent_of_the_batch():
    single, single_phis = linear_sea_state(160.0, 0.08, nx=NX, dx=DX, depth=DEPTH, seed=42)
    batch, batch_phis = linear_sea_state(
        [110.0, 160.0, 160.0], [0.03, 0.08, 0.08], nx=NX, dx=DX, depth=DEPTH, seed=[3, 42, 43]
    )
    again, _ = linear_sea_state(160.0, 0.08, nx=NX, dx=DX, depth=DEPTH, seed=42)
    assert torch.equal(single, again)
    torch.testing.assert_close(batch[1], single, rtol=0, atol=1e-15)
    torch.testing.assert_close(batch_phis[1], single_phis, rtol=0, atol=1e-13)
    assert (batch[2] - batch[1]).abs().max() > 0.1  # another seed, another sea
    float32, _ = linear_sea_state(160.0, 0.08, nx=NX, dx=DX, depth=DEPTH, seed=42, dtype=torch.float32)
    assert float32.dtype == torch.float32
    torch.testing.assert_close(float32, single.float())


def test_scalars_broadcast_over_sequences():
    eta, _ = linear_sea_state(150.0, [0.02, 0.04], nx=64, dx=DX * 8, depth=DEPTH, seed=5)
    assert eta.shape == (2, 64)
    # Same seed and wavelength: the same sea scaled by the steepness ratio.
    torch.testing.assert_close(eta[1], 2 * eta[0])


def test_sea_state_rejects_bad_requests():
    with pytest.raises(PhysicsInputError, match="equal lengths"):
        linear_sea_state([100.0, 120.0], [0.1, 0.1, 0.1], nx=NX, dx=DX, depth=DEPTH, seed=0)
    with pytest.raises(PhysicsInputError, match="peak_wavelength must lie in"):
        linear_sea_state(3000.0, 0.1, nx=NX, dx=DX, depth=DEPTH, seed=0)
    with pytest.raises(PhysicsInputError, match="seed must be a non-negative int"):
        linear_sea_state(100.0, 0.1, nx=NX, dx=DX, depth=DEPTH, seed=-1)
    with pytest.raises(PhysicsInputError, match="steepness must be positive"):
        linear_sea_state(100.0, 0.0, nx=NX, dx=DX, depth=DEPTH, seed=0)
