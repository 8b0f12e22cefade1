"""MLflow tracking: URI precedence, params, per-epoch metrics, test artifacts, the logged model."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import mlflow.artifacts
import mlflow.pyfunc
import numpy as np
import pytest
import torch
import yaml
from _training_fixtures import SPLITS, tiny_config, trained_run, write_store  # noqa: F401 (fixture)
from mlflow import MlflowClient

from pinowave.data.datamodule import WaveDataModule
from pinowave.tracking.figures import ssp_heatmap
from pinowave.tracking.logger import flatten_config
from pinowave.tracking.models import ModelLoadError, load_logged_model
from pinowave.tracking.settings import DEFAULT_TRACKING_URI, resolve_tracking_uri, ui_command
from pinowave.training.module import PINOModule, load_checkpoint
from pinowave.workflows.runner import fit_from_config

TEST_SAMPLES = [i for i, s in enumerate(SPLITS) if s == 2]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run(trained_run):  # noqa: F811
    client = MlflowClient(trained_run.tracking_uri)
    return client, client.get_run(trained_run.result.mlflow_run_id)


def test_tracking_uri_precedence(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    assert resolve_tracking_uri(None) == DEFAULT_TRACKING_URI == "sqlite:///mlflow.db"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://tracking:5000")
    assert resolve_tracking_uri(None) == "http://tracking:5000"
    assert resolve_tracking_uri("sqlite:///other.db") == "sqlite:///other.db"
    assert ui_command("sqlite:///mlflow.db") == "mlflow ui --backend-store-uri sqlite:///mlflow.db"


def test_flatten_config_keeps_every_key():
    flat = flatten_config({"model": {"layers": 3, "tags": {}}, "trainer": {"callbacks": [{"class_path": "X"}]}, "seed": None})
    assert flat == {"model.layers": "3", "model.tags": "{}", "trainer.callbacks.0.class_path": "X", "seed": "None"}


def test_run_holds_the_resolved_config_and_per_epoch_metrics(run, trained_run):  # noqa: F811
    client, info = run
    assert info.info.status == "FINISHED" and info.info.run_name == "tiny"
    assert info.data.tags["purpose"] == "tests"
    params = info.data.params
    assert params["model.layers"] == "1" and params["data.case"] == "buoy" and params["trainer.max_epochs"] == "2"
    assert params["model.nx"] == "32"  # linked from the data module, logged with the rest
    assert params["early_stopping.patience"] == "50"
    for name in ("train/loss", "val/loss", "val/ssp_eta", "train/epoch_time_s", "train/sensor", "val/dynamic"):
        assert [m.step for m in client.get_metric_history(info.info.run_id, name)] == [0, 1], name
    metrics = info.data.metrics
    for name in ("test/ssp_eta", "test/ssp_phis", "test/ssp_eta_var", "test/inference_time_s", "test/loss"):
        assert np.isfinite(metrics[name]), name
    assert 0.0 <= metrics["test/ssp_eta"] <= 1.0
    assert info.data.tags["pinowave.checkpoint_dir"].endswith(info.info.run_id)
    assert trained_run.result.test_metrics["test/ssp_eta"] == pytest.approx(metrics["test/ssp_eta"])


def test_test_artifacts_table_heat_maps_and_panels(run, tmp_path):
    client, info = run
    run_id = info.info.run_id
    names = {a.path for a in client.list_artifacts(run_id, "test")}
    assert {"test/per_sample.csv", "test/ssp_eta_heatmap.png", "test/ssp_phis_heatmap.png"} <= names
    panels = {a.path for a in client.list_artifacts(run_id, "test/panels")}
    assert panels == {"test/panels/sample_00009.png", "test/panels/sample_00011.png"}
    for name in ("test/ssp_eta_heatmap.png", "test/panels/sample_00009.png"):
        assert open(client.download_artifacts(run_id, name, str(tmp_path)), "rb").read(8) == PNG_SIGNATURE
    text = open(client.download_artifacts(run_id, "test/per_sample.csv", str(tmp_path))).read()
    rows = list(csv.DictReader(io.StringIO(text)))
    assert [int(r["sample"]) for r in rows] == TEST_SAMPLES
    assert set(rows[0]) >= {"peak_wavelength", "steepness", "ssp_eta", "ssp_phis", "inference_time_s"}
    mean = np.mean([float(r["ssp_eta"]) for r in rows])
    assert mean == pytest.approx(info.data.metrics["test/ssp_eta"], rel=1e-5)
    config = yaml.safe_load(open(client.download_artifacts(run_id, "config.yaml", str(tmp_path))))
    assert config["model"]["layers"] == 1 and config["data"]["path"].endswith("tiny.h5")


def test_logged_model_loads_with_mlflow_and_matches_the_best_checkpoint(run, trained_run):  # noqa: F811
    client, info = run
    run_id = info.info.run_id
    assert trained_run.result.model_uri == f"runs:/{run_id}/model"
    mlflow.set_tracking_uri(trained_run.tracking_uri)
    logged = mlflow.pyfunc.load_model(f"runs:/{run_id}/model")
    registered = mlflow.pyfunc.load_model("models:/tiny-pino/1")
    checkpointed, layout = load_checkpoint(trained_run.result.best_checkpoint)
    data = WaveDataModule(str(trained_run.store), batch_size=3)
    measurements = next(iter(data.test_dataloader()))["input"]
    with torch.no_grad():
        expected = checkpointed(measurements)
        torch.testing.assert_close(torch.from_numpy(logged.predict(measurements.numpy())), expected)
        torch.testing.assert_close(torch.from_numpy(registered.predict(measurements.numpy())), expected)
    # params={"refine_steps": N}: each sample refined on its own loss, as the checkpoint's module does it
    batch = next(iter(data.test_dataloader()))
    refiner = PINOModule.for_inference(checkpointed.reconstructor, dict(checkpointed.hparams), dt=layout["dt"], refine_steps=3)
    refined = logged.predict(measurements.numpy(), params={"refine_steps": 3})
    torch.testing.assert_close(torch.from_numpy(refined), refiner.refined_fields(batch)[0], atol=1e-5, rtol=1e-4)
    assert not np.allclose(refined, expected.numpy())
    # an MLflow 3 LoggedModel of the run: listed as its output, with the model's params
    [model] = client.search_logged_models(experiment_ids=[info.info.experiment_id])
    assert model.source_run_id == run_id and model.name == "model" and model.status.to_int() == 2  # READY
    assert model.params["layers"] == "1"
    assert [output.model_id for output in client.get_run(run_id).outputs.model_outputs] == [model.model_id]
    # the test results of its weights are the model's metrics, tied to the dataset of the run
    linked = {metric.key: metric for metric in model.metrics}
    expected_ssp = trained_run.result.test_metrics["test/ssp_eta"]
    assert linked["test/ssp_eta"].value == pytest.approx(expected_ssp) and linked["test/ssp_eta"].dataset_name == "tiny.h5"
    # weights and config only: the files load with weights_only=True, no pickle anywhere
    folder = Path(mlflow.artifacts.download_artifacts(f"runs:/{run_id}/model"))
    torch.load(folder / "data" / "pinowave" / "weights.pt", weights_only=True)
    assert not list(folder.rglob("*.pkl")) and "pytorch" not in (folder / "MLmodel").read_text()
    module, metadata = load_logged_model(f"runs:/{run_id}/model", trained_run.tracking_uri)
    assert metadata["data"] == layout == data.layout()
    assert metadata["model"]["layers"] == 1
    eta, phis = module.fields(measurements)
    torch.testing.assert_close(phis, checkpointed.reconstructor.linear_potential(expected))


def test_loading_an_unknown_model_uri_is_one_line(trained_run):  # noqa: F811
    with pytest.raises(ModelLoadError, match="runs:/0123456789abcdef/model") as info:
        load_logged_model("runs:/0123456789abcdef/model", trained_run.tracking_uri)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("uri", "expected"),
    [
        ("models:/no-such-model/1", "models:/no-such-model/1: Registered Model with name=no-such-model not found"),
        ("models:/tiny-pino/99", "models:/tiny-pino/99:"),
        ("models:/tiny-pino@champion", "models:/tiny-pino@champion:"),
    ],
)
def test_an_unknown_registered_model_version_or_alias_is_one_line(trained_run, tmp_path, capsys, uri, expected):  # noqa: F811
    from pinowave.cli import main

    out = tmp_path / "fields.h5"
    code = main(["reconstruct", "--model", uri, "--input", str(trained_run.store), "--out", str(out),
                 "--tracking_uri", trained_run.tracking_uri])
    error = capsys.readouterr().err.strip()
    assert code == 2 and len(error.splitlines()) == 1 and expected in error, error
    if "@" in uri:
        assert "alias" in error.lower()
    assert not out.exists()


def test_heatmap_is_skipped_without_sea_state_metadata(tmp_path):
    nan = np.full(4, np.nan)
    assert ssp_heatmap(nan, nan, np.ones(4), tmp_path / "h.png") is None
    assert not (tmp_path / "h.png").exists()
    path = ssp_heatmap(np.array([100.0, 100.0, 110.0]), np.array([0.02, 0.02, 0.03]), np.array([0.1, 0.3, 0.2]), tmp_path / "h.png")
    assert path.read_bytes()[:8] == PNG_SIGNATURE


def test_disabled_tracking_writes_no_store(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    store = write_store(tmp_path / "tiny.h5")
    result = fit_from_config(tiny_config(store, tmp_path, trainer={"max_epochs": 1}))
    assert result.mlflow_run_id is None and result.model_uri is None
    assert not (tmp_path / "mlflow.db").exists() and not (tmp_path / "mlruns").exists()


def _closed_port() -> int:
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_an_unreachable_tracking_server_is_one_line_within_seconds(tmp_path, capsys):
    import time

    from _training_fixtures import tiny_config, write_config, write_store

    from pinowave.cli import main as pinowave_main
    from pinowave.tracking.settings import TrackingUnavailable, check_tracking_server

    uri = f"http://127.0.0.1:{_closed_port()}"
    started = time.monotonic()
    with pytest.raises(TrackingUnavailable, match=rf"mlflow.tracking_uri {uri}: no MLflow server answers within 5 s"):
        check_tracking_server(uri)
    assert time.monotonic() - started < 6
    check_tracking_server("sqlite:///not-checked.db")  # only servers are checked

    store = write_store(tmp_path / "tiny.h5")
    config = write_config(tmp_path / "c.yaml", tiny_config(store, tmp_path, tracking_uri=uri))
    capsys.readouterr()
    assert pinowave_main(["fit", "--config", str(config)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"pinowave: error: mlflow.tracking_uri {uri}: no MLflow server answers")
    assert not any("Traceback" in line for line in err)


class _PayloadModule(torch.nn.Module):
    """A module whose unpickling would run a command: what a hostile model file can hold."""

    marker = ""

    def __reduce_ex__(self, protocol):
        import os

        return (os.system, (f"touch {self.marker}",))


def test_a_pickled_model_is_refused_and_its_payload_never_runs(tmp_path):
    import mlflow.pytorch

    module = _PayloadModule()
    module.marker = str(tmp_path / "executed")
    folder = tmp_path / "old-model"
    mlflow.pytorch.save_model(
        module, str(folder), serialization_format="pickle", metadata={"pinowave": {"model": {}, "data": {}}},
        pip_requirements=["torch"],
    )
    with pytest.raises(ModelLoadError, match="pickled-module model of pinowave 0.1, not loaded") as caught:
        load_logged_model(str(folder))
    assert "\n" not in str(caught.value) and "checkpoint" in str(caught.value)
    assert not (tmp_path / "executed").exists()


def test_runs_open_in_the_model_training_view(run, trained_run, capsys):
    """MLflow 3 shows untagged experiments as GenAI; pinowave's are tagged as model training."""
    from pinowave.tracking.settings import run_page_url
    from pinowave.tracking.summary import print_summary

    client, info = run
    experiment = client.get_experiment(info.info.experiment_id)
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"
    url = run_page_url(trained_run.tracking_uri, info.info.experiment_id, info.info.run_id)
    assert url == (
        f"http://127.0.0.1:5000/#/experiments/{info.info.experiment_id}/runs/{info.info.run_id}"
        "?workflowType=machine_learning"
    )
    assert run_page_url("http://tracking:5000/", "3", "abc").startswith("http://tracking:5000/#/experiments/3/runs/abc?")
    print_summary("pinowave fit", metrics={}, facts={}, tracking_uri=trained_run.tracking_uri, run_id=info.info.run_id)
    assert f"run page: {url}" in capsys.readouterr().out


