"""The LightningModule: a PINO trained with the physics-informed loss, no ground truth needed.

Wiring only: the network is :class:`pinowave.models.PINO` inside a
:class:`~pinowave.training.reconstructor.WaveReconstructor`, the loss is
:class:`~pinowave.training.loss.PINOLoss`, the metric :class:`pinowave.metrics.SSP`.
Batches are the dicts of :mod:`pinowave.data.datamodule`.
"""

from __future__ import annotations

import inspect
import math
import pickle
import time
import zipfile
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from lightning.pytorch import LightningModule
from lightning.pytorch.callbacks import Timer
from torch import Tensor, nn

from pinowave.configs import POSITIVE, at_least, require
from pinowave.errors import first_line
from pinowave.metrics import SSP, amplitude_factor, ssp
from pinowave.models import PINO, count_weights
from pinowave.physics.regions import central_slices
from pinowave.sensors import CaseName
from pinowave.training.errors import CheckpointError, TrainingConfigError
from pinowave.training.loss import PINOLoss, RadarObservation
from pinowave.training.reconstructor import WaveReconstructor
from pinowave.training.refinement import refine_fields

__all__ = ["DATA_LAYOUT_KEY", "INFERENCE_SETTINGS", "PINOModule", "TEST_TABLE_COLUMNS", "load_checkpoint"]

DATA_LAYOUT_KEY = "pinowave_data_layout"
"""Checkpoint entry with the data layout (``WaveDataModule.layout()``) the model was trained on."""

INFERENCE_SETTINGS = ("refine_steps", "refine_lr")
"""Model settings of how a trained network answers, not of the network: a test or predict of
a checkpoint takes them from its config and command line, not from the checkpoint."""

LR_SCHEDULES = ("step", "budget")
"""Values of ``PINOModule(lr_schedule=...)``."""

STAGES = ("train", "val", "test")
FIELDS = ("eta", "phis")

TEST_TABLE_COLUMNS: tuple[str, ...] = (
    "sample",
    "peak_wavelength",
    "steepness",
    "hs",
    "seed",
    "ssp_eta",
    "ssp_phis",
    "amplitude_factor",
    "inference_time_s",
    "ssp_eta_operator",
    "ssp_phis_operator",
)
"""Columns of :attr:`PINOModule.test_table` (one row per test sample; SSPs and the amplitude
factor of eta, :func:`pinowave.metrics.amplitude_factor`, NaN without truth). The
``*_operator`` SSPs are those of the trained operator's own fields; they differ from
``ssp_eta``/``ssp_phis`` only with instance-wise refinement (``refine_steps``)."""


