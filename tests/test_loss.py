"""The PINO loss (pinowave.training.loss.PINOLoss)."""

import math

import pytest
import torch

from pinowave.physics.dispersion import angular_frequency
from pinowave.physics.residuals import fsbc_residuals, linear_potential
from pinowave.physics.spectral import wavenumbers
from pinowave.physics.spectrum import linear_sea_state
from pinowave.sensors import buoy_indices, buoy_series
from pinowave.training.loss import LOSS_TERMS, LossInputError, PINOLoss

NX, NT, DX, DT, DEPTH = 96, 75, 4.0, 0.4, 200.0
SENSORS = buoy_indices(NX)


def linear_sea(steepness=0.06, seed=0, nx=NX, nt=NT):
    """A linear sea travelling towards +x, evolved exactly: eta (batch, nx, nt) [m]."""
    eta0, _ = linear_sea_state(90.0, steepness, nx=nx, dx=DX, depth=DEPTH, seed=seed)
    omega = angular_frequency(wavenumbers(nx, DX, dtype=torch.float64), DEPTH)
    t = torch.arange(nt, dtype=torch.float64) * DT
    modes = torch.fft.rfft(eta0, dim=-1).unsqueeze(-1) * torch.exp(
        -1j * omega[:, None] * t
    )
    return torch.fft.irfft(modes, n=nx, dim=-2)


def central_numpy(field):
    """The paper's central region, written out independently of the code."""
    nx, nt = field.shape[-2:]
    return field[
        ...,
        math.floor(0.25 * nx) : nx - math.floor(0.25 * nx),
        math.floor(0.04 * nt) : nt - math.floor(0.04 * nt),
    ]


@pytest.fixture
def sample():
    eta = linear_sea(seed=[1, 2])
    return eta, buoy_series(eta, SENSORS)


def test_terms_follow_the_corrected_paper_equations(sample):
    eta_true, eta_cal = sample
    generator = torch.Generator().manual_seed(0)
    eta = eta_true + 0.1 * torch.randn(
        eta_true.shape, generator=generator, dtype=torch.float64
    )
    terms = PINOLoss(DX, DT, DEPTH)(eta, eta_cal, SENSORS)
    assert set(terms) == set(LOSS_TERMS) and all(v.ndim == 0 for v in terms.values())

    # Independent transcription (numpy) of paper Eqs. 13-18 with the corrected residuals.
    kinematic, dynamic = (
        r.numpy()
        for r in fsbc_residuals(
            eta, linear_potential(eta, dx=DX, depth=DEPTH), dx=DX, dt=DT, depth=DEPTH
        )
    )
    eta_np = eta.numpy()
    cal_np = eta_cal.numpy()[..., 3 : NT - 3]  # floor(0.04 * 75) = 3
    n_norm = (cal_np**2).mean(axis=(1, 2))
    expected = {
        "sensor": ((eta_np[:, SENSORS.numpy(), 3 : NT - 3] - cal_np) ** 2).mean(
            axis=(1, 2)
        )
        / n_norm,
        "kinematic": (central_numpy(kinematic) ** 2).mean(axis=(1, 2)) / n_norm,
        "dynamic": (central_numpy(dynamic) ** 2).mean(axis=(1, 2)) / n_norm,
        "regularization": (
            cal_np.reshape(2, -1).std(axis=1, ddof=1)
            - central_numpy(eta_np).reshape(2, -1).std(axis=1, ddof=1)
        )
        ** 2
        / n_norm,
    }
    for name, per_sample in expected.items():
        assert terms[name].item() == pytest.approx(per_sample.mean(), rel=1e-10)
    total = (
        expected["sensor"]
        + expected["kinematic"]
        + expected["dynamic"]
        + 0.25 * expected["regularization"]
    )
    assert terms["loss"].item() == pytest.approx(total.mean(), rel=1e-10)


