"""Free-surface residuals and the linear surface potential (pinowave.physics.residuals)."""

import math

import pytest
import torch

from pinowave.metrics import ssp
from pinowave.physics.constants import GRAVITY, PhysicsInputError
from pinowave.physics.dispersion import angular_frequency
from pinowave.physics.hosm import simulate
from pinowave.physics.regions import central_slices
from pinowave.physics.residuals import fsbc_residuals, linear_potential
from pinowave.physics.spectrum import linear_sea_state


def travelling_wave(amplitude, wavenumber, depth, x, t, direction=1.0, phase=0.0):
    """eta = a cos(kx - omega t + phase) and its linear surface potential, (nx, nt) each."""
    omega = angular_frequency(wavenumber, depth)
    argument = direction * wavenumber * x[:, None] - omega * t[None, :] + phase
    eta = amplitude * torch.cos(argument)
    phis = amplitude * GRAVITY / omega * torch.sin(argument)
    return eta, phis


def periodic_wave_grid(n_wavelengths, nx, nt, periods, depth, wavelength=80.0):
    """Grids on which a wave of this wavelength is periodic in x and in t."""
    k = 2 * math.pi / wavelength
    omega = angular_frequency(k, depth)
    dx = n_wavelengths * wavelength / nx
    dt = periods * 2 * math.pi / omega / nt
    x = torch.arange(nx, dtype=torch.float64) * dx
    t = torch.arange(nt, dtype=torch.float64) * dt
    return k, x, t, dx, dt


def central(field):
    x_slice, t_slice = central_slices(*field.shape[-2:])
    return field[..., x_slice, t_slice]


# --------------------------------------------------------------------------------------------
# linear_potential
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("depth", [30.0, 500.0, math.inf])
def test_linear_potential_of_a_periodic_wave_is_exact(depth):
    k, x, t, dx, _ = periodic_wave_grid(5, 100, 7, 1, depth)
    eta, phis_exact = travelling_wave(0.8, k, depth, x, t, phase=0.4)
    phis = linear_potential(eta, dx=dx, depth=depth, window_alpha=0.0)
    torch.testing.assert_close(
        phis, phis_exact, rtol=0, atol=1e-12 * phis_exact.abs().max().item()
    )


def test_linear_potential_satisfies_the_linear_kinematic_condition_for_waves_towards_plus_x():
    depth, amplitude = 40.0, 0.5
    k, x, t, dx, _ = periodic_wave_grid(4, 64, 64, 2, depth)
    omega = angular_frequency(k, depth)
    eta, _ = travelling_wave(amplitude, k, depth, x, t)
    phis = linear_potential(eta, dx=dx, depth=depth, window_alpha=0.0)
    # One mode: Phi^s_z = k tanh(kd) Phi^s must equal eta_t = a omega sin(kx - omega t).
    eta_t = amplitude * omega * torch.sin(k * x[:, None] - omega * t[None, :])
    torch.testing.assert_close(
        k * math.tanh(k * depth) * phis, eta_t, rtol=0, atol=1e-12
    )
    # A wave travelling towards -x gets the potential of the opposite sign (wrong direction).
    eta_left, phis_left = travelling_wave(0.5, k, depth, x, t, direction=-1.0)
    torch.testing.assert_close(
        linear_potential(eta_left, dx=dx, depth=depth, window_alpha=0.0), -phis_left
    )


def test_linear_potential_matches_the_linear_sea_state():
    nx, dx, depth = 256, 4.0, 200.0
    eta, phis = linear_sea_state(120.0, 0.08, nx=nx, dx=dx, depth=depth, seed=[3, 4])
    derived = linear_potential(eta, dx=dx, depth=depth, dim=-1, window_alpha=0.0)
    torch.testing.assert_close(
        derived, phis, rtol=0, atol=1e-12 * phis.abs().max().item()
    )


