"""Train from Python with exactly what ``pinowave fit`` does: the API of ``pinowave sweep``.

Example::

    from pinowave.workflows.runner import fit_from_config

    result = fit_from_config(
        "conf/quickstart.yaml",
        ["--model.layers=2", "--trainer.max_epochs=3"],
        extra_callbacks=[pruning_callback],
        mlflow_parent_run_id=study_run_id,
        mlflow_run_name="trial-7",
    )
    result.best_val_loss, result.metrics["best/val/ssp_eta"], result.n_weights
"""

from __future__ import annotations

import tempfile
from argparse import ArgumentError
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from lightning.pytorch import Callback

from pinowave.configs import ConfigNotFound
from pinowave.training.errors import TrainingConfigError
from pinowave.workflows.fit import FitResult, PinowaveCLI, config_error

__all__ = ["FitResult", "fit_from_config"]

PARENT_RUN_TAG = "mlflow.parentRunId"


def fit_from_config(
    config: str | Path | Mapping[str, Any],
    overrides: Sequence[str] = (),
    *,
    extra_callbacks: Sequence[Callback] = (),
    mlflow_parent_run_id: str | None = None,
    mlflow_run_name: str | None = None,
    mlflow_tags: Mapping[str, str] | None = None,
    run_test: bool = False,
) -> FitResult:
    """Build the CLI's model, data and trainer from a config and train.

    Args:
        config: A training config: YAML path or the same content as a dict (the ``fit``
            section of ``--print_config``, i.e. keys ``model``, ``data``, ``trainer``, ...).
        overrides: CLI-style overrides applied after the config, e.g.
            ``["--model.layers=2", "--trainer.max_epochs=3"]``.
        extra_callbacks: Callbacks added to the trainer (e.g. an Optuna pruning callback,
            which can read ``val/loss`` from ``trainer.callback_metrics``).
        mlflow_parent_run_id: Nest the MLflow run under this run (tag ``mlflow.parentRunId``).
        mlflow_run_name: Name of the MLflow run (overrides ``mlflow.run_name``).
        mlflow_tags: Extra MLflow run tags.
        run_test: Test the best checkpoint after fit (its metrics in ``FitResult.test_metrics``);
            the config's ``test_after_fit`` also turns this on.

    Returns:
        The :class:`~pinowave.workflows.fit.FitResult` of the run.

    Raises:
        TrainingConfigError: An invalid config file, key, value or override (one line).
        StoreError, DataConfigError, PINOError, ...: Bad data or model settings, as the CLI
            reports them (every :class:`pinowave.errors.PinowaveError`).
    """
    tags = dict(mlflow_tags or {})
    if mlflow_parent_run_id:
        tags[PARENT_RUN_TAG] = mlflow_parent_run_id
    with tempfile.TemporaryDirectory(prefix="pinowave-config-") as scratch:
        if isinstance(config, Mapping):
            path = Path(scratch) / "config.yaml"
            path.write_text(yaml.safe_dump(dict(config), sort_keys=False))
        else:
            path = Path(config)
        args = ["--config", str(path), *overrides]
        try:
            cli = PinowaveCLI(args, run=False, extra_callbacks=extra_callbacks, run_name=mlflow_run_name, run_tags=tags)
        except ArgumentError as error:
            raise config_error(error) from None
        except ConfigNotFound as error:
            raise TrainingConfigError(str(error)) from None
        except SystemExit as exit_:
            # jsonargparse exits only for --help / --print_config, which make no sense here.
            raise config_error(ArgumentError(None, f"overrides {list(overrides)} asked the parser to exit ({exit_.code})")) from None
    return cli.fit(cli.model, cli.datamodule, run_test=run_test or None)
