"""Where and how a training run is tracked in MLflow.

The tracking URI is resolved in this order (first one set wins):

1. ``mlflow.tracking_uri`` in the YAML config or on the command line,
2. the ``MLFLOW_TRACKING_URI`` environment variable,
3. ``sqlite:///mlflow.db``, a SQLite store in the working directory.

MLflow 3 refuses a plain ``./mlruns`` file store by default, so the embedded default is SQLite;
MLflow stores the run artifacts of that store under ``./mlruns/<experiment id>/``.
"""

from __future__ import annotations

import os
import re
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

from pinowave.errors import PinowaveError

__all__ = [
    "DEFAULT_TRACKING_URI",
    "EXPERIMENT_KIND_TAG",
    "MODEL_TRAINING_KIND",
    "SERVER_CHECK_TIMEOUT_S",
    "TRACKING_URI_ENV",
    "MlflowSettings",
    "TrackingUnavailable",
    "artifact_location",
    "check_tracking_server",
    "create_experiment",
    "model_training_experiment",
    "resolve_tracking_uri",
    "run_page_url",
    "ui_command",
]

EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
"""Experiment tag that MLflow 3's UI reads to choose its view (GenAI or model training)."""
MODEL_TRAINING_KIND = "custom_model_development"
"""Its value for model training: the Runs table and metric charts instead of traces."""
LOCAL_UI_ADDRESS = "http://127.0.0.1:5000"
"""Where ``mlflow ui`` serves a local store by default."""

SERVER_CHECK_TIMEOUT_S = 5.0
"""Seconds a tracking server has to answer before a run starts."""

DEFAULT_TRACKING_URI = "sqlite:///mlflow.db"
TRACKING_URI_ENV = "MLFLOW_TRACKING_URI"


@dataclass
class MlflowSettings:
    """The ``mlflow:`` section of a pinowave training config.

    Args:
        enabled: Track the run in MLflow. Off, training still runs and checkpoints are still
            written; nothing is logged.
        tracking_uri: MLflow tracking URI; ``None`` falls back to ``MLFLOW_TRACKING_URI`` and
            then to ``sqlite:///mlflow.db`` (see the module docstring).
        experiment_name: MLflow experiment that receives the run (created if missing).
        run_name: Name shown in the MLflow UI; ``None`` lets MLflow choose one.
        tags: Extra run tags, e.g. ``{"case": "buoy", "purpose": "paper"}``.
        log_model: Log the best weights as an MLflow model at the end of ``fit``, loadable by
            ``pinowave reconstruct --model runs:/<run_id>/model`` and ``mlflow.pyfunc.load_model``
            (a LoggedModel of weights and config, no pickle: ``pinowave.tracking.models``).
        register_as: Also register that model under this name in the model registry (a new
            version each run; ``models:/<name>/<version>`` and ``models:/<name>@<alias>``
            then load it).
        panel_samples: Sample ids (the ``sample`` coordinate of the file) of the test samples
            drawn as reconstruction panels; ``None`` draws the test samples with the median and
            the largest SSP(eta) (the first test sample when the file has no ground truth).
    """

    enabled: bool = True
    tracking_uri: str | None = None
    experiment_name: str = "pinowave"
    run_name: str | None = None
    tags: dict[str, str] = field(default_factory=dict)
    log_model: bool = True
    register_as: str | None = None
    panel_samples: list[int] | None = None


def resolve_tracking_uri(configured: str | None = None) -> str:
    """The tracking URI to use: the configured one, else ``$MLFLOW_TRACKING_URI``, else SQLite.

    Args:
        configured: ``mlflow.tracking_uri`` from the config (``None`` or empty when not set).

    Returns:
        An MLflow tracking URI such as ``sqlite:///mlflow.db`` or ``http://host:5000``.
    """
    if configured:
        return configured
    return os.environ.get(TRACKING_URI_ENV) or DEFAULT_TRACKING_URI