def test_linear_potential_any_x_axis_batch_and_dtype():
    generator = torch.Generator().manual_seed(0)
    eta = torch.randn(2, 3, 40, 30, generator=generator, dtype=torch.float64)
    along_x = linear_potential(eta, dx=2.0, depth=60.0)
    torch.testing.assert_close(
        linear_potential(eta.transpose(-1, -2), dx=2.0, depth=60.0, dim=-1).transpose(
            -1, -2
        ),
        along_x,
    )
    torch.testing.assert_close(
        linear_potential(eta[1, 2], dx=2.0, depth=60.0), along_x[1, 2]
    )
    single = linear_potential(eta.float(), dx=2.0, depth=60.0)
    assert single.dtype == torch.float32
    torch.testing.assert_close(
        single.double(), along_x, rtol=1e-4, atol=1e-4 * along_x.abs().max().item()
    )


def test_linear_potential_taper_error_is_a_smooth_trend_with_small_slope():
    """The taper changes Phi^s in the centre only by a long, nearly linear trend.

    1/omega weights the low wavenumbers that the taper leaks into, so the potential of a
    tapered periodic wave is off by up to ~10 % of its amplitude in the centre, but its
    slope (the velocity Phi^s_x that the residuals use) by far less.
    """
    depth = 500.0
    k, x, t, dx, _ = periodic_wave_grid(13, 500, 1, 1, depth)
    eta, phis_exact = travelling_wave(1.0, k, depth, x, t)
    error = (linear_potential(eta, dx=dx, depth=depth) - phis_exact)[125:375, 0]
    amplitude = phis_exact.abs().max().item()
    slope_error = (error[1:] - error[:-1]).abs().max().item() / dx
    print(
        f"\ntapered linear potential: max error {error.abs().max().item() / amplitude:.3f} of the amplitude, "
        f"slope error {slope_error / (k * amplitude):.4f} of the velocity amplitude"
    )
    assert error.abs().max().item() < 0.2 * amplitude
    assert slope_error < 0.02 * k * amplitude


def test_linear_potential_rejects_bad_input():
    with pytest.raises(
        PhysicsInputError, match="eta must be a float32 or float64 tensor"
    ):
        linear_potential(torch.zeros(4, 4, dtype=torch.long), dx=1.0, depth=10.0)
    with pytest.raises(PhysicsInputError, match="dim 2 out of range"):
        linear_potential(torch.zeros(4, 4), dx=1.0, depth=10.0, dim=2)
    with pytest.raises(PhysicsInputError, match="dx must be a positive finite float"):
        linear_potential(torch.zeros(4, 4), dx=0.0, depth=10.0)
    with pytest.raises(
        PhysicsInputError, match="depth must be a positive float or math.inf"
    ):
        linear_potential(torch.zeros(4, 4), dx=1.0, depth=-1.0)


