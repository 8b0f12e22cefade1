"""MLflow runs of forecasts: scores (``pinowave forecast --score true --experiment NAME``)
and streams (``pinowave stream --experiment NAME``).

A forecast run holds the settings as params, the SSP inside the predictable zone as metric
curves whose step is the horizon in seconds (so MLflow's chart of ``forecast/ssp_forecast``
is the skill curve, and the baselines overlay it), the reconstruction SSP of the same
samples, and the table and figures as artifacts. A stream run holds its settings, the latency
and SSP of each update (step: the update) and, at the end, the skill by lead.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pinowave.tracking.settings import check_tracking_server, model_training_experiment, resolve_tracking_uri

__all__ = ["StreamRun", "log_forecast_scores", "start_stream_run"]


def log_forecast_scores(
    tracking_uri: str | None,
    experiment: str,
    *,
    params: Mapping[str, Any],
    skill: Mapping[str, np.ndarray],
    reconstruction_ssp: float,
    artifacts: Iterable[str | Path],
) -> str:
    """Log one finished forecast evaluation as an MLflow run and return its id.

    Args:
        tracking_uri: MLflow tracking URI (None: ``$MLFLOW_TRACKING_URI``, then SQLite).
        experiment: Experiment name (created if missing, tagged for the model-training view).
        params: Settings of the evaluation.
        skill: The skill table: ``horizon_s`` and ``ssp_<method>`` columns.
        reconstruction_ssp: Mean reconstruction SSP(eta) of the same samples.
        artifacts: Files to attach (table, figures).
    """
    from mlflow import MlflowClient
    from mlflow.entities import Metric, Param

    uri = resolve_tracking_uri(tracking_uri)
    check_tracking_server(uri)
    client = MlflowClient(uri)
    experiment_id = model_training_experiment(client, experiment)
    run = client.create_run(experiment_id, run_name="forecast-skill", tags={"pinowave.kind": "forecast"})
    run_id = run.info.run_id
    try:
        client.log_batch(run_id, params=[Param(str(k), str(v)[:6000]) for k, v in params.items()])
        horizon = np.asarray(skill["horizon_s"])
        metrics = [Metric("forecast/reconstruction_ssp_eta", float(reconstruction_ssp), 0, 0)]
        # one point per whole second: MLflow steps are integers, charts plot them on the x axis
        seconds = np.rint(horizon).astype(int)
        for column, values in skill.items():
            if not column.startswith("ssp_"):
                continue
            for second in np.unique(seconds):
                value = float(np.nanmean(np.asarray(values)[seconds == second])) if np.isfinite(values[seconds == second]).any() else None
                if value is not None:
                    metrics.append(Metric(f"forecast/{column}", value, 0, int(second)))
        for start in range(0, len(metrics), 1000):
            client.log_batch(run_id, metrics=metrics[start : start + 1000])
        for path in artifacts:
            if Path(path).exists():
                client.log_artifact(run_id, str(path))
    except BaseException:
        client.set_terminated(run_id, status="FAILED")
        raise
    client.set_terminated(run_id, status="FINISHED")
    return run_id


def start_stream_run(tracking_uri: str | None, experiment: str, settings: Mapping[str, Any]) -> str:
    """Create the MLflow run of a ``pinowave stream`` with its settings as params; returns its id."""
    from mlflow import MlflowClient
    from mlflow.entities import Param

    uri = resolve_tracking_uri(tracking_uri)
    check_tracking_server(uri)
    client = MlflowClient(uri)
    experiment_id = model_training_experiment(client, experiment)
    run = client.create_run(experiment_id, run_name="stream", tags={"pinowave.kind": "stream"})
    client.log_batch(run.info.run_id, params=[Param(k, str(v)[:6000]) for k, v in settings.items()])
    return run.info.run_id


class StreamRun:
    """MLflow metrics of a stream's updates, in the run :func:`start_stream_run` created
    (resumed streams reopen it)."""

    def __init__(self, tracking_uri: str | None, run_id: str) -> None:
        from mlflow import MlflowClient

        uri = resolve_tracking_uri(tracking_uri)
        check_tracking_server(uri)  # a resumed stream's server may be gone: seconds, not minutes
        self._client = MlflowClient(uri)
        self._run_id = run_id
        self._client.update_run(run_id, status="RUNNING")

    def stop(self, error: BaseException) -> None:
        """Close the run of a stream that stopped early: KILLED when interrupted, else FAILED
        (a rerun resumes the stream and sets it RUNNING again)."""
        status = "KILLED" if isinstance(error, KeyboardInterrupt) else "FAILED"
        try:
            self._client.set_terminated(self._run_id, status=status)
        except Exception:  # noqa: BLE001 - the error being raised is the one to report
            pass

    def update(self, update: int, row: Mapping[str, float]) -> None:
        """Log one update's latency (``reconstruction_s + propagation_s``) and SSP at step ``update``."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        metrics = [Metric("stream/latency_s", row["reconstruction_s"] + row["propagation_s"], now, update)]
        if math.isfinite(row["ssp"]):
            metrics.append(Metric("stream/ssp", row["ssp"], now, update))
        self._client.log_batch(self._run_id, metrics=metrics)

    def finish(self, skill: Mapping[str, np.ndarray]) -> None:
        """Log the skill by lead (``lead_s``, ``ssp``) and close the run FINISHED."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        metrics = [
            Metric("stream/ssp_lead", float(value), now, int(round(lead)))
            for lead, value in zip(skill["lead_s"], skill["ssp"])
            if math.isfinite(value)
        ]
        if metrics:
            self._client.log_batch(self._run_id, metrics=metrics)
        self._client.set_terminated(self._run_id, status="FINISHED")
