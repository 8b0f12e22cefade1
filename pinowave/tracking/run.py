"""Open the MLflow run of a training command and record its configuration."""

from __future__ import annotations

import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from mlflow.entities import Param

from pinowave.tracking.logger import EpochMLFlowLogger, flatten_config
from pinowave.tracking.settings import (
    MlflowSettings,
    artifact_location,
    check_tracking_server,
    model_training_experiment,
    resolve_tracking_uri,
)

__all__ = ["CONFIG_ARTIFACT", "existing_run", "start_run"]

CONFIG_ARTIFACT = "config.yaml"
"""Artifact name of the resolved config; ``pinowave fit --config`` accepts it as is."""

_BATCH = 100  # MLflow accepts at most 100 params or tags per log_batch call
_MAX_PARAM_LENGTH = 6000  # MLflow 3's limit on a param value


def start_run(
    settings: MlflowSettings,
    config: Mapping[str, Any],
    *,
    tags: Mapping[str, str] | None = None,
    resume_run_id: str | None = None,
) -> EpochMLFlowLogger:
    """Create (or continue) the run and log the resolved config (params and ``config.yaml``).

    Call on rank 0 only (other ranks leave the logger's run unset; Lightning logs on rank 0).

    Args:
        settings: The ``mlflow:`` section of the config.
        config: The whole resolved config (nested dict, as ``--print_config`` shows it).
        tags: Extra tags (e.g. ``mlflow.parentRunId``, which nests the run under a study's
            parent run in the UI), on top of ``settings.tags``; set when the run is created.
        resume_run_id: Continue this existing run (a fit resumed from one of its checkpoints):
            metrics go on at the next epochs. MLflow params cannot change, so config values
            that differ from the logged ones (typically ``trainer.max_epochs``) are recorded
            in the tag ``pinowave.resume_changes`` instead.

    Returns:
        A logger bound to the run (``logger.run_id``).
    """
    check_tracking_server(resolve_tracking_uri(settings.tracking_uri))
    all_tags = {str(k): str(v) for k, v in {**settings.tags, **(tags or {})}.items()}
    uri = resolve_tracking_uri(settings.tracking_uri)
    logger = EpochMLFlowLogger(
        experiment_name=settings.experiment_name,
        run_name=settings.run_name,
        tracking_uri=uri,
        artifact_location=artifact_location(uri, settings.experiment_name),
        tags=all_tags or None,
        run_id=resume_run_id,
    )
    client, run_id = logger.experiment, logger.run_id
    model_training_experiment(client, client.get_experiment(client.get_run(run_id).info.experiment_id).name)
    flat = {key: value[:_MAX_PARAM_LENGTH] for key, value in flatten_config(config).items()}
    if resume_run_id is not None:
        logged = client.get_run(run_id).data.params
        changes = {key: value for key, value in flat.items() if key in logged and logged[key] != value}
        if changes:
            record = "; ".join(f"{key}: {logged[key]} -> {value}" for key, value in changes.items())
            client.set_tag(run_id, "pinowave.resume_changes", record[:_MAX_PARAM_LENGTH])
        flat = {key: value for key, value in flat.items() if key not in logged}
        client.update_run(run_id, status="RUNNING")
    params = [Param(key, value) for key, value in flat.items()]
    for start in range(0, len(params), _BATCH):
        client.log_batch(run_id, params=params[start : start + _BATCH])
    with tempfile.TemporaryDirectory(prefix="pinowave-config-") as scratch:
        path = Path(scratch) / CONFIG_ARTIFACT
        path.write_text(yaml.safe_dump(dict(config), sort_keys=False))
        client.log_artifact(run_id, str(path))
    return logger


def existing_run(tracking_uri: str, run_id: str) -> bool:
    """Whether ``run_id`` names a (not deleted) run of the store at ``tracking_uri``."""
    from mlflow import MlflowClient
    from mlflow.exceptions import MlflowException

    try:
        return MlflowClient(tracking_uri).get_run(run_id).info.lifecycle_stage == "active"
    except MlflowException:
        return False


def file_digest(path: str | Path) -> str:
    """Content digest of a data file: the first 32 hex digits of its BLAKE2b hash.

    Reads the whole file (about 1 GB/s), so two runs share a digest exactly when they read
    the same bytes, whatever the file is called or where it lies.
    """
    import hashlib

    with open(path, "rb") as handle:
        return hashlib.file_digest(handle, "blake2b").hexdigest()[:32]


def log_dataset_input(
    tracking_uri: str, run_id: str, path: str | Path, *, context: str, split_sizes: Mapping[str, int], case: str
) -> None:
    """Record the data file of a run as an MLflow dataset input (the run page's "Datasets").

    Args:
        tracking_uri: Tracking URI of the run.
        run_id: The run.
        path: The wave store file; the dataset's name is its file name, its source the
            absolute path, its digest :func:`file_digest`.
        context: ``"training"`` (fit) or ``"testing"`` (test), MLflow's ``mlflow.data.context``.
        split_sizes: Samples per split, recorded as the input tag ``pinowave.split_sizes``.
        case: ``"buoy"`` or ``"radar"``, the input tag ``pinowave.case``.
    """
    from mlflow import MlflowClient
    from mlflow.data.dataset_source_registry import resolve_dataset_source
    from mlflow.data.meta_dataset import MetaDataset
    from mlflow.entities import DatasetInput, InputTag

    path = Path(path).resolve()
    dataset = MetaDataset(source=resolve_dataset_source(str(path)), name=path.name, digest=file_digest(path))
    tags = [
        InputTag("mlflow.data.context", context),
        InputTag("pinowave.split_sizes", " / ".join(f"{n} {name}" for name, n in split_sizes.items())),
        InputTag("pinowave.case", case),
    ]
    MlflowClient(tracking_uri).log_inputs(run_id, datasets=[DatasetInput(dataset._to_mlflow_entity(), tags)])