# --------------------------------------------------------------------------------------------
# fsbc_residuals on linear waves
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("depth", [10.0, 100.0])
def test_linear_wave_residuals_are_the_second_order_terms(depth):
    """Periodic and untapered, a linear wave leaves only the second-order terms.

    For eta = a cos(theta), Phi^s = b sin(theta), theta = kx - omega t, b = a g / omega, the
    linear parts cancel and the HOSM series to M = 2 (W^(2) as in test_hosm) leaves
    kinematic = -a b k^2 (1 - T1 T2) sin(2 theta) and
    dynamic = (b k)^2 (cos^2 theta - T1^2 sin^2 theta) / 2, T_n = tanh(n k d),
    up to third-order terms, i.e. relative errors O(ka).
    """
    k, x, t, dx, dt = periodic_wave_grid(4, 64, 48, 3, depth)
    omega = angular_frequency(k, depth)
    t1, t2 = math.tanh(k * depth), math.tanh(2 * k * depth)
    theta = k * x[:, None] - omega * t[None, :]
    for order in (2, 4):
        for steepness in (1e-2, 1e-3):
            a = steepness / k
            b = a * GRAVITY / omega
            eta, phis = travelling_wave(a, k, depth, x, t)
            kinematic, dynamic = fsbc_residuals(
                eta, phis, dx=dx, dt=dt, depth=depth, order=order, window_alpha=0.0
            )
            expected_kinematic = -a * b * k**2 * (1 - t1 * t2) * torch.sin(2 * theta)
            expected_dynamic = (
                0.5
                * (b * k) ** 2
                * (torch.cos(theta) ** 2 - t1**2 * torch.sin(theta) ** 2)
            )
            # What is left is third order: ka times the second-order scales.
            tolerance = 3 * steepness * max(a * b * k**2, (b * k) ** 2)
            assert (kinematic - expected_kinematic).abs().max().item() < tolerance
            assert (dynamic - expected_dynamic).abs().max().item() < tolerance
    # At M = 1 the linear parts cancel to rounding: relative to the linear terms (eta_t ~ a
    # omega, g eta ~ g a) the residual is only the O(ka) nonlinear products.
    steepness = 1e-6
    eta, phis = travelling_wave(steepness / k, k, depth, x, t)
    kinematic, dynamic = fsbc_residuals(
        eta, phis, dx=dx, dt=dt, depth=depth, order=1, window_alpha=0.0
    )
    assert kinematic.abs().max().item() < 2 * steepness * (steepness / k * omega)
    assert dynamic.abs().max().item() < 2 * steepness * (GRAVITY * steepness / k)


def test_linear_wave_residuals_are_small_with_tapers_on_a_nonperiodic_window():
    depth = 500.0
    k = 2 * math.pi / 150.0
    x = torch.arange(200, dtype=torch.float64) * 3.90625
    t = torch.arange(250, dtype=torch.float64) * 0.2
    omega = angular_frequency(k, depth)
    amplitude = 1e-3 / k
    eta, phis = travelling_wave(amplitude, k, depth, x, t, phase=1.1)
    kinematic, dynamic = fsbc_residuals(eta, phis, dx=3.90625, dt=0.2, depth=depth)
    kinematic_relative = central(kinematic).abs().max().item() / (amplitude * omega)
    dynamic_relative = central(dynamic).abs().max().item() / (GRAVITY * amplitude)
    print(
        f"\ntapered linear wave: kinematic {kinematic_relative:.2e}, dynamic {dynamic_relative:.2e} (relative)"
    )
    assert kinematic_relative < 0.05 and dynamic_relative < 0.05


def test_residuals_batched_dtype_and_gradient():
    depth, dx, dt = 80.0, 3.0, 0.25
    generator = torch.Generator().manual_seed(5)
    eta = 0.3 * torch.randn(2, 3, 24, 20, generator=generator, dtype=torch.float64)
    phis = 2.0 * torch.randn(2, 3, 24, 20, generator=generator, dtype=torch.float64)
    kinematic, dynamic = fsbc_residuals(eta, phis, dx=dx, dt=dt, depth=depth)
    assert kinematic.shape == dynamic.shape == eta.shape
    one_kinematic, one_dynamic = fsbc_residuals(
        eta[1, 0], phis[1, 0], dx=dx, dt=dt, depth=depth
    )
    torch.testing.assert_close(one_kinematic, kinematic[1, 0])
    torch.testing.assert_close(one_dynamic, dynamic[1, 0])
    single = fsbc_residuals(eta.float(), phis.float(), dx=dx, dt=dt, depth=depth)
    for low, high in zip(single, (kinematic, dynamic)):
        assert low.dtype == torch.float32
        torch.testing.assert_close(
            low.double(), high, rtol=1e-4, atol=1e-4 * high.abs().max().item()
        )

    small_eta = eta[0, 0, :8, :6].clone().requires_grad_()
    small_phis = phis[0, 0, :8, :6].clone().requires_grad_()
    assert torch.autograd.gradcheck(
        lambda e, p: fsbc_residuals(e, p, dx=dx, dt=dt, depth=depth),
        (small_eta, small_phis),
        fast_mode=True,
    )