class PINOModule(LightningModule):
    """Physics-informed neural operator for wave field reconstruction (paper Sec. II.C).

    Logged per epoch for ``train``, ``val`` and ``test`` (``<stage>/<name>``): every loss
    term of :data:`pinowave.training.loss.LOSS_TERMS` (and ``radar_image`` with a radar weight), and, when the data have ground truth,
    ``ssp_eta``, ``ssp_phis`` (mean over samples, central region) and their variances
    ``ssp_eta_var``, ``ssp_phis_var``; also ``train/epoch_time_s``, ``train/lr`` and
    ``test/inference_time_s`` (reconstruction time per sample, eta and Phi^s) and, with ground
    truth, ``test/amplitude_factor`` (mean of the per-sample least-squares factor that would
    scale the reconstructed eta onto the truth: above 1 for fields that are too small).

    Args:
        case: ``"buoy"`` (case A) or ``"radar"`` (case B); linked from the data.
        n_sensors: Size of the sparse input axis (buoys or radar snapshots); linked.
        nx: Grid points along x; linked.
        nt: Time steps; linked.
        dx: Grid spacing [m]; linked.
        dt: Time step [s]; linked.
        depth: Water depth [m]; linked.
        layers: Fourier layers n_F.
        modes: Fourier modes n_m kept per axis.
        width: Latent channels n_w.
        padding: Zero padding at the end of the x axis before the Fourier layers, and of
            the t axis unless ``time_padding`` is set.
        time_modes: Fourier t frequencies kept per layer; ``None``: ``modes`` (paper). See
            ``PINO``: 128 x-modes with 32 t-modes follow the dispersion relation on the paper grid.
        counter_modes: Fourier x-modes kept per layer for waves travelling towards -x;
            ``None``: ``modes`` (paper). See ``PINO``: the seas travel towards +x, so few of
            these free the weights for more ``modes``.
        time_padding: Zero padding at the end of the t axis; ``None``: ``padding`` (paper).
            Pick it so that ``nt + time_padding`` is a fast FFT length (e.g. 250 + 6 = 256).
        input_normalization: ``"none"`` (paper) or ``"standardize"``: measurements are
            standardised per row (buoy or range bin) with statistics of the training split,
            computed by the data module at the start of ``fit`` and stored with the weights
            (``PINO``; needed for radar, docs/radar.md).
        surface_potential: Where Phi^s comes from: ``"linear"`` (the paper: linear theory
            of the predicted eta), ``"network"`` (a second output channel of the PINO) or
            ``"linear_plus_network"`` (linear theory plus that channel as a correction).
            Both surface conditions are evaluated on the resulting (eta, Phi^s), and the Phi^s
            metrics use it (``WaveReconstructor``, docs/loss.md).
        hosm_order: Order M of the HOSM series in the physics loss.
        window_alpha: Tukey parameter of the tapers in the loss (paper: 0.05).
        potential_window_alpha: Tukey parameter of the x taper before the linear Phi^s, in
            the loss and in the reconstructed fields; ``None``: ``window_alpha`` (paper). 0.5
            removes most of the bias of the linear potential (``PINOLoss``, docs/loss.md).
        sensor_weight: Weight of L_sensor.
        kinematic_weight: Weight of L_phy,1.
        dynamic_weight: Weight of L_phy,2.
        regularization_weight: lambda_reg, weight of L_reg.
        radar_weight: Weight of the radar-image term (case B only; not in the paper: 0, off):
            one minus the correlation of the range-detrended tilt modulation of the predicted
            eta with the observed snapshots' (``PINOLoss``, docs/radar.md), so that the loss
            sees every lit pixel and not only the calibration buoy. Logged as
            ``<stage>/radar_image``.
        radar_amplitude_gate: Scale the radar-image term by min(1, std(eta) / std(eta_cal)),
            with no gradient through the factor (``PINOLoss``): keeps the fields from
            collapsing under heavy receiver noise (docs/radar.md); off by default, since on
            clean images it costs a little accuracy.
        loss_balancing: ``"fixed"`` (the paper's weights throughout) or ``"relobralo"``
            (Bischof & Kraus 2021; :mod:`pinowave.training.balancing`); the effective weights
            are logged per epoch as ``train/weight_<term>``.
        balancing_alpha: ReLoBraLo's memory alpha, in [0, 1].
        balancing_lookback: ReLoBraLo's mean lookback probability E[rho], in [0, 1].
        balancing_temperature: ReLoBraLo's temperature T > 0.
        balancing_warmup: Training steps before ReLoBraLo starts (its reference losses are
            those of that step; the PINO's physics terms start near zero).
        lr: Initial AdamW learning rate.
        weight_decay: AdamW weight decay.
        lr_schedule: ``"step"`` (the paper's: times ``lr_gamma`` every ``lr_step_epochs``
            epochs) or ``"budget"``: linear decay to zero over the training budget, updated
            every step (the schedule Li, Yumer & Ramanan 2020, "Budgeted training", found best
            when the budget is fixed). The budget is whichever of ``trainer.max_time`` and the
            trainer's step limit (``max_epochs``/``max_steps``) ends first, so a 28-min preset
            anneals in 28 min however fast the machine is.
        lr_step_epochs: With ``"step"``: the learning rate is multiplied by ``lr_gamma`` every
            this many epochs.
        lr_gamma: With ``"step"``: factor of each learning-rate step.
        refine_steps: Instance-wise refinement at test and predict (not in the paper; 0, off):
            each sample's fields come from a copy of the trained network after this many Adam
            steps on that sample's own loss (:mod:`pinowave.training.refinement`). The test
            table then also holds the trained operator's own SSPs (``ssp_eta_operator``,
            ``ssp_phis_operator``), logged as ``test/ssp_eta_operator``.
        refine_lr: Adam's learning rate of the refinement.
    """

    def __init__(
        self,
        case: CaseName = "buoy",
        n_sensors: int = 5,
        nx: int = 500,
        nt: int = 500,
        dx: float = 2000.0 / 512,
        dt: float = 0.2,
        depth: float = 500.0,
        layers: int = 3,
        modes: int = 128,
        width: int = 32,
        padding: int = 12,
        time_modes: int | None = None,
        counter_modes: int | None = None,
        time_padding: int | None = None,
        input_normalization: Literal["none", "standardize"] = "none",
        surface_potential: Literal["linear", "network", "linear_plus_network"] = "linear",
        hosm_order: int = 4,
        window_alpha: float = 0.05,
        potential_window_alpha: float | None = None,
        sensor_weight: float = 1.0,
        kinematic_weight: float = 1.0,
        dynamic_weight: float = 1.0,
        regularization_weight: float = 0.25,
        radar_weight: float = 0.0,
        radar_amplitude_gate: bool = False,
        loss_balancing: Literal["fixed", "relobralo"] = "fixed",
        balancing_alpha: float = 0.99,
        balancing_lookback: float = 0.99,
        balancing_temperature: float = 1.0,
        balancing_warmup: int = 100,
        lr: float = 1e-3,
        weight_decay: float = 0.01,
        lr_schedule: Literal["step", "budget"] = "step",
        lr_step_epochs: int = 25,
        lr_gamma: float = 0.5,
        refine_steps: int = 0,
        refine_lr: float = 1e-3,
    ) -> None:
        super().__init__()
        require(refine_steps, at_least(0), "model.refine_steps", TrainingConfigError)
        require(refine_lr, POSITIVE, "model.refine_lr", TrainingConfigError)
        if lr_schedule not in LR_SCHEDULES:
            raise TrainingConfigError(f"model.lr_schedule must be one of {LR_SCHEDULES}, got {lr_schedule!r}")
        if radar_weight != 0 and case != "radar":
            raise TrainingConfigError(
                f"model.radar_weight = {radar_weight!r} needs case 'radar' (the radar images are its data), got case {case!r}"
            )
        # The run's params are the whole resolved config (pinowave.tracking), not these alone.
        self.save_hyperparameters(logger=False)
        self.configure_models()
        self.configure_losses()
        self.configure_metrics()
        self.test_table: dict[str, np.ndarray] = {}
        self._test_records: dict[str, list[Tensor]] = {}
        self._epoch_started = 0.0

    @classmethod
    def for_inference(
        cls, reconstructor: WaveReconstructor, hyperparameters: dict[str, Any], *, dt: float, **settings: Any
    ) -> PINOModule:
        """A module around an already trained ``reconstructor`` (eval mode), with the loss of its
        training ``hyperparameters`` on a grid of time step ``dt`` [s] (a finer one than in
        training after ``PINO.refine_time``), for instance-wise refinement of a loaded model.

        Args:
            reconstructor: The trained reconstructor; used as it is, not copied.
            hyperparameters: The training module's hyperparameters (a checkpoint's, or a logged
                model's ``metadata["pinowave"]["model"]``); keys this version does not know are
                ignored.
            dt: Time step of the fields the reconstructor gives [s].
            settings: Overrides, e.g. ``refine_steps`` and ``refine_lr``.
        """
        known = inspect.signature(cls.__init__).parameters
        values = {key: value for key, value in hyperparameters.items() if key in known and key != "self"}
        module = cls(**{**values, "dt": float(dt), **settings})
        module.reconstructor = reconstructor
        return module.eval()

    # ------------------------------------------------------------------ configuration
    def configure_models(self) -> None:
        h = self.hparams
        network = PINO(
            h.case,
            h.n_sensors,
            h.nx,
            h.nt,
            h.layers,
            h.modes,
            h.width,
            h.padding,
            # checkpoints written before the option pad both axes alike
            time_padding=h.get("time_padding"),
            time_modes=h.get("time_modes"),
            counter_modes=h.get("counter_modes"),
            input_normalization=h.get("input_normalization", "none"),
            outputs=1 if self._surface_potential == "linear" else 2,
        )
        self.reconstructor = WaveReconstructor(
            network,
            dx=h.dx,
            depth=h.depth,
            window_alpha=self._potential_window_alpha,
            surface_potential=self._surface_potential,
        )

    def configure_losses(self) -> None:
        h = self.hparams
        self.loss_fn = PINOLoss(
            h.dx,
            h.dt,
            h.depth,
            order=h.hosm_order,
            window_alpha=h.window_alpha,
            potential_window_alpha=self._potential_window_alpha,
            sensor_weight=h.sensor_weight,
            kinematic_weight=h.kinematic_weight,
            dynamic_weight=h.dynamic_weight,
            regularization_weight=h.regularization_weight,
            radar_weight=h.get("radar_weight", 0.0),  # checkpoints written before the term have none
            radar_amplitude_gate=h.get("radar_amplitude_gate", False),
            # checkpoints written before balancing existed have none of these: the paper's
            balancing=h.get("loss_balancing", "fixed"),
            balancing_alpha=h.get("balancing_alpha", 0.99),
            balancing_lookback=h.get("balancing_lookback", 0.99),
            balancing_temperature=h.get("balancing_temperature", 1.0),
            balancing_warmup=h.get("balancing_warmup", 100),
        )

    @property
    def _surface_potential(self) -> str:
        # checkpoints written before the option have none: the paper's; WaveReconstructor checks it
        return self.hparams.get("surface_potential", "linear")

    @property
    def _potential_window_alpha(self) -> float:
        # checkpoints written before the option have no such hyperparameter: the paper's taper
        value = self.hparams.get("potential_window_alpha")
        return self.hparams.window_alpha if value is None else value

    def configure_metrics(self) -> None:
        self.ssp_metrics = nn.ModuleDict({f"{stage}_{field}": SSP() for stage in STAGES for field in FIELDS})

    def configure_optimizers(self) -> dict[str, Any]:
        h = self.hparams
        optimizer = torch.optim.AdamW(self.parameters(), lr=h.lr, weight_decay=h.weight_decay)
        # checkpoints written before the option have none: the paper's step schedule
        if h.get("lr_schedule", "step") == "budget":
            scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda _: 1.0 - self.budget_spent())
            return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
        scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=h.lr_step_epochs, gamma=h.lr_gamma)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "epoch"}}

    def budget_spent(self) -> float:
        """Fraction in [0, 1] of the training budget spent: the larger of the time fraction
        (``trainer.max_time``, from Lightning's ``Timer``, whose clock a resumed fit restores)
        and the step fraction (``trainer.estimated_stepping_batches``); rank 0's value under
        DDP. 0 outside a fit, and throughout a fit with neither limit."""
        if self._trainer is None:
            return 0.0
        trainer = self.trainer
        spent = 0.0
        total_steps = trainer.estimated_stepping_batches
        if math.isfinite(total_steps) and total_steps > 0:
            spent = trainer.global_step / total_steps
        for callback in trainer.callbacks:
            if isinstance(callback, Timer) and callback.time_remaining() is not None:
                elapsed = callback.time_elapsed()
                spent = max(spent, elapsed / max(elapsed + callback.time_remaining(), 1e-9))
        if trainer.world_size > 1:
            # each process has its own clock; DDP replicas must step with one learning rate
            spent = trainer.strategy.broadcast(spent, src=0)
        return min(max(spent, 0.0), 1.0)

    @property
    def n_weights(self) -> int:
        """Number of real weights of the network (complex weights count twice)."""
        return count_weights(self.reconstructor.network)

    def setup(self, stage: str) -> None:
        # Input statistics come from the training split; a resumed fit then restores the
        # same values from its checkpoint, and test/predict take them from the checkpoint.
        network = self.reconstructor.network
        datamodule = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if stage == "fit" and network.input_normalization != "none" and hasattr(datamodule, "input_statistics"):
            mean, std = datamodule.input_statistics()
            network.set_input_statistics(torch.from_numpy(mean), torch.from_numpy(std))

    # ------------------------------------------------------------------ forward
    def forward(self, measurements: Tensor) -> Tensor:
        """Surface elevation [m] ``(batch, nx, nt)`` from measurements ``(batch, a, b)``."""
        return self.reconstructor(measurements)

    def _step(self, batch: dict[str, Tensor], stage: str) -> Tensor:
        eta, phis = self.reconstructor.reconstruct(batch["input"])
        terms = self._loss_terms(eta, phis, batch)
        self._log_terms(terms, stage, batch_size=eta.shape[0])
        if "eta" in batch:
            self._update_ssp(stage, eta.detach(), phis.detach(), batch)
        return terms["loss"]

    def _loss_terms(self, eta: Tensor, phis: Tensor, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        return self.loss_fn(
            eta, batch["eta_cal"], batch["sensor_index"], phis=phis, valid=batch.get("eta_cal_valid"),
            radar=self._radar_observation(batch),
        )

    def _radar_observation(self, batch: dict[str, Tensor]) -> RadarObservation | None:
        """The snapshots of a radar batch for the loss's radar-image term (None without the term)."""
        if self.loss_fn.radar_weight == 0:
            return None
        if "snapshot_index" not in batch:
            raise TrainingConfigError(
                "model.radar_weight > 0 needs every radar snapshot on the output time grid: "
                f"the snapshots are not a multiple of dt = {float(batch['dt'][0]):g} s apart (choose data.t_stride so they are)"
            )
        return RadarObservation(
            intensity=batch["input"],
            snapshot_index=batch["snapshot_index"][0],
            x=batch["x"][0],
            antenna_height=float(batch["antenna_height"][0]),
        )

    def training_step(self, batch: dict[str, Tensor], batch_idx: int) -> Tensor:
        loss = self._step(batch, "train")
        self.log("loss", loss, prog_bar=True, logger=False, on_step=True, on_epoch=False)
        return loss

    def validation_step(self, batch: dict[str, Tensor], batch_idx: int) -> None:
        self._step(batch, "val")

    def test_step(self, batch: dict[str, Tensor], batch_idx: int) -> None:
        started = time.perf_counter()
        eta, phis = self.reconstructor.fields(batch["input"])
        operator_fields = (eta, phis)
        if self.refine_steps:
            eta, phis = self.refined_fields(batch)
        if eta.is_cuda:
            torch.cuda.synchronize(eta.device)
        per_sample_time = (time.perf_counter() - started) / eta.shape[0]
        terms = self._loss_terms(eta, phis, batch)
        self._log_terms(terms, "test", batch_size=eta.shape[0])
        self.log("test/inference_time_s", per_sample_time, on_step=False, on_epoch=True, batch_size=eta.shape[0], sync_dist=True)
        nan = torch.full_like(batch["peak_wavelength"], float("nan"))
        ssp_eta = ssp_phis = amplitude = operator_ssp_eta = operator_ssp_phis = nan
        if "eta" in batch:
            self._update_ssp("test", eta, phis, batch)
            ssp_eta, ssp_phis, amplitude = self._central_scores(eta, phis, batch)
            operator_ssp_eta, operator_ssp_phis, _ = (
                self._central_scores(*operator_fields, batch) if self.refine_steps else (ssp_eta, ssp_phis, None)
            )
            self.log("test/amplitude_factor", amplitude.nanmean(), on_step=False, on_epoch=True, batch_size=eta.shape[0], sync_dist=True)
            if self.refine_steps:
                for field, values in (("eta", operator_ssp_eta), ("phis", operator_ssp_phis)):
                    self.log(f"test/ssp_{field}_operator", values.mean(), on_step=False, on_epoch=True, batch_size=eta.shape[0], sync_dist=True)
        row = {
            "sample": batch["sample"],
            "peak_wavelength": batch["peak_wavelength"],
            "steepness": batch["steepness"],
            "hs": batch["hs"],
            "seed": batch["seed"],
            "ssp_eta": ssp_eta,
            "ssp_phis": ssp_phis,
            "amplitude_factor": amplitude,
            "inference_time_s": torch.full_like(nan, per_sample_time),
            "ssp_eta_operator": operator_ssp_eta,
            "ssp_phis_operator": operator_ssp_phis,
        }
        for name, values in row.items():
            self._test_records.setdefault(name, []).append(values.detach())

    @staticmethod
    def _central_scores(eta: Tensor, phis: Tensor, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """Per-sample SSP(eta), SSP(Phi^s) and amplitude factor on the central region, ``(batch,)`` each."""
        x_slice, t_slice = central_slices(eta.shape[-2], eta.shape[-1])
        central_eta, true_eta = eta[:, x_slice, t_slice], batch["eta"][:, x_slice, t_slice]
        return (
            ssp(central_eta, true_eta).double(),
            ssp(phis[:, x_slice, t_slice], batch["phis"][:, x_slice, t_slice]).double(),
            amplitude_factor(central_eta, true_eta).double(),
        )

    @property
    def refine_steps(self) -> int:
        # checkpoints written before the option have none: no refinement
        return int(self.hparams.get("refine_steps", 0))

    def refined_fields(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Each sample's ``(eta, phis)``, ``(batch, nx, nt)`` each, after ``refine_steps`` Adam
        steps on its own loss (:func:`~pinowave.training.refinement.refine_fields`); the
        batch's truth, if any, is dropped first."""
        truthless = {key: value for key, value in batch.items() if key not in FIELDS}
        eta, phis, _ = refine_fields(
            self.reconstructor,
            lambda eta, phis, sample: self._loss_terms(eta, phis, sample)["loss"],
            truthless,
            steps=self.refine_steps,
            lr=float(self.hparams.get("refine_lr", 1e-3)),
        )
        return eta, phis

    def predict_step(self, batch: dict[str, Tensor], batch_idx: int) -> dict[str, Tensor]:
        """``{"sample": (b,), "eta": (b, nx, nt) [m], "phis": (b, nx, nt) [m^2/s]}``."""
        eta, phis = self.refined_fields(batch) if self.refine_steps else self.reconstructor.fields(batch["input"])
        return {"sample": batch["sample"], "eta": eta, "phis": phis}

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # What a measurement file must match to be reconstructed by these weights.
        datamodule = getattr(self.trainer, "datamodule", None)
        if datamodule is not None and hasattr(datamodule, "layout"):
            checkpoint[DATA_LAYOUT_KEY] = datamodule.layout()

    # ------------------------------------------------------------------ epoch hooks
    def on_train_epoch_start(self) -> None:
        self._epoch_started = time.perf_counter()

    def on_train_epoch_end(self) -> None:
        self.log("train/epoch_time_s", time.perf_counter() - self._epoch_started)
        self.log("train/lr", self.optimizers().param_groups[0]["lr"])
        if self.loss_fn.balancer is not None:
            for name, weight in self.loss_fn.effective_weights().items():
                self.log(f"train/weight_{name}", weight)
        self._log_ssp_variance("train")

    def on_validation_epoch_end(self) -> None:
        self._log_ssp_variance("val")

    def on_test_epoch_start(self) -> None:
        self._test_records = {}
        self.test_table = {}

    def on_test_epoch_end(self) -> None:
        self._log_ssp_variance("test")
        self.test_table = self._gather_test_records()

    # ------------------------------------------------------------------ logging helpers
    def _log_terms(self, terms: dict[str, Tensor], stage: str, batch_size: int) -> None:
        for name in terms:
            self.log(f"{stage}/{name}", terms[name], on_step=False, on_epoch=True, batch_size=batch_size, sync_dist=True)

    def _update_ssp(self, stage: str, eta: Tensor, phis: Tensor, batch: dict[str, Tensor]) -> None:
        for field, predicted in (("eta", eta), ("phis", phis)):
            metric = self.ssp_metrics[f"{stage}_{field}"]
            metric.update(predicted, batch[field])
            self.log(f"{stage}/ssp_{field}", metric, on_step=False, on_epoch=True, batch_size=eta.shape[0])

    def _log_ssp_variance(self, stage: str) -> None:
        for field in FIELDS:
            metric = self.ssp_metrics[f"{stage}_{field}"]
            # Every process sees ground truth or none does (it is a property of the file),
            # so this collective call is made on all ranks or on none.
            if metric.update_called:
                self.log(f"{stage}/ssp_{field}_var", metric.variance().float())

    def _gather_test_records(self) -> dict[str, np.ndarray]:
        """Per-sample test rows of all processes, one per sample, sorted by sample index."""
        if not self._test_records:
            return {}
        local = {name: torch.cat(values) for name, values in self._test_records.items()}
        if self.trainer.world_size > 1:
            # DistributedSampler pads the ranks to equal length by repeating samples.
            local = {name: self.all_gather(values).reshape(-1) for name, values in local.items()}
        samples = local["sample"].cpu().numpy()
        _, first = np.unique(samples, return_index=True)
        return {name: local[name].cpu().numpy()[first] for name in TEST_TABLE_COLUMNS}


def load_checkpoint(path: str) -> tuple[PINOModule, dict[str, Any]]:
    """A trained module (eval mode, CPU) and the data layout it was trained on.

    Loads with ``weights_only=True``: a pinowave checkpoint holds tensors and plain values only.

    Args:
        path: A checkpoint written by a pinowave ``fit``.

    Returns:
        ``(module, layout)``; ``layout`` is the ``WaveDataModule.layout()`` dict of training.

    Raises:
        CheckpointError: If the file cannot be read as a pinowave checkpoint.
    """
    checkpoint = read_checkpoint(path)
    module = PINOModule.load_from_checkpoint(path, map_location="cpu", weights_only=True)
    return module.eval(), dict(checkpoint[DATA_LAYOUT_KEY])


def read_checkpoint(path: str) -> dict[str, Any]:
    """The contents of a pinowave checkpoint file, read safely (``weights_only``, memory-mapped).

    The one loader of fit, test and reconstruct: a missing, truncated or foreign file, or a
    pickle payload (which ``weights_only`` refuses to execute), is a one-line error.

    Raises:
        CheckpointError: Naming the file and what is wrong with it.
    """
    if not Path(path).is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    if not zipfile.is_zipfile(path):  # what torch.save writes; a truncated one has no central directory
        raise CheckpointError(f"{path}: not a readable checkpoint (not a torch.save zip archive: truncated or another kind of file)")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except pickle.UnpicklingError:
        # torch's own message is a paragraph about its defaults; the user needs the gist
        raise CheckpointError(
            f"{path}: not a readable checkpoint (it holds pickled Python objects beyond tensors and plain "
            "values; pinowave loads weights only and never runs code from a file)"
        ) from None
    except (OSError, RuntimeError, EOFError, ValueError, AttributeError) as error:
        reason = first_line(error)
        raise CheckpointError(f"{path}: not a readable checkpoint ({reason})") from None
    layout = checkpoint.get(DATA_LAYOUT_KEY) if isinstance(checkpoint, dict) else None
    if layout is None or "hyper_parameters" not in checkpoint:
        raise CheckpointError(f"{path}: not a pinowave checkpoint (no {DATA_LAYOUT_KEY!r} entry)")
    return checkpoint
