"""Spectral helpers: wavenumbers, Tukey window (against scipy), periodic derivatives."""

import math

import numpy as np
import pytest
import scipy.signal.windows
import torch

from pinowave.physics.constants import PhysicsInputError
from pinowave.physics.spectral import spectral_derivative, tukey_window, wavenumbers


@pytest.mark.parametrize("n", [1, 2, 7, 8, 500, 512])
def test_wavenumbers_match_numpy_rfftfreq(n):
    spacing = 3.90625
    k = wavenumbers(n, spacing, dtype=torch.float64)
    np.testing.assert_allclose(k.numpy(), 2 * np.pi * np.fft.rfftfreq(n, spacing), rtol=1e-15, atol=0)


@pytest.mark.parametrize("n", [1, 2, 3, 10, 11, 100, 500, 513])
@pytest.mark.parametrize("alpha", [0.0, 0.05, 0.3, 0.5, 0.999, 1.0])
def test_tukey_window_matches_scipy(n, alpha):
    window = tukey_window(n, alpha, dtype=torch.float64)
    np.testing.assert_allclose(window.numpy(), scipy.signal.windows.tukey(n, alpha), rtol=0, atol=1e-14)


def test_tukey_window_dtype_and_bad_alpha():
    assert tukey_window(16, 0.05, dtype=torch.float32).dtype == torch.float32
    with pytest.raises(PhysicsInputError, match="alpha must be in"):
        tukey_window(16, 1.5)


def _grid(n, length, dtype=torch.float64):
    return torch.arange(n, dtype=dtype) * (length / n)


@pytest.mark.parametrize("n", [31, 32])
@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_derivative_of_a_resolved_mode_is_exact(n, order):
    length = 200.0
    x = _grid(n, length)
    k = 2 * math.pi * 5 / length
    f = torch.sin(k * x + 0.3)
    # d^p sin(theta) = k^p sin(theta + p pi / 2)
    expected = k**order * torch.sin(k * x + 0.3 + order * math.pi / 2)
    result = spectral_derivative(f, length / n, order=order)
    torch.testing.assert_close(result, expected, rtol=0, atol=1e-13 * k**order)


def test_odd_derivatives_drop_the_nyquist_mode_even_ones_keep_it():
    n, spacing = 16, 1.0
    nyquist = torch.cos(math.pi * torch.arange(n, dtype=torch.float64))
    assert spectral_derivative(nyquist, spacing, order=1).abs().max().item() < 1e-14
    torch.testing.assert_close(spectral_derivative(nyquist, spacing, order=2), -(math.pi**2) * nyquist)


def test_derivative_converges_spectrally_for_a_smooth_periodic_field():
    length = 2 * math.pi
    errors = []
    for n in (8, 16, 32):
        x = _grid(n, length)
        f = torch.exp(torch.sin(x))
        errors.append((spectral_derivative(f, length / n) - torch.cos(x) * f).abs().max().item())
    # Geometric (exponential) convergence: each doubling gains far more than the fourfold of
    # a second-order scheme, down to rounding.
    assert errors[0] > 1e-3
    assert errors[1] < errors[0] / 100
    assert errors[2] < 1e-13


def test_derivative_along_other_axes_and_batch_shapes():
    nx, nt = 24, 10
    field = torch.randn(2, nx, nt, dtype=torch.float64)
    along_x = spectral_derivative(field, 2.0, dim=-2, order=1)
    for column in range(nt):
        torch.testing.assert_close(along_x[..., column], spectral_derivative(field[..., column], 2.0, dim=-1))
    along_t = spectral_derivative(field, 0.2, dim=2, order=2)
    for row in range(nx):
        torch.testing.assert_close(along_t[:, row], spectral_derivative(field[:, row], 0.2, order=2))


def test_window_tapers_the_field_before_the_transform():
    n = 64
    field = torch.randn(3, n, dtype=torch.float64)
    window = torch.as_tensor(scipy.signal.windows.tukey(n, 0.05))
    torch.testing.assert_close(
        spectral_derivative(field, 0.5, window_alpha=0.05), spectral_derivative(field * window, 0.5)
    )
    # A constant field tapered by the window has a derivative; untapered it has none.
    ones = torch.ones(n, dtype=torch.float64)
    assert spectral_derivative(ones, 0.5).abs().max().item() < 1e-14
    assert spectral_derivative(ones, 0.5, window_alpha=0.05).abs().max().item() > 0.1


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtype_is_kept_and_autograd_works(dtype):
    f = torch.randn(2, 16, dtype=dtype, requires_grad=True)
    result = spectral_derivative(f, 1.0, order=2, window_alpha=0.1)
    assert result.dtype == dtype
    result.square().sum().backward()
    assert f.grad is not None and torch.isfinite(f.grad).all()


def test_bad_arguments_raise_one_line_errors():
    with pytest.raises(PhysicsInputError, match="real floating tensor"):
        spectral_derivative(torch.arange(4), 1.0)
    with pytest.raises(PhysicsInputError, match="dim 2 out of range"):
        spectral_derivative(torch.zeros(3, 4), 1.0, dim=2)
    with pytest.raises(PhysicsInputError, match="order must be"):
        spectral_derivative(torch.zeros(4), 1.0, order=-1)
    with pytest.raises(PhysicsInputError, match="spacing must be"):
        spectral_derivative(torch.zeros(4), 0.0)


@pytest.mark.parametrize("nx, nt", [(500, 500), (4, 25), (7, 3), (1, 1)])
def test_central_region_is_the_documented_fraction(nx, nt):
    from pinowave.physics.regions import central_slices

    slice_x, slice_t = central_slices(nx, nt)
    x, t = np.arange(nx)[slice_x], np.arange(nt)[slice_t]
    assert x[0] == math.floor(0.25 * nx) and x[-1] == nx - math.floor(0.25 * nx) - 1
    assert t[0] == math.floor(0.04 * nt) and t[-1] == nt - math.floor(0.04 * nt) - 1
    if (nx, nt) == (500, 500):
        # The paper's grid: x 125 .. 374 (half the points), t 20 .. 479.
        assert (slice_x.start, slice_x.stop, slice_t.start, slice_t.stop) == (125, 375, 20, 480)


def test_central_region_rejects_non_positive_sizes():
    from pinowave.physics.regions import central_slices

    with pytest.raises(PhysicsInputError, match="nt must be a positive int"):
        central_slices(10, 0)


def test_mode_mixing_real_blocks_equal_the_complex_product_and_its_gradients(monkeypatch):
    from pinowave.models import spectral

    torch.manual_seed(0)
    spectrum = torch.randn(3, 5, 4, 6, dtype=torch.complex128, requires_grad=True)
    weight = torch.randn(4, 6, 5, 7, 2, dtype=torch.float64, requires_grad=True)
    results = []
    for limit in (0, 5):  # 0: complex einsum; 5: real blocks for these 5 channels
        monkeypatch.setattr(spectral, "REAL_BLOCK_MAX_WIDTH", limit)
        mixed = spectral._mix_modes(spectrum, weight)
        assert mixed.shape == (3, 7, 4, 6)
        grads = torch.autograd.grad((mixed * mixed.conj()).real.sum() + mixed.imag.sum(), (spectrum, weight))
        results.append((mixed.detach(), *grads))
    for complex_result, block_result in zip(*results):
        torch.testing.assert_close(block_result, complex_result, rtol=1e-12, atol=1e-12)
