"""The physics-informed neural operator of the paper (Sec. II.C.2, Fig. 2, Tables A1/A2).

Sparse measurements are lifted to the full space-time grid by a linear layer ``I`` along the
sparse axis, to ``width`` channels by ``P``, zero-padded at the end of both axes, processed by
``layers`` Fourier layers and projected back to one channel by ``Q`` (two with
``outputs=2``: eta and a surface-potential channel, see :class:`PINO`).
"""

from __future__ import annotations

import itertools
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from pinowave.models.errors import PINOError, require_int
from pinowave.models.spectral import FourierLayer, SpectralConv2d, check_modes_fit
from pinowave.sensors import CASE_NAMES, CaseName, SensorInputError, sensor_case

__all__ = ["CASES", "INPUT_NORMALIZATIONS", "OUTPUTS", "PINO", "count_weights"]

CASES = CASE_NAMES
"""Measurement cases: ``"buoy"`` (paper case A, sparse in x) and ``"radar"`` (case B, sparse in t)."""

INPUT_NORMALIZATIONS = ("none", "standardize")
"""How measurements are scaled before the lifting layer ``I`` (see :class:`PINO`)."""

OUTPUTS = (1, 2)
"""Output channels of a PINO: 1 (eta, the paper) or 2 (eta and a surface-potential channel)."""

PROJECTION_WIDTHS = (128, 32)
"""Hidden widths of the projection ``Q`` (authors' code: ``w -> 128 -> 32 -> 1``)."""

LINEAR_BIAS_INIT = 1e-4
"""Constant the authors give every ``nn.Linear`` bias at initialisation."""


def count_weights(model: nn.Module) -> int:
    """Number of trainable weights of ``model``, each complex parameter counting twice.

    This is the ``#weights`` column of paper Tables A1/A2 (real and imaginary parts are
    separate weights). Works on models built on the ``meta`` device.

    Parameters
    ----------
    model : torch.nn.Module
        Any module.

    Returns
    -------
    int
        Sum over parameters with ``requires_grad`` of ``numel`` (times 2 for complex dtypes).
    """
    return sum(
        parameter.numel() * (2 if parameter.is_complex() else 1)
        for parameter in model.parameters()
        if parameter.requires_grad
    )


