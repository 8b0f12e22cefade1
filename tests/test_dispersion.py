"""Linear dispersion relation: limits, inversion to machine precision, derivatives."""

import math

import pytest
import torch

from pinowave.physics.constants import GRAVITY, PhysicsInputError
from pinowave.physics.dispersion import angular_frequency, group_velocity, wavenumber


def test_deep_water_and_shallow_water_limits():
    k = torch.logspace(-3, 1, 50, dtype=torch.float64)
    torch.testing.assert_close(angular_frequency(k, math.inf), torch.sqrt(GRAVITY * k), rtol=1e-15, atol=0)
    # k d = 1e3: tanh is 1 to machine precision, so finite depth equals deep water.
    torch.testing.assert_close(angular_frequency(k, 1e3 / k.min().item()), torch.sqrt(GRAVITY * k), rtol=1e-15, atol=0)
    # Shallow water (k d <= 1e-3): omega = k sqrt(g d) (1 - (kd)^2 / 6), non-dispersive to O((kd)^2).
    depth = 1e-4
    shallow = k[k * depth <= 1e-3]
    expected = shallow * math.sqrt(GRAVITY * depth) * (1 - (shallow * depth) ** 2 / 6)
    torch.testing.assert_close(angular_frequency(shallow, depth), expected, rtol=1e-12, atol=0)


def test_float_in_float_out_matches_tensor():
    value = angular_frequency(2 * math.pi / 150, 500.0)
    assert isinstance(value, float)
    assert value == pytest.approx(
        angular_frequency(torch.tensor(2 * math.pi / 150, dtype=torch.float64), 500.0).item(), rel=1e-15
    )
    k = wavenumber(value, 500.0)
    assert isinstance(k, float)
    assert k == pytest.approx(2 * math.pi / 150, rel=1e-14)


@pytest.mark.parametrize("dtype, tolerance", [(torch.float64, 4e-16), (torch.float32, 2.4e-7)])
@pytest.mark.parametrize("depth", [0.5, 20.0, 500.0, math.inf])
def test_wavenumber_inverts_dispersion_to_machine_precision(dtype, tolerance, depth):
    # k d from 1e-4 (shallow) to 1e3 (deep), batched in a 2-D shape.
    k = (torch.logspace(-4, 3, 400, dtype=torch.float64) / (depth if math.isfinite(depth) else 1.0)).reshape(20, 20)
    omega = angular_frequency(k, depth).to(dtype)
    k_back = wavenumber(omega, depth)
    assert k_back.shape == omega.shape and k_back.dtype == dtype
    # Residual of the dispersion relation relative to omega^2, in units of the dtype's eps.
    residual = (angular_frequency(k_back.double(), depth) ** 2 - omega.double() ** 2) / omega.double() ** 2
    assert residual.abs().max().item() <= 8 * tolerance


def test_wavenumber_of_zero_frequency_is_zero():
    omega = torch.tensor([0.0, 1.0], dtype=torch.float64)
    k = wavenumber(omega, 10.0)
    assert k[0].item() == 0.0 and k[1].item() > 0


def test_wavenumber_derivative_is_inverse_group_velocity():
    depth = 30.0
    k = torch.linspace(0.01, 0.5, 30, dtype=torch.float64)
    omega = angular_frequency(k, depth).requires_grad_(True)
    wavenumber(omega, depth).sum().backward()
    omega_value = omega.detach()
    kd = k * depth
    group_velocity = GRAVITY / (2 * omega_value) * (torch.tanh(kd) + kd / torch.cosh(kd) ** 2)
    torch.testing.assert_close(omega.grad, 1 / group_velocity, rtol=1e-10, atol=0)


@pytest.mark.parametrize("bad_depth", [0.0, -1.0, float("nan")])
def test_bad_depth_is_rejected_with_a_clear_message(bad_depth):
    with pytest.raises(PhysicsInputError, match="depth must be a positive"):
        angular_frequency(0.1, bad_depth)
    with pytest.raises(PhysicsInputError, match="depth must be a positive"):
        wavenumber(0.1, bad_depth)


def test_integer_omega_tensor_is_rejected():
    with pytest.raises(PhysicsInputError, match="floating-point"):
        wavenumber(torch.tensor([1, 2]), 10.0)


@pytest.mark.parametrize("depth", [5.0, 100.0, math.inf])
def test_group_velocity_is_the_derivative_of_the_dispersion_relation(depth):
    k = torch.linspace(1e-3, 2.0, 200, dtype=torch.float64).requires_grad_(True)
    angular_frequency(k, depth).sum().backward()
    torch.testing.assert_close(group_velocity(k.detach(), depth), k.grad, rtol=1e-12, atol=0)


def test_group_velocity_limits():
    zero = torch.zeros(1, dtype=torch.float64)
    assert group_velocity(zero, 10.0).item() == pytest.approx(math.sqrt(GRAVITY * 10.0), rel=1e-15)
    k = torch.tensor([0.1], dtype=torch.float64)
    # Deep water: half the phase speed.
    assert group_velocity(k, math.inf).item() == pytest.approx(0.5 * math.sqrt(GRAVITY / 0.1), rel=1e-15)
