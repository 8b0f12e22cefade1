"""The trained reconstructor as an MLflow model: log it with a run, load it back.

The model is saved in MLflow's pickle format (``serialization_format="pickle"``), not the
``torch.export`` format that MLflow 3 picks by default: exporting traces ``forward`` into a
graph, which the complex FFT layers of a PINO and the variable batch size do not survive.
Pickle stores the module by reference to its classes, so loading needs pinowave installed,
and it needs trust in the store (pickle runs code); MLflow refuses it when
``MLFLOW_ALLOW_MODEL_CODE_EXECUTION=false``.

Everything that a measurement file must match (case, grid, sensors, subsampling) is saved
as the model's MLflow ``metadata`` under the key ``"pinowave"``.
"""

from __future__ import annotations

import os
import tempfile
from typing import Any

import numpy as np
import torch

__all__ = ["MODEL_ARTIFACT_PATH", "ModelLoadError", "load_logged_model", "log_model"]

MODEL_ARTIFACT_PATH = "model"
"""Artifact folder of the model in its run: ``runs:/<run_id>/model``."""


class ModelLoadError(RuntimeError):
    """An MLflow model URI that cannot be resolved or is not a pinowave model (one-line message)."""


def log_model(
    module: torch.nn.Module,
    *,
    tracking_uri: str,
    run_id: str,
    metadata: dict[str, Any],
    input_shape: tuple[int, int],
    output_shape: tuple[int, int],
    registered_model_name: str | None = None,
) -> str:
    """Save ``module`` as an MLflow pytorch model into the artifacts of ``run_id``.

    Uses the client API only (no fluent ``mlflow.start_run``), so it neither depends on nor
    disturbs an active run or experiment of the calling process (an Optuna study's parent
    run, for instance).

    Args:
        module: The model to log; ``module(measurements)`` returns eta.
        tracking_uri: MLflow tracking URI of the run.
        run_id: The run that receives the model.
        metadata: JSON-serialisable description saved as ``metadata["pinowave"]``.
        input_shape: Shape of one sample's measurements, for the model signature.
        output_shape: Shape of one reconstructed field ``(nx, nt)``.
        registered_model_name: Also register the model under this name.

    Returns:
        The model URI, ``runs:/<run_id>/model``.
    """
    import mlflow.pytorch
    from mlflow import MlflowClient
    from mlflow.models import ModelSignature
    from mlflow.types import Schema, TensorSpec

    from pinowave import __version__

    signature = ModelSignature(
        inputs=Schema([TensorSpec(np.dtype(np.float32), (-1, *input_shape), "measurements")]),
        outputs=Schema([TensorSpec(np.dtype(np.float32), (-1, *output_shape), "eta")]),
    )
    client = MlflowClient(tracking_uri)
    with tempfile.TemporaryDirectory(prefix="pinowave-model-") as scratch:
        local = os.path.join(scratch, MODEL_ARTIFACT_PATH)
        mlflow.pytorch.save_model(
            module.cpu().eval(),
            local,
            serialization_format="pickle",
            signature=signature,
            metadata={"pinowave": metadata},
            # Listing requirements skips MLflow's inference, which would re-import and re-run
            # the model in a subprocess.
            pip_requirements=[f"torch=={torch.__version__.split('+')[0]}", f"pinowave=={__version__}"],
        )
        client.log_artifacts(run_id, local, MODEL_ARTIFACT_PATH)
    model_uri = f"runs:/{run_id}/{MODEL_ARTIFACT_PATH}"
    if registered_model_name:
        from mlflow.exceptions import MlflowException

        try:
            client.create_registered_model(registered_model_name)
        except MlflowException:
            pass  # already registered: add a new version below
        run = client.get_run(run_id)
        client.create_model_version(
            registered_model_name,
            source=f"{run.info.artifact_uri}/{MODEL_ARTIFACT_PATH}",
            run_id=run_id,
        )
    return model_uri


def load_logged_model(model_uri: str, tracking_uri: str | None = None) -> tuple[torch.nn.Module, dict[str, Any]]:
    """Load a model logged by :func:`log_model` and its pinowave metadata.

    Args:
        model_uri: ``runs:/<run_id>/model``, ``models:/<name>/<version>`` or a local path of
            a saved MLflow model.
        tracking_uri: Tracking URI to resolve ``runs:/`` and ``models:/`` against; ``None``
            uses :func:`pinowave.tracking.settings.resolve_tracking_uri`.

    Returns:
        ``(module, metadata)``: the module in eval mode on the CPU and ``metadata["pinowave"]``.

    Raises:
        ModelLoadError: If the URI cannot be resolved or holds no pinowave model.
    """
    import mlflow
    import mlflow.pytorch
    from mlflow.exceptions import MlflowException
    from mlflow.models import Model

    from pinowave.tracking.settings import check_tracking_server, resolve_tracking_uri

    if model_uri.startswith(("runs:/", "models:/")):
        check_tracking_server(resolve_tracking_uri(tracking_uri))
    previous = mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(resolve_tracking_uri(tracking_uri))
    try:
        metadata = (Model.load(model_uri).metadata or {}).get("pinowave")
        if metadata is None:
            raise ModelLoadError(f"{model_uri}: not a pinowave model (no 'pinowave' metadata in MLmodel)")
        # The pickle format needs weights_only=False: it stores the module itself, whose
        # classes torch's weights-only unpickler does not accept.
        module = mlflow.pytorch.load_model(model_uri, map_location="cpu", weights_only=False)
    except MlflowException as error:
        raise ModelLoadError(f"{model_uri}: {_first_line(error.message)}") from None
    except OSError as error:
        raise ModelLoadError(f"{model_uri}: {error}") from None
    finally:
        mlflow.set_tracking_uri(previous)
    return module.eval(), metadata


def _first_line(text: str) -> str:
    return str(text).strip().splitlines()[0] if str(text).strip() else "unknown MLflow error"
