"""pinowave on real services: Optuna studies on PostgreSQL, runs on an MLflow server over HTTP.

Every command runs as the shell runs it (``python -m pinowave.cli ...`` in a fresh process,
``MLFLOW_TRACKING_URI`` pointing at the server); the results are read back through
``MlflowClient`` and Optuna's API, never from pinowave's own objects.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import _training_fixtures as fixtures
import optuna
import pytest
import yaml
from mlflow.tracking import MlflowClient

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

GRID = {"model.width": [4, 8], "model.layers": [1, 2]}
PARENT_TAG = "mlflow.parentRunId"
STUDY_TAG = "optuna.study_name"
TRIAL_TAG = "optuna.trial_number"
OUTAGE_EPOCHS = 30  # epochs of the trials that see the server go away after their first


# --------------------------------------------------------------------------- helpers


def environment(stack, **extra: str) -> dict[str, str]:
    """The environment of a pinowave process that tracks to the stack's MLflow server."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    env.update(
        MLFLOW_TRACKING_URI=stack.tracking_uri,
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        MPLBACKEND="Agg",
        PYTHONUNBUFFERED="1",
    )
    env.update(extra)
    return env


def pinowave(args: list[str], *, cwd: Path, env: dict[str, str], timeout: float = 600):
    result = subprocess.run(
        [sys.executable, "-m", "pinowave.cli", *args],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout,
    )
    assert result.returncode == 0, (
        f"pinowave {' '.join(args)} exited with {result.returncode}:\n"
        f"{result.stdout[-3000:]}\n{result.stderr[-6000:]}"
    )
    return result


def write_training_config(folder: Path, store: Path, experiment: str, **sections) -> Path:
    """A tiny training config that tracks to ``$MLFLOW_TRACKING_URI`` (no URI in the file)."""
    config = fixtures.tiny_config(
        store, folder,
        mlflow={"enabled": True, "tracking_uri": None, "experiment_name": experiment},
        **sections,
    )
    return fixtures.write_config(folder / f"{experiment}.yaml", config)


def write_study(folder: Path, name: str, base_config: Path, search_space: dict) -> Path:
    study = {
        "study_name": name,
        "base_config": base_config.name,  # relative to the study file
        "search_space": search_space,
        "sampler": {"name": "grid"},
        "objective": {"metric": "val_loss", "direction": "minimize"},
    }
    path = folder / f"{name}-study.yaml"
    path.write_text(yaml.safe_dump(study, sort_keys=False))
    return path


def metric_steps(client: MlflowClient, run_id: str, key: str) -> dict[int, float]:
    return {m.step: m.value for m in client.get_metric_history(run_id, key)}


def artifact_paths(client: MlflowClient, run_id: str, path: str | None = None) -> set[str]:
    """Every file under ``path`` in the run's artifacts (recursively), via the server."""
    found = set()
    for info in client.list_artifacts(run_id, path):
        found |= artifact_paths(client, run_id, info.path) if info.is_dir else {info.path}
    return found


def logged_model_files(client: MlflowClient, run_id: str) -> set[str]:
    """Files of the run's LoggedModel ``model`` (MLflow 3 keeps them out of the run's artifacts)."""
    experiment_id = client.get_run(run_id).info.experiment_id
    models = [m for m in client.search_logged_models(experiment_ids=[experiment_id]) if m.source_run_id == run_id]
    assert [m.name for m in models] == ["model"], models
    assert models[0].status.to_int() == 2, models[0].status  # READY

    def files(path: str | None = None) -> set[str]:
        found = set()
        for info in client.list_logged_model_artifacts(models[0].model_id, path):
            found |= files(info.path) if info.is_dir else {info.path}
        return found

    return {f"model/{path}" for path in files()}


