"""Which running trials still have a live worker, and what to do with the others.

Optuna's own heartbeat exists only for :class:`~optuna.storages.RDBStorage` and only inside
:meth:`optuna.Study.optimize`; pinowave's workers run journal files too and drive trials from the
queue themselves (see :mod:`pinowave.tuning.worker`), so they keep their own record:

* when a worker claims a trial it writes who it is (host, boot id, pid, process start time) into
  the trial's user attrs, and while it trains a thread refreshes a heartbeat time stamp in the
  trial's system attrs;
* before claiming the next trial every worker looks at the ``RUNNING`` trials: one whose worker
  process is gone (same machine, checked through ``/proc``) or whose heartbeat is older than the
  grace period (any machine) is marked ``FAIL`` with ``failure_kind="interrupted"`` and, up to
  ``max_retries`` times, put back in the queue as a new ``WAITING`` trial with the same
  parameters (what :class:`optuna.storages.RetryHeartbeatStaleTrialCallback` does for RDB
  heartbeats).

Declaring a trial dead is race-free: the storage refuses to finish a finished trial, so of two
workers that reap the same trial only the one whose ``FAIL`` lands first re-queues it.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import optuna
from optuna.exceptions import UpdateFinishedTrialError
from optuna.trial import FrozenTrial, TrialState

from pinowave.optuna_internals import trial_id, trial_parameters
from pinowave.tracking.studies import FAILURE_KIND_ATTR, FAILURE_REASON_ATTR
from pinowave.tuning.spec import ResilienceSpec

WORKER_ATTR = "worker"  # user attr: the WorkerIdentity of the process running the trial
HEARTBEAT_ATTR = "pinowave:heartbeat"  # system attr: time.time() of the last heartbeat
RETRY_OF_ATTR = "retry_of"  # user attr of a re-queued trial: number of the trial it reruns
RETRY_HISTORY_ATTR = "retry_history"  # user attr of a re-queued trial: all earlier attempts


@dataclass(frozen=True)
class WorkerIdentity:
    """Enough about a process to tell, later and from another process, whether it still runs.

    ``boot_id`` separates machines that share a host name (containers) and reboots;
    ``start_ticks`` (the process start time in clock ticks since boot) separates a process from
    a later one that got the same pid.
    """

    host: str
    boot_id: str
    pid: int
    start_ticks: int | None

    @classmethod
    def current(cls) -> WorkerIdentity:
        """The identity of this process."""
        return cls(socket.gethostname(), _boot_id(), os.getpid(), _start_ticks(os.getpid()))

    @classmethod
    def from_attr(cls, value: Any) -> WorkerIdentity | None:
        """Read back :meth:`as_attr`; ``None`` for anything else."""
        try:
            ticks = value["start_ticks"]
            return cls(str(value["host"]), str(value["boot_id"]), int(value["pid"]), ticks)
        except (KeyError, TypeError, ValueError):
            return None

    def as_attr(self) -> dict[str, Any]:
        """JSON form stored in the trial's user attrs."""
        return asdict(self)

    def same_machine(self, other: WorkerIdentity) -> bool:
        return self.host == other.host and self.boot_id == other.boot_id

    def is_alive(self) -> bool:
        """Whether this process runs (call only for identities of the same machine)."""
        if self.start_ticks is not None and Path("/proc").is_dir():
            ticks, state = _stat(self.pid)
            # A zombie has exited; only its parent has not collected its status yet.
            return ticks == self.start_ticks and state != "Z"
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True


