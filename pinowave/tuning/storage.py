"""Where studies live: an Optuna journal file by default, or any SQL database.

* A plain path (``optuna-journal.log``) is an Optuna journal file
  (:class:`optuna.storages.JournalStorage` on a
  :class:`optuna.storages.journal.JournalFileBackend`). Its appends are guarded by a lock file,
  so several processes on one machine (or on a shared file system) can share a study. The
  default one sits next to the MLflow store, so that a study and its runs travel together.
* A database URL (``sqlite:///optuna.db``, ``postgresql://user:pw@host/db``) is an
  :class:`optuna.storages.RDBStorage`; a server database is what workers on several machines
  should share.

Opened for a sweep (with the study file's ``resilience``), both kinds keep Optuna's heartbeat:
a running trial whose worker has not beaten for ``grace_period`` seconds is failed by the next
worker that looks (:func:`optuna.storages.fail_stale_trials`) and queued again by Optuna's
:class:`~optuna.storages.RetryHeartbeatStaleTrialCallback`, at most ``max_retries`` times.
Optuna implements the heartbeat for ``RDBStorage`` only; :class:`HeartbeatJournalStorage`
adds it to journal files through the same interface.

``optuna-dashboard <path-or-url>`` opens the same storage (a path to an existing non-SQLite
file is read as a journal by the dashboard).
"""

from __future__ import annotations

import functools
import re
import time
from collections.abc import Callable
from pathlib import Path
from urllib.parse import unquote, urlsplit

import optuna
from optuna.exceptions import UpdateFinishedTrialError
from optuna.trial import FrozenTrial, TrialState

from pinowave.errors import first_line
from pinowave.optuna_internals import BaseHeartbeat, trial_id
from pinowave.tuning.errors import StorageError
from pinowave.tuning.spec import ResilienceSpec
from pinowave.tuning.study import HEARTBEAT_ATTR, optuna_experimental, requeue

DEFAULT_JOURNAL_NAME = "optuna-journal.log"
_SQLITE_HEADER = b"SQLite format 3\x00"
# A missing database server should fail in seconds, not after the driver's default (forever).
_CONNECT_TIMEOUT_S = 10
# SQLite serialises writers; a waiting worker should wait, not fail with "database is locked".
_SQLITE_BUSY_TIMEOUT_S = 60
_CREATE_ATTEMPTS = 5

StaleTrialCallback = Callable[[optuna.Study, FrozenTrial], None]


class HeartbeatJournalStorage(optuna.storages.JournalStorage, BaseHeartbeat):
    """A journal file storage with Optuna's heartbeat, as ``RDBStorage`` has it.

    A beat is the trial's system attr :data:`HEARTBEAT_ATTR` (wall-clock time, so workers that
    share a journal over a network file system need synchronised clocks). Failing stale trials
    and calling ``on_stale`` for each is then Optuna's own :func:`~optuna.storages.fail_stale_trials`.

    Args:
        backend: the journal file.
        heartbeat_interval: seconds between two beats of a running trial.
        grace_period: a running trial without a beat for this long is stale.
        on_stale: called with each trial failed as stale (Optuna's retry callback).
    """

    def __init__(
        self,
        backend: optuna.storages.journal.JournalFileBackend,
        heartbeat_interval: float,
        grace_period: float,
        on_stale: StaleTrialCallback | None = None,
    ):
        super().__init__(backend)
        self._heartbeat_interval = heartbeat_interval
        self._grace_period = grace_period
        self._on_stale = on_stale

    def record_heartbeat(self, trial_id: int) -> None:
        try:
            self.set_trial_system_attr(trial_id, HEARTBEAT_ATTR, time.time())
        except UpdateFinishedTrialError:
            pass  # another worker declared the trial dead; its rerun's result will stand

    def _get_stale_trial_ids(self, study_id: int) -> list[int]:
        now, stale = time.time(), []
        for trial in self.get_all_trials(study_id, deepcopy=False, states=(TrialState.RUNNING,)):
            # A worker killed before its first beat leaves only the trial's start time.
            started = trial.datetime_start.timestamp() if trial.datetime_start else now
            if now - trial.system_attrs.get(HEARTBEAT_ATTR, started) > self._grace_period:
                stale.append(trial_id(trial))
        return stale

    def get_heartbeat_interval(self) -> float:
        return self._heartbeat_interval

    def get_heartbeat_stale_trial_callback(self) -> StaleTrialCallback | None:
        return self._on_stale


def is_database_url(storage: str) -> bool:
    """Whether ``storage`` is a SQLAlchemy database URL (otherwise it is a journal file path)."""
    return re.match(r"^[A-Za-z][A-Za-z0-9+.-]*://", storage) is not None


def redact(storage: str) -> str:
    """The storage URL with its password replaced by ``***``, fit for logs and MLflow tags."""
    if not is_database_url(storage):
        return storage
    return re.sub(r"^([^:/]+://[^:/@]*:)[^@]*@", r"\1***@", storage)


