"""Fourier layers of the PINO (paper Sec. II.C.2, Fig. 2; Li et al. 2020, arXiv:2010.08895).

A Fourier layer maps a latent field ``v`` of shape ``(batch, width, nx, nt)`` to
``GELU(K v + W v + b)``: ``K`` multiplies a truncated set of Fourier modes by learned complex
matrices (the upper path ``R_Li`` of paper Fig. 2) and ``W v + b`` is a 1x1 convolution, a
per-point linear map over the channels (the lower path ``W_Li``).

Activations are channel-first so that both FFT axes are the contiguous trailing ones, which is
several times faster on CPU than transforming strided axes of a channel-last tensor.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from pinowave.models.errors import PINOError, require_int

__all__ = ["FourierLayer", "SpectralConv2d", "check_modes_fit", "truncated_rfft"]


def check_modes_fit(
    modes: int,
    nx: int,
    nt: int,
    *,
    time_modes: int | None = None,
    counter_modes: int | None = None,
    who: str = "",
    x_axis: str = "nx",
    t_axis: str = "nt",
) -> None:
    """Raise ``PINOError`` unless a ``nx`` x ``nt`` (padded) grid holds the kept modes.

    The x axis holds ``modes + counter_modes`` distinct wavenumbers (``2 * modes`` where
    ``counter_modes`` is None) only if they are at most ``nx``; the ``rfft`` along t has
    ``nt // 2 + 1`` frequencies for the ``time_modes`` (None: ``modes``). ``who`` prefixes the
    message, and ``x_axis``, ``t_axis`` say how the caller's sizes make up ``nx`` and ``nt``.
    """
    if counter_modes is None and 2 * modes > nx:
        raise PINOError(f"{who}modes={modes} does not fit x: needs 2*modes={2 * modes} <= {x_axis} = {nx}")
    if counter_modes is not None and modes + counter_modes > nx:
        raise PINOError(
            f"{who}modes={modes} and counter_modes={counter_modes} do not fit x: needs "
            f"modes + counter_modes = {modes + counter_modes} <= {x_axis} = {nx}"
        )
    name, kept = ("modes", modes) if time_modes is None else ("time_modes", time_modes)
    if kept > nt // 2 + 1:
        raise PINOError(f"{who}{name}={kept} does not fit t: needs {name} <= {t_axis}//2 + 1 = {nt // 2 + 1}")


class _TruncatedRFFT(torch.autograd.Function):
    """``rfft`` along the last axis, keeping only its first ``n_modes`` frequencies.

    PyTorch differentiates a one-sided ``rfft`` with a full complex FFT of the zero-padded
    gradient (twice the work of a real transform). The adjoint of the truncated real DFT is
    ``Re(sum_k g_k exp(+2 pi i k j / n))``, which one ``irfft`` computes once every frequency
    that ``irfft`` counts twice (all but 0 and the Nyquist one) is halved.
    """

    @staticmethod
    def forward(ctx, signal: torch.Tensor, n_modes: int) -> torch.Tensor:  # type: ignore[override]
        ctx.length = signal.shape[-1]
        ctx.n_modes = n_modes
        return torch.fft.rfft(signal, dim=-1)[..., :n_modes]

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:  # type: ignore[override]
        length, n_modes = ctx.length, ctx.n_modes
        # irfft's 1/length normalisation and its doubling of the inner modes, both undone
        scale = torch.full(
            (n_modes,), 0.5 * length, dtype=grad.real.dtype, device=grad.device
        )
        scale[0] = length
        if length % 2 == 0 and n_modes == length // 2 + 1:
            scale[-1] = length
        return torch.fft.irfft(grad * scale, n=length, dim=-1), None


def truncated_rfft(signal: torch.Tensor, n_modes: int) -> torch.Tensor:
    """First ``n_modes`` coefficients of ``torch.fft.rfft(signal, dim=-1)``, with a cheap backward.

    Parameters
    ----------
    signal : torch.Tensor
        Real tensor ``(..., n)``.
    n_modes : int
        Number of frequencies to keep, ``1 <= n_modes <= n // 2 + 1``.

    Returns
    -------
    torch.Tensor
        Complex tensor ``(..., n_modes)``, unnormalised (``norm="backward"``) like ``rfft``.
    """
    return _TruncatedRFFT.apply(signal, n_modes)


REAL_BLOCK_MAX_WIDTH = 16
"""Widest CPU layer whose modes are mixed as real blocks (:func:`_mix_modes`)."""


def _mix_modes(spectrum: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``einsum("bixt,xtio->boxt", spectrum, view_as_complex(weight))``, the fastest way.

    Each complex product ``(a + ib)(c + id)`` is also the real block product
    ``[a, b] @ [[c, d], [-d, c]]``. On CPU, PyTorch's complex ``bmm`` of small matrices is
    much slower than a real one of twice the size, most of all backward; for wider ones it
    is faster forward (benchmarks/mode_mixing.py, 64 x 64 modes, forward + backward /
    forward speed-up of the real blocks: width 12, batch 4: 4.7x / 3.2x; width 16: 5.3x /
    2.5x; width 24: 2.3x / 0.7x; width 32: 1.07x / 0.44x). So CPU layers up to
    ``REAL_BLOCK_MAX_WIDTH`` channels mix real blocks; wider ones, and CUDA, use the
    complex product. Both give the same result to float rounding.

    Args:
        spectrum: Complex ``(batch, width_in, modes_x, modes_t)``.
        weight: Real ``(modes_x, modes_t, width_in, width_out, 2)`` (real, imaginary parts).

    Returns:
        Complex ``(batch, width_out, modes_x, modes_t)``.
    """
    if spectrum.device.type != "cpu" or spectrum.shape[1] > REAL_BLOCK_MAX_WIDTH:
        return torch.einsum("bixt,xtio->boxt", spectrum, torch.view_as_complex(weight))
    batch, width_in, modes_x, modes_t = spectrum.shape
    width_out = weight.shape[-2]
    n_modes = modes_x * modes_t
    # (x, t, batch, re/im, i) -> (x t, batch, 2 i)
    rows = torch.view_as_real(spectrum).permute(2, 3, 0, 4, 1).reshape(n_modes, batch, 2 * width_in)
    real, imag = weight[..., 0], weight[..., 1]
    blocks = torch.cat(
        [torch.cat([real, imag], dim=-1), torch.cat([-imag, real], dim=-1)], dim=-2
    ).reshape(n_modes, 2 * width_in, 2 * width_out)
    mixed = torch.bmm(rows, blocks).reshape(modes_x, modes_t, batch, 2, width_out)
    return torch.view_as_complex(mixed.permute(2, 4, 0, 1, 3).contiguous())


