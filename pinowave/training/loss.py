"""The PINO training loss: sensor fit, free-surface physics and a variance regulariser.

Paper Sec. II.C.2, Eqs. (13)-(18), with the residuals of Eqs. (15)-(16) corrected as in
FACTS.md (see ``docs/loss.md``)::

    L = w_sensor L_sensor + w_kinematic L_phy,1 + w_dynamic L_phy,2 + lambda_reg L_reg
        [+ w_radar L_radar]

The last term is ours, not the paper's, and off unless ``radar_weight > 0`` (case B): how
far the radar images of the predicted elevation are from the observed snapshots
(:func:`pinowave.sensors.radar_image_mismatch`), so that every lit pixel, not only the one
calibration buoy, tells the loss where the waves are (docs/radar.md).

The weights are the paper's fixed ones unless ``balancing="relobralo"``
(:mod:`pinowave.training.balancing`). The surface potential is the linear construction of
the paper from eta unless the caller passes a predicted one (``phis=``).

Every term is evaluated on the central region only (``pinowave.physics.central_slices``),
divided per sample by ``N_norm = mean(eta_cal^2)`` over the sensors and the central time
window, and then averaged over the batch.
"""

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from pinowave.configs import BOOLEAN, NON_NEGATIVE, POSITIVE, WATER_DEPTH, at_least, require, within
from pinowave.errors import PinowaveError
from pinowave.physics.constants import GRAVITY
from pinowave.physics.regions import central_slices
from pinowave.physics.residuals import fsbc_residuals, linear_potential
from pinowave.sensors import SensorInputError, radar_image_mismatch
from pinowave.training.balancing import BalancingError, ReLoBraLo, check_balancing

__all__ = ["LOSS_TERMS", "RADAR_TERM", "LossInputError", "PINOLoss", "RadarObservation"]

LOSS_TERMS: tuple[str, ...] = (
    "loss",
    "sensor",
    "kinematic",
    "dynamic",
    "regularization",
)
"""Keys of the dict returned by :class:`PINOLoss` (and :data:`RADAR_TERM` with a radar weight)."""

RADAR_TERM: str = "radar_image"
"""Key of the radar-image term, present when ``radar_weight > 0``."""


@dataclass(frozen=True)
class RadarObservation:
    """The radar snapshots behind a batch, for the radar-image term.

    Attributes:
        intensity: Observed intensities, ``(batch, nx, n_snapshots)``, on eta's x grid.
        snapshot_index: Time index on eta's grid of each snapshot, ``(n_snapshots,)`` int64.
        x: Grid positions [m] measured from the antenna, ``(nx,)``.
        antenna_height: Antenna height above still water [m].
    """

    intensity: Tensor
    snapshot_index: Tensor
    x: Tensor
    antenna_height: float


class LossInputError(PinowaveError):
    """Raised when the loss receives inputs of the wrong shape, kind or range."""