def test_the_data_file_is_a_dataset_input_of_the_run(run, trained_run):
    from pinowave.tracking.run import file_digest

    client, info = run
    inputs = client.get_run(info.info.run_id).inputs.dataset_inputs
    contexts = {}
    for dataset_input in inputs:
        tags = {tag.key: tag.value for tag in dataset_input.tags}
        contexts[tags["mlflow.data.context"]] = (dataset_input.dataset, tags)
    # the test after fit reads the same file: MLflow keeps one input per dataset and run
    assert set(contexts) == {"training"}
    dataset, tags = contexts["training"]
    assert dataset.name == "tiny.h5" and dataset.digest == file_digest(trained_run.store)
    assert str(Path(trained_run.store).resolve()) in dataset.source
    assert tags["pinowave.case"] == "buoy" and tags["pinowave.split_sizes"].endswith("test")


def test_a_sqlite_store_keeps_its_artifacts_beside_it_whatever_the_working_folder(tmp_path, monkeypatch):
    store_folder, elsewhere = tmp_path / "store", tmp_path / "elsewhere"
    store_folder.mkdir()
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    uri = f"sqlite:///{store_folder / 'mlflow.db'}"
    data = write_store(tmp_path / "tiny.h5")
    result = fit_from_config(tiny_config(data, tmp_path, tracking_uri=uri, trainer={"max_epochs": 1}))
    client = MlflowClient(uri)
    run = client.get_run(result.mlflow_run_id)
    assert run.info.artifact_uri.startswith((store_folder / "mlruns" / "tests").as_uri())
    assert any((store_folder / "mlruns" / "tests").rglob("config.yaml"))
    assert not (elsewhere / "mlruns").exists()


