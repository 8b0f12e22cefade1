"""Buoys and radar (paper Sec. II.B, Eqs. 3-4) against geometry worked out by hand."""

import math

import numpy as np
import pytest
import torch

from pinowave.sensors import (
    SensorInputError,
    buoy_indices,
    buoy_series,
    nominal_incidence_angle,
    radar_image_mismatch,
    radar_intensity,
    radar_snapshots,
    shadow_mask,
    snapshot_stride,
    surface_slope,
    tilt_modulation,
)

PAPER_DX = 2000.0 / 512


def _grid(nx: int, dx: float = PAPER_DX, dtype=torch.float64) -> torch.Tensor:
    return torch.arange(nx, dtype=dtype) * dx


# ---------------------------------------------------------------- buoys


def test_buoy_indices_paper_layout():
    indices = buoy_indices(500)
    assert indices.tolist() == [125, 187, 249, 311, 374]
    # The paper quotes x_b = 488.76, 731.18, 973.61, 1216.03, 1462.37 m, the same indices on
    # its spacing of 3.9101 m; on 2000 m / 512 they lie within 0.15 % of those values.
    paper_x = np.array([488.76, 731.18, 973.61, 1216.03, 1462.37])
    np.testing.assert_allclose(indices.numpy() * PAPER_DX, paper_x, rtol=1.5e-3)
    np.testing.assert_allclose(paper_x / indices.numpy(), 3.9101, rtol=1e-4)


@pytest.mark.parametrize("nx", [12, 100, 244, 255, 500, 511])
@pytest.mark.parametrize("n_buoys", [1, 2, 3, 5, 7])
def test_buoy_indices_match_numpy_linspace(nx, n_buoys):
    first = math.floor(0.25 * nx)
    if n_buoys > nx - 2 * first:
        with pytest.raises(SensorInputError, match="n_buoys"):
            buoy_indices(nx, n_buoys)
        return
    expected = np.floor(np.linspace(first, nx - first - 1, n_buoys)).astype(np.int64)
    assert buoy_indices(nx, n_buoys).tolist() == expected.tolist()


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_buoy_indices_reject_bad_counts(bad):
    with pytest.raises(SensorInputError, match="buoy_indices"):
        buoy_indices(bad)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_buoy_series_picks_rows_batched(dtype):
    eta = torch.randn(3, 2, 40, 7, dtype=dtype)
    indices = buoy_indices(40, 3)
    series = buoy_series(eta, indices)
    assert series.shape == (3, 2, 3, 7) and series.dtype == dtype
    for k, i in enumerate(indices.tolist()):
        assert torch.equal(series[..., k, :], eta[..., i, :])


def test_buoy_series_rejects_out_of_range_indices():
    with pytest.raises(SensorInputError, match=r"\[0, 10\)"):
        buoy_series(torch.zeros(10, 4), torch.tensor([2, 10]))
    with pytest.raises(SensorInputError, match="integer"):
        buoy_series(torch.zeros(10, 4), torch.tensor([2.0]))


# ---------------------------------------------------------------- shadowing


def _brute_force_shadow(eta: np.ndarray, x: np.ndarray, antenna_height: float) -> np.ndarray:
    """Paper Eq. 4 literally: dark if any strictly nearer point has Theta' >= Theta."""
    theta = np.arctan2(x[:, None], antenna_height - eta)
    dark = np.zeros_like(eta, dtype=bool)
    for i in range(eta.shape[0]):
        for j in range(eta.shape[1]):
            dark[i, j] = bool((theta[:i, j] >= theta[i, j]).any())
    return dark


def test_flat_sea_has_no_shadow():
    x = _grid(500)
    assert not shadow_mask(torch.zeros(500, 3, dtype=torch.float64), x).any()


def test_single_tall_crest_shadows_the_trough_behind_it():
    x = _grid(200, dx=5.0)
    eta = torch.zeros(200, 1, dtype=torch.float64)
    crest = 60
    eta[crest, 0] = 3.0
    eta[crest + 1 : crest + 6, 0] = -1.0  # trough right behind the crest
    dark = shadow_mask(eta, x, antenna_height=20.0)[:, 0]
    assert not dark[: crest + 1].any(), "the crest and everything in front of it is lit"
    assert dark[crest + 1 : crest + 6].all(), "the trough behind the crest is dark"
    # Flat water far behind the crest is lit again once the ray from the antenna over the
    # crest top has come down to the still-water level: R / 20 >= 300 / 17.
    first_lit = int(np.ceil(300.0 / 17.0 * 20.0 / 5.0))
    assert dark[crest + 6 : first_lit].all()
    assert not dark[first_lit:].any()