def check_logged_model(stack, run_id: str, store: Path) -> None:
    """The run's model loads through the server and reconstructs a sample of the store."""
    import torch

    from pinowave.data.reader import WaveStore
    from pinowave.tracking.models import load_logged_model

    module, metadata = load_logged_model(f"runs:/{run_id}/model", tracking_uri=stack.tracking_uri)
    assert metadata, "the logged model has no pinowave metadata"
    with WaveStore(store) as wave_store:
        sample = wave_store.read(0, "buoy_eta")["buoy_eta"]
    with torch.no_grad():
        eta = module(torch.as_tensor(sample, dtype=torch.float32)[None])
    assert tuple(eta.shape) == (1, fixtures.NX, fixtures.NT)
    assert torch.isfinite(eta).all()


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("workspace")
    fixtures.write_store(folder / "store.h5")
    return folder


# --------------------------------------------------------------------------- tests


def test_sweep_two_workers_on_postgres(stack, workspace):
    """A grid study of 4 trials by 2 worker processes: each trial once, in Optuna and MLflow."""
    store = workspace / "store.h5"
    base = write_training_config(workspace, store, "sweep")
    study_file = write_study(workspace, "integration-sweep", base, GRID)
    result = pinowave(
        ["sweep", "--config", str(study_file), "--storage", stack.optuna_url, "--workers", "2"],
        cwd=workspace, env=environment(stack),
    )

    # Optuna: the whole grid, each point exactly once, all complete
    study = optuna.load_study(study_name="integration-sweep", storage=stack.optuna_url)
    trials = study.get_trials(deepcopy=False)
    grid = {(w, layers) for w in GRID["model.width"] for layers in GRID["model.layers"]}
    points = [(t.params["model.width"], t.params["model.layers"]) for t in trials]
    assert sorted(points) == sorted(grid), f"trials {points}, expected each of {sorted(grid)} once"
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in trials), [t.state for t in trials]
    assert all(math.isfinite(t.value) for t in trials)
    workers = {str(t.user_attrs.get("worker")) for t in trials}
    assert len(workers) == 2, f"expected trials from 2 worker processes, got {workers}"

    # MLflow: one parent run, one child run per trial, with metrics, artifacts and the model
    client = MlflowClient(stack.tracking_uri)
    experiment = client.get_experiment_by_name("sweep")
    assert experiment is not None
    assert experiment.artifact_location.startswith("mlflow-artifacts:"), experiment.artifact_location
    runs = client.search_runs([experiment.experiment_id], max_results=1000)
    children = [r for r in runs if PARENT_TAG in r.data.tags]
    parents = {r.info.run_id for r in runs} - {r.info.run_id for r in children}
    assert len(parents) == 1, f"expected one parent run, got {len(parents)}"
    (parent,) = parents
    assert {r.data.tags[PARENT_TAG] for r in children} == {parent}
    numbers = sorted(int(r.data.tags[TRIAL_TAG]) for r in children)
    assert numbers == sorted(t.number for t in trials), f"child runs of trials {numbers}"
    by_number = {int(r.data.tags[TRIAL_TAG]): r for r in children}
    for trial in trials:
        run = by_number[trial.number]
        assert run.info.status == "FINISHED", (trial.number, run.info.status)
        assert run.data.tags[STUDY_TAG] == "integration-sweep"
        assert run.data.params["model.width"] == str(trial.params["model.width"])
        val_loss = metric_steps(client, run.info.run_id, "val/loss")
        assert sorted(val_loss) == [0, 1], f"trial {trial.number}: val/loss steps {sorted(val_loss)}"
        # the value Optuna keeps is the best validation loss MLflow shows
        assert trial.value == pytest.approx(min(val_loss.values()), rel=1e-6)
        files = artifact_paths(client, run.info.run_id)
        assert "config.yaml" in files, sorted(files)
        assert "model/MLmodel" in logged_model_files(client, run.info.run_id)
    # the artifacts went through the server into its artifact store
    stored = list((stack.root / "mlartifacts").rglob("MLmodel"))
    assert len(stored) >= len(trials)
    check_logged_model(stack, by_number[study.best_trial.number].info.run_id, store)
    assert "Traceback" not in result.stderr


