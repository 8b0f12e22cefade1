"""Surface Similarity Parameter (SSP), the error metric of the paper (Sec. II.C.3, Eq. 17).

The SSP of Perlin & Bustamante (2016) compares two fields through their discrete Fourier
transforms::

    SSP(a, b) = ||F(a) - F(b)|| / (||F(a)|| + ||F(b)||)

It lies in [0, 1]: 0 for identical fields, 1 for a field against its negative or against
zero. By Parseval's theorem the unnormalised DFT multiplies every L2 norm by the same factor
sqrt(N), which cancels in the ratio, so the SSP equals the same ratio of L2 norms in physical
space. That is what :func:`ssp` computes: exact, and cheaper than two 2D FFTs.

Two zero fields agree perfectly, so ``SSP(0, 0)`` is defined as 0.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchmetrics import Metric

from pinowave.errors import PinowaveError
from pinowave.physics.regions import central_slices

__all__ = ["SSP", "MetricInputError", "amplitude_factor", "ssp"]


class MetricInputError(PinowaveError):
    """Raised when a metric receives fields of the wrong shape or kind."""


def _check_pair(pred: Tensor, ref: Tensor) -> None:
    if not isinstance(pred, Tensor) or not isinstance(ref, Tensor):
        raise MetricInputError(
            f"ssp: pred and ref must be torch tensors, got {type(pred).__name__} and "
            f"{type(ref).__name__}"
        )
    if pred.shape != ref.shape:
        raise MetricInputError(
            f"ssp: pred and ref must have the same shape, got {tuple(pred.shape)} and "
            f"{tuple(ref.shape)}"
        )
    if pred.ndim < 2:
        raise MetricInputError(
            f"ssp: fields need at least 2 dimensions (..., nx, nt), got shape {tuple(pred.shape)}"
        )
    if not (pred.is_floating_point() or pred.is_complex()):
        raise MetricInputError(
            f"ssp: fields must be floating point, got dtype {pred.dtype}"
        )


def ssp(pred: Tensor, ref: Tensor) -> Tensor:
    """Surface Similarity Parameter over the last two dimensions (paper Eq. 17).

    Args:
        pred: Field, shape ``(..., nx, nt)`` (any unit; the SSP is dimensionless).
        ref: Reference field, same shape, dtype and device as ``pred``.

    Returns:
        SSP per leading index, shape ``(...)`` (a 0-d tensor for 2-d inputs), in [0, 1];
        0 where both fields are zero. Differentiable wherever the fields are not both zero.

    Raises:
        MetricInputError: if the shapes differ, have fewer than 2 dimensions, or are not
            floating point.
    """
    _check_pair(pred, ref)
    dims = (-2, -1)
    difference = torch.linalg.vector_norm(pred - ref, dim=dims)
    scale = torch.linalg.vector_norm(pred, dim=dims) + torch.linalg.vector_norm(
        ref, dim=dims
    )
    both_zero = scale == 0
    # The safe denominator keeps the 0/0 branch finite so that autograd through torch.where
    # does not produce NaN gradients for the other samples.
    safe_scale = scale.masked_fill(both_zero, 1.0)
    return torch.where(both_zero, torch.zeros_like(difference), difference / safe_scale)


def amplitude_factor(pred: Tensor, ref: Tensor) -> Tensor:
    """The factor that scales ``pred`` closest to ``ref``: ``<pred, ref> / <pred, pred>``.

    The least-squares amplitude correction over the last two dimensions: 1 for a field of the
    right size, above 1 for one that is too small (whatever its phase errors). A loss whose
    terms favour small fields shows up here as a median above 1 (docs/radar.md).

    Args:
        pred: Field, shape ``(..., nx, nt)``.
        ref: Reference field, same shape, dtype and device as ``pred``.

    Returns:
        The factor per leading index, shape ``(...)``; NaN where ``pred`` is zero.

    Raises:
        MetricInputError: As :func:`ssp`.
    """
    _check_pair(pred, ref)
    dims = (-2, -1)
    energy = (pred * pred).sum(dim=dims)
    return (pred * ref).sum(dim=dims) / energy.masked_fill(energy == 0, float("nan"))


class SSP(Metric):
    """Mean (and variance) of the per-sample SSP, accumulated over batches and processes.

    Each update adds the per-sample SSPs of a batch of fields ``(..., nx, nt)`` (every leading
    index is a sample) to running sums of SSP and SSP^2 and to a sample count. All three
    states reduce with ``sum`` across processes, so the DDP result is exactly the mean over
    all samples, whatever the batching. By default the fields are first cut to the central
    region of the paper (``pinowave.physics.central_slices``), where the reconstruction is
    evaluated; pass ``central_region=False`` to compare the whole fields.

    States are float64 so that the variance from sums of squares does not lose precision.

    Args:
        central_region: Cut the fields to the central region before comparing.
        **kwargs: Passed to :class:`torchmetrics.Metric`.

    Example:
        >>> metric = SSP()
        >>> metric.update(eta_pred, eta_true)   # (batch, nx, nt) each
        >>> mean, variance = metric.compute(), metric.variance()
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    ssp_sum: Tensor
    ssp_squared_sum: Tensor
    count: Tensor

    def __init__(self, central_region: bool = True, **kwargs) -> None:
        super().__init__(**kwargs)
        self.central_region = central_region
        zero = torch.tensor(0.0, dtype=torch.float64)
        self.add_state("ssp_sum", default=zero.clone(), dist_reduce_fx="sum")
        self.add_state("ssp_squared_sum", default=zero.clone(), dist_reduce_fx="sum")
        self.add_state(
            "count", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum"
        )

    def update(self, pred: Tensor, ref: Tensor) -> None:
        """Add the SSPs of a batch of fields.

        Args:
            pred: Fields, shape ``(..., nx, nt)``; every leading index is one sample.
            ref: Reference fields, same shape.
        """
        _check_pair(pred, ref)
        if self.central_region:
            x_slice, t_slice = central_slices(pred.shape[-2], pred.shape[-1])
            pred = pred[..., x_slice, t_slice]
            ref = ref[..., x_slice, t_slice]
        values = ssp(pred.detach(), ref.detach()).reshape(-1).to(torch.float64)
        self.ssp_sum += values.sum()
        self.ssp_squared_sum += values.square().sum()
        self.count += values.numel()

    def compute(self) -> Tensor:
        """Mean SSP over all samples seen (NaN before any update)."""
        return self.ssp_sum / self.count

    def variance(self, unbiased: bool = False) -> Tensor:
        """Variance of the per-sample SSP over all samples seen (and all processes).

        Args:
            unbiased: Divide by ``n - 1`` instead of ``n`` (numpy's ``ddof=1``).

        Returns:
            0-d float64 tensor; NaN when there are too few samples.
        """
        # compute() is synchronised by torchmetrics; this extra accessor must be as well.
        with self.sync_context(
            dist_sync_fn=self.dist_sync_fn,
            should_sync=self._to_sync,
            should_unsync=self._should_unsync,
        ):
            count = self.count.to(torch.float64)
            mean = self.ssp_sum / count
            # The clamp removes the tiny negative values that round-off can leave when all
            # samples have the same SSP.
            sum_of_squared_deviations = (
                self.ssp_squared_sum - count * mean.square()
            ).clamp_min(0.0)
            return sum_of_squared_deviations / (count - 1.0 if unbiased else count)
