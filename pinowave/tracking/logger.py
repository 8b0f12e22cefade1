"""The MLflow logger of a training run: Lightning's, with epochs as metric steps."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from lightning.pytorch.loggers import MLFlowLogger
from lightning.pytorch.utilities.rank_zero import rank_zero_only, rank_zero_warn

from pinowave.errors import first_line

__all__ = ["EpochMLFlowLogger", "flatten_config"]


class EpochMLFlowLogger(MLFlowLogger):
    """``MLFlowLogger`` whose metric step is the epoch, not the optimiser step.

    Lightning adds the current epoch to every epoch-level metric dict; using it as the
    MLflow step makes the curves in the UI read "per epoch" whatever the batch size, and
    keeps train, validation and test values of one epoch on the same step.

    Hyperparameters are not logged through :meth:`log_hyperparams` (the LightningModule
    saves them with ``logger=False``): :func:`pinowave.tracking.run.start_run` logs the whole
    resolved config instead, so there is one flat set of params per run.

    A tracking server that stops answering (after the MLflow client's own retries) must not
    cost the training: the first failure prints one warning naming the server, marks the
    logger ``tracking_lost``, and training goes on untracked; checkpoints are unaffected.
    """

    tracking_lost: bool = False

    def mark_tracking_lost(self, error: BaseException, what: str) -> None:
        """Stop tracking this run after ``error`` while doing ``what``; warn once."""
        if not self.tracking_lost:
            reason = first_line(error)
            rank_zero_warn(
                f"pinowave: MLflow tracking at {self._tracking_uri} failed while {what} ({reason[:200]}); "
                f"training continues without tracking run {self.run_id}"
            )
        self.tracking_lost = True

    @rank_zero_only
    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        if self.tracking_lost:
            return
        metrics = dict(metrics)
        epoch = metrics.pop("epoch", None)
        if epoch is not None:
            step = int(epoch)
        if metrics:
            try:
                super().log_metrics(metrics, step)
            except Exception as error:  # noqa: BLE001 - any transport error of the MLflow client
                self.mark_tracking_lost(error, "logging metrics")

    @rank_zero_only
    def finalize(self, status: str = "success") -> None:
        if self.tracking_lost:
            return
        try:
            super().finalize(status)
        except Exception as error:  # noqa: BLE001
            self.mark_tracking_lost(error, "closing the run")

    @rank_zero_only
    def log_hyperparams(self, params: Any) -> None:
        """Ignored: the run's params are the resolved config, logged once at start."""


def flatten_config(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Flatten a nested config into ``{"model.layers": "3", ...}`` for MLflow params.

    Lists of scalars stay one value (``"[1, 2]"``); lists of mappings (callbacks) get their
    index in the key. ``None`` becomes ``"None"`` so every key of the config is visible.

    Args:
        config: Nested dict of the resolved config.
        prefix: Key prefix (used by the recursion).

    Returns:
        Flat dict of strings.
    """
    flat: dict[str, str] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            if value:
                flat.update(flatten_config(value, f"{name}."))
            else:
                flat[name] = "{}"
        elif isinstance(value, (list, tuple)) and any(isinstance(item, Mapping) for item in value):
            for index, item in enumerate(value):
                if isinstance(item, Mapping):
                    flat.update(flatten_config(item, f"{name}.{index}."))
                else:
                    flat[f"{name}.{index}"] = str(item)
        else:
            flat[name] = str(value)
    return flat