def test_sensor_term_of_an_offset_is_offset_squared_over_n_norm(sample):
    eta_true, eta_cal = sample
    offset = 0.3
    terms = PINOLoss(DX, DT, DEPTH)(eta_true + offset, eta_cal, SENSORS)
    n_norm = eta_cal[..., 3 : NT - 3].square().mean(dim=(1, 2))
    assert terms["sensor"].item() == pytest.approx(
        (offset**2 / n_norm).mean().item(), rel=1e-12
    )
    # The truth fits its own sensors exactly; a constant offset leaves the spread unchanged.
    truth_terms = PINOLoss(DX, DT, DEPTH)(eta_true, eta_cal, SENSORS)
    assert truth_terms["sensor"].item() == 0.0
    assert terms["regularization"].item() == pytest.approx(
        truth_terms["regularization"].item(), rel=1e-10
    )


def test_weights_scale_their_terms_only(sample):
    eta_true, eta_cal = sample
    eta = 1.3 * eta_true
    plain = PINOLoss(DX, DT, DEPTH)(eta, eta_cal, SENSORS)
    weights = {
        "sensor_weight": 2.0,
        "kinematic_weight": 0.5,
        "dynamic_weight": 0.0,
        "regularization_weight": 3.0,
    }
    weighted = PINOLoss(DX, DT, DEPTH, **weights)(eta, eta_cal, SENSORS)
    for name in ("sensor", "kinematic", "dynamic", "regularization"):
        torch.testing.assert_close(weighted[name], plain[name])
    expected = (
        2.0 * plain["sensor"] + 0.5 * plain["kinematic"] + 3.0 * plain["regularization"]
    )
    torch.testing.assert_close(weighted["loss"], expected)


def test_normalisation_makes_data_terms_amplitude_independent_and_batch_is_a_mean(
    sample,
):
    eta_true, eta_cal = sample
    loss_fn = PINOLoss(DX, DT, DEPTH)
    eta = eta_true + 0.05
    batch = loss_fn(eta, eta_cal, SENSORS)
    singles = [loss_fn(eta[i : i + 1], eta_cal[i : i + 1], SENSORS) for i in range(2)]
    for name in LOSS_TERMS:
        torch.testing.assert_close(
            batch[name], 0.5 * (singles[0][name] + singles[1][name])
        )
    louder = loss_fn(4.0 * eta, 4.0 * eta_cal, SENSORS)
    torch.testing.assert_close(louder["sensor"], batch["sensor"])
    torch.testing.assert_close(louder["regularization"], batch["regularization"])


def test_sensor_data_outside_the_central_time_window_is_ignored(sample):
    eta_true, eta_cal = sample
    loss_fn = PINOLoss(DX, DT, DEPTH)
    eta = 0.8 * eta_true
    altered = eta_cal.clone()
    altered[..., :3] += 5.0
    altered[..., NT - 3 :] -= 5.0
    for name, value in loss_fn(eta, eta_cal, SENSORS).items():
        torch.testing.assert_close(loss_fn(eta, altered, SENSORS)[name], value)
    altered[..., 3] += 5.0  # first step inside the window
    assert (
        loss_fn(eta, altered, SENSORS)["sensor"]
        > loss_fn(eta, eta_cal, SENSORS)["sensor"]
    )


def test_radar_case_one_calibration_buoy_and_per_sample_indices(sample):
    eta_true, _ = sample
    middle = int(SENSORS[2])
    loss_fn = PINOLoss(DX, DT, DEPTH)
    eta_cal = eta_true[:, [middle], :]
    shared = loss_fn(1.1 * eta_true, eta_cal, [middle])
    per_sample = loss_fn(1.1 * eta_true, eta_cal, torch.tensor([[middle], [middle]]))
    for name in LOSS_TERMS:
        torch.testing.assert_close(per_sample[name], shared[name])
    assert shared["sensor"].item() == pytest.approx(
        0.01, rel=1e-12
    )  # (1.1 - 1)^2 eta^2 / eta^2


