"""Tests of the Surface Similarity Parameter (pinowave.metrics)."""

import math

import numpy as np
import pytest
import torch
from ssp.numpy import (
    ssp as package_ssp,  # independent implementation (PyPI surface-similarity-parameter)
)

from pinowave.metrics import SSP, MetricInputError, amplitude_factor, ssp


def fourier_ssp(a: np.ndarray, b: np.ndarray) -> float:
    """The paper's Eq. 17 transcribed literally: norms of the 2D DFTs."""
    fa, fb = np.fft.fft2(a), np.fft.fft2(b)
    return np.linalg.norm(fa - fb) / (np.linalg.norm(fa) + np.linalg.norm(fb))


def central(field: torch.Tensor) -> torch.Tensor:
    """The central region written out from the paper (Sec. II.C.2), independent of the code."""
    nx, nt = field.shape[-2:]
    cut_x, cut_t = math.floor(0.25 * nx), math.floor(0.04 * nt)
    return field[..., cut_x : nx - cut_x, cut_t : nt - cut_t]


@pytest.fixture
def pair() -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(1)
    truth = torch.randn(12, 40, 50, generator=generator, dtype=torch.float64)
    prediction = truth + 0.3 * torch.randn(
        12, 40, 50, generator=generator, dtype=torch.float64
    )
    return prediction, truth


@pytest.mark.filterwarnings("ignore:'where' used without 'out'")  # inside the package
@pytest.mark.parametrize("shape", [(6, 17, 23), (3, 32, 32), (5, 1, 9)])
def test_ssp_matches_package_and_fourier_definition(shape):
    rng = np.random.default_rng(0)
    a = rng.standard_normal(shape)
    b = a + rng.standard_normal(shape)
    ours = ssp(torch.from_numpy(a), torch.from_numpy(b)).numpy()
    np.testing.assert_allclose(ours, package_ssp(a, b, batched=True), rtol=1e-12)
    np.testing.assert_allclose(
        ours, [fourier_ssp(x, y) for x, y in zip(a, b)], rtol=1e-12
    )


def test_ssp_float32_close_to_float64():
    rng = np.random.default_rng(2)
    a, b = rng.standard_normal((2, 4, 64, 48))
    value64 = ssp(torch.from_numpy(a), torch.from_numpy(b))
    value32 = ssp(torch.from_numpy(a).float(), torch.from_numpy(b).float())
    assert value32.dtype == torch.float32
    torch.testing.assert_close(value32.double(), value64, rtol=1e-5, atol=0)


def test_ssp_limits(pair):
    prediction, truth = pair
    zeros = torch.zeros_like(truth)
    torch.testing.assert_close(ssp(truth, truth), torch.zeros(12, dtype=truth.dtype))
    torch.testing.assert_close(ssp(truth, -truth), torch.ones(12, dtype=truth.dtype))
    torch.testing.assert_close(ssp(truth, zeros), torch.ones(12, dtype=truth.dtype))
    torch.testing.assert_close(ssp(zeros, truth), torch.ones(12, dtype=truth.dtype))
    torch.testing.assert_close(ssp(zeros, zeros), torch.zeros(12, dtype=truth.dtype))
    values = ssp(prediction, truth)
    assert torch.all((values > 0) & (values < 1))


def test_ssp_is_symmetric_and_scale_invariant(pair):
    prediction, truth = pair
    torch.testing.assert_close(ssp(prediction, truth), ssp(truth, prediction))
    torch.testing.assert_close(
        ssp(7.5 * prediction, 7.5 * truth), ssp(prediction, truth)
    )


def test_ssp_batched_over_any_leading_dims(pair):
    prediction, truth = pair
    one_by_one = torch.stack([ssp(p, t) for p, t in zip(prediction, truth)])
    assert one_by_one.shape == (12,)
    torch.testing.assert_close(ssp(prediction, truth), one_by_one)
    grouped = ssp(prediction.reshape(3, 4, 40, 50), truth.reshape(3, 4, 40, 50))
    torch.testing.assert_close(grouped, one_by_one.reshape(3, 4))


def test_ssp_gradient_and_zero_case_are_finite():
    generator = torch.Generator().manual_seed(3)
    truth = torch.randn(2, 5, 6, generator=generator, dtype=torch.float64)
    prediction = torch.randn(
        2, 5, 6, generator=generator, dtype=torch.float64, requires_grad=True
    )
    assert torch.autograd.gradcheck(lambda p: ssp(p, truth), (prediction,))
    both_zero = torch.zeros(2, 5, 6, dtype=torch.float64, requires_grad=True)
    ssp(both_zero, torch.zeros(2, 5, 6, dtype=torch.float64)).sum().backward()
    assert torch.isfinite(both_zero.grad).all()


