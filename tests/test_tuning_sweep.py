"""``pinowave sweep`` / ``sweep-report`` end to end: real (tiny) trainings, MLflow, resume.

The trainings use the tiny 32 x 32 stores and configs of the training tests
(``_training_fixtures``): one Fourier layer, 4 modes, width 4, one epoch.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
import yaml
from _training_fixtures import tiny_config, write_config, write_store
from mlflow.tracking import MlflowClient
from optuna.trial import TrialState

from pinowave.cli import main
from pinowave.tracking.studies import FAILURE_KIND_ATTR, FAILURE_REASON_ATTR, failure_of
from pinowave.tuning.storage import HEARTBEAT_ATTR, open_storage
from pinowave.tuning.study import PARENT_RUN_ATTR, final_trials, rerun_history

MODES_TOO_LARGE = 64  # 2 * 64 > 32 + 4 (padding): the PINO refuses it


@pytest.fixture(scope="session")
def empty_mlflow_db(tmp_path_factory) -> Path:
    """An initialised MLflow SQLite store, copied by each test (creating one takes seconds)."""
    path = tmp_path_factory.mktemp("mlflow") / "mlflow.db"
    MlflowClient(f"sqlite:///{path}").search_experiments()
    return path


@pytest.fixture
def project(tmp_path, monkeypatch, empty_mlflow_db):
    """A folder with a tiny store, a training config tracked in SQLite, and a study file."""
    monkeypatch.chdir(tmp_path)
    shutil.copyfile(empty_mlflow_db, tmp_path / "mlflow.db")
    data = write_store(tmp_path / "tiny.h5")
    tracking = f"sqlite:///{tmp_path}/mlflow.db"
    config = tiny_config(data, tmp_path, tracking_uri=tracking, trainer={"max_epochs": 1})
    write_config(tmp_path / "train.yaml", config)
    return tmp_path


def write_study(folder: Path, search_space: dict, **changes) -> Path:
    content = {
        "study_name": "tiny",
        "base_config": "train.yaml",
        "search_space": search_space,
        "sampler": {"name": "grid"},
        "paper_case": "A",
        "resilience": {"heartbeat_interval": 1, "grace_period": 4},
        **changes,
    }
    path = folder / "study.yaml"
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    return path


def load(folder: Path) -> optuna.Study:
    return optuna.load_study(study_name="tiny", storage=open_storage(str(folder / "studies.log")))


def runs_of(folder: Path) -> tuple[MlflowClient, list]:
    client = MlflowClient(f"sqlite:///{folder}/mlflow.db")
    experiment = client.get_experiment_by_name("tests")
    return client, client.search_runs([experiment.experiment_id])


def test_grid_end_to_end_with_mlflow_runs_and_report(project, capsys):
    study_file = write_study(project, {"model.layers": [1], "model.modes": [4, MODES_TOO_LARGE]})
    assert main(["sweep", "--config", str(study_file), "--storage", "studies.log", "--register_as", "tiny-best"]) == 0

    study = load(project)
    trained, too_large = study.trials
    assert trained.state == TrialState.COMPLETE
    assert trained.user_attrs["n_weights"] > 0 and trained.user_attrs["epochs"] == 1
    assert too_large.state == TrialState.FAIL  # recorded, and the study went on
    assert too_large.user_attrs[FAILURE_KIND_ATTR] == "config"
    assert "modes=64 does not fit" in too_large.user_attrs[FAILURE_REASON_ATTR]

    client, runs = runs_of(project)
    (parent,) = [r for r in runs if r.data.tags.get("pinowave.role") == "study"]
    assert parent.info.run_id == study.user_attrs[PARENT_RUN_ATTR]
    assert parent.info.status == "FINISHED"
    children = {
        r.data.tags["optuna.trial_number"]: r
        for r in runs
        if r is not parent and "optuna.trial_number" in r.data.tags
    }
    assert set(children) == {"0", "1"}
    assert all(r.data.tags["mlflow.parentRunId"] == parent.info.run_id for r in children.values())
    child = children["0"]
    assert child.info.run_id == trained.user_attrs["mlflow_run_id"]
    assert child.info.status == "FINISHED" and child.data.metrics["objective"] == trained.value
    assert child.data.params["model.modes"] == "4"  # the training run logged its config
    assert "val/loss" in child.data.metrics
    failed = children["1"]
    assert failed.info.status == "FAILED"
    assert failed.data.tags["failure_reason"].startswith("config: PINO modes=64")
    assert parent.data.params["best.model.modes"] == "4"
    assert parent.data.tags["best.trial"] == "0"
    assert parent.data.metrics["objective"] == trained.value
    best_model = [a.path for a in client.list_artifacts(parent.info.run_id, "best_model")]
    assert "best_model/MLmodel" in best_model
    # what MLflow's parallel-coordinates and scatter charts of the trials compare
    assert child.data.params["n_weights"] == str(trained.user_attrs["n_weights"])
    assert child.data.metrics["best/val/ssp_eta"] == pytest.approx(trained.user_attrs["ssp_val"])
    # --register_as: the best trial's LoggedModel is version 1 of the name
    [version] = client.search_model_versions("name = 'tiny-best'")
    assert version.run_id == child.info.run_id and version.tags["optuna.trial_number"] == "0"
    # a finished study attaches its Table-A1 table and plot without a sweep-report
    assert "report/tiny_ssp_vs_weights.png" in [a.path for a in client.list_artifacts(parent.info.run_id, "report")]

    capsys.readouterr()
    assert (
        main(["sweep-report", str(study_file), "--storage", "studies.log", "--out", "reports"]) == 0
    )
    out = capsys.readouterr().out
    assert "FAIL (config)" in out and "trial 1: config: PINO modes=64" in out
    written = sorted(p.name for p in (project / "reports" / "tiny").iterdir())
    assert written == ["tiny.csv", "tiny.md", "tiny_ssp_vs_weights.png"]
    rows = (project / "reports" / "tiny" / "tiny.md").read_text().splitlines()[4:]
    assert len(rows) == 2 and rows[0].startswith("| 0 * | 1 | 4 |")
    attached = [a.path for a in client.list_artifacts(parent.info.run_id, "report")]
    assert sorted(attached) == [
        "report/tiny.csv",
        "report/tiny.md",
        "report/tiny_ssp_vs_weights.png",
    ]


def test_pruned_trial_stops_inside_lightning_and_is_recorded(project):
    # ThresholdPruner(upper=0) prunes at the first report: any validation loss is above 0.
    study_file = write_study(
        project,
        {"model.layers": [1]},
        overrides=["--trainer.max_epochs=3"],
        pruning={"enabled": True, "pruner": "threshold", "upper": 0.0},
    )
    assert main(["sweep", "--config", str(study_file), "--storage", "studies.log"]) == 0
    (trial,) = load(project).trials
    assert trial.state == TrialState.PRUNED
    assert list(trial.intermediate_values) == [0]  # reported after epoch 0, then stopped
    assert trial.value == trial.intermediate_values[0]
    _, runs = runs_of(project)
    (child,) = [r for r in runs if r.data.tags.get("optuna.trial_number") == "0"]
    assert child.info.status == "KILLED" and child.data.tags["optuna.trial_state"] == "PRUNED"
    assert (
        len(
            MlflowClient(f"sqlite:///{project}/mlflow.db").get_metric_history(
                child.info.run_id, "val/loss"
            )
        )
        == 1
    )


@pytest.mark.parametrize(
    ("search_space", "storage", "expected"),
    [
        (
            {"model.layerz": [1, 2]},
            None,
            "search_space names 'model.layerz', which is not a key of the training config",
        ),
        (
            {"model.layers": ["deep"]},
            None,
            "search_space.model.layers: the training config rejects 'deep'",
        ),
        (
            {"model.dropout": {"type": "float", "low": 0.0, "high": 0.5}},
            None,
            "the grid sampler needs finite values",
        ),
        (
            {"model.layers": [1]},
            "postgresql://u:pw@127.0.0.1:9/optuna",
            "storage postgresql://u:***@127.0.0.1:9/optuna: cannot connect",
        ),
    ],
)
def test_bad_study_fails_before_any_trial(project, capsys, search_space, storage, expected):
    study_file = write_study(project, search_space, storage=storage or "studies.log")
    assert main(["sweep", "--config", str(study_file)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pinowave: error: ") and expected in err[0]
    assert not (project / "studies.log").exists()  # nothing was created, no trial started
    assert MlflowClient(f"sqlite:///{project}/mlflow.db").get_experiment_by_name("tests") is None


def test_unknown_study_in_report(project, capsys):
    (project / "studies.log").write_text("")
    assert main(["sweep-report", "nope", "--storage", "studies.log"]) == 2
    assert "no study named 'nope' (it holds no study)" in capsys.readouterr().err


def _sweep_process(*args: str) -> subprocess.Popen:
    # Its own process group, so that the test can stop it and every worker it started.
    command = [sys.executable, "-m", "pinowave.cli", "sweep", *args]
    return subprocess.Popen(
        command,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def _stop_group(process: subprocess.Popen, signum: int = signal.SIGKILL) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signum)
    process.wait(timeout=120)


def _wait_for(condition, timeout: float = 240.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.2)


@pytest.mark.slow
def test_killed_study_resumes_and_completes_the_grid_without_repeats(project):
    study_file = write_study(project, {"model.layers": [1, 2], "model.width": [4, 6]})
    process = _sweep_process("--config", str(study_file), "--storage", "studies.log")
    try:
        # kill -9 while trial 1 trains, after trial 0 finished
        def second_trial_running() -> bool:
            try:
                trials = load(project).get_trials(deepcopy=False)
            except KeyError:  # the study is not created yet
                return False
            return (
                len(trials) > 1
                and trials[0].state == TrialState.COMPLETE
                and trials[1].state == TrialState.RUNNING
                and HEARTBEAT_ATTR in trials[1].system_attrs  # its worker is past the claim
            )

        _wait_for(second_trial_running)
    finally:
        _stop_group(process)
    assert load(project).trials[1].state == TrialState.RUNNING  # left behind by kill -9

    assert main(["sweep", "--config", str(study_file), "--storage", "studies.log"]) == 0
    study = load(project)
    cut_off = study.trials[1]
    assert cut_off.state == TrialState.FAIL and failure_of(cut_off)[0] == "interrupted"
    reruns = [number for t in study.trials for number in rerun_history(t)]
    assert reruns == [1]  # only the cut-off trial ran again; trial 0 was not repeated
    done = [tuple(t.params.values()) for t in final_trials(study.trials)]
    assert sorted(done) == [(1, 4), (1, 6), (2, 4), (2, 6)]
    assert all(t.state == TrialState.COMPLETE for t in final_trials(study.trials))
    client, runs = runs_of(project)
    assert len([r for r in runs if r.data.tags.get("pinowave.role") == "study"]) == 1
    # the run of the killed worker is closed as FAILED, not left RUNNING (issue 12)
    (killed,) = [r for r in runs if r.data.tags.get("optuna.trial_number") == "1"]
    assert killed.info.status == "FAILED"
    assert all(r.info.status != "RUNNING" for r in runs)


@pytest.mark.slow
def test_two_worker_processes_on_sqlite_complete_the_grid_once(project):
    storage = f"sqlite:///{project}/studies.db"
    study_file = write_study(project, {"model.layers": [1, 2], "model.modes": [4, MODES_TOO_LARGE]})
    process = _sweep_process("--config", str(study_file), "--storage", storage, "--workers", "2")
    try:
        _, err = process.communicate(timeout=600)
    finally:
        _stop_group(process)
    assert process.returncode == 0, err[-2000:]
    study = optuna.load_study(study_name="tiny", storage=open_storage(storage))
    assert len(study.trials) == 4
    assert sorted(tuple(t.params.values()) for t in study.trials) == [
        (1, 4),
        (1, 64),
        (2, 4),
        (2, 64),
    ]
    assert sorted(t.state.name for t in study.trials) == ["COMPLETE", "COMPLETE", "FAIL", "FAIL"]
    client, runs = runs_of(project)
    (parent,) = [r for r in runs if r.data.tags.get("pinowave.role") == "study"]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert sorted(r.data.tags["optuna.trial_number"] for r in children) == ["0", "1", "2", "3"]
    assert parent.info.status == "FINISHED"