def test_return_fields_gives_the_linear_potential_and_residual_fields(sample):
    eta_true, eta_cal = sample
    terms, fields = PINOLoss(DX, DT, DEPTH)(
        eta_true, eta_cal, SENSORS, return_fields=True
    )
    torch.testing.assert_close(
        fields["phis"], linear_potential(eta_true, dx=DX, depth=DEPTH)
    )
    assert fields["kinematic"].shape == fields["dynamic"].shape == eta_true.shape
    assert terms.keys() == set(LOSS_TERMS)


def test_float32_and_gradients(sample):
    eta_true, eta_cal = sample
    eta = (1.2 * eta_true).float().requires_grad_()
    terms = PINOLoss(DX, DT, DEPTH)(eta, eta_cal.float(), SENSORS)
    assert all(v.dtype == torch.float32 for v in terms.values())
    terms["loss"].backward()
    assert torch.isfinite(eta.grad).all() and eta.grad.abs().sum() > 0
    reference = PINOLoss(DX, DT, DEPTH)(1.2 * eta_true, eta_cal, SENSORS)
    for name in LOSS_TERMS:
        assert terms[name].item() == pytest.approx(
            reference[name].item(), rel=1e-3, abs=1e-9
        )


def test_adam_steps_lower_every_term():
    """Starting from a perturbed truth, 20 Adam steps on the total lower each term."""
    eta_true = linear_sea(steepness=0.05, seed=3, nx=64, nt=50)[None]
    sensors = buoy_indices(64)
    eta_cal = buoy_series(eta_true, sensors)
    generator = torch.Generator().manual_seed(1)
    x = torch.arange(64, dtype=torch.float64)[:, None]
    # A smooth, wave-like perturbation (mostly not a free wave) plus noise.
    perturbation = 0.3 * torch.cos(2 * math.pi * x / 20.0 + 0.7) + 0.1 * torch.randn(
        1, 64, 50, generator=generator, dtype=torch.float64
    )
    eta = torch.nn.Parameter(eta_true * 1.4 + perturbation)
    loss_fn = PINOLoss(DX, DT, DEPTH)
    before = {
        name: value.item() for name, value in loss_fn(eta, eta_cal, sensors).items()
    }
    optimiser = torch.optim.Adam([eta], lr=0.01)
    for _ in range(20):
        optimiser.zero_grad()
        loss_fn(eta, eta_cal, sensors)["loss"].backward()
        optimiser.step()
    after = {
        name: value.item() for name, value in loss_fn(eta, eta_cal, sensors).items()
    }
    print(
        "\n"
        + "\n".join(
            f"{name}: {before[name]:.4g} -> {after[name]:.4g}" for name in LOSS_TERMS
        )
    )
    for name in LOSS_TERMS:
        assert after[name] < before[name], name


@pytest.mark.parametrize(
    ("eta_shape", "cal_shape", "indices", "message"),
    [
        (
            (2, 16, 10),
            (2, 3, 9),
            [1, 2, 3],
            r"eta_cal must have shape \(batch=2, n_sensors >= 1, nt=10\)",
        ),
        ((2, 16, 10), (1, 3, 10), [1, 2, 3], "eta_cal must have shape"),
        ((16, 10), (3, 10), [1, 2, 3], r"eta must have shape \(batch, nx, nt\)"),
        (
            (2, 16, 10),
            (2, 3, 10),
            [1, 2],
            r"sensor_indices must have shape \(3,\) or \(2, 3\)",
        ),
        ((2, 16, 10), (2, 3, 10), [1, 2, 16], r"must lie in \[0, nx=16\)"),
        ((2, 16, 10), (2, 3, 10), [-1, 2, 3], r"must lie in \[0, nx=16\)"),
        ((2, 16, 10), (2, 3, 10), [1.0, 2.0, 3.0], "sensor_indices must be integers"),
    ],
)
def test_bad_inputs_raise_one_line_errors(eta_shape, cal_shape, indices, message):
    with pytest.raises(LossInputError, match=message):
        PINOLoss(DX, DT, DEPTH)(torch.ones(eta_shape), torch.ones(cal_shape), indices)


