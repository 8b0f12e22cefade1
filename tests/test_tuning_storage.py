"""Study storages: the default journal next to the MLflow store, database URLs, bad ones."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from pinowave.tuning.errors import StorageError
from pinowave.tuning.storage import (
    DEFAULT_JOURNAL_NAME,
    default_storage,
    is_database_url,
    open_storage,
    redact,
)


@pytest.mark.parametrize(
    ("tracking_uri", "folder"),
    [
        ("sqlite:///mlflow.db", "{cwd}"),
        ("sqlite:///runs/mlflow.db", "{cwd}/runs"),
        ("sqlite:////srv/mlflow/mlflow.db", "/srv/mlflow"),
        ("file:///srv/mlflow/mlruns", "/srv/mlflow"),
        ("mlruns", "{cwd}"),
        ("http://mlflow:5000", "{cwd}"),
        ("postgresql://u:p@db/mlflow", "{cwd}"),
    ],
)
def test_default_journal_sits_next_to_the_mlflow_store(tmp_path, tracking_uri, folder):
    expected = Path(folder.format(cwd=tmp_path)) / DEFAULT_JOURNAL_NAME
    assert default_storage(tracking_uri, cwd=tmp_path) == str(expected)


def test_urls_and_redaction():
    assert is_database_url("postgresql+psycopg://u:secret@host:5432/optuna")
    assert is_database_url("sqlite:///optuna.db")
    assert not is_database_url("optuna-journal.log")
    assert not is_database_url("/abs/path/journal.log")
    assert redact("postgresql://u:secret@host:5432/optuna") == "postgresql://u:***@host:5432/optuna"
    assert redact("sqlite:///x.db") == "sqlite:///x.db"


def test_journal_and_sqlite_open_and_hold_studies(tmp_path):
    journal = open_storage(str(tmp_path / "j.log"))
    assert isinstance(journal, optuna.storages.JournalStorage)
    optuna.create_study(storage=journal, study_name="s")
    # A second handle on the same file sees the study (what another worker does).
    assert optuna.load_study(study_name="s", storage=open_storage(str(tmp_path / "j.log")))
    database = open_storage(f"sqlite:///{tmp_path}/o.db")
    optuna.create_study(storage=database, study_name="t")
    assert [s.study_name for s in optuna.get_all_study_summaries(database)] == ["t"]


def _closed_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_unreachable_and_unusable_storages_fail_with_one_line(tmp_path):
    (tmp_path / "o.db").write_bytes(b"SQLite format 3\x00" + bytes(100))
    (tmp_path / "bad.log").write_text("not json\n{}\n")  # a torn last line alone is skipped
    cases = {
        f"postgresql://u:secret@127.0.0.1:{_closed_port()}/optuna": "u:***@127.0.0.1",
        f"sqlite:///{tmp_path}/missing/o.db": "does not exist",
        str(tmp_path / "missing" / "j.log"): f"directory {tmp_path / 'missing'} does not exist",
        str(tmp_path): "is a directory",
        str(tmp_path / "o.db"): f"is an SQLite database; pass it as sqlite:///{tmp_path / 'o.db'}",
        str(tmp_path / "bad.log"): "not an Optuna journal file",
        "nosuchdb://host/x": "cannot connect",
    }
    for url, expected in cases.items():
        with pytest.raises(StorageError) as error:
            open_storage(url)
        message = str(error.value)
        assert expected in message and "\n" not in message, message
        assert "secret" not in message


# ----------------------------------------------------------------------------- Optuna internals


def test_the_private_trial_id_is_the_one_the_storage_knows(tmp_path):
    from pinowave.optuna_internals import trial_id

    storage = open_storage(str(tmp_path / "ids.log"))
    study = optuna.create_study(study_name="ids", storage=storage)
    for _ in range(3):  # numbers and ids differ once a second study shares the storage
        optuna.create_study(study_name=f"other-{_}", storage=storage).ask()
        trial = study.ask()
        study_id = storage.get_study_id_from_name("ids")
        public = storage.get_trial_id_from_study_id_trial_number(study_id, trial.number)
        assert trial_id(trial) == public
        assert trial_id(storage.get_trial(public)) == public  # a FrozenTrial too


def test_distribution_contains_follows_range_step_and_choices():
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

    from pinowave.optuna_internals import distribution_contains

    width = IntDistribution(16, 64, step=16)
    assert distribution_contains(width, 32) and not distribution_contains(width, 40)
    assert not distribution_contains(width, 80)
    rate = FloatDistribution(1e-4, 1e-2, log=True)
    assert distribution_contains(rate, 1e-3) and not distribution_contains(rate, 0.1)
    layers = CategoricalDistribution([2, 3, "deep"])
    assert distribution_contains(layers, "deep") and not distribution_contains(layers, 4)


def test_enqueued_parameters_are_a_trials_parameters_before_it_suggests_them(tmp_path):
    from pinowave.optuna_internals import trial_parameters

    study = optuna.create_study(storage=open_storage(str(tmp_path / "queue.log")))
    study.enqueue_trial({"model.layers": 3})
    (waiting,) = study.get_trials(deepcopy=False)
    assert waiting.params == {} and trial_parameters(waiting) == {"model.layers": 3}
    trial = study.ask()
    assert trial.suggest_int("model.layers", 1, 4) == 3
    study.tell(trial, 1.0)
    assert trial_parameters(study.trials[0]) == {"model.layers": 3}


def test_the_database_behind_a_cached_rdb_storage_is_found(tmp_path):
    from pinowave.optuna_internals import database_url

    url = f"sqlite:///{tmp_path / 'optuna.db'}"
    assert database_url(open_storage(url)) == url  # the storage SQLite's claim lock sits beside
    assert database_url(open_storage(str(tmp_path / "journal.log"))) is None


@pytest.mark.parametrize("kind", ["journal", "sqlite"])
def test_optunas_heartbeat_fails_a_trial_only_once_it_stops_beating(tmp_path, kind):
    import warnings

    from pinowave.optuna_internals import BaseHeartbeat, heartbeat
    from pinowave.tuning.spec import ResilienceSpec

    url = str(tmp_path / "studies.log") if kind == "journal" else f"sqlite:///{tmp_path / 'optuna.db'}"
    storage = open_storage(url, ResilienceSpec(heartbeat_interval=0.1, grace_period=1.0, max_retries=0))
    assert isinstance(storage, BaseHeartbeat) and storage.get_heartbeat_interval() == 0.1
    assert not isinstance(open_storage(url), BaseHeartbeat) or open_storage(url).get_heartbeat_interval() is None
    study = optuna.create_study(storage=storage)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trial = study.ask()
        with heartbeat(storage, trial):
            time.sleep(1.5)  # longer than the grace period, but beating all along
            optuna.storages.fail_stale_trials(study)
            assert study.trials[0].state == TrialState.RUNNING
        time.sleep(2.1)  # SQLite's clock has whole seconds
        optuna.storages.fail_stale_trials(study)
    assert study.trials[0].state == TrialState.FAIL
    assert len(study.trials) == 1  # max_retries 0: no rerun queued