class PINO(nn.Module):
    """Physics-informed neural operator from sparse wave measurements to ``eta(x, t)``.

    The architecture of paper Fig. 2 as in the authors' code; its weight count is
    ``n_I (n_sensors + 1) + 2 w + layers (4 w^2 m^2 + w^2 + w) + 128 w + 4289`` with
    ``n_I = nx`` (buoy) or ``nt`` (radar), every entry of paper Tables A1/A2; a second
    output adds the 33 weights of one more row of the last ``Q`` layer. With ``time_modes`` t and
    ``counter_modes`` c the spectral part of a layer is ``2 w^2 (m + c) t`` instead of ``4 w^2 m^2``.

    Parameters
    ----------
    case : {"buoy", "radar"}
        ``"buoy"`` (paper case A): input ``(batch, n_sensors, nt)``, buoy time series; ``I`` is
        ``Linear(n_sensors -> nx)`` along the buoy axis. ``"radar"`` (case B): input
        ``(batch, nx, n_sensors)``, radar snapshots; ``I`` is ``Linear(n_sensors -> nt)``
        along time.
    n_sensors : int
        Number of buoys (``"buoy"``, paper: 5) or radar snapshots (``"radar"``, paper: 50).
    nx, nt : int
        Output grid: points in space and time (paper: 500 x 500).
    layers : int
        Number of Fourier layers ``n_F``.
    modes : int
        Fourier modes ``n_m`` kept per layer: x-modes ``[-modes:]`` and ``[:modes]`` (or
        ``[:counter_modes]``), t-modes ``[:modes]`` (or ``[:time_modes]``). Needs
        ``2 * modes <= nx + padding`` (``modes + counter_modes``, where given) and
        ``modes <= (nt + time_padding)//2 + 1`` (``time_modes``, where given).
    width : int
        Number of latent channels ``n_w``.
    padding : int
        Zeros appended at the end of the x axis before the Fourier layers (paper: 12, so that
        500 -> 512), and of the t axis unless ``time_padding`` is given; removed before ``Q``.
    counter_modes : int or None
        x-modes ``[:counter_modes]`` kept per layer for the waves travelling towards -x;
        ``None`` (the paper): ``modes``. The seas travel towards +x, so a few suffice and
        ``modes`` can grow at the same cost (``SpectralConv2d``). Needs
        ``modes + counter_modes <= nx + padding``.
    time_modes : int or None
        t frequencies kept per layer; ``None`` (the paper): ``modes``. On the paper grid at
        dt = 0.4 s, 64 x-modes end at 0.20 rad/m (3.2 k_p at Lp = 100 m) while 64 t-modes reach
        3.9 rad/s, the frequency of 1.6 rad/m waves: 128 x-modes with 32 t-modes keep the
        waves up to 0.40 rad/m and 1.96 rad/s, both ends of one dispersion relation, with the
        same weights (benchmarks/mode_floor.py).
    time_padding : int or None
        Zeros appended at the end of the t axis; ``None`` (the paper): ``padding``. A separate
        value lets each padded axis be a fast FFT length: a 250-point time axis padded by 12
        is 262 = 2 x 131 points, whose transforms cost twice those of 256 (docs/ablation.md).
    input_normalization : {"none", "standardize"}
        ``"none"`` (the paper): measurements enter ``I`` as they are. ``"standardize"``:
        each row of the input (a buoy in case A, a range bin in case B) is shifted and
        scaled by fixed statistics of the training set, ``(input - mean[row]) / std[row]``,
        held as buffers ``input_mean`` and ``input_std`` shaped ``(rows, 1)`` (set them with
        :meth:`set_input_statistics`; identity until then). They are not trained, so the
        weight count is that of the paper. Radar intensities need it: their mean falls
        ~10x with range (the nominal incidence angle), which dominates the raw input and
        hides the wave modulation of a few hundredths (docs/radar.md). The statistics are
        per row over all samples and times, so each sample keeps its own amplitude (a
        per-sample scaling would hide the sea state from the network).
    outputs : {1, 2}
        Output channels. 1 (the paper): eta. 2: eta and a second channel that the
        training module turns into the surface potential Phi^s (``WaveReconstructor``), so
        that the physics loss no longer needs linear theory to get Phi^s from eta. Both
        share everything up to the last layer of ``Q``.
    device, dtype
        Factory arguments of the parameters, as for ``torch.nn.Linear``; ``device="meta"``
        builds the model without memory (e.g. to count the weights of large configurations).

    Attributes
    ----------
    lift_sensors : torch.nn.Linear
        ``I``.
    lift_channels : torch.nn.Linear
        ``P``: ``Linear(1 -> width)``, no grid coordinates appended.
    fourier_layers : torch.nn.ModuleList
        ``layers`` instances of ``FourierLayer``, GELU after each, the last included.
    project : torch.nn.Sequential
        ``Q``: ``Linear(width -> 128) -> Linear(128 -> 32) -> Linear(32 -> outputs)``, no activation in
        between, so ``forward`` applies it as the single affine map it equals (its factors
        multiplied first): identical up to rounding, and the gradients still reach each factor.

    Raises
    ------
    PINOError
        For an unknown case, a size that is not a positive integer (``padding`` may be 0), or
        modes that the padded grid cannot hold.

    Examples
    --------
    >>> model = PINO("buoy", n_sensors=5, nx=64, nt=48, layers=2, modes=8, width=4, padding=4)
    >>> model(torch.randn(2, 5, 48)).shape
    torch.Size([2, 64, 48])
    """

    def __init__(
        self,
        case: CaseName = "buoy",
        n_sensors: int = 5,
        nx: int = 500,
        nt: int = 500,
        layers: int = 3,
        modes: int = 128,
        width: int = 32,
        padding: int = 12,
        *,
        time_modes: int | None = None,
        counter_modes: int | None = None,
        time_padding: int | None = None,
        input_normalization: Literal["none", "standardize"] = "none",
        outputs: int = 1,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        try:
            self.sensor_case = sensor_case(case)
        except SensorInputError as error:
            raise PINOError(f"PINO {error}") from None
        self.case = case
        self.n_sensors = require_int("PINO", "n_sensors", n_sensors, minimum=1)
        self.nx = require_int("PINO", "nx", nx, minimum=1)
        self.nt = require_int("PINO", "nt", nt, minimum=1)
        self.layers = require_int("PINO", "layers", layers, minimum=1)
        self.modes = require_int("PINO", "modes", modes, minimum=1)
        self.time_modes = None if time_modes is None else require_int("PINO", "time_modes", time_modes, minimum=1)
        self.counter_modes = (
            None if counter_modes is None else require_int("PINO", "counter_modes", counter_modes, minimum=1)
        )
        self.width = require_int("PINO", "width", width, minimum=1)
        self.padding = require_int("PINO", "padding", padding, minimum=0)
        self.time_padding = (
            self.padding if time_padding is None else require_int("PINO", "time_padding", time_padding, minimum=0)
        )
        check_modes_fit(
            self.modes, self.nx + self.padding, self.nt + self.time_padding, time_modes=self.time_modes,
            counter_modes=self.counter_modes, who="PINO ", x_axis="nx + padding", t_axis="(nt + time_padding)",
        )
        if input_normalization not in INPUT_NORMALIZATIONS:
            raise PINOError(
                f"PINO input_normalization must be one of {INPUT_NORMALIZATIONS}, got {input_normalization!r}"
            )
        self.input_normalization = input_normalization
        if isinstance(outputs, bool) or outputs not in OUTPUTS:
            raise PINOError(f"PINO outputs must be one of {OUTPUTS}, got {outputs!r}")
        self.outputs = outputs

        factory = {"device": device, "dtype": dtype}
        if input_normalization == "standardize":
            rows = self.input_shape[0]
            # Registered only when used, so that state dicts of "none" models keep the paper's keys.
            self.register_buffer("input_mean", torch.zeros(rows, 1, **factory))
            self.register_buffer("input_std", torch.ones(rows, 1, **factory))
        lifted_length = self.sensor_case.lifted_length(self.nx, self.nt)
        self.lift_sensors = nn.Linear(self.n_sensors, lifted_length, **factory)
        self.lift_channels = nn.Linear(1, self.width, **factory)
        self.fourier_layers = nn.ModuleList(
            FourierLayer(
                SpectralConv2d(
                    self.width, self.modes, time_modes=self.time_modes, counter_modes=self.counter_modes, **factory
                )
            )
            for _ in range(self.layers)
        )
        widths = (self.width, *PROJECTION_WIDTHS, self.outputs)
        self.project = nn.Sequential(
            *(
                nn.Linear(n_in, n_out, **factory)
                for n_in, n_out in itertools.pairwise(widths)
            )
        )
        self._reset_linear_layers()  # the Fourier layers drew their own weights

    def reset_parameters(self) -> None:
        """Draw all weights anew, as the authors initialise them.

        Every ``nn.Linear`` (``I``, ``P``, ``Q``) Xavier-normal with bias ``1e-4``; the Fourier
        layers as described in ``FourierLayer`` and ``SpectralConv2d``.
        """
        for layer in self.fourier_layers:
            layer.reset_parameters()
        self._reset_linear_layers()

    def _reset_linear_layers(self) -> None:
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_normal_(module.weight)
                nn.init.constant_(module.bias, LINEAR_BIAS_INIT)

    @property
    def input_shape(self) -> tuple[int, int]:
        """Shape of one input sample: ``(n_sensors, nt)`` (buoy) or ``(nx, n_sensors)`` (radar)."""
        return self.sensor_case.input_shape(self.nx, self.nt, self.n_sensors)

    def set_input_statistics(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Set the fixed statistics of ``input_normalization="standardize"``.

        Parameters
        ----------
        mean, std : torch.Tensor
            Per-row mean and standard deviation of the training inputs, shaped ``(rows,)``
            or ``(rows, 1)`` with ``rows = input_shape[0]`` (buoys or range bins). A row
            whose standard deviation is not positive (e.g. a range bin in permanent
            shadow) keeps scale 1.

        Raises
        ------
        PINOError
            If the model does not standardize its input, or on shapes or non-finite values.
        """
        if self.input_normalization != "standardize":
            raise PINOError(
                f"PINO input statistics need input_normalization='standardize', not {self.input_normalization!r}"
            )
        rows = self.input_shape[0]
        mean, std = torch.as_tensor(mean), torch.as_tensor(std)
        for name, value in (("mean", mean), ("std", std)):
            if value.numel() != rows:
                raise PINOError(f"PINO input statistics: {name} has {value.numel()} values, expected {rows} (input_shape[0])")
        mean, std = mean.reshape(rows, 1), std.reshape(rows, 1)
        if not (bool(torch.isfinite(mean).all()) and bool(torch.isfinite(std).all())):
            raise PINOError("PINO input statistics must be finite")
        std = torch.where(std > 0, std, torch.ones_like(std))
        self.input_mean.copy_(mean.to(self.input_mean))
        self.input_std.copy_(std.to(self.input_std))

    def refine_time(self, nt: int, refinement: int) -> None:
        """Evaluate a buoy model, in place, on a time grid ``refinement`` times finer than the
        one it was trained on, with ``nt`` points.

        A Fourier layer's t-mode ``j`` is the frequency ``2 pi j / T_pad`` of the padded
        record ``T_pad = (nt + time_padding) dt``; every other map acts per point. So the
        weights mean the same on a finer grid as long as ``T_pad`` stays: the padded length
        becomes ``refinement (nt + time_padding)`` and the time padding what it leaves after
        the new ``nt``. A model trained at dt = 0.8 s then reconstructs at 0.2 s as accurately
        (docs/ablation.md, "A coarser time step"). Radar models cannot: their input is lifted
        to the trained number of time steps.

        Parameters
        ----------
        nt : int
            Number of time steps of the finer grid, at most ``refinement (nt + time_padding)``.
        refinement : int
            Ratio of the trained time step to the new one (1 leaves the model as it is).

        Raises
        ------
        PINOError
            For a radar model, or if ``nt`` does not fit the padded record.
        """
        refinement = require_int("PINO.refine_time", "refinement", refinement, minimum=1)
        nt = require_int("PINO.refine_time", "nt", nt, minimum=1)
        if refinement == 1 and nt == self.nt:
            return
        if self.sensor_case.lifted_length(self.nx, self.nt) == self.nt:
            raise PINOError(
                f"PINO(case={self.case!r}) cannot refine its time grid: its input is lifted to its {self.nt} time steps"
            )
        padded = refinement * (self.nt + self.time_padding)
        if nt > padded:
            raise PINOError(
                f"PINO.refine_time: nt = {nt} does not fit the padded record of {padded} steps "
                f"({refinement} x ({self.nt} + {self.time_padding}))"
            )
        self.nt, self.time_padding = nt, padded - nt

    def _check_input(self, measurements: torch.Tensor) -> None:
        expected = self.input_shape
        if measurements.dim() != 3 or tuple(measurements.shape[1:]) != expected:
            raise PINOError(
                f"PINO(case={self.case!r}) expects input (batch, {expected[0]}, {expected[1]}), "
                f"got {tuple(measurements.shape)}"
            )
        parameter = self.lift_sensors.weight
        if measurements.dtype != parameter.dtype:
            raise PINOError(
                f"PINO(case={self.case!r}) expects input of dtype {parameter.dtype} (its "
                f"parameters'), got {measurements.dtype}"
            )
        if measurements.device != parameter.device:
            raise PINOError(
                f"PINO(case={self.case!r}) expects input on {parameter.device} (its parameters'), "
                f"got {measurements.device}"
            )

    def _collapsed_projection(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``Q`` as one affine map: weight ``(outputs, width)`` and bias ``(outputs,)``."""
        weight, bias = self.project[0].weight, self.project[0].bias
        for linear in self.project[1:]:
            bias = linear.weight @ bias + linear.bias
            weight = linear.weight @ weight
        return weight, bias

    def forward(self, measurements: torch.Tensor) -> torch.Tensor:
        """Reconstruct the surface elevation from the measurements.

        Parameters
        ----------
        measurements : torch.Tensor
            ``(batch, n_sensors, nt)`` buoy series (``"buoy"``) or ``(batch, nx, n_sensors)``
            radar snapshots (``"radar"``), in the parameters' dtype and device.

        Returns
        -------
        torch.Tensor
            ``eta`` on the full grid, ``(batch, nx, nt)``; with ``outputs=2``, eta and the
            potential channel stacked, ``(batch, 2, nx, nt)``.

        Raises
        ------
        PINOError
            If the input shape, dtype or device does not match the model.
        """
        self._check_input(measurements)
        if self.input_normalization == "standardize":
            measurements = (measurements - self.input_mean) / self.input_std
        # I along the sensor axis: buoys are lifted to every x, radar snapshots to every t
        field = self.sensor_case.sensors_last(self.lift_sensors(self.sensor_case.sensors_last(measurements)))
        # P on a single input channel is an outer product with its weight column
        latent = torch.addcmul(
            self.lift_channels.bias.view(1, -1, 1, 1),
            field.unsqueeze(1),
            self.lift_channels.weight.view(1, -1, 1, 1),
        )
        latent = F.pad(latent, (0, self.time_padding, 0, self.padding))
        for layer in self.fourier_layers:
            latent = layer(latent)
        batch, width, padded_nx, padded_nt = latent.shape
        weight, bias = self._collapsed_projection()
        # Q on the padded grid, then unpad: slicing the one- or two-channel result copies little
        output = torch.matmul(weight, latent.view(batch, width, padded_nx * padded_nt))
        output = output.view(batch, self.outputs, padded_nx, padded_nt)[..., : self.nx, : self.nt]
        output = output + bias.view(1, -1, 1, 1)
        return output[:, 0] if self.outputs == 1 else output

    def extra_repr(self) -> str:
        return (
            f"case={self.case!r}, n_sensors={self.n_sensors}, nx={self.nx}, nt={self.nt}, "
            f"layers={self.layers}, modes={self.modes}, time_modes={self.time_modes}, "
            f"counter_modes={self.counter_modes}, width={self.width}, "
            f"padding={self.padding}, "
            f"time_padding={self.time_padding}, "
            f"input_normalization={self.input_normalization!r}, outputs={self.outputs}"
        )