class SpectralConv2d(nn.Module):
    """Multiplication of the lowest Fourier modes of a 2D field by learned complex matrices.

    The upper path ``R_Li`` of a Fourier layer (paper Fig. 2; Li et al. 2020, Eq. 4). The field
    is transformed with an FFT along x and an ``rfft`` along t; the modes kept are the x
    wavenumbers ``[-modes:]`` and ``[:counter_modes]`` (negative and non-negative; both
    ``modes`` in the paper) times the t frequencies ``[:time_modes]``; each kept mode
    ``(kx, kt)`` is multiplied by its own complex ``(width, width)`` matrix over the
    channels; all other modes are set to zero before the inverse transform.

    The two x blocks are the two directions of travel. The ``rfft`` keeps the components
    ``exp(+i omega t)``, omega >= 0, so a mode ``exp(i (kx x + omega t))`` travels towards +x
    when kx < 0 and towards -x when kx >= 0. pinowave's seas run towards +x (the direction
    ``physics.linear_potential`` assumes): 99 % of their energy lies in the ``[-modes:]``
    block, and the paper's layout spends half its weights on the other one. Fewer
    ``counter_modes`` pay for more ``modes`` at the same cost (docs/ablation.md,
    "Fourier modes in the direction of travel").

    Parameters
    ----------
    width : int
        Number of channels ``n_w`` of the latent field (input and output).
    modes : int
        Number of modes ``n_m`` kept in x for the waves travelling towards +x (kx < 0), and
        for those towards -x unless ``counter_modes``; along t, unless ``time_modes``.
    counter_modes : int, optional
        x-modes kept for the waves travelling towards -x (kx >= 0, the zero mode included);
        None (the paper): ``modes``.
    time_modes : int, optional
        Number of t frequencies kept; None (the paper): ``modes``. Waves tie the two axes by
        their dispersion relation, so the frequencies that matter can end long before the
        wavenumbers do (docs/ablation.md, "Fourier modes along the dispersion relation").
    device, dtype
        Factory arguments of the (real) parameters, as for ``torch.nn.Linear``.

    Attributes
    ----------
    weight_kx_nonnegative, weight_kx_negative : torch.nn.Parameter
        Real tensors ``(counter_modes, time_modes, width, width, 2)`` and ``(modes, time_modes,
        width, width, 2)``: real and imaginary parts of the complex weights for the x-modes
        ``[:counter_modes]`` and ``[-modes:]``. Entry
        ``[kx, kt, i, o]`` is the authors' ``weights[i, o, kx, kt]``: stored mode-major so the
        contraction is a batched matrix product that never copies the weights, and as real
        pairs so ``.double()``/``.to(dtype)`` convert them like every other parameter (both
        drop or ignore the imaginary part of complex parameters). Initialised uniform in
        ``[0, 1/width^2)``, real and imaginary parts alike, as the authors.
    """

    def __init__(
        self,
        width: int,
        modes: int,
        *,
        time_modes: int | None = None,
        counter_modes: int | None = None,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        self.width = require_int("SpectralConv2d", "width", width, minimum=1)
        self.modes = require_int("SpectralConv2d", "modes", modes, minimum=1)
        self.time_modes = self.modes if time_modes is None else require_int(
            "SpectralConv2d", "time_modes", time_modes, minimum=1
        )
        self.counter_modes = self.modes if counter_modes is None else require_int(
            "SpectralConv2d", "counter_modes", counter_modes, minimum=1
        )
        factory = {"device": device, "dtype": dtype}
        channels = (self.width, self.width, 2)
        self.weight_kx_nonnegative = nn.Parameter(torch.empty(self.counter_modes, self.time_modes, *channels, **factory))
        self.weight_kx_negative = nn.Parameter(torch.empty(self.modes, self.time_modes, *channels, **factory))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Draw the weights uniform in ``[0, 1/width^2)`` (real and imaginary parts)."""
        for weight in (self.weight_kx_nonnegative, self.weight_kx_negative):
            nn.init.uniform_(weight, 0.0, 1.0 / self.width**2)

    def check_grid(self, nx: int, nt: int) -> None:
        """Raise ``PINOError`` unless a ``nx`` x ``nt`` grid holds the kept modes (:func:`check_modes_fit`)."""
        # name a separate setting in the message only where there is one
        separate = None if self.time_modes == self.modes else self.time_modes
        counter = None if self.counter_modes == self.modes else self.counter_modes
        check_modes_fit(self.modes, nx, nt, time_modes=separate, counter_modes=counter)

    def forward(
        self, latent: torch.Tensor, bias: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Apply the spectral convolution.

        Parameters
        ----------
        latent : torch.Tensor
            Real field ``(batch, width, nx, nt)`` with ``modes + counter_modes <= nx`` and
            ``time_modes <= nt // 2 + 1``.
        bias : torch.Tensor, optional
            ``(width,)`` constant added to every point of the output channels. It is added to
            the zero mode before the inverse transform, where it costs ``batch * width`` additions
            instead of a pass over the whole field.

        Returns
        -------
        torch.Tensor
            Real field ``(batch, width, nx, nt)``.
        """
        batch, width, nx, nt = latent.shape
        self.check_grid(nx, nt)
        modes, counter_modes = self.modes, self.counter_modes
        # t first: the rfft halves the data, the truncation keeps time_modes of nt//2+1
        # columns, and the x transform then runs on those columns only
        spectrum = torch.fft.fft(truncated_rfft(latent, self.time_modes), dim=-2)
        mixed_nonnegative = _mix_modes(spectrum[..., :counter_modes, :], self.weight_kx_nonnegative)
        mixed_negative = _mix_modes(spectrum[..., nx - modes :, :], self.weight_kx_negative)
        blocks = [mixed_nonnegative, mixed_negative]
        if modes + counter_modes < nx:
            blocks.insert(
                1, mixed_nonnegative.new_zeros(batch, width, nx - modes - counter_modes, self.time_modes)
            )
        spectrum = torch.cat(blocks, dim=-2)
        if bias is not None:
            # a constant c on every point has the unnormalised transform c * nx * nt at (0, 0)
            spectrum[:, :, 0, 0] += bias * (nx * nt)
        return torch.fft.irfft(torch.fft.ifft(spectrum, dim=-2), n=nt, dim=-1)


class FourierLayer(nn.Module):
    """One Fourier layer ``v -> GELU(K v + W v + b)`` (paper Sec. II.C.2, Fig. 2).

    Parameters
    ----------
    spectral : SpectralConv2d
        The upper path ``R_Li``, built with the modes to keep; the 1x1 path takes its width,
        device and dtype.

    Attributes
    ----------
    spectral : SpectralConv2d
        The upper path ``R_Li``.
    pointwise_weight : torch.nn.Parameter
        ``(width_out, width_in)``, the 1x1 convolution of the lower path ``W_Li``.
    pointwise_bias : torch.nn.Parameter
        ``(width,)``, its bias. Both are initialised as PyTorch initialises ``nn.Conv2d``
        (uniform in ``+-1/sqrt(width)``), which the authors' code leaves in place.
    """

    def __init__(self, spectral: SpectralConv2d) -> None:
        super().__init__()
        self.spectral = spectral
        width = spectral.width
        factory = {"device": spectral.weight_kx_negative.device, "dtype": spectral.weight_kx_negative.dtype}
        self.pointwise_weight = nn.Parameter(torch.empty(width, width, **factory))
        self.pointwise_bias = nn.Parameter(torch.empty(width, **factory))
        self._reset_pointwise()  # the spectral weights were drawn by SpectralConv2d

    def reset_parameters(self) -> None:
        """Draw all weights anew: the spectral ones as ``SpectralConv2d``, the 1x1 as ``nn.Conv2d``."""
        self.spectral.reset_parameters()
        self._reset_pointwise()

    def _reset_pointwise(self) -> None:
        nn.init.kaiming_uniform_(self.pointwise_weight, a=math.sqrt(5))
        bound = 1.0 / math.sqrt(self.pointwise_weight.shape[1])
        nn.init.uniform_(self.pointwise_bias, -bound, bound)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        """Apply the layer.

        Parameters
        ----------
        latent : torch.Tensor
            Real field ``(batch, width, nx, nt)``.

        Returns
        -------
        torch.Tensor
            Real field ``(batch, width, nx, nt)``.
        """
        batch, width, nx, nt = latent.shape
        spectral = self.spectral(latent, bias=self.pointwise_bias)
        # one fused pass: spectral + W @ latent, per sample, over the flattened grid
        summed = torch.baddbmm(
            spectral.reshape(batch, width, nx * nt),
            self.pointwise_weight.expand(batch, width, width),
            latent.reshape(batch, width, nx * nt),
        )
        return F.gelu(summed).view(batch, width, nx, nt)
