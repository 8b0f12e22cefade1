"""The training side of a study: check a study file against its training config, train a trial.

Checking happens before any trial starts: the base config and the fixed overrides are parsed by
the same parser as ``pinowave fit`` (nothing is instantiated, no data is read), every searched
key must be a key of the resolved config, and every grid value (or the ends of a range) must be
accepted by the parser.

:func:`train_trial` is the objective of every ``pinowave sweep`` (see
:mod:`pinowave.tuning.objective` for what it returns and raises).
"""

from __future__ import annotations

import gc
from argparse import ArgumentError
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import optuna
import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from optuna_integration import PyTorchLightningPruningCallback

from pinowave.tracking.settings import resolve_tracking_uri
from pinowave.tracking.studies import MLFLOW_RUN_ATTR, trial_run_name, trial_tags
from pinowave.training.errors import TrainingConfigError
from pinowave.tuning.errors import StudyFileError
from pinowave.tuning.objective import (
    StudyCannotRun,
    TrialContext,
    TrialFailure,
    TrialResult,
    check_finite,
)
from pinowave.tuning.report import EPOCHS, N_WEIGHTS
from pinowave.tuning.spec import StudySpec, check_config_keys, flatten_keys
from pinowave.workflows.fit import PinowaveCLI, one_line

# objective.metric -> (what Lightning logs per validation epoch, FitResult metric at the best epoch)
OBJECTIVE_KEYS = {
    "val_loss": ("val/loss", "best/val/loss"),
    "val_ssp": ("val/ssp_eta", "best/val/ssp_eta"),
}
# report column -> FitResult metric at the best epoch
RESULT_METRICS = {
    "loss_train": "best/train/loss",
    "loss_val": "best/val/loss",
    "ssp_train": "best/train/ssp_eta",
    "ssp_val": "best/val/ssp_eta",
    "ssp_val_variance": "best/val/ssp_eta_var",
}


@dataclass(frozen=True)
class TrainingSettings:
    """What the study needs to know of its training config.

    Attributes:
        config: the resolved training config (base config and fixed overrides).
        tracking_uri: where the training runs are tracked (``None``: MLflow is off).
        experiment_name: their MLflow experiment.
    """

    config: Mapping[str, Any]
    tracking_uri: str | None
    experiment_name: str


class _ParseOnlyCLI(PinowaveCLI):
    """The parser of ``pinowave fit``, stopped before it builds model, data or trainer."""

    def instantiate_classes(self) -> None:
        """Nothing to build: only the parsed config is wanted."""


def check_training_config(spec: StudySpec) -> TrainingSettings:
    """Check the study file against its training config (before any trial starts).

    Raises:
        StudyFileError: a key the training config does not have, or a value it rejects.
    """
    base = ["--config", str(spec.base_config), *spec.overrides]
    try:
        # Not seeding this process (and saying so) is all that the last override changes.
        cli = _ParseOnlyCLI([*base, "--seed_everything=false"], run=False)
    except ArgumentError as error:
        raise StudyFileError(
            f"{spec.path}: base_config {spec.base_config.name} with the fixed overrides is "
            f"rejected by the training config parser: {one_line(error)}"
        ) from None
    resolved = cli.resolved_config()
    check_config_keys(spec, flatten_keys(resolved), str(spec.base_config))
    for parameter in spec.search_space:
        # every choice, or the two ends of a range
        for value in parameter.choices or (parameter.low, parameter.high):
            try:
                cli.parser.parse_args([*base, parameter.override(value)])
            except ArgumentError as error:
                raise StudyFileError(
                    f"{spec.path}: search_space.{parameter.key}: the training config rejects "
                    f"{value!r} ({one_line(error)})"
                ) from None
    mlflow = resolved.get("mlflow") or {}
    enabled = bool(mlflow.get("enabled", True))
    return TrainingSettings(
        config=resolved,
        tracking_uri=resolve_tracking_uri(mlflow.get("tracking_uri")) if enabled else None,
        experiment_name=mlflow.get("experiment_name") or "pinowave",
    )