def test_far_point_behind_tall_near_crest_is_dark():
    x = _grid(400, dx=5.0)
    eta = torch.full((400, 1), 0.5, dtype=torch.float64)
    eta[20, 0] = 19.5  # a near crest at R = 100 m almost as high as the antenna (20 m)
    eta[390, 0] = 4.0  # a distant crest, still below the ray over the near one
    dark = shadow_mask(eta, x, antenna_height=20.0)[:, 0]
    assert dark[390] and dark[21:].all()
    assert not dark[:21].any()


def test_point_never_shadows_itself_and_exact_ties_are_dark():
    x = torch.tensor([0.0, 10.0, 20.0], dtype=torch.float64)
    # Theta(10 m, eta=10) = atan(10/20) and Theta(20 m, eta=-10) = atan(20/40): the same angle
    eta = torch.tensor([[0.0], [10.0], [-10.0]], dtype=torch.float64)
    theta = nominal_incidence_angle(eta, x, antenna_height=30.0)
    assert theta[1, 0] == theta[2, 0]
    assert shadow_mask(eta, x, antenna_height=30.0)[:, 0].tolist() == [False, False, True]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_shadow_mask_matches_the_definition_on_random_seas(dtype):
    generator = torch.Generator().manual_seed(3)
    eta = 1.5 * torch.randn(2, 120, 6, generator=generator, dtype=torch.float64)
    x = _grid(120, dx=4.0)
    eta_in_dtype = eta.to(dtype)
    expected = np.stack([_brute_force_shadow(e.double().numpy(), x.numpy(), 12.0) for e in eta_in_dtype])
    mask = shadow_mask(eta_in_dtype, x.to(dtype), antenna_height=12.0)
    assert mask.shape == eta.shape and mask.dtype == torch.bool
    if dtype == torch.float64:
        assert np.array_equal(mask.numpy(), expected)
    else:  # Theta in float32 may only flip near-ties
        assert (mask.numpy() != expected).mean() < 0.01
    assert 0.05 < expected.mean() < 0.95, "the test sea must have both lit and dark points"


# ---------------------------------------------------------------- tilt


@pytest.mark.parametrize("c1, c2", [(1.0, 0.0), (2.5, 0.3)])
@pytest.mark.parametrize("antenna_height", [20.0, 45.0])
def test_tilt_on_flat_sea_is_cosine_of_nominal_angle(c1, c2, antenna_height):
    x = _grid(300)
    eta = torch.zeros(2, 300, 4, dtype=torch.float64)
    tilt = tilt_modulation(eta, x, antenna_height=antenna_height, c1=c1, c2=c2)
    nominal = torch.atan(x / antenna_height)[:, None]
    torch.testing.assert_close(tilt, (c1 * torch.cos(nominal) + c2).expand_as(tilt))


def test_tilt_on_inclined_plane_matches_vector_formula():
    x = _grid(50, dx=10.0)
    slope_value, offset = 0.08, -2.0
    eta = (slope_value * x + offset - 20.0)[:, None]  # stays well below the antenna
    tilt = tilt_modulation(eta, x, antenna_height=25.0)[:, 0].numpy()
    normal = np.array([-slope_value, 1.0])
    for i, xi in enumerate(x.numpy()):
        to_antenna = np.array([-xi, 25.0 - eta[i, 0].item()])
        cosine = normal @ to_antenna / (np.linalg.norm(normal) * np.linalg.norm(to_antenna))
        assert cosine > 0 and tilt[i] == pytest.approx(cosine, rel=1e-12)