def artifact_location(tracking_uri: str, experiment_name: str) -> str | None:
    """Where a new experiment of ``tracking_uri`` keeps its artifacts.

    For a SQLite store, ``mlruns/<experiment>`` beside the database file: MLflow's default is
    ``./mlruns`` of whatever folder the first run happened to start in, which scatters one
    store's artifacts over the working folders of its commands. ``None`` (the server's or
    MLflow's own choice) for every other store.
    """
    if not tracking_uri.startswith("sqlite:///"):
        return None
    database = Path(tracking_uri[len("sqlite:///") :])
    folder = re.sub(r"[^A-Za-z0-9._-]+", "_", experiment_name).strip("_") or "experiment"
    return (database.resolve().parent / "mlruns" / folder).as_uri()


def create_experiment(client, name: str) -> str:
    """Create experiment ``name`` with its artifacts where :func:`artifact_location` says."""
    return client.create_experiment(name, artifact_location=artifact_location(client.tracking_uri, name))


def model_training_experiment(client, name: str) -> str:
    """The id of experiment ``name`` (created if missing), tagged for MLflow's model-training view.

    MLflow 3's UI shows an untagged experiment in its GenAI view ("Send your first trace");
    the tag makes it a model-training experiment: Runs table, metric charts, Logged models.

    Args:
        client: An ``mlflow.MlflowClient``.
        name: The experiment name.
    """
    from mlflow.exceptions import MlflowException

    found = client.get_experiment_by_name(name)
    experiment_id = found.experiment_id if found else create_experiment(client, name)
    if found is None or EXPERIMENT_KIND_TAG not in found.tags:
        try:
            client.set_experiment_tag(experiment_id, EXPERIMENT_KIND_TAG, MODEL_TRAINING_KIND)
        except MlflowException:
            # Two processes tagging at once (the workers of a sweep): a database-backed server
            # refuses the second insert of the same key. The tag being there is all we need.
            if client.get_experiment(experiment_id).tags.get(EXPERIMENT_KIND_TAG) != MODEL_TRAINING_KIND:
                raise
    return experiment_id


def ui_command(tracking_uri: str) -> str:
    """The shell command that opens the MLflow UI on ``tracking_uri``.

    A remote tracking server already serves its own UI, so for ``http(s)://`` URIs this is
    just the address to open.
    """
    if tracking_uri.startswith(("http://", "https://")):
        return f"open {tracking_uri} in a browser"
    return f"mlflow ui --backend-store-uri {tracking_uri}"


def run_page_url(tracking_uri: str, experiment_id: str, run_id: str) -> str:
    """The address of a run's page in the MLflow UI, in its model-training view.

    ``workflowType=machine_learning`` opens the Runs table and metric charts even where the
    experiment is not tagged (MLflow 3 opens the GenAI view by default). For a local store
    the address is that of ``mlflow ui`` with its default port (:func:`ui_command`).
    """
    base = tracking_uri.rstrip("/") if tracking_uri.startswith(("http://", "https://")) else LOCAL_UI_ADDRESS
    return f"{base}/#/experiments/{experiment_id}/runs/{run_id}?workflowType=machine_learning"


class TrackingUnavailable(PinowaveError):
    """The tracking server does not answer (one line naming the URI and the reason)."""


def check_tracking_server(tracking_uri: str, timeout: float = SERVER_CHECK_TIMEOUT_S) -> None:
    """Fail fast if an ``http(s)://`` tracking server does not answer its health check.

    MLflow's own client retries a refused connection for minutes before it gives up (issue
    12 measured 254 s); this one request answers in at most ``timeout`` seconds. Database
    and file URIs are not checked here (they fail at once by themselves). Once a run has
    started, an outage is handled by the logger (a warning, training goes on).

    Raises:
        TrackingUnavailable: The server refused, timed out or answered with an error.
    """
    if not tracking_uri.startswith(("http://", "https://")):
        return
    url = tracking_uri.rstrip("/") + "/health"
    try:
        with urllib.request.urlopen(url, timeout=timeout) as response:  # noqa: S310 - http(s) only
            response.read(64)
    except urllib.error.HTTPError as error:
        if error.code in (401, 403):  # an authenticating proxy answers: the server is there
            return
        raise TrackingUnavailable(f"mlflow.tracking_uri {tracking_uri}: the server answered HTTP {error.code} at /health") from None
    except (urllib.error.URLError, OSError) as error:
        reason = getattr(error, "reason", error)
        raise TrackingUnavailable(
            f"mlflow.tracking_uri {tracking_uri}: no MLflow server answers within {timeout:g} s ({reason}); "
            "start it or fix the tracking URI"
        ) from None