class DivergenceGuard(Callback):
    """Stop a trial as ``diverged`` as soon as the training or validation loss is not finite.

    (The early stopping of the training config also stops on a non-finite loss, but quietly,
    and its best epoch before the blow-up would pass as a result.)
    """

    def on_train_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._check(trainer, "train/loss")

    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if not trainer.sanity_checking:
            self._check(trainer, "val/loss")

    @staticmethod
    def _check(trainer: Trainer, name: str) -> None:
        value = trainer.callback_metrics.get(name)
        if value is not None and not torch.isfinite(value).all():
            raise TrialFailure(
                "diverged", f"{name} is {float(value)} at epoch {trainer.current_epoch}"
            )


def train_trial(trial: optuna.Trial, context: TrialContext) -> TrialResult:
    """Train one trial with :func:`pinowave.workflows.runner.fit_from_config`.

    The trial's MLflow run is a child of the study's parent run, named
    ``<study>-trial-<number>`` and tagged with the study name and trial number.

    Raises:
        optuna.TrialPruned: the pruner stopped the trial.
        TrialFailure: a configuration the model cannot take, out of memory, divergence.
        StudyCannotRun: the data cannot be read (no trial can run; fix and rerun).
    """
    from pinowave.data.datamodule import DataConfigError
    from pinowave.data.layout import StoreError
    from pinowave.models import PINOError
    from pinowave.training.loss import LossInputError
    from pinowave.workflows.runner import fit_from_config

    spec = context.spec
    monitor, best_key = OBJECTIVE_KEYS[spec.objective.metric]
    callbacks = [PyTorchLightningPruningCallback(trial, monitor=monitor), DivergenceGuard()]
    failure: TrialFailure | None = None
    try:
        result = fit_from_config(
            spec.base_config,
            spec.trial_overrides(context.params),
            extra_callbacks=callbacks,
            mlflow_parent_run_id=context.parent_run_id,
            mlflow_run_name=trial_run_name(spec.study_name, trial.number),
            mlflow_tags=trial_tags(spec.study_name, trial.number),
        )
    except (PINOError, TrainingConfigError, LossInputError) as error:
        failure = TrialFailure("config", one_line(error))
    except (StoreError, DataConfigError) as error:
        raise StudyCannotRun(one_line(error)) from None
    except (torch.cuda.OutOfMemoryError, MemoryError) as error:  # CUDA: any torch >= 1.13
        failure = TrialFailure("out_of_memory", one_line(error) or "out of memory")
    except RuntimeError as error:
        if not _is_out_of_memory(error):
            raise
        failure = TrialFailure("out_of_memory", one_line(error))
    if failure is not None:
        _release_memory()  # outside the except block: its traceback holds the tensors
        raise failure
    if best_key not in result.metrics:
        raise TrialFailure(
            "config",
            f"objective {spec.objective.metric} needs {best_key}, which the training did not log "
            "(no ground truth in the validation data?)",
        )
    value = check_finite(result.metrics[best_key], f"{best_key} of the best epoch")
    attrs: dict[str, Any] = {
        N_WEIGHTS: result.n_weights,
        # the paper's "epochs": epochs trained up to the best validation loss
        EPOCHS: result.best_epoch + 1 if result.best_epoch >= 0 else None,
        "best_epoch": result.best_epoch,
        "epochs_run": result.epochs_run,
        **{column: result.metrics.get(key) for column, key in RESULT_METRICS.items()},
        # a study that tests its trials (--test_after_fit=true) shows their test SSPs too
        "ssp_test": result.test_metrics.get("test/ssp_eta"),
        "ssp_phis_test": result.test_metrics.get("test/ssp_phis"),
        MLFLOW_RUN_ATTR: result.mlflow_run_id,
        "best_checkpoint": result.best_checkpoint,
    }
    return TrialResult(
        value=value,
        attrs=attrs,
        checkpoint=result.best_checkpoint,
        mlflow_run_id=result.mlflow_run_id,
    )


def _is_out_of_memory(error: RuntimeError) -> bool:
    text = str(error).lower()
    return "out of memory" in text or "can't allocate memory" in text


def _release_memory() -> None:
    gc.collect()
    if torch.cuda.is_available():
        torch.cuda.empty_cache()
