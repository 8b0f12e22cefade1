"""Tests of pinowave.models: the PINO (paper Fig. 2), its Fourier layers and its weight count."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from pinowave.models import PINO, FourierLayer, PINOError, SpectralConv2d, count_weights
from pinowave.models.spectral import truncated_rfft

REPO_ROOT = Path(__file__).resolve().parent.parent
TABLE_NAME = "paper_hyperparameter_tables.csv"
SENSORS_OF_TABLE_CASE = {"A": ("buoy", 5), "B": ("radar", 50)}  # paper Sec. III


def _hyperparameter_table() -> Path | None:
    """The paper's Tables A1/A2 as CSV: ``$PINOWAVE_SHARED/reference``, else ``shared/`` beside
    the clone (CI's layout), found from this file or from the working directory."""
    candidates = []
    if os.environ.get("PINOWAVE_SHARED"):
        candidates.append(
            Path(os.environ["PINOWAVE_SHARED"]) / "reference" / TABLE_NAME
        )
    candidates += [
        REPO_ROOT.parent / "shared" / "reference" / TABLE_NAME,
        Path.cwd().parent / "shared" / "reference" / TABLE_NAME,
    ]
    return next((path for path in candidates if path.is_file()), None)


def _table_rows() -> list:
    table = _hyperparameter_table()
    if table is None:
        reason = f"{TABLE_NAME} not found (set PINOWAVE_SHARED to the shared/ folder)"
        return [
            pytest.param(None, marks=pytest.mark.skip(reason=reason), id="table-absent")
        ]
    with table.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    return [
        pytest.param(
            row, id=f"{row['case']}-L{row['layers']}-m{row['modes']}-w{row['width']}"
        )
        for row in rows
    ]


def closed_form_weights(n_sensors: int, layers: int, modes: int, width: int) -> int:
    """Weight count of FACTS.md for nx = nt = 500, padding 12."""
    return (
        500 * (n_sensors + 1)
        + 2 * width
        + layers * (4 * width**2 * modes**2 + width**2 + width)
        + 128 * width
        + 4289
    )


# --- independent reference implementations (explicit DFT sums, authors' layer order) ---


def naive_spectral_conv(latent: torch.Tensor, conv: SpectralConv2d) -> torch.Tensor:
    """SpectralConv2d by explicit DFT sums, without torch.fft.

    Forward DFT on the kept modes, per-mode channel mixing with the authors' weight layout
    ``(in, out, kx, kt)``, and the inverse of a one-sided spectrum along t: modes other than
    0 and the Nyquist one stand for themselves and their conjugate, hence weight 2.
    """
    _, _, nx, nt = latent.shape
    modes, time_modes, counter_modes = conv.modes, conv.time_modes, conv.counter_modes
    dtype = torch.complex128
    kx = torch.cat([torch.arange(counter_modes), torch.arange(nx - modes, nx)]).to(
        torch.float64
    )
    kt = torch.arange(time_modes, dtype=torch.float64)
    n = torch.arange(nx, dtype=torch.float64)
    j = torch.arange(nt, dtype=torch.float64)
    forward_x = torch.exp(-2j * math.pi * torch.outer(kx, n) / nx).to(dtype)
    forward_t = torch.exp(-2j * math.pi * torch.outer(kt, j) / nt).to(dtype)
    spectrum = torch.einsum("kn,binj,lj->bikl", forward_x, latent.to(dtype), forward_t)
    weights = [
        torch.view_as_complex(w.to(torch.float64)).permute(2, 3, 0, 1)
        for w in (conv.weight_kx_nonnegative, conv.weight_kx_negative)
    ]
    mixed = torch.cat(
        [
            torch.einsum("bixy,ioxy->boxy", spectrum[:, :, :counter_modes], weights[0]),
            torch.einsum("bixy,ioxy->boxy", spectrum[:, :, counter_modes:], weights[1]),
        ],
        dim=2,
    )
    multiplicity = torch.full((time_modes,), 2.0, dtype=torch.float64)
    multiplicity[0] = 1.0
    if nt % 2 == 0 and time_modes == nt // 2 + 1:
        multiplicity[-1] = 1.0
    inverse_x = torch.exp(2j * math.pi * torch.outer(n, kx) / nx).to(dtype)
    inverse_t = (torch.exp(2j * math.pi * torch.outer(j, kt) / nt) * multiplicity).to(
        dtype
    )
    return torch.einsum("nk,bokl,jl->bonj", inverse_x, mixed, inverse_t).real / (
        nx * nt
    )


def reference_pino_forward(model: PINO, measurements: torch.Tensor) -> torch.Tensor:
    """The PINO forward pass written the straightforward way (channel-last Linear layers,
    Conv2d for the 1x1 path, Q as three Linear layers, spectral path by explicit DFT)."""
    if model.case == "buoy":
        field = model.lift_sensors(measurements.transpose(1, 2)).transpose(1, 2)
    else:
        field = model.lift_sensors(measurements)
    latent = model.lift_channels(field.unsqueeze(-1)).permute(0, 3, 1, 2)
    latent = F.pad(latent, [0, model.time_padding, 0, model.padding])
    for layer in model.fourier_layers:
        pointwise = F.conv2d(
            latent, layer.pointwise_weight[:, :, None, None], layer.pointwise_bias
        )
        latent = F.gelu(naive_spectral_conv(latent, layer.spectral) + pointwise)
    latent = latent[..., : model.nx, : model.nt].permute(0, 2, 3, 1)
    return model.project(latent).squeeze(-1)


def small_pino(case: str, nx: int, nt: int, **overrides) -> PINO:
    config = {
        "n_sensors": 3,
        "nx": nx,
        "nt": nt,
        "layers": 2,
        "modes": 4,
        "width": 3,
        "padding": 3,
    }
    config.update(overrides)
    return PINO(case, **config)


def sample_input(
    model: PINO, batch: int = 2, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    return torch.randn(batch, *model.input_shape, dtype=dtype)


SIZES = [(16, 12), (17, 13), (20, 15)]  # (nx, nt): even, odd, mixed


# --- shapes, dtypes, devices ---


@pytest.mark.parametrize("case", ["buoy", "radar"])
@pytest.mark.parametrize(("nx", "nt"), SIZES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_output_shape_and_dtype(case, nx, nt, dtype):
    model = small_pino(case, nx, nt, dtype=dtype)
    measurements = sample_input(model, batch=3, dtype=dtype)
    eta = model(measurements)
    assert eta.shape == (3, nx, nt)
    assert eta.dtype == dtype
    assert torch.isfinite(eta).all()


@pytest.mark.parametrize("case", ["buoy", "radar"])
def test_input_shape_follows_case(case):
    model = small_pino(case, 16, 12, n_sensors=5)
    assert model.input_shape == ((5, 12) if case == "buoy" else (16, 5))


@pytest.mark.parametrize("case", ["buoy", "radar"])
@pytest.mark.parametrize(
    ("nx", "nt", "padding", "time_padding"),
    [(16, 12, 3, None), (15, 17, 0, None), (14, 9, 2, None), (16, 12, 3, 0), (15, 13, 1, 5)],
)
def test_forward_matches_reference_implementation(case, nx, nt, padding, time_padding):
    model = small_pino(case, nx, nt, padding=padding, time_padding=time_padding, dtype=torch.float64)
    assert model.time_padding == (padding if time_padding is None else time_padding)
    measurements = sample_input(model, dtype=torch.float64)
    torch.testing.assert_close(
        model(measurements),
        reference_pino_forward(model, measurements),
        rtol=1e-10,
        atol=1e-12,
    )


def test_time_modes_default_to_modes_and_must_fit_the_padded_time_axis():
    # the paper's layout: modes per axis, so the weight counts of Tables A1/A2 stay as they are
    same = small_pino("buoy", 16, 12, modes=4, padding=3)
    assert same.time_modes is None and same.fourier_layers[0].spectral.time_modes == 4
    along_dispersion = small_pino("buoy", 16, 12, modes=6, padding=4, time_modes=2)
    assert along_dispersion.fourier_layers[0].spectral.weight_kx_nonnegative.shape[:2] == (6, 2)
    assert along_dispersion(torch.randn(2, 3, 12)).shape == (2, 16, 12)
    with pytest.raises(PINOError, match=r"time_modes=9 does not fit t: needs time_modes <= \(nt \+ time_padding\)//2 \+ 1 = 8"):
        small_pino("buoy", 16, 12, modes=4, padding=3, time_modes=9)
    with pytest.raises(PINOError, match="time_modes"):
        small_pino("buoy", 16, 12, time_modes=0)


def test_time_padding_bounds_the_time_modes():
    # 12 + 3 = 15 padded points hold 8 t-modes; 12 + 0 hold only 7
    assert small_pino("buoy", 16, 12, modes=8, padding=3).modes == 8
    with pytest.raises(PINOError, match=r"does not fit t: needs modes <= \(nt \+ time_padding\)//2 \+ 1 = 7"):
        small_pino("buoy", 16, 12, modes=8, padding=3, time_padding=0)
    with pytest.raises(PINOError, match="time_padding"):
        small_pino("buoy", 16, 12, time_padding=-1)


def test_float32_agrees_with_float64_after_double():
    model = small_pino("buoy", 16, 12)
    measurements = sample_input(model)
    eta32 = model(measurements)
    eta64 = model.double()(measurements.double())
    assert model.fourier_layers[0].spectral.weight_kx_nonnegative.dtype == torch.float64
    torch.testing.assert_close(eta32.double(), eta64, rtol=1e-4, atol=1e-5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("case", ["buoy", "radar"])
def test_cuda_matches_cpu(case):
    model = small_pino(case, 16, 12, dtype=torch.float64)
    measurements = sample_input(model, dtype=torch.float64)
    eta_cpu = model(measurements)
    eta_cuda = model.cuda()(measurements.cuda())
    torch.testing.assert_close(eta_cuda.cpu(), eta_cpu, rtol=1e-10, atol=1e-12)


def test_meta_device_builds_without_memory():
    with torch.device("meta"):
        model = PINO()
    assert model.lift_sensors.weight.is_meta
    assert count_weights(model) == closed_form_weights(5, 3, 128, 32)
    model = PINO("radar", 50, width=64, device="meta")
    assert all(parameter.is_meta for parameter in model.parameters())


# --- weight count (paper Tables A1/A2) ---


@pytest.mark.parametrize("row", _table_rows())
def test_count_weights_matches_paper_table(row):
    case, n_sensors = SENSORS_OF_TABLE_CASE[row["case"]]
    layers, modes, width = int(row["layers"]), int(row["modes"]), int(row["width"])
    model = PINO(case, n_sensors, 500, 500, layers, modes, width, 12, device="meta")
    counted = count_weights(model)
    assert counted == closed_form_weights(n_sensors, layers, modes, width)
    if row[
        "weights"
    ]:  # the paper leaves the count out of some rows that did not fit a GPU
        assert counted == int(row["weights"])


def test_count_weights_counts_complex_twice_and_skips_frozen():
    module = nn.Module()
    module.complex_weight = nn.Parameter(torch.zeros(3, 4, dtype=torch.complex64))
    module.real_weight = nn.Parameter(torch.zeros(5))
    module.frozen = nn.Parameter(torch.zeros(7), requires_grad=False)
    assert count_weights(module) == 2 * 12 + 5


@pytest.mark.parametrize(("nx", "nt", "padding"), [(20, 15, 3), (9, 11, 0)])
def test_count_weights_of_small_model(nx, nt, padding):
    width, modes, layers, n_sensors = 3, 2, 2, 4
    model = PINO("radar", n_sensors, nx, nt, layers, modes, width, padding)
    expected = (
        nt * (n_sensors + 1)
        + 2 * width
        + layers * (4 * width**2 * modes**2 + width**2 + width)
        + 128 * width
        + 4289
    )
    assert count_weights(model) == expected


# --- gradients ---


@pytest.mark.parametrize("case", ["buoy", "radar"])
def test_gradients_reach_every_parameter(case):
    model = small_pino(case, 17, 12)
    measurements = sample_input(model)
    (model(measurements) * torch.randn(2, 17, 12)).sum().backward()
    for name, parameter in model.named_parameters():
        assert parameter.grad is not None, name
        assert torch.isfinite(parameter.grad).all(), name
        assert parameter.grad.abs().max() > 0, name


@pytest.mark.parametrize("case", ["buoy", "radar"])
def test_gradients_match_reference_implementation(case):
    model = small_pino(case, 14, 11, dtype=torch.float64)
    measurements = sample_input(model, dtype=torch.float64)
    weights = torch.randn(2, 14, 11, dtype=torch.float64)
    parameters = list(model.parameters())
    ours = torch.autograd.grad((model(measurements) * weights).sum(), parameters)
    reference = torch.autograd.grad(
        (reference_pino_forward(model, measurements) * weights).sum(), parameters
    )
    for (name, _), got, expected in zip(model.named_parameters(), ours, reference):
        torch.testing.assert_close(got, expected, rtol=1e-9, atol=1e-12, msg=name)


@pytest.mark.parametrize(
    ("length", "n_modes"), [(8, 3), (8, 5), (9, 5), (9, 1), (7, 4)]
)
def test_truncated_rfft_value_and_gradient(length, n_modes):
    signal = torch.randn(2, 3, length, dtype=torch.float64, requires_grad=True)
    torch.testing.assert_close(
        truncated_rfft(signal, n_modes), torch.fft.rfft(signal, dim=-1)[..., :n_modes]
    )
    assert torch.autograd.gradcheck(lambda s: truncated_rfft(s, n_modes), (signal,))
    assert torch.autograd.gradgradcheck(lambda s: truncated_rfft(s, n_modes), (signal,))


# --- the spectral layer against explicit DFT sums ---


@pytest.mark.parametrize(
    ("nx", "nt", "modes", "time_modes", "counter_modes"),
    [
        (12, 10, 3, None, None),
        (11, 9, 4, None, None),
        (8, 10, 4, None, None),  # 2*modes == nx: all x-modes kept
        (10, 8, 5, None, None),  # modes == nt//2 + 1: the t Nyquist frequency kept
        (9, 7, 4, None, None),  # odd: modes == nt//2 + 1 without a Nyquist frequency
        (12, 10, 5, 2, None),  # more x-modes than t-modes (waves: along their dispersion relation)
        (12, 10, 2, 6, None),  # fewer, up to the t Nyquist frequency
        (12, 10, 7, 3, 2),  # more modes towards +x than towards -x
        (12, 10, 2, None, 5),  # and the other way round
        (11, 9, 8, 4, 3),  # modes + counter_modes == nx: all x-modes kept
        (12, 10, 6, 4, 1),  # towards -x only the zero mode (which carries the bias)
    ],
)
def test_spectral_conv_matches_naive_dft(nx, nt, modes, time_modes, counter_modes):
    conv = SpectralConv2d(width=3, modes=modes, time_modes=time_modes, counter_modes=counter_modes, dtype=torch.float64)
    assert conv.weight_kx_negative.shape == (modes, time_modes or modes, 3, 3, 2)
    assert conv.weight_kx_nonnegative.shape == (counter_modes or modes, time_modes or modes, 3, 3, 2)
    # symmetric weights would hide a wrong pairing of modes and weights
    nn.init.normal_(conv.weight_kx_nonnegative)
    nn.init.normal_(conv.weight_kx_negative)
    latent = torch.randn(2, 3, nx, nt, dtype=torch.float64)
    bias = torch.randn(3, dtype=torch.float64)
    expected = naive_spectral_conv(latent, conv)
    torch.testing.assert_close(conv(latent), expected, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(
        conv(latent, bias=bias), expected + bias[:, None, None], rtol=1e-10, atol=1e-12
    )


def test_the_negative_x_modes_carry_the_waves_travelling_towards_plus_x():
    # With one non-negative x-mode (the mean) and unit weights, the layer keeps a wave
    # cos(k x - omega t) that travels towards +x and removes its mirror cos(k x + omega t).
    nx, nt, width = 16, 12, 2
    conv = SpectralConv2d(width=width, modes=6, time_modes=4, counter_modes=1, dtype=torch.float64)
    identity = torch.zeros_like(conv.weight_kx_negative)
    identity[..., 0] = torch.eye(width, dtype=torch.float64)
    with torch.no_grad():
        conv.weight_kx_negative.copy_(identity)
        conv.weight_kx_nonnegative.copy_(identity[:1])
    x = torch.arange(nx, dtype=torch.float64)[:, None] * (2 * math.pi / nx)
    t = torch.arange(nt, dtype=torch.float64)[None, :] * (2 * math.pi / nt)
    towards_plus_x = torch.cos(3 * x - 2 * t).expand(1, width, nx, nt)
    towards_minus_x = torch.cos(3 * x + 2 * t).expand(1, width, nx, nt)
    torch.testing.assert_close(conv(towards_plus_x), towards_plus_x, rtol=0, atol=1e-12)
    torch.testing.assert_close(conv(towards_minus_x), torch.zeros_like(towards_minus_x), rtol=0, atol=1e-12)


def test_counter_modes_default_to_modes_and_must_fit_the_padded_x_axis():
    paper = small_pino("buoy", 16, 12, modes=4, padding=3)
    assert paper.counter_modes is None and paper.fourier_layers[0].spectral.counter_modes == 4
    directional = small_pino("buoy", 16, 12, modes=8, counter_modes=2, padding=3, time_modes=3)
    spectral = directional.fourier_layers[0].spectral
    assert spectral.weight_kx_negative.shape[:2] == (8, 3)
    assert spectral.weight_kx_nonnegative.shape[:2] == (2, 3)
    # the paper's 4 w^2 m^2 per layer becomes 2 w^2 (modes + counter_modes) time_modes
    assert count_weights(directional) - count_weights(small_pino("buoy", 16, 12, modes=4, padding=3, time_modes=3)) == (
        2 * 2 * 3**2 * ((8 + 2) - (4 + 4)) * 3
    )
    assert directional(torch.randn(2, 3, 12)).shape == (2, 16, 12)
    with pytest.raises(
        PINOError, match=r"modes=12 and counter_modes=8 do not fit x: needs modes \+ counter_modes = 20 <= nx \+ padding = 19"
    ):
        small_pino("buoy", 16, 12, modes=12, counter_modes=8, padding=3, time_modes=3)
    with pytest.raises(PINOError, match="counter_modes"):
        small_pino("buoy", 16, 12, counter_modes=0)


def test_fourier_layer_is_gelu_of_spectral_plus_pointwise():
    layer = FourierLayer(SpectralConv2d(width=4, modes=3, dtype=torch.float64))
    latent = torch.randn(2, 4, 9, 8, dtype=torch.float64)
    pointwise = F.conv2d(
        latent, layer.pointwise_weight[:, :, None, None], layer.pointwise_bias
    )
    expected = F.gelu(naive_spectral_conv(latent, layer.spectral) + pointwise)
    torch.testing.assert_close(layer(latent), expected, rtol=1e-10, atol=1e-12)


# --- initialisation and determinism ---


@torch.no_grad()
def test_initialisation_as_the_authors():
    width = 8
    model = PINO("buoy", 5, 40, 30, layers=2, modes=6, width=width, padding=4)
    for linear in [model.lift_sensors, model.lift_channels, *model.project]:
        assert torch.all(linear.bias == 1e-4)
        fan_in, fan_out = linear.weight.shape[1], linear.weight.shape[0]
        xavier_std = math.sqrt(2.0 / (fan_in + fan_out))
        # loose bounds: the sample std of >= 8 Gaussian draws, far from 0.1x or 10x
        assert 0.3 * xavier_std < linear.weight.std() < 3 * xavier_std
    for layer in model.fourier_layers:
        for weight in (
            layer.spectral.weight_kx_nonnegative,
            layer.spectral.weight_kx_negative,
        ):
            assert weight.min() >= 0 and weight.max() < 1 / width**2
            assert weight.mean().item() == pytest.approx(0.5 / width**2, rel=0.05)
        bound = 1 / math.sqrt(width)
        assert layer.pointwise_weight.abs().max() <= bound
        assert layer.pointwise_bias.abs().max() <= bound


def test_reset_parameters_draws_anew():
    model = small_pino("radar", 16, 12)
    before = [parameter.detach().clone() for parameter in model.parameters()]
    model.reset_parameters()
    for (name, parameter), old in zip(model.named_parameters(), before):
        if name.endswith("bias") and torch.all(old == 1e-4):
            continue  # constant by design
        assert not torch.equal(parameter, old), name


@pytest.mark.parametrize("case", ["buoy", "radar"])
def test_deterministic_under_seed(case):
    def build_and_run(seed):
        torch.manual_seed(seed)
        model = small_pino(case, 16, 13)
        return model, model(sample_input(model))

    model_a, eta_a = build_and_run(7)
    model_b, eta_b = build_and_run(7)
    _, eta_c = build_and_run(8)
    for parameter_a, parameter_b in zip(model_a.parameters(), model_b.parameters()):
        assert torch.equal(parameter_a, parameter_b)
    assert torch.equal(eta_a, eta_b)
    assert not torch.allclose(eta_a, eta_c)


def _buoy_series(nt: int, dt: float) -> torch.Tensor:
    """Three buoys' band-limited records (periods 17-40 s), ``(1, 3, nt)`` float64."""
    t = torch.arange(nt, dtype=torch.float64) * dt
    components = ((1 / 40, 0.3), (1 / 25, 1.0), (1 / 17, 2.0))
    return torch.stack(
        [sum(torch.cos(2 * math.pi * f * t + phase * (buoy + 1)) for f, phase in components) for buoy in range(3)]
    ).unsqueeze(0)


@pytest.mark.parametrize("seed", [0, 1])
def test_refined_time_grid_gives_the_trained_grid_output_at_the_shared_instants(seed):
    # The padded record must keep its length in seconds: padding the finer grid by the trained
    # number of steps (a shorter record, other t-mode frequencies) is 10-40x further off.
    torch.manual_seed(seed)
    nt, refinement = 48, 4
    model = PINO("buoy", n_sensors=3, nx=32, nt=nt, layers=2, modes=6, width=8, padding=4, time_padding=16).double()
    with torch.no_grad():
        coarse = model(_buoy_series(nt, 1.0))
        model.refine_time(nt * refinement, refinement)
        fine = model(_buoy_series(nt * refinement, 1.0 / refinement))
    assert fine.shape == (1, 32, nt * refinement)
    assert model.time_padding == 16 * refinement
    assert float((fine[..., ::refinement] - coarse).norm() / coarse.norm()) < 5e-4


def test_refine_time_refuses_radar_models_and_grids_beyond_the_padded_record():
    with pytest.raises(PINOError, match="cannot refine its time grid"):
        small_pino("radar", 16, 12).refine_time(24, 2)
    model = small_pino("buoy", 16, 12, n_sensors=5)
    padded = 2 * (model.nt + model.time_padding)
    with pytest.raises(PINOError, match=f"nt = {padded + 1} does not fit the padded record of {padded} steps"):
        model.refine_time(padded + 1, 2)
    model.refine_time(24, 2)
    assert model(torch.randn(2, 5, 24)).shape == (2, 16, 24)


# --- errors ---


def test_wrong_input_shape_error_message():
    model = PINO(device="meta")
    with pytest.raises(PINOError) as caught:
        model(torch.empty(8, 4, 500, device="meta"))
    assert (
        str(caught.value)
        == "PINO(case='buoy') expects input (batch, 5, 500), got (8, 4, 500)"
    )


@pytest.mark.parametrize("shape", [(5, 12), (2, 1, 5, 12), (2, 12, 5)])
def test_wrong_input_shape_raises(shape):
    model = small_pino("buoy", 16, 12, n_sensors=5)
    with pytest.raises(PINOError, match=r"expects input \(batch, 5, 12\)"):
        model(torch.randn(*shape))


def test_wrong_input_dtype_raises():
    model = small_pino("radar", 16, 12)
    with pytest.raises(PINOError, match="dtype torch.float32.*got torch.float64"):
        model(sample_input(model, dtype=torch.float64))


@pytest.mark.parametrize(
    ("config", "message"),
    [
        (
            {"nx": 500, "padding": 12, "modes": 257},
            r"2\*modes=514 <= nx \+ padding = 512",
        ),
        ({"nx": 20, "padding": 0, "modes": 11}, r"2\*modes=22 <= nx \+ padding = 20"),
        (
            {"nx": 1000, "nt": 500, "padding": 12, "modes": 258},
            r"modes <= \(nt \+ time_padding\)//2 \+ 1 = 257",
        ),
        (
            {"nx": 40, "nt": 19, "padding": 0, "modes": 11},
            r"modes <= \(nt \+ time_padding\)//2 \+ 1 = 10",
        ),
    ],
)
def test_modes_too_large_raise(config, message):
    with pytest.raises(PINOError, match=message):
        PINO("buoy", device="meta", **config)


@pytest.mark.parametrize(
    "config",
    [
        {"nx": 500, "nt": 500, "padding": 12, "modes": 256},
        {"nx": 40, "nt": 19, "modes": 10, "padding": 0},
    ],
)
def test_largest_modes_accepted(config):
    model = PINO("radar", n_sensors=2, layers=1, width=2, **config)
    assert model(sample_input(model, batch=1)).shape == (1, config["nx"], config["nt"])


def test_spectral_conv_rejects_grid_too_small():
    conv = SpectralConv2d(width=2, modes=5)
    with pytest.raises(
        PINOError, match="does not fit x: needs 2\\*modes=10 <= nx = 9"
    ):
        conv(torch.randn(1, 2, 9, 12))
    with pytest.raises(PINOError, match="does not fit t: needs modes <= nt//2 \\+ 1 = 4"):
        conv(torch.randn(1, 2, 12, 7))


def test_unknown_case_raises():
    with pytest.raises(
        PINOError, match="case must be one of \\('buoy', 'radar'\\), got 'lidar'"
    ):
        PINO("lidar", device="meta")


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("n_sensors", 0),
        ("nx", -3),
        ("nt", 0),
        ("layers", 0),
        ("modes", 0),
        ("width", 0),
        ("padding", -1),
        ("width", 2.5),
        ("layers", True),
    ],
)
def test_bad_sizes_raise(name, value):
    with pytest.raises(PINOError, match=f"PINO {name} must be an integer >= [01], got"):
        PINO("buoy", device="meta", **{name: value})


# --- the benchmark script stays runnable (no timing is checked) ---


def test_benchmark_script_runs_on_a_tiny_configuration(capsys):
    import importlib.util

    script = REPO_ROOT / "benchmarks" / "pino_step.py"
    spec = importlib.util.spec_from_file_location("pino_step", script)
    benchmark = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(benchmark)
    argv = "--case radar --n-sensors 4 --layers 1 --modes 3 --width 2 --batch 2 --nx 16 --nt 12"
    summary = benchmark.main(
        [
            *argv.split(),
            "--padding",
            "2",
            "--repeats",
            "1",
            "--peer",
            "none",
            "--loss",
            "mse",
        ]
    )
    assert (
        summary["pinowave_step_s"] > 0 and summary["pinowave_infer_ms_per_sample"] > 0
    )
    assert capsys.readouterr().out.splitlines()[-1].startswith("SUMMARY {")
