"""The trained reconstructor as an MLflow 3 LoggedModel: log it with a run, load it back.

The model is MLflow's ``python_function`` flavor with pinowave as its loader module
(:mod:`pinowave.tracking.pyfunc`): a state dict (``weights.pt``, read with
``torch.load(weights_only=True)``) and the constructor config (``config.json``). No pickle is
written or read, so loading a model from a shared server or registry runs no code from it,
and a model outlives a refactor that moves classes. (``mlflow.pytorch`` would pickle the
module, or ``torch.export`` it, which the PINO's FFT layers and variable batch do not survive.)

The model is a LoggedModel of its run's experiment (``name="model"``, ``source_run_id`` the
run, the model's hyperparameters as its params, linked as the run's output), so the run page
lists it under "Logged models" and ``runs:/<run_id>/model`` resolves to it.

Everything that a measurement file must match (case, grid, sensors, subsampling) is saved
as the model's MLflow ``metadata`` under the key ``"pinowave"`` and in ``config.json``.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pinowave.errors import PinowaveError, first_line

__all__ = ["MODEL_ARTIFACT_PATH", "ModelLoadError", "link_metrics_to_model", "load_logged_model", "log_model", "logged_model_metadata"]

MODEL_ARTIFACT_PATH = "model"
"""Name of the LoggedModel of a run: ``runs:/<run_id>/model``."""
_LOADER_MODULE = "pinowave.tracking.pyfunc"
_DATA_FOLDER = "pinowave"


class ModelLoadError(PinowaveError):
    """An MLflow model URI that cannot be resolved or is not a pinowave model (one-line message)."""


def _flat_params(values: dict[str, Any], prefix: str = "") -> dict[str, str]:
    flat: dict[str, str] = {}
    for key, value in values.items():
        if key.startswith("_"):
            continue
        if isinstance(value, dict):
            flat.update(_flat_params(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = json.dumps(value) if isinstance(value, (list, tuple)) else str(value)
    return flat


def log_model(
    module: torch.nn.Module,
    *,
    tracking_uri: str,
    run_id: str,
    metadata: dict[str, Any],
    input_shape: tuple[int, int],
    output_shape: tuple[int, int],
    registered_model_name: str | None = None,
    input_example: np.ndarray | None = None,
) -> str:
    """Save ``module`` as a LoggedModel of ``run_id``: weights plus config, no pickle.

    Uses the client API only (no fluent ``mlflow.start_run``), so it neither depends on nor
    disturbs an active run or experiment of the calling process (an Optuna study's parent
    run, for instance).

    Args:
        module: The reconstructor to log (:class:`~pinowave.training.reconstructor.WaveReconstructor`).
        tracking_uri: MLflow tracking URI of the run.
        run_id: The run that the model comes from.
        metadata: ``{"model": PINOModule hyperparameters, "data": data layout}``, saved as
            ``metadata["pinowave"]`` and as the model's ``config.json``.
        input_shape: Shape of one sample's measurements, for the model signature.
        output_shape: Shape of one reconstructed field ``(nx, nt)``.
        registered_model_name: Also register the model under this name (a new version).
        input_example: One batch of measurements ``(1, *input_shape)``, saved with the model.

    Returns:
        The model URI, ``runs:/<run_id>/model``.
    """
    import mlflow.pyfunc
    from mlflow import MlflowClient
    from mlflow.entities import LoggedModelOutput
    from mlflow.models import ModelSignature
    from mlflow.types import ParamSchema, ParamSpec, Schema, TensorSpec

    from pinowave import __version__
    from pinowave.tracking.pyfunc import write_model_folder

    signature = ModelSignature(
        inputs=Schema([TensorSpec(np.dtype(np.float32), (-1, *input_shape), "measurements")]),
        outputs=Schema([TensorSpec(np.dtype(np.float32), (-1, *output_shape), "eta")]),
        # predict(..., params={"refine_steps": N}): instance-wise refinement (tracking.pyfunc)
        params=ParamSchema([ParamSpec("refine_steps", "long", 0), ParamSpec("refine_lr", "double", 1e-3)]),
    )
    client = MlflowClient(tracking_uri)
    run = client.get_run(run_id)
    logged = client.create_logged_model(
        run.info.experiment_id,
        name=MODEL_ARTIFACT_PATH,
        source_run_id=run_id,
        params=_flat_params(metadata.get("model", {})),
        tags={"pinowave.case": str(metadata.get("model", {}).get("case", "")), "pinowave.version": __version__},
        model_type="pinowave PINO",
    )
    try:
        with tempfile.TemporaryDirectory(prefix="pinowave-model-") as scratch:
            data = Path(scratch) / _DATA_FOLDER
            write_model_folder(data, module, metadata)
            local = Path(scratch) / MODEL_ARTIFACT_PATH
            mlflow.pyfunc.save_model(
                str(local),
                loader_module=_LOADER_MODULE,
                data_path=str(data),
                signature=signature,
                input_example=input_example,
                metadata={"pinowave": metadata},
                # Listing requirements skips MLflow's inference, which would re-import and
                # re-run the model in a subprocess.
                pip_requirements=[f"torch>={torch.__version__.split('+')[0]}", f"pinowave=={__version__}"],
            )
            client.log_model_artifacts(logged.model_id, str(local))
    except BaseException:
        client.finalize_logged_model(logged.model_id, "FAILED")
        raise
    client.finalize_logged_model(logged.model_id, "READY")
    client.log_outputs(run_id, [LoggedModelOutput(logged.model_id, step=0)])
    model_uri = f"runs:/{run_id}/{MODEL_ARTIFACT_PATH}"
    if registered_model_name:
        from mlflow.exceptions import MlflowException

        try:
            client.create_registered_model(registered_model_name)
        except MlflowException:
            pass  # already registered: add a new version below
        client.create_model_version(
            registered_model_name, source=f"models:/{logged.model_id}", run_id=run_id, model_id=logged.model_id
        )
    return model_uri


def link_metrics_to_model(tracking_uri: str, run_id: str, metrics: Mapping[str, float]) -> str | None:
    """Attach metrics (the test results) to the LoggedModel of a run, and to the run's
    dataset, so the model page and the models table show them.

    Args:
        tracking_uri: MLflow tracking URI.
        run_id: The run whose model was logged (:func:`log_model`).
        metrics: Name -> value.

    Returns:
        The model id, None if the run has no LoggedModel.
    """
    import time

    from mlflow import MlflowClient
    from mlflow.entities import Metric

    client = MlflowClient(tracking_uri)
    run = client.get_run(run_id)
    models = client.search_logged_models(
        experiment_ids=[run.info.experiment_id], filter_string=f"source_run_id = '{run_id}'"
    )
    if not models or not metrics:
        return None
    model = max(models, key=lambda found: found.creation_timestamp or 0)
    inputs = run.inputs.dataset_inputs if run.inputs else []
    dataset = inputs[0].dataset if inputs else None
    now = int(time.time() * 1000)
    client.log_batch(
        run_id,
        metrics=[
            Metric(
                key, float(value), now, 0, model_id=model.model_id,
                dataset_name=dataset.name if dataset else None, dataset_digest=dataset.digest if dataset else None,
            )
            for key, value in metrics.items()
        ],
    )
    return model.model_id


def logged_model_metadata(model_uri: str, tracking_uri: str | None = None) -> dict[str, Any]:
    """The ``"pinowave"`` metadata of a logged model (``{"model": hyperparameters, "data":
    layout}``), read from its MLmodel file alone: no weights are fetched.

    Raises:
        ModelLoadError: If the URI cannot be resolved or is not a pinowave model.
    """
    with _resolving(model_uri, tracking_uri):
        return _pinowave_metadata(model_uri)[0]


def load_logged_model(model_uri: str, tracking_uri: str | None = None) -> tuple[torch.nn.Module, dict[str, Any]]:
    """The reconstructor of a logged model (eval mode, CPU) and its ``"pinowave"`` metadata.

    Reads the weights with ``weights_only=True``; no code from the model is run. A model
    logged by pinowave 0.1 (a pickled module) is refused with a one-line message naming the
    safe replacement, the run's checkpoint.

    Args:
        model_uri: ``runs:/<run_id>/model``, ``models:/<name>/<version>``,
            ``models:/<name>@<alias>``, ``models:/<model_id>`` or a local model folder.
        tracking_uri: Tracking URI to resolve ``runs:/`` and ``models:/`` against; ``None``
            uses :func:`pinowave.tracking.settings.resolve_tracking_uri`.

    Returns:
        ``(reconstructor, metadata)``; ``metadata["data"]`` is the data layout of training.

    Raises:
        ModelLoadError: If the URI cannot be resolved or is not a pinowave model.
    """
    from mlflow.artifacts import download_artifacts

    from pinowave.tracking.pyfunc import ModelFolderError, load_model_folder

    with _resolving(model_uri, tracking_uri):
        metadata, model = _pinowave_metadata(model_uri)
        pyfunc = model.flavors.get("python_function", {})
        if pyfunc.get("loader_module") != _LOADER_MODULE:
            raise ModelLoadError(
                f"{model_uri}: a pickled-module model of pinowave 0.1, not loaded (unpickling runs code from the "
                "file); use the run's checkpoint instead (pinowave reconstruct --model <the run's tag "
                "pinowave.checkpoint_dir>/best-*.ckpt), or log it again from that checkpoint"
            )
        with tempfile.TemporaryDirectory(prefix="pinowave-model-") as scratch:
            local = download_artifacts(artifact_uri=f"{model_uri.rstrip('/')}/{pyfunc['data']}", dst_path=scratch)
            try:
                module, _ = load_model_folder(local)
            except ModelFolderError as error:
                raise ModelLoadError(f"{model_uri}: {error}") from None
    return module, metadata


@contextmanager
def _resolving(model_uri: str, tracking_uri: str | None):
    """Resolve ``model_uri`` against ``tracking_uri`` (restored after), MLflow's and the file
    system's errors as one-line ``ModelLoadError``s."""
    import mlflow
    from mlflow.exceptions import MlflowException

    from pinowave.tracking.settings import check_tracking_server, resolve_tracking_uri

    if model_uri.startswith(("runs:/", "models:/")):
        check_tracking_server(resolve_tracking_uri(tracking_uri))
    previous = mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(resolve_tracking_uri(tracking_uri))
    try:
        yield
    except MlflowException as error:
        raise ModelLoadError(f"{model_uri}: {first_line(error.message, 'unknown MLflow error')}") from None
    except OSError as error:
        raise ModelLoadError(f"{model_uri}: {error}") from None
    finally:
        mlflow.set_tracking_uri(previous)


def _pinowave_metadata(model_uri: str) -> tuple[dict[str, Any], Any]:
    """``(metadata["pinowave"], the MLflow Model)`` of ``model_uri`` (tracking URI already set)."""
    from mlflow.models import Model

    model = Model.load(model_uri)
    metadata = (model.metadata or {}).get("pinowave")
    if metadata is None:
        raise ModelLoadError(f"{model_uri}: not a pinowave model (no 'pinowave' metadata in MLmodel)")
    return metadata, model
