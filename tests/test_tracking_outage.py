"""A tracking server that goes away mid-run costs the run's tracking, never the training."""

from __future__ import annotations

import warnings

import pytest
from mlflow.exceptions import MlflowException

from pinowave.tracking.logger import EpochMLFlowLogger


class _FailingClient:
    """An MLflow client whose server has gone: every call raises as the real one does."""

    def __getattr__(self, name):
        def fail(*args, **kwargs):
            raise MlflowException("API request to http://127.0.0.1:9/api/2.0/mlflow/runs/log-batch failed")

        return fail


@pytest.fixture
def logger(tmp_path):
    logger = EpochMLFlowLogger(experiment_name="outage", tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    logger.log_metrics({"val/loss": 1.0, "epoch": 0})  # creates the run on a working store
    logger._mlflow_client = _FailingClient()
    return logger


def test_first_failure_warns_once_naming_the_server_then_training_goes_on(logger):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        logger.log_metrics({"val/loss": 0.5, "epoch": 1})
        logger.log_metrics({"val/loss": 0.4, "epoch": 2})
        logger.finalize("success")
    messages = [str(w.message) for w in caught if "MLflow tracking" in str(w.message)]
    assert len(messages) == 1, messages
    assert logger._tracking_uri in messages[0] and "logging metrics" in messages[0]
    assert logger.run_id in messages[0]
    assert logger.tracking_lost


def test_a_working_server_is_not_marked_lost(tmp_path):
    logger = EpochMLFlowLogger(experiment_name="fine", tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    logger.log_metrics({"val/loss": 1.0, "epoch": 0})
    logger.finalize("success")
    assert not logger.tracking_lost
    run = logger.experiment.get_run(logger.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.metrics["val/loss"] == 1.0


def test_a_failed_dataset_input_costs_only_the_input(tmp_path, monkeypatch):
    """Two runs starting together on one file race for its dataset row on the server; the
    loser retries once, and if that fails too only the input is missing, not the metrics."""
    from types import SimpleNamespace

    import pinowave.tracking.run as run_module
    from pinowave.tracking.callback import DatasetInput

    logger = EpochMLFlowLogger(experiment_name="inputs", tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    logger.log_metrics({"val/loss": 1.0, "epoch": 0})
    store = SimpleNamespace(indices=lambda split: [0, 1])
    trainer = SimpleNamespace(logger=logger, datamodule=SimpleNamespace(path=tmp_path / "d.h5", store=store, case="buoy"))
    calls = []

    def flaky(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise MlflowException("duplicate key value violates unique constraint \"datasets_pk\"")

    monkeypatch.setattr(run_module, "log_dataset_input", flaky)
    monkeypatch.setattr("time.sleep", lambda seconds: None)
    DatasetInput()._log(trainer, "training")
    assert len(calls) == 2 and not logger.tracking_lost

    def always(*args, **kwargs):
        raise MlflowException("duplicate key value violates unique constraint \"datasets_pk\"")

    monkeypatch.setattr(run_module, "log_dataset_input", always)
    with pytest.warns(UserWarning, match="dataset input of run"):
        DatasetInput()._log(trainer, "testing")
    assert not logger.tracking_lost
    logger.log_metrics({"val/loss": 0.5, "epoch": 1})
    history = logger.experiment.get_metric_history(logger.run_id, "val/loss")
    assert [m.step for m in history] == [0, 1]