def test_facets_facing_away_are_zero():
    x = _grid(100, dx=10.0)
    eta = torch.zeros(100, 1, dtype=torch.float64)
    # back faces steeper than the grazing ray, n.u = eta_x R + z_a < 0 for R > 30 / 0.5
    slope = torch.full_like(eta, -0.5)
    tilt = tilt_modulation(eta, x, antenna_height=30.0, c1=1.0, c2=0.7, slope=slope)[:, 0]
    facing_away = x * -0.5 + 30.0 < 0
    assert facing_away.any() and (~facing_away).any()
    assert (tilt[facing_away] == 0).all()
    assert (tilt[~facing_away] >= 0.7).all()


def test_radar_intensity_is_tilt_where_lit_and_zero_where_dark():
    generator = torch.Generator().manual_seed(1)
    eta = torch.randn(150, 5, generator=generator, dtype=torch.float64)
    x = _grid(150, dx=4.0)
    xi = radar_intensity(eta, x, antenna_height=15.0, c1=1.3, c2=0.1)
    dark = shadow_mask(eta, x, antenna_height=15.0)
    tilt = tilt_modulation(eta, x, antenna_height=15.0, c1=1.3, c2=0.1)
    assert dark.any() and (~dark).any()
    assert (xi[dark] == 0).all()
    assert torch.equal(xi[~dark], tilt[~dark])


def test_tilt_is_differentiable():
    eta = (0.3 * torch.randn(40, 3, dtype=torch.float64)).requires_grad_()
    tilt_modulation(eta, _grid(40, dx=5.0), antenna_height=10.0).sum().backward()
    assert torch.isfinite(eta.grad).all() and eta.grad.abs().sum() > 0


def test_surface_slope_second_order_accuracy():
    errors = []
    for nx in (200, 400):
        x = torch.linspace(0.0, 300.0, nx, dtype=torch.float64)
        k = 2 * math.pi / 100.0
        eta = torch.sin(k * x)[:, None]
        errors.append((surface_slope(eta, x)[:, 0] - k * torch.cos(k * x)).abs().max().item())
    assert errors[1] < errors[0] / 3.5  # second order: about a factor 4 per halving of dx


# ---------------------------------------------------------------- snapshots


def test_snapshots_every_rotation_paper_numbers():
    assert snapshot_stride(0.2, 2.0) == 10
    generator = torch.Generator().manual_seed(0)
    eta = 0.5 * torch.randn(2, 64, 500, generator=generator, dtype=torch.float64)
    x = _grid(64)
    snapshots = radar_snapshots(eta, x, dt=0.2, interval=2.0, antenna_height=30.0)
    assert snapshots.shape == (2, 64, 50)
    full = radar_intensity(eta, x, antenna_height=30.0)
    torch.testing.assert_close(snapshots, full[..., ::10])


def test_snapshot_noise_is_seeded():
    eta = torch.zeros(1, 200, 20, dtype=torch.float64)
    x = _grid(200)

    def noisy(seed):
        return radar_snapshots(
            eta, x, dt=0.5, interval=1.0, noise_std=0.1, generator=torch.Generator().manual_seed(seed)
        )

    clean = radar_snapshots(eta, x, dt=0.5, interval=1.0)
    assert torch.equal(noisy(4), noisy(4))
    assert not torch.equal(noisy(4), noisy(5))
    assert (noisy(4) - clean).std().item() == pytest.approx(0.1, rel=0.05)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_snapshots_keep_dtype_and_batch_consistency(dtype):
    generator = torch.Generator().manual_seed(2)
    eta = (0.8 * torch.randn(3, 80, 12, generator=generator, dtype=torch.float64)).to(dtype)
    x = _grid(80, dtype=dtype)
    batched = radar_snapshots(eta, x, dt=0.25, interval=0.5, antenna_height=20.0)
    assert batched.dtype == dtype
    for i in range(3):
        torch.testing.assert_close(batched[i], radar_snapshots(eta[i], x, dt=0.25, interval=0.5, antenna_height=20.0))


def test_radar_rejects_bad_geometry_and_timing():
    x = _grid(30)
    with pytest.raises(SensorInputError, match="not a multiple"):
        snapshot_stride(0.2, 0.5)
    with pytest.raises(SensorInputError, match="antenna height"):
        radar_intensity(torch.full((30, 2), 31.0, dtype=torch.float64), x, antenna_height=30.0)
    with pytest.raises(SensorInputError, match="antenna"):
        radar_intensity(torch.zeros(30, 2, dtype=torch.float64), x + 5.0, antenna_x=10.0)
    with pytest.raises(SensorInputError, match="shape"):
        shadow_mask(torch.zeros(31, 2), x)
    with pytest.raises(SensorInputError, match="noise_std"):
        radar_snapshots(torch.zeros(30, 2), x, dt=1.0, interval=1.0, noise_std=-1.0)