def _boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def _stat(pid: int) -> tuple[int | None, str | None]:
    """(start time in clock ticks, state letter) of a process from ``/proc/<pid>/stat``."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None, None
    # The command name (field 2) may contain spaces and parentheses; fields follow the last ")".
    fields = text[text.rindex(")") + 2 :].split()
    return int(fields[19]), fields[0]


def _start_ticks(pid: int) -> int | None:
    return _stat(pid)[0]


class Heartbeat:
    """Context manager: refresh the heartbeat of one trial from a daemon thread while it runs.

    Args:
        storage: the study storage.
        trial_id: storage id of the running trial.
        interval: seconds between two heartbeats.
    """

    def __init__(self, storage: optuna.storages.BaseStorage, trial_id: int, interval: float):
        self._storage = storage
        self._trial_id = trial_id
        self._interval = interval
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._beat, name=f"heartbeat-{trial_id}", daemon=True
        )

    def __enter__(self) -> Heartbeat:
        self._write()
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join()

    def _beat(self) -> None:
        while not self._stop.wait(self._interval):
            try:
                self._write()
            except UpdateFinishedTrialError:
                return  # another worker declared this trial dead; nothing left to keep alive
            except Exception:  # noqa: BLE001 - a missed beat must not kill the training
                continue

    def _write(self) -> None:
        self._storage.set_trial_system_attr(self._trial_id, HEARTBEAT_ATTR, time.time())


def claim(storage: optuna.storages.BaseStorage, trial_id: int, identity: WorkerIdentity) -> None:
    """Record that ``identity`` runs this (already ``RUNNING``) trial, with a first heartbeat."""
    storage.set_trial_user_attr(trial_id, WORKER_ATTR, identity.as_attr())
    storage.set_trial_system_attr(trial_id, HEARTBEAT_ATTR, time.time())


def death_reason(
    trial: FrozenTrial, me: WorkerIdentity, grace_period: float, now: float | None = None
) -> str | None:
    """Why a ``RUNNING`` trial is considered dead, or ``None`` while its worker may be alive."""
    now = time.time() if now is None else now
    owner = WorkerIdentity.from_attr(trial.user_attrs.get(WORKER_ATTR))
    if owner is not None and owner.same_machine(me) and owner != me and not owner.is_alive():
        return f"worker process {owner.pid} on {owner.host} is gone"
    beat = trial.system_attrs.get(HEARTBEAT_ATTR)
    if beat is None and trial.datetime_start is not None:
        beat = trial.datetime_start.timestamp()
    if beat is not None and now - float(beat) > grace_period:
        return f"no heartbeat from its worker for {now - float(beat):.0f} s"
    return None


def reap_dead_trials(
    study: optuna.Study,
    storage: optuna.storages.BaseStorage,
    me: WorkerIdentity,
    resilience: ResilienceSpec,
) -> list[int]:
    """Fail the running trials of dead workers and re-queue them; returns the failed numbers."""
    study_id = storage.get_study_id_from_name(study.study_name)
    reaped = []
    for trial in storage.get_all_trials(study_id, deepcopy=False, states=(TrialState.RUNNING,)):
        reason = death_reason(trial, me, resilience.grace_period)
        if reason is not None and fail_and_requeue(
            study, storage, trial, reason, resilience.max_retries
        ):
            reaped.append(trial.number)
    return reaped


def fail_and_requeue(
    study: optuna.Study,
    storage: optuna.storages.BaseStorage,
    trial: FrozenTrial,
    reason: str,
    max_retries: int | None,
) -> bool:
    """Mark a cut-off trial ``FAIL`` (interrupted) and queue a rerun of its parameters.

    Args:
        max_retries: queue no rerun once the trial's parameters were tried this many times
            more; ``None``: always (a trial stopped by the user is not to blame).

    Returns:
        ``False`` when another worker finished or reaped the trial first (nothing was done).
    """
    try:
        # The attrs must land while the trial is still RUNNING (finished trials are read-only);
        # the state change below decides which worker re-queues.
        storage.set_trial_user_attr(trial_id(trial), FAILURE_KIND_ATTR, "interrupted")
        storage.set_trial_user_attr(trial_id(trial), FAILURE_REASON_ATTR, reason)
        storage.set_trial_state_values(trial_id(trial), TrialState.FAIL)
    except UpdateFinishedTrialError:
        return False
    if max_retries is None or len(trial.user_attrs.get(RETRY_HISTORY_ATTR, [])) < max_retries:
        enqueue_rerun(study, trial)
    return True


def enqueue_rerun(study: optuna.Study, trial: FrozenTrial) -> bool:
    """Queue a new trial with the parameters of ``trial``, recording which attempts it reruns.

    Returns:
        ``False`` for a trial cut off before it drew its parameters: nothing to rerun (the
        budget simply lets a fresh trial take its place).
    """
    # Enqueued parameters count even if the worker died before it suggested them.
    params = trial_parameters(trial)
    if not params:
        return False
    history = [*trial.user_attrs.get(RETRY_HISTORY_ATTR, []), trial.number]
    study.enqueue_trial(params, user_attrs={RETRY_OF_ATTR: trial.number, RETRY_HISTORY_ATTR: history})
    return True