def test_fsbc_residuals_reject_bad_input():
    field = torch.zeros(8, 6)
    with pytest.raises(PhysicsInputError, match="eta and phis must match"):
        fsbc_residuals(field, torch.zeros(8, 7), dx=1.0, dt=1.0, depth=10.0)
    with pytest.raises(PhysicsInputError, match="at least 2 dimensions"):
        fsbc_residuals(torch.zeros(8), torch.zeros(8), dx=1.0, dt=1.0, depth=10.0)
    with pytest.raises(PhysicsInputError, match="dt must be a positive finite float"):
        fsbc_residuals(field, field, dx=1.0, dt=-0.2, depth=10.0)
    with pytest.raises(PhysicsInputError, match="order must be an int >= 1"):
        fsbc_residuals(field, field, dx=1.0, dt=0.2, depth=10.0, order=0)


# --------------------------------------------------------------------------------------------
# fsbc_residuals on nonlinear HOSM simulations (the data the loss will see)
# --------------------------------------------------------------------------------------------

PAPER_DOMAIN, PAPER_POINTS, SAVED_POINTS, DEPTH, PEAK_WAVELENGTH, DT = (
    2000.0,
    512,
    500,
    500.0,
    150.0,
    0.2,
)
STEEPNESSES = (0.05, 0.10)


@pytest.fixture(scope="module")
def simulated_seas():
    """Paper-like seas (50 s instead of 100 s): 2000 m periodic, 512 points, 500 saved."""
    dx = PAPER_DOMAIN / PAPER_POINTS
    eta0, phis0 = linear_sea_state(
        PEAK_WAVELENGTH,
        list(STEEPNESSES),
        nx=PAPER_POINTS,
        dx=dx,
        depth=DEPTH,
        seed=[7, 7],
    )
    t_out = DT * torch.arange(250, dtype=torch.float64)
    # Thousands of small FFTs: on a shared CPU, intra-op threads spin and cost 30x the time.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        eta, phis = simulate(eta0, phis0, dx=dx, depth=DEPTH, order=4, t_out=t_out)
    finally:
        torch.set_num_threads(threads)
    return eta, phis, dx


def normalised_mean_squares(eta_saved, phis_saved, dx, n_norm, order=4):
    """Mean squared residuals on the central region divided by n_norm [m^2]."""
    kinematic, dynamic = fsbc_residuals(
        eta_saved, phis_saved, dx=dx, dt=DT, depth=DEPTH, order=order
    )
    return central(kinematic).square().mean().item() / n_norm, central(
        dynamic
    ).square().mean().item() / n_norm


@pytest.mark.parametrize("sea", [0, 1], ids=[f"eps={s}" for s in STEEPNESSES])
def test_simulated_sea_satisfies_the_surface_conditions_far_better_than_perturbed_fields(
    simulated_seas, sea
):
    eta_full, phis_full, dx = (
        v[sea] if isinstance(v, torch.Tensor) else v for v in simulated_seas
    )
    eta, phis = eta_full[:SAVED_POINTS], phis_full[:SAVED_POINTS]
    quarter_wavelength = round(PEAK_WAVELENGTH / 4 / dx)
    shifted = torch.roll(eta_full, quarter_wavelength, dims=0)[:SAVED_POINTS]
    # One normalisation for all, as N_norm comes from the measurements, not the prediction.
    n_norm = central(eta).square().mean().item()
    results = {
        "true eta, true phis": normalised_mean_squares(eta, phis, dx, n_norm),
        "true eta, true phis, M=1": normalised_mean_squares(
            eta, phis, dx, n_norm, order=1
        ),
        "true eta, linear phis": normalised_mean_squares(
            eta, linear_potential(eta, dx=dx, depth=DEPTH), dx, n_norm
        ),
        "eta shifted Lp/4": normalised_mean_squares(shifted, phis, dx, n_norm),
        "eta x2": normalised_mean_squares(2 * eta, phis, dx, n_norm),
        "eta x2, phis x2": normalised_mean_squares(2 * eta, 2 * phis, dx, n_norm),
    }
    print(
        f"\neps = {STEEPNESSES[sea]}: mean squared residual / mean(eta_true^2) on the central region"
    )
    for name, (kinematic, dynamic) in results.items():
        print(
            f"  {name:26s} kinematic {kinematic:.3e} 1/s^2   dynamic {dynamic:.3e} m^2/s^4"
        )
    true, linear = results["true eta, true phis"], results["true eta, linear phis"]
    for term in (0, 1):
        for perturbed in ("eta shifted Lp/4", "eta x2"):
            assert results[perturbed][term] > 100 * true[term]
            assert results[perturbed][term] > 20 * linear[term]
        # Doubling both fields keeps the linear terms balanced: what is left are the nonlinear
        # terms, which the residual resolves well above its error.
        assert results["eta x2, phis x2"][term] > 20 * true[term]
    # The HOSM series beyond linear theory is needed to balance the kinematic condition.
    assert results["true eta, true phis, M=1"][0] > 5 * true[0]