# ---------------------------------------------------------------- radar-image mismatch


def _linear_sea_snapshots(shift: float = 0.0, nx: int = 500, n_snapshots: int = 20):
    """Three linear deep-water waves travelling towards +x at snapshot times 0, 2, ... s:
    eta and its exact slope, ``(1, nx, n_snapshots)``, on x from the antenna."""
    x = _grid(nx)
    t = 2.0 * torch.arange(n_snapshots, dtype=torch.float64)
    eta = torch.zeros(nx, n_snapshots, dtype=torch.float64)
    slope = torch.zeros_like(eta)
    for amplitude, wavelength, phase in ((1.0, 150.0, 0.3), (0.5, 110.0, 2.0), (0.3, 80.0, 4.1)):
        k = 2 * math.pi / wavelength
        omega = math.sqrt(9.81 * k)
        theta = k * (x[:, None] - shift) - omega * t[None, :] + phase
        eta += amplitude * torch.cos(theta)
        slope -= amplitude * k * torch.sin(theta)
    return x, eta[None], slope[None]


def _observed(eta, slope, x, c1=1.0, c2=0.0):
    return radar_intensity(eta, x, c1=c1, c2=c2, slope=slope)


def test_radar_image_mismatch_vanishes_on_the_true_sea_whatever_the_calibration():
    x, eta, slope = _linear_sea_snapshots()
    central = slice(125, 375)
    plain = radar_image_mismatch(eta, _observed(eta, slope, x), x, rows=central)
    calibrated = radar_image_mismatch(eta, _observed(eta, slope, x, c1=2.5, c2=0.4), x, rows=central)
    assert plain.shape == (1,)
    assert float(plain) < 1e-3
    assert float(calibrated) == pytest.approx(float(plain), abs=1e-9)


def test_radar_image_mismatch_sees_the_phase_but_hardly_the_amplitude():
    x, eta, slope = _linear_sea_snapshots()
    observed = _observed(eta, slope, x)
    central = slice(125, 375)
    _, shifted, _ = _linear_sea_snapshots(shift=150.0 / 4)
    quarter = radar_image_mismatch(shifted, observed, x, rows=central)
    mirror = radar_image_mismatch(-eta, observed, x, rows=central)
    halved = radar_image_mismatch(0.5 * eta, observed, x, rows=central)
    assert float(quarter) > 0.5
    assert float(mirror) > 1.5
    assert float(halved) < 0.02  # the amplitude is the calibration buoy's business


def test_radar_image_mismatch_stays_informative_with_receiver_noise():
    x, eta, slope = _linear_sea_snapshots()
    observed = _observed(eta, slope, x)
    noise_std = 0.05 * float(observed.max() - observed.min())
    generator = torch.Generator().manual_seed(0)
    noisy = observed + noise_std * torch.randn(observed.shape, generator=generator, dtype=observed.dtype)
    _, shifted, _ = _linear_sea_snapshots(shift=150.0 / 4)
    central = slice(125, 375)
    true_value = float(radar_image_mismatch(eta, noisy, x, rows=central))
    assert true_value < 0.5 * float(radar_image_mismatch(shifted, noisy, x, rows=central))


def test_radar_image_mismatch_has_gradients_and_rejects_bad_shapes():
    x, eta, slope = _linear_sea_snapshots()
    observed = _observed(eta, slope, x)
    _, guess, _ = _linear_sea_snapshots(shift=10.0)
    guess = guess.clone().requires_grad_(True)
    radar_image_mismatch(guess, observed, x, rows=slice(125, 375)).sum().backward()
    assert torch.isfinite(guess.grad).all() and float(guess.grad.abs().max()) > 0
    with pytest.raises(SensorInputError, match="radar_image_mismatch"):
        radar_image_mismatch(eta, observed[..., :-1], x)
    with pytest.raises(SensorInputError, match="radar_image_mismatch: x"):
        radar_image_mismatch(eta, observed, x[:-1])
