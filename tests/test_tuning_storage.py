"""Study storages: the default journal next to the MLflow store, database URLs, bad ones."""

from __future__ import annotations

import socket
from pathlib import Path

import optuna
import pytest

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
