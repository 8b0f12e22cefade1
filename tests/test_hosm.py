"""HOSM: vertical velocity series (paper Eqs. 4-7) and the Zakharov time integration."""

import math

import pytest
import torch

from pinowave.physics.constants import PhysicsInputError
from pinowave.physics.dispersion import angular_frequency
from pinowave.physics.hosm import vertical_velocity

LENGTH = 400.0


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
    for lower, higher in zip(errors[:-1], errors[1:]):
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