@pytest.mark.parametrize("sea", [0, 1], ids=[f"eps={s}" for s in STEEPNESSES])
def test_linear_potential_of_a_simulated_sea_is_close_to_the_true_one(
    simulated_seas, sea
):
    """Linear theory plus the taper miss Phi^s by a few percent in SSP (central region)."""
    eta_full, phis_full, dx = (
        simulated_seas[0][sea],
        simulated_seas[1][sea],
        simulated_seas[2],
    )
    eta, phis = eta_full[:SAVED_POINTS], phis_full[:SAVED_POINTS]
    tapered = ssp(
        central(linear_potential(eta, dx=dx, depth=DEPTH)), central(phis)
    ).item()
    untapered_periodic = ssp(
        central(
            linear_potential(eta_full, dx=dx, depth=DEPTH, window_alpha=0.0)[
                :SAVED_POINTS
            ]
        ),
        central(phis),
    ).item()
    print(
        f"\neps = {STEEPNESSES[sea]}: SSP(linear Phi^s, true Phi^s) = {tapered:.4f} "
        f"(without taper on the periodic domain: {untapered_periodic:.4f})"
    )
    assert untapered_periodic < tapered < 0.15


@pytest.mark.parametrize("sea", [0, 1], ids=[f"eps={s}" for s in STEEPNESSES])
def test_a_taper_ending_at_the_central_region_removes_most_of_the_linear_potential_bias(
    simulated_seas, sea
):
    """alpha = 0.5 for the potential: the dynamic residual of the true eta falls several-fold.

    The linear potential is non-local and its gain g / omega is largest at small k, where the
    abrupt 5 % taper leaks; a taper over the outer quarters (where the loss does not look)
    keeps the leakage small, and the true eta comes much closer to minimising the loss.
    """
    eta_full, phis_full, dx = (v[sea] if isinstance(v, torch.Tensor) else v for v in simulated_seas)
    eta, phis = eta_full[:SAVED_POINTS], phis_full[:SAVED_POINTS]
    n_norm = central(eta).square().mean().item()
    results = {}
    for alpha in (0.05, 0.5):
        potential = linear_potential(eta, dx=dx, depth=DEPTH, window_alpha=alpha)
        results[alpha] = (
            ssp(central(potential), central(phis)).item(),
            normalised_mean_squares(eta, potential, dx, n_norm)[1],
        )
    true_dynamic = normalised_mean_squares(eta, phis, dx, n_norm)[1]
    print(f"\neps = {STEEPNESSES[sea]}: (SSP(Phi^s), dynamic term) {results}, true Phi^s: {true_dynamic:.3e}")
    assert results[0.5][0] < 0.7 * results[0.05][0]
    assert results[0.5][1] < 0.3 * results[0.05][1]
    assert results[0.5][1] > true_dynamic  # linear theory still misses the nonlinear potential