def default_storage(tracking_uri: str, cwd: Path | None = None) -> str:
    """The default study storage: a journal file next to the MLflow store.

    ``sqlite:///runs/mlflow.db`` gives ``runs/optuna-journal.log``; a file store
    (``mlruns`` or ``file:///.../mlruns``) gives a file beside that folder; a remote tracking
    server gives one in the working directory (workers on other machines then need a shared
    ``--storage``).
    """
    cwd = Path.cwd() if cwd is None else cwd
    if tracking_uri.startswith("sqlite:///"):
        database = Path(unquote(tracking_uri[len("sqlite:///") :]))
        folder = database.parent if str(database) not in {"", ":memory:"} else Path(".")
    elif tracking_uri.startswith("file:"):
        folder = Path(unquote(urlsplit(tracking_uri).path)).parent
    elif not is_database_url(tracking_uri):
        folder = Path(tracking_uri).parent
    else:
        folder = Path(".")
    if not folder.is_absolute():
        folder = cwd / folder
    return str(folder / DEFAULT_JOURNAL_NAME)


def open_storage(storage: str, resilience: ResilienceSpec | None = None) -> optuna.storages.BaseStorage:
    """Open (and create if needed) a study storage.

    Args:
        storage: a journal file path or a database URL.
        resilience: the heartbeat and retry settings of the workers (``None``: no heartbeat,
            e.g. to read a study for its report).

    Returns:
        The storage object that :func:`optuna.create_study` and :func:`optuna.load_study`
        use as is (an RDB storage comes wrapped in Optuna's usual cache).

    Raises:
        StorageError: the file cannot be written or the database cannot be reached.
    """
    heartbeat = {}
    if resilience is not None:
        heartbeat = {
            "heartbeat_interval": resilience.heartbeat_interval,
            "grace_period": resilience.grace_period,
            "on_stale": functools.partial(requeue, max_retries=resilience.max_retries),
        }
    if is_database_url(storage):
        return _open_database(storage, heartbeat)
    return _open_journal(Path(storage), heartbeat)


def _open_journal(path: Path, heartbeat: dict) -> optuna.storages.JournalStorage:
    if path.is_dir():
        raise StorageError(f"storage {path}: is a directory, expected a journal file path")
    if not path.parent.is_dir():
        raise StorageError(f"storage {path}: directory {path.parent} does not exist")
    if path.is_file():
        with path.open("rb") as handle:
            if handle.read(len(_SQLITE_HEADER)) == _SQLITE_HEADER:
                raise StorageError(
                    f"storage {path}: is an SQLite database; pass it as sqlite:///{path}"
                )
    try:
        backend = optuna.storages.journal.JournalFileBackend(str(path))
        if heartbeat:
            return HeartbeatJournalStorage(backend, **heartbeat)
        return optuna.storages.JournalStorage(backend)
    except OSError as error:
        raise StorageError(f"storage {path}: cannot open journal file ({error.strerror})") from None
    except ValueError as error:
        # A journal that is not valid JSON lines fails while Optuna replays it.
        raise StorageError(f"storage {path}: not an Optuna journal file ({error})") from None


def _open_database(url: str, heartbeat: dict) -> optuna.storages.BaseStorage:
    import sqlalchemy.exc

    dialect = url.split("://", 1)[0].split("+", 1)[0].lower()
    connect_args: dict[str, object] = {}
    if dialect == "sqlite":
        connect_args["timeout"] = _SQLITE_BUSY_TIMEOUT_S
        database = url[len("sqlite:///") :] if url.startswith("sqlite:///") else ""
        if database and database != ":memory:" and not Path(database).parent.is_dir():
            raise StorageError(f"storage {url}: directory {Path(database).parent} does not exist")
    elif dialect in {"postgresql", "mysql"}:
        connect_args["connect_timeout"] = _CONNECT_TIMEOUT_S
    for attempt in range(_CREATE_ATTEMPTS):
        try:
            with optuna_experimental():
                rdb = optuna.storages.RDBStorage(
                    url,
                    engine_kwargs={"connect_args": connect_args},
                    heartbeat_interval=heartbeat.get("heartbeat_interval"),
                    grace_period=heartbeat.get("grace_period"),
                    heartbeat_stale_trial_callback=heartbeat.get("on_stale"),
                )
            break
        except (sqlalchemy.exc.OperationalError, sqlalchemy.exc.IntegrityError) as error:
            # Two workers opening a new database at once both create its tables (and stamp
            # its schema version); the slower one only needs to open it again.
            creation_race = isinstance(error, sqlalchemy.exc.IntegrityError) or (
                "already exists" in str(error)
            )
            if not creation_race or attempt == _CREATE_ATTEMPTS - 1:
                raise StorageError(
                    f"storage {redact(url)}: cannot connect ({first_line(error)})"
                ) from None
            time.sleep(0.5)
        except (sqlalchemy.exc.SQLAlchemyError, ImportError, ValueError) as error:
            raise StorageError(
                f"storage {redact(url)}: cannot connect ({first_line(error)})"
            ) from None
    # The same wrapping optuna.create_study applies to an RDBStorage, done once here so that the
    # study and the worker's own queue queries share one cache.
    return optuna.storages.get_storage(rdb)