@pytest.mark.parametrize(
    ("pred_shape", "ref_shape", "message"),
    [((3, 8, 8), (3, 8, 9), "same shape"), ((8,), (8,), "at least 2 dimensions")],
)
def test_ssp_rejects_bad_shapes(pred_shape, ref_shape, message):
    with pytest.raises(MetricInputError, match=message):
        ssp(torch.zeros(pred_shape), torch.zeros(ref_shape))


def test_ssp_rejects_integer_fields():
    with pytest.raises(MetricInputError, match="floating point"):
        ssp(torch.zeros(2, 3, dtype=torch.long), torch.zeros(2, 3, dtype=torch.long))


@pytest.mark.parametrize("chunks", [[12], [1] * 12, [5, 7], [3, 3, 6], [11, 1]])
def test_metric_equals_mean_over_samples_in_any_chunking(pair, chunks):
    prediction, truth = pair
    expected = ssp(central(prediction), central(truth))
    metric = SSP()
    for p, t in zip(prediction.split(chunks), truth.split(chunks)):
        metric.update(p, t)
    torch.testing.assert_close(metric.compute(), expected.mean())
    torch.testing.assert_close(metric.variance(), expected.var(correction=0))
    torch.testing.assert_close(
        metric.variance(unbiased=True), expected.var(correction=1)
    )


def test_metric_on_whole_fields_when_central_region_disabled(pair):
    prediction, truth = pair
    metric = SSP(central_region=False)
    metric.update(prediction, truth)
    torch.testing.assert_close(metric.compute(), ssp(prediction, truth).mean())
    # The central cut changes the result, so the option is not a no-op.
    assert not torch.isclose(
        metric.compute(), ssp(central(prediction), central(truth)).mean()
    )


@pytest.mark.filterwarnings(
    "ignore:The ``compute`` method of metric SSP was called before"
)
def test_metric_two_process_reduction_is_exact(pair):
    """Each 'process' sees half the samples; DDP sums every state, as declared."""
    prediction, truth = pair
    ranks = [SSP(), SSP()]
    ranks[0].update(prediction[:5], truth[:5])
    ranks[1].update(prediction[5:], truth[5:])
    reduced = SSP()
    for name in reduced._defaults:
        assert reduced._reductions[name].__name__ == "dim_zero_sum"
        setattr(reduced, name, getattr(ranks[0], name) + getattr(ranks[1], name))
    single = SSP()
    single.update(prediction, truth)
    torch.testing.assert_close(reduced.compute(), single.compute())
    torch.testing.assert_close(reduced.variance(), single.variance())
    # torchmetrics' own merge applies the declared reduction functions.
    ranks[0].merge_state(ranks[1])
    torch.testing.assert_close(ranks[0].compute(), single.compute())


def test_metric_reset_and_forward(pair):
    prediction, truth = pair
    metric = SSP()
    batch_value = metric(prediction[:4], truth[:4])
    torch.testing.assert_close(
        batch_value, ssp(central(prediction[:4]), central(truth[:4])).mean()
    )
    metric.reset()
    metric.update(prediction[4:], truth[4:])
    torch.testing.assert_close(
        metric.compute(), ssp(central(prediction[4:]), central(truth[4:])).mean()
    )


def test_metric_rejects_mismatched_batches():
    with pytest.raises(MetricInputError, match="same shape"):
        SSP().update(torch.zeros(2, 8, 8), torch.zeros(3, 8, 8))


def test_amplitude_factor_recovers_the_scale_of_a_scaled_field_despite_noise():
    generator = torch.Generator().manual_seed(3)
    truth = torch.randn(4, 30, 20, generator=generator, dtype=torch.float64)
    noise = 0.3 * torch.randn(4, 30, 20, generator=generator, dtype=torch.float64)
    # a field 20 % too small, plus errors uncorrelated with the truth: the factor is ~1.25
    factor = amplitude_factor(0.8 * truth + noise, truth)
    assert factor.shape == (4,)
    assert torch.allclose(amplitude_factor(truth, truth), torch.ones(4, dtype=torch.float64))
    assert torch.allclose(amplitude_factor(2.0 * truth, truth), torch.full((4,), 0.5, dtype=torch.float64))
    # least squares: pred * factor is the closest multiple of pred to the truth
    pred = 0.8 * truth + noise
    for offset in (-0.05, 0.05):
        assert ((factor + offset)[:, None, None] * pred - truth).square().sum() > (factor[:, None, None] * pred - truth).square().sum()
    assert (factor > 1.0).all()


def test_amplitude_factor_of_a_zero_field_is_nan_and_bad_shapes_fail():
    truth = torch.ones(2, 5, 5)
    assert torch.isnan(amplitude_factor(torch.zeros(2, 5, 5), truth)).all()
    with pytest.raises(MetricInputError):
        amplitude_factor(torch.ones(2, 5, 4), truth)