def test_fit_then_test_tracked_on_the_server(stack, workspace):
    """``pinowave fit`` then ``pinowave test`` on its best checkpoint, both on the server."""
    store = workspace / "store.h5"
    config = write_training_config(workspace, store, "fit-test")
    env = environment(stack)
    pinowave(["fit", "--config", str(config), "--mlflow.register_as", "stack-pino", "--test_after_fit", "true"],
             cwd=workspace, env=env)

    client = MlflowClient(stack.tracking_uri)
    experiment = client.get_experiment_by_name("fit-test")
    (fit_run,) = client.search_runs([experiment.experiment_id])
    run_id = fit_run.info.run_id
    assert fit_run.info.status == "FINISHED"
    assert sorted(metric_steps(client, run_id, "val/loss")) == [0, 1]
    assert "val/ssp_eta" in fit_run.data.metrics
    assert fit_run.data.params["model.width"] == "4"
    files = artifact_paths(client, run_id)
    assert "config.yaml" in files, sorted(files)
    assert {"model/MLmodel", "model/data/pinowave/weights.pt"} <= logged_model_files(client, run_id)
    check_logged_model(stack, run_id, store)
    # through the server's REST API: the dataset input, the registered version, the model's test metrics
    (dataset_input,) = client.get_run(run_id).inputs.dataset_inputs
    assert dataset_input.dataset.name == "store.h5" and dataset_input.dataset.digest
    (version,) = client.search_model_versions("name = 'stack-pino'")
    assert version.run_id == run_id
    (model,) = [m for m in client.search_logged_models(experiment_ids=[experiment.experiment_id]) if m.source_run_id == run_id]
    assert version.source == f"models:/{model.model_id}"  # the server's version record names the LoggedModel
    assert math.isfinite({metric.key: metric.value for metric in model.metrics}["test/ssp_eta"])
    from pinowave.tracking.models import load_logged_model

    registered, _ = load_logged_model("models:/stack-pino/1", tracking_uri=stack.tracking_uri)  # weights only
    assert sum(p.numel() for p in registered.parameters()) > 0

    checkpoints = sorted((workspace / "checkpoints" / run_id).glob("best-*.ckpt"))
    assert checkpoints, "fit wrote no best checkpoint"
    pinowave(["test", "--config", str(config), "--ckpt_path", str(checkpoints[-1])], cwd=workspace, env=env)
    runs = client.search_runs([experiment.experiment_id])
    assert len(runs) == 2
    (test_run,) = [r for r in runs if r.info.run_id != run_id]
    assert test_run.info.status == "FINISHED"
    assert math.isfinite(test_run.data.metrics["test/ssp_eta"])
    files = artifact_paths(client, test_run.info.run_id)
    assert "test/per_sample.csv" in files, sorted(files)
    assert any(f.startswith("test/panels/") and f.endswith(".png") for f in files), sorted(files)