def test_zero_calibration_series_and_bad_settings_are_rejected():
    with pytest.raises(LossInputError, match="N_norm"):
        PINOLoss(DX, DT, DEPTH)(torch.ones(1, 16, 10), torch.zeros(1, 1, 10), [8])
    with pytest.raises(LossInputError, match="eta_cal must have the dtype"):
        PINOLoss(DX, DT, DEPTH)(
            torch.ones(1, 16, 10), torch.ones(1, 1, 10, dtype=torch.float64), [8]
        )
    with pytest.raises(
        LossInputError, match="regularization_weight = -0.25: must be a non-negative number"
    ):
        PINOLoss(DX, DT, DEPTH, regularization_weight=-0.25)
    with pytest.raises(LossInputError, match="dt = 0.0: must be a positive number"):
        PINOLoss(DX, 0.0, DEPTH)
    with pytest.raises(LossInputError, match=r"window_alpha = 1.5: must lie in \[0, 1\]"):
        PINOLoss(DX, DT, DEPTH, window_alpha=1.5)


def test_potential_window_alpha_defaults_to_the_paper_taper_and_is_validated():
    loss = PINOLoss(dx=4.0, dt=0.2, depth=500.0, window_alpha=0.1)
    assert loss.potential_window_alpha == 0.1
    assert PINOLoss(dx=4.0, dt=0.2, depth=500.0, potential_window_alpha=0.5).potential_window_alpha == 0.5
    with pytest.raises(LossInputError, match=r"potential_window_alpha = 1.5: must lie in \[0, 1\]"):
        PINOLoss(dx=4.0, dt=0.2, depth=500.0, potential_window_alpha=1.5)


def test_the_potential_taper_changes_only_the_potential_and_the_terms_built_on_it():
    torch.manual_seed(0)
    eta = torch.randn(2, 64, 40, dtype=torch.float64)
    cal, index = eta[:, [10, 30], :], [10, 30]
    paper, tapered = (
        PINOLoss(dx=4.0, dt=0.2, depth=500.0, potential_window_alpha=alpha)(eta, cal, index, return_fields=True)
        for alpha in (None, 0.5)
    )
    for term in ("sensor", "regularization"):
        torch.testing.assert_close(paper[0][term], tapered[0][term])
    expected = linear_potential(eta, dx=4.0, depth=500.0, window_alpha=0.5)
    torch.testing.assert_close(tapered[1]["phis"], expected)
    assert not torch.allclose(paper[1]["phis"], tapered[1]["phis"])


def test_deep_water_is_a_depth_and_nan_is_not():
    assert PINOLoss(DX, DT, float("inf")).depth == float("inf")
    with pytest.raises(LossInputError, match=r"PINOLoss: depth = nan: must be a positive number of metres"):
        PINOLoss(DX, DT, float("nan"))
    with pytest.raises(LossInputError, match=r"PINOLoss: order = True: must be an integer >= 1"):
        PINOLoss(DX, DT, DEPTH, order=True)


def _radar_observation(eta, shift_points=0):
    """The radar snapshots (every 5th time step) of ``eta``, on x measured from the antenna."""
    from pinowave.physics.spectral import spectral_derivative
    from pinowave.sensors import radar_intensity
    from pinowave.training.loss import RadarObservation

    x = torch.arange(NX, dtype=torch.float64) * DX
    index = torch.arange(0, NT, 5)
    snapshots = torch.roll(eta, shift_points, dims=-2)[..., index]
    slope = spectral_derivative(snapshots, DX, dim=-2)  # the sea is periodic on this grid
    return RadarObservation(radar_intensity(snapshots, x, slope=slope), index, x, 30.0)