def test_study_runs_turn_mlflow_failures_into_one_line(tmp_path):
    from pinowave.tracking.studies import StudyRuns, TrackingError

    runs = StudyRuns(f"sqlite:///{tmp_path / 'mlflow.db'}")
    with pytest.raises(TrackingError, match=r"^MLflow sqlite:///.*: cannot reopen the parent run \(") as failure:
        runs.mark_running("0" * 32)
    assert "\n" not in str(failure.value)


def test_a_second_process_tagging_the_experiment_at_once_is_no_error(tmp_path):
    # Two sweep workers both find the experiment untagged; a PostgreSQL-backed server refuses
    # the second insert of the tag (seen in the integration suite). The tag is there: no error.
    import mlflow
    from mlflow.exceptions import MlflowException

    from pinowave.tracking.settings import EXPERIMENT_KIND_TAG, MODEL_TRAINING_KIND, model_training_experiment

    client = mlflow.MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    experiment_id = model_training_experiment(client, "race")

    class RacedClient:
        """Sees the experiment as untagged, then loses the insert to the other process."""

        tracking_uri = client.tracking_uri

        def get_experiment_by_name(self, name):
            found = client.get_experiment_by_name(name)
            return type("Untagged", (), {"experiment_id": found.experiment_id, "tags": {}})()

        def set_experiment_tag(self, *args):
            raise MlflowException("duplicate key value violates unique constraint experiment_tag_pk")

        def get_experiment(self, experiment_id):
            return client.get_experiment(experiment_id)

    assert model_training_experiment(RacedClient(), "race") == experiment_id
    assert client.get_experiment(experiment_id).tags[EXPERIMENT_KIND_TAG] == MODEL_TRAINING_KIND
    client.delete_experiment_tag(experiment_id, EXPERIMENT_KIND_TAG)  # a real failure still surfaces
    with pytest.raises(MlflowException):
        model_training_experiment(RacedClient(), "race")