class PINOLoss(nn.Module):
    """Physics-informed loss of the PINO (paper Eqs. 13-18, corrected residuals).

    In the paper the surface potential is not a network output: it follows from the
    predicted elevation by linear theory (``linear_potential``, waves travelling towards +x).
    A model that predicts Phi^s itself passes it as ``phis``. The residuals of the kinematic
    and dynamic surface conditions then follow from ``fsbc_residuals``.
    Per sample b, with ``C`` the central region and ``T`` its time window:

    - ``N_norm[b] = mean_{sensors, T} eta_cal^2``
    - ``sensor = mean_{sensors, T} (eta[sensor_x] - eta_cal)^2 / N_norm``
    - ``kinematic = mean_C kinematic_residual^2 / N_norm``, ``dynamic`` likewise
    - ``regularization = (std_{sensors, T}(eta_cal) - std_C(eta))^2 / N_norm``
      (sample standard deviations as ``torch.std``, as the authors; all sensors pooled)

    and each term is then averaged over the batch. The physics terms keep their physical
    units divided by m^2 (so ``kinematic`` is in 1/s^2 and ``dynamic`` in m^2/s^4), as in
    the paper; the weights balance them.

    Args:
        dx: Grid spacing along x [m].
        dt: Time step [s].
        depth: Water depth [m] (``math.inf`` for deep water).
        order: Order M of the HOSM series for W (paper: 4).
        window_alpha: Tukey parameter of the tapers before each transform (paper: 0.05).
        potential_window_alpha: Tukey parameter of the x taper of eta before the linear
            potential is computed from it; ``None`` (default): ``window_alpha``, as the paper.
            The potential is a non-local (Hilbert-like) transform whose gain g / omega grows
            at small k, where the leakage of an abruptly tapered, non-periodic window lands:
            with 0.05, the dynamic residual of the *true* elevation is 0.30 (0.018 with the
            true potential), so the loss prefers smaller waves; 0.5, a taper that ends where
            the central region begins, gives 0.08 (docs/loss.md).
        sensor_weight: Weight of ``L_sensor`` (paper: 1).
        kinematic_weight: Weight of ``L_phy,1`` (paper: 1).
        dynamic_weight: Weight of ``L_phy,2`` (paper: 1).
        regularization_weight: ``lambda_reg``, weight of ``L_reg`` (paper: 0.25).
        radar_weight: Weight of the radar-image term (not in the paper: 0, off). With a
            positive weight, ``forward`` needs ``radar``; the term is the batch mean of
            :func:`~pinowave.sensors.radar_image_mismatch` over the central region and the
            snapshots in its time window, dimensionless (not divided by ``N_norm``) and not
            balanced by ReLoBraLo.
        radar_amplitude_gate: Scale each sample's radar-image mismatch by ``min(1, std_C(eta)
            / std(eta_cal))``, held constant in the backward pass. The mismatch is blind to
            amplitude, so its gradient grows as 1 / amplitude; the gate keeps a shrinking
            field from being pulled ever harder, which is what makes the fields collapse
            under heavy receiver noise or at radar weights of 4 and more (docs/radar.md). Like
            the balancing, it steers the optimiser only: in eval mode the term is ungated,
            since a gated value would make validation prefer small fields. Off by default:
            on clean images it costs a little accuracy, since it also mutes the term while
            the young network's fields are still small.
        balancing: ``"fixed"`` (the paper: the four weights above throughout) or
            ``"relobralo"``: each training step multiplies them by the ReLoBraLo multipliers
            of the terms whose weight is positive (:class:`~pinowave.training.balancing.ReLoBraLo`).
            The multipliers weigh the training loss only: in eval mode (validation, test)
            ``"loss"`` is the configured, unbalanced total, one objective over the epochs for
            early stopping and checkpoint selection.
        balancing_alpha, balancing_lookback, balancing_temperature, balancing_warmup:
            ReLoBraLo's ``alpha``, mean of ``rho``, ``T`` and the steps before it starts.
        g: Gravitational acceleration [m/s^2].

    Example:
        >>> loss_fn = PINOLoss(dx=3.90625, dt=0.2, depth=500.0)
        >>> terms = loss_fn(eta_pred, buoy_eta, buoy_index)   # (8, 500, 500), (8, 5, 500), (5,)
        >>> terms["loss"].backward()
    """

    def __init__(
        self,
        dx: float,
        dt: float,
        depth: float,
        *,
        order: int = 4,
        window_alpha: float = 0.05,
        potential_window_alpha: float | None = None,
        sensor_weight: float = 1.0,
        kinematic_weight: float = 1.0,
        dynamic_weight: float = 1.0,
        regularization_weight: float = 0.25,
        radar_weight: float = 0.0,
        radar_amplitude_gate: bool = False,
        balancing: str = "fixed",
        balancing_alpha: float = 0.99,
        balancing_lookback: float = 0.99,
        balancing_temperature: float = 1.0,
        balancing_warmup: int = 100,
        g: float = GRAVITY,
    ) -> None:
        super().__init__()
        for name, value in (("dx", dx), ("dt", dt), ("g", g)):
            require(value, POSITIVE, name, LossInputError, "PINOLoss")
        require(depth, WATER_DEPTH, "depth", LossInputError, "PINOLoss")
        require(order, at_least(1), "order", LossInputError, "PINOLoss")
        if potential_window_alpha is None:
            potential_window_alpha = window_alpha
        for name, value in (("window_alpha", window_alpha), ("potential_window_alpha", potential_window_alpha)):
            require(value, within(0.0, 1.0), name, LossInputError, "PINOLoss")
        weights = {
            "sensor_weight": sensor_weight,
            "kinematic_weight": kinematic_weight,
            "dynamic_weight": dynamic_weight,
            "regularization_weight": regularization_weight,
        }
        for name, value in {**weights, "radar_weight": radar_weight}.items():
            require(value, NON_NEGATIVE, name, LossInputError, "PINOLoss")
        require(radar_amplitude_gate, BOOLEAN, "radar_amplitude_gate", LossInputError, "PINOLoss")
        self.radar_weight = float(radar_weight)
        self.radar_amplitude_gate = radar_amplitude_gate
        self.dx, self.dt, self.depth = dx, dt, depth
        self.order, self.window_alpha, self.g = order, window_alpha, g
        self.potential_window_alpha = float(potential_window_alpha)
        self.weights = {
            "sensor": float(sensor_weight),
            "kinematic": float(kinematic_weight),
            "dynamic": float(dynamic_weight),
            "regularization": float(regularization_weight),
        }
        try:
            check_balancing(
                balancing,
                alpha=balancing_alpha,
                lookback=balancing_lookback,
                temperature=balancing_temperature,
                warmup=balancing_warmup,
            )
        except BalancingError as error:
            raise LossInputError(f"PINOLoss: {error}") from None
        self.balancing = balancing
        self.balancer: ReLoBraLo | None = None
        if balancing == "relobralo":
            balanced = [name for name, weight in self.weights.items() if weight > 0]
            self.balancer = ReLoBraLo(
                balanced,
                alpha=balancing_alpha,
                lookback=balancing_lookback,
                temperature=balancing_temperature,
                warmup=balancing_warmup,
            )

    def effective_weights(self) -> dict[str, float]:
        """The weight each term has now: the configured one times its balancing multiplier."""
        multipliers = self.balancer.weights() if self.balancer is not None else {}
        return {name: weight * multipliers.get(name, 1.0) for name, weight in self.weights.items()}

    def extra_repr(self) -> str:
        weights = ", ".join(f"{name}={value:g}" for name, value in self.weights.items())
        return (
            f"dx={self.dx:g}, dt={self.dt:g}, depth={self.depth:g}, order={self.order}, "
            f"window_alpha={self.window_alpha:g}, potential_window_alpha={self.potential_window_alpha:g}, "
            f"weights=({weights}), radar_weight={self.radar_weight:g}, "
            f"radar_amplitude_gate={self.radar_amplitude_gate}, balancing={self.balancing!r}"
        )

    def forward(
        self,
        eta: Tensor,
        eta_cal: Tensor,
        sensor_indices: Tensor | Sequence[int],
        *,
        phis: Tensor | None = None,
        valid: Tensor | None = None,
        radar: RadarObservation | None = None,
        return_fields: bool = False,
    ) -> dict[str, Tensor] | tuple[dict[str, Tensor], dict[str, Tensor]]:
        """Loss terms of a batch.

        Args:
            eta: Predicted elevation [m], shape ``(batch, nx, nt)``, float32 or float64.
            eta_cal: Sensor series [m], shape ``(batch, n_sensors, nt)``: the 5 buoys in case
                "buoy", the calibration buoy (n_sensors = 1) in case "radar".
            sensor_indices: x grid indices of the sensors, shape ``(n_sensors,)`` shared by
                the batch or ``(batch, n_sensors)``; each in ``[0, nx)``.
            phis: Predicted surface potential [m^2/s] shaped like ``eta``; None (the paper):
                the linear potential of ``eta``.
            valid: bool ``(batch, n_sensors, nt)``, False where ``eta_cal`` is no
                measurement (a gap of an imported record): those samples drop out of
                ``N_norm``, the sensor term and the sensors' standard deviation, which then
                average over the measured samples only. None: all are measured.
            radar: The snapshots behind the batch; required when ``radar_weight > 0``,
                ignored otherwise.
            return_fields: Also return the fields behind the terms.

        Returns:
            ``terms``: dict with keys ``LOSS_TERMS`` (and ``RADAR_TERM`` when
            ``radar_weight > 0``), each a 0-d tensor; ``"loss"`` is the
            weighted total, the others are unweighted. With ``return_fields``, the tuple
            ``(terms, fields)`` where ``fields`` holds, each ``(batch, nx, nt)``: ``"phis"``,
            the surface potential [m^2/s] the residuals used (``phis`` or the linear one),
            and the residual fields ``"kinematic"`` [m/s] and ``"dynamic"`` [m^2/s^2] (valid
            in the central region only).

        Raises:
            LossInputError: On shape, dtype or device mismatches, sensor indices out of
                range, an all-zero sensor series (N_norm = 0), or a radar weight without
                ``radar`` (or with snapshots that do not fit eta).
        """
        indices = self._check_inputs(eta, eta_cal, sensor_indices)
        if phis is not None and (
            not isinstance(phis, Tensor) or phis.shape != eta.shape or phis.dtype != eta.dtype or phis.device != eta.device
        ):
            got = (tuple(phis.shape), phis.dtype, phis.device) if isinstance(phis, Tensor) else type(phis).__name__
            raise LossInputError(
                f"PINOLoss: phis must be a tensor shaped like eta {tuple(eta.shape)} with its dtype and device, got {got}"
            )
        batch, nx, nt = eta.shape
        x_central, t_central = central_slices(nx, nt)

        cal_central = eta_cal[..., t_central]
        if valid is None:
            weight = torch.ones_like(cal_central)
        else:
            if not isinstance(valid, Tensor) or valid.shape != eta_cal.shape:
                got = tuple(valid.shape) if isinstance(valid, Tensor) else type(valid).__name__
                raise LossInputError(f"PINOLoss: valid must be a tensor shaped like eta_cal {tuple(eta_cal.shape)}, got {got}")
            weight = valid[..., t_central].to(device=eta.device, dtype=eta.dtype)
            cal_central = torch.where(weight > 0, cal_central, torch.zeros_like(cal_central))  # NaN-safe
        measured = weight.sum(dim=(-2, -1))
        if bool((measured < 2).any()):
            empty = torch.nonzero(measured < 2).flatten().tolist()
            raise LossInputError(
                f"PINOLoss: eta_cal has fewer than 2 measured samples in the central time window for batch index(es) {empty}"
            )
        n_norm = (weight * cal_central.square()).sum(dim=(-2, -1)) / measured
        if bool((n_norm == 0).any()):
            zero_samples = torch.nonzero(n_norm == 0).flatten().tolist()
            raise LossInputError(
                f"PINOLoss: eta_cal is zero in the central time window for batch index(es) {zero_samples}, "
                "so N_norm = mean(eta_cal^2) = 0"
            )

        at_sensors = torch.gather(eta, 1, indices.unsqueeze(-1).expand(-1, -1, nt))
        sensor = (weight * (at_sensors[..., t_central] - cal_central).square()).sum(dim=(-2, -1)) / measured

        if phis is None:
            phis = linear_potential(eta, dx=self.dx, depth=self.depth, window_alpha=self.potential_window_alpha, g=self.g)
        kinematic_field, dynamic_field = fsbc_residuals(
            eta,
            phis,
            dx=self.dx,
            dt=self.dt,
            depth=self.depth,
            order=self.order,
            window_alpha=self.window_alpha,
            g=self.g,
        )
        kinematic = (
            kinematic_field[..., x_central, t_central].square().mean(dim=(-2, -1))
        )
        dynamic = dynamic_field[..., x_central, t_central].square().mean(dim=(-2, -1))

        # Sample standard deviation (Bessel's correction, as torch.std) over the measured samples.
        cal_mean = (weight * cal_central).sum(dim=(-2, -1), keepdim=True) / measured[:, None, None]
        std_cal = ((weight * (cal_central - cal_mean).square()).sum(dim=(-2, -1)) / (measured - 1)).sqrt()
        std_pred = eta[..., x_central, t_central].reshape(batch, -1).std(dim=-1)
        regularization = (std_cal - std_pred).square()

        per_sample = {
            "sensor": sensor,
            "kinematic": kinematic,
            "dynamic": dynamic,
            "regularization": regularization,
        }
        terms = {name: (value / n_norm).mean() for name, value in per_sample.items()}
        # Balancing steers the optimiser only: outside training the total is the configured
        # loss, so that val/loss, which early stopping and the best checkpoint follow, stays
        # one objective over the epochs (the multipliers move every step).
        weights = self.weights
        if self.balancer is not None and self.training:
            self.balancer.update(terms)
            weights = self.effective_weights()
        total = sum(weights[name] * value for name, value in terms.items())
        if self.radar_weight > 0:
            mismatch = self._radar_mismatch(eta, radar, x_central, t_central)
            if self.radar_amplitude_gate and self.training:
                # Without it, a field that shrinks is pulled ever harder by the images until the
                # calibration buoy loses its grip on the amplitude (see the class). In eval mode
                # the term stays ungated, or val/loss would reward small fields.
                ratio = torch.where(std_cal > 0, std_pred / std_cal, torch.ones_like(std_pred))
                mismatch = ratio.detach().clamp(max=1.0) * mismatch
            terms[RADAR_TERM] = mismatch.mean()
            total = total + self.radar_weight * terms[RADAR_TERM]
        terms = {"loss": total, **terms}
        if not return_fields:
            return terms
        return terms, {
            "phis": phis,
            "kinematic": kinematic_field,
            "dynamic": dynamic_field,
        }

    def _radar_mismatch(self, eta: Tensor, radar: RadarObservation | None, rows: slice, times: slice) -> Tensor:
        """Radar-image mismatch per sample, ``(batch,)``, over the central region (see the class)."""
        if radar is None:
            raise LossInputError("PINOLoss: radar_weight > 0 needs the radar snapshots (radar=RadarObservation(...))")
        batch, nx, nt = eta.shape
        index = torch.as_tensor(radar.snapshot_index, dtype=torch.int64, device=eta.device)
        if radar.intensity.shape != (batch, nx, index.numel()) or bool(((index < 0) | (index >= nt)).any()):
            raise LossInputError(
                f"PINOLoss: radar intensity of shape {tuple(radar.intensity.shape)} with snapshot indices in "
                f"[{int(index.min())}, {int(index.max())}] does not fit eta of shape {tuple(eta.shape)}"
            )
        inside = (index >= times.start) & (index < times.stop)
        try:
            mismatch = radar_image_mismatch(
                eta[..., index[inside]],
                radar.intensity[..., inside.to(radar.intensity.device)].to(device=eta.device),
                torch.as_tensor(radar.x, device=eta.device),
                antenna_height=radar.antenna_height,
                window_alpha=self.window_alpha,
                rows=rows,
            )
        except SensorInputError as error:
            raise LossInputError(f"PINOLoss: {error}") from None
        return mismatch

    @staticmethod
    def _check_inputs(
        eta: Tensor, eta_cal: Tensor, sensor_indices: Tensor | Sequence[int]
    ) -> Tensor:
        """Validate the inputs; return the sensor indices as a long tensor (batch, n_sensors)."""
        for name, value in (("eta", eta), ("eta_cal", eta_cal)):
            if not isinstance(value, Tensor) or value.dtype not in (
                torch.float32,
                torch.float64,
            ):
                got = value.dtype if isinstance(value, Tensor) else type(value).__name__
                raise LossInputError(
                    f"PINOLoss: {name} must be a float32 or float64 tensor, got {got}"
                )
            if value.ndim != 3:
                expected = (
                    "(batch, nx, nt)" if name == "eta" else "(batch, n_sensors, nt)"
                )
                raise LossInputError(
                    f"PINOLoss: {name} must have shape {expected}, got {tuple(value.shape)}"
                )
        batch, nx, nt = eta.shape
        if eta_cal.shape[0] != batch or eta_cal.shape[1] < 1 or eta_cal.shape[2] != nt:
            raise LossInputError(
                f"PINOLoss: eta_cal must have shape (batch={batch}, n_sensors >= 1, nt={nt}) to match eta, "
                f"got {tuple(eta_cal.shape)}"
            )
        if eta_cal.dtype != eta.dtype or eta_cal.device != eta.device:
            raise LossInputError(
                f"PINOLoss: eta_cal must have the dtype and device of eta ({eta.dtype}, {eta.device}), "
                f"got ({eta_cal.dtype}, {eta_cal.device})"
            )
        n_sensors = eta_cal.shape[1]
        indices = torch.as_tensor(sensor_indices)
        given_shape = tuple(indices.shape)
        if (
            indices.is_floating_point()
            or indices.is_complex()
            or indices.dtype == torch.bool
        ):
            raise LossInputError(
                f"PINOLoss: sensor_indices must be integers, got dtype {indices.dtype}"
            )
        if indices.ndim == 1:
            indices = indices.unsqueeze(0).expand(batch, -1)
        if indices.shape != (batch, n_sensors):
            raise LossInputError(
                f"PINOLoss: sensor_indices must have shape ({n_sensors},) or ({batch}, {n_sensors}) "
                f"to match eta_cal, got {given_shape}"
            )
        if indices.numel() and bool(((indices < 0) | (indices >= nx)).any()):
            raise LossInputError(
                f"PINOLoss: sensor_indices must lie in [0, nx={nx}), got min {int(indices.min())} "
                f"and max {int(indices.max())}"
            )
        return indices.to(device=eta.device, dtype=torch.long)