def test_radar_term_is_small_on_the_true_sea_and_large_on_a_shifted_one(sample):
    eta, _ = sample
    calibration = eta[:, NX // 2 : NX // 2 + 1]
    at_calibration = torch.tensor([NX // 2])
    loss = PINOLoss(DX, DT, DEPTH, radar_weight=0.5)
    true_terms = loss(eta, calibration, at_calibration, radar=_radar_observation(eta))
    shifted_terms = loss(eta, calibration, at_calibration, radar=_radar_observation(eta, shift_points=5))
    assert set(true_terms) == set(LOSS_TERMS) | {"radar_image"}
    assert float(true_terms["radar_image"]) < 0.02
    assert float(shifted_terms["radar_image"]) > 0.3
    without = {name: value for name, value in true_terms.items() if name not in ("loss", "radar_image")}
    assert float(true_terms["loss"]) == pytest.approx(
        float(PINOLoss(DX, DT, DEPTH)(eta, calibration, at_calibration)["loss"]) + 0.5 * float(true_terms["radar_image"])
    )
    assert without.keys() == set(LOSS_TERMS) - {"loss"}


def test_radar_term_does_not_pull_a_shrinking_field_ever_harder(sample):
    # The image mismatch is blind to amplitude, so its gradient grows as 1 / amplitude; the
    # gate min(1, std(eta) / std(eta_cal)) keeps it at its full-amplitude size (ungated, it
    # grows 100x here).
    eta, _ = sample
    calibration = eta[:, NX // 2 : NX // 2 + 1]
    at_calibration = torch.tensor([NX // 2])
    observation = _radar_observation(eta, shift_points=5)

    def term_and_gradient_norm(loss, scale):
        field = (scale * eta).requires_grad_(True)
        term = loss(field, calibration, at_calibration, radar=observation)["radar_image"]
        (gradient,) = torch.autograd.grad(term, field)
        return float(term.detach()), float(gradient.norm())

    gated = PINOLoss(DX, DT, DEPTH, radar_weight=1.0, radar_amplitude_gate=True)
    (full_term, full_gradient), (small_term, small_gradient) = (term_and_gradient_norm(gated, s) for s in (1.0, 0.01))
    assert 0.3 < full_term and small_term < 0.05 * full_term
    assert 1 / 3 < small_gradient / full_gradient < 3
    ungated = PINOLoss(DX, DT, DEPTH, radar_weight=1.0)
    (_, full_gradient), (small_term, small_gradient) = (term_and_gradient_norm(ungated, s) for s in (1.0, 0.01))
    assert small_term == pytest.approx(full_term, rel=0.05)
    assert small_gradient / full_gradient > 30
    # validation sees the ungated term, or it would prefer small fields
    assert term_and_gradient_norm(gated.eval(), 0.01)[0] == pytest.approx(small_term)
    with pytest.raises(LossInputError, match="radar_amplitude_gate"):
        PINOLoss(DX, DT, DEPTH, radar_weight=1.0, radar_amplitude_gate=1)


def test_radar_term_needs_its_snapshots_and_a_valid_weight(sample):
    eta, _ = sample
    calibration, at_calibration = eta[:, :1], torch.tensor([0])
    with pytest.raises(LossInputError, match="radar_weight > 0 needs the radar snapshots"):
        PINOLoss(DX, DT, DEPTH, radar_weight=1.0)(eta, calibration, at_calibration)
    observation = _radar_observation(eta)
    from dataclasses import replace

    with pytest.raises(LossInputError, match="does not fit eta"):
        PINOLoss(DX, DT, DEPTH, radar_weight=1.0)(
            eta, calibration, at_calibration, radar=replace(observation, snapshot_index=observation.snapshot_index + NT)
        )
    with pytest.raises(LossInputError, match="radar_weight"):
        PINOLoss(DX, DT, DEPTH, radar_weight=-1.0)
    # without a weight the snapshots are not looked at
    assert "radar_image" not in PINOLoss(DX, DT, DEPTH)(eta, calibration, at_calibration, radar=observation)