def start_sweep_and_wait_for_first_epoch(stack, workspace, name: str, env: dict[str, str]):
    """Start a one-trial sweep of OUTAGE_EPOCHS epochs; return (process, run id) once epoch 0
    is logged."""
    store = workspace / "store.h5"
    base = write_training_config(
        workspace, store, name, trainer={"max_epochs": OUTAGE_EPOCHS}, early_stopping={"patience": 100}
    )
    study_file = write_study(workspace, f"integration-{name}", base, {"model.width": [4]})
    client = MlflowClient(stack.tracking_uri)
    sweep = subprocess.Popen(
        [sys.executable, "-m", "pinowave.cli", "sweep", "--config", str(study_file),
         "--storage", stack.optuna_url],
        cwd=workspace, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    deadline = time.monotonic() + 300
    try:
        while True:
            if sweep.poll() is not None:
                pytest.fail(f"the sweep ended before the outage:\n{sweep.communicate()[1][-4000:]}")
            assert time.monotonic() < deadline, "the trial never logged an epoch to MLflow"
            experiment = client.get_experiment_by_name(name)
            if experiment is not None:
                for run in client.search_runs([experiment.experiment_id]):
                    if PARENT_TAG in run.data.tags and "val/loss" in run.data.metrics:
                        return sweep, run.info.run_id
            time.sleep(0.2)
    except BaseException:
        sweep.kill()
        sweep.communicate()
        raise


def finish_sweep_through(stack, sweep, restart_after: float | None) -> tuple[str, str]:
    """Stop the MLflow server under a running sweep, restart it after ``restart_after``
    seconds (None: only once the sweep has ended), and return the sweep's (stdout, stderr).
    The server is up again afterwards whatever happens, for the tests that follow."""
    try:
        stack.mlflow.stop()
        if restart_after is not None:
            time.sleep(restart_after)
            stack.mlflow.start()
        return sweep.communicate(timeout=600)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.communicate()
        stack.mlflow.start()


def test_tracking_server_blip_is_retried(stack, workspace):
    """The MLflow server restarts in the middle of a trial: the client's retries carry the run
    over the gap, and the run ends with every epoch logged."""
    env = environment(stack, MLFLOW_HTTP_REQUEST_MAX_RETRIES="6", MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR="2")
    sweep, run_id = start_sweep_and_wait_for_first_epoch(stack, workspace, "blip", env)
    stdout, stderr = finish_sweep_through(stack, sweep, restart_after=1.0)
    assert sweep.returncode == 0, stderr[-4000:]
    (trial,) = optuna.load_study(study_name="integration-blip", storage=stack.optuna_url).trials
    assert trial.state == optuna.trial.TrialState.COMPLETE, trial.user_attrs.get("failure_reason")
    client = MlflowClient(stack.tracking_uri)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert sorted(metric_steps(client, run_id, "val/loss")) == list(range(OUTAGE_EPOCHS))
    assert "model/MLmodel" in logged_model_files(client, run_id)


def test_tracking_server_outage_keeps_the_trial(stack, workspace):
    """The MLflow server stops in the middle of a trial and stays away: Optuna keeps the
    trial's result, the sweep reports the outage in one clear line instead of crashing, and
    the restarted server still serves the run."""
    # fail fast instead of MLflow's default of 7 retries with exponential backoff (minutes)
    env = environment(
        stack,
        MLFLOW_HTTP_REQUEST_MAX_RETRIES="1",
        MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR="1",
        MLFLOW_HTTP_REQUEST_TIMEOUT="5",
    )
    client = MlflowClient(stack.tracking_uri)
    sweep, run_id = start_sweep_and_wait_for_first_epoch(stack, workspace, "outage", env)
    stdout, stderr = finish_sweep_through(stack, sweep, restart_after=None)

    study = optuna.load_study(study_name="integration-outage", storage=stack.optuna_url)
    (trial,) = study.get_trials(deepcopy=False)
    assert trial.state == optuna.trial.TrialState.COMPLETE, (
        f"trial {trial.state.name} ({trial.user_attrs.get('failure_reason')}); output:\n{stderr[-4000:]}"
    )
    assert math.isfinite(trial.value)
    assert trial.user_attrs.get("epochs_run") == OUTAGE_EPOCHS, trial.user_attrs
    output = stdout + stderr
    assert "Traceback" not in output, f"the outage crashed a process:\n{output[-4000:]}"
    lines = [line for line in output.splitlines() if "MLflow" in line and stack.tracking_uri in line]
    assert lines, f"no line names the MLflow server {stack.tracking_uri}:\n{output[-4000:]}"
    # after the restart the server serves the run of the interrupted trial again
    assert stack.mlflow.healthy()
    assert client.get_run(run_id).data.metrics["val/loss"] > 0
