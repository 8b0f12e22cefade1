"""The worker: the loop that takes trials of a shared study one after the other and runs them.

Any number of workers, on one machine (``pinowave sweep --workers N``) or on several (the same
``pinowave sweep`` command with the same ``--storage`` and study name in another shell), work on
one study. Each worker, until the budget or ``--timeout`` is spent:

1. fails the trials of dead workers, whose heartbeat stopped, and queues them again (Optuna's
   heartbeat and retry callback, see :mod:`pinowave.tuning.storage`);
2. claims the next trial (:func:`pinowave.tuning.study.claim_next_trial`);
3. runs it under Optuna's heartbeat and records its outcome (value, results, or failure and
   reason);
4. if nothing can be claimed while others still run trials, waits and looks again, so that it
   can rerun a trial whose worker dies; it stops when no trial runs and none can be claimed.

The processes that ``--workers`` starts run ``python -m pinowave.tuning.cli`` (the same options
as ``pinowave sweep``), which calls :func:`run_worker`.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import optuna
from optuna.exceptions import UpdateFinishedTrialError
from optuna.trial import TrialState

from pinowave.errors import first_line
from pinowave.optuna_internals import heartbeat, trial_id
from pinowave.tracking.studies import FAILURE_KIND_ATTR, FAILURE_REASON_ATTR
from pinowave.tuning.objective import (
    Objective,
    StudyCannotRun,
    TrialContext,
    TrialFailure,
    TrialResult,
)
from pinowave.tuning.spec import StudySpec
from pinowave.tuning.study import claim_next_trial, fail_and_requeue, fail_stale_trials, study_progress

log = logging.getLogger("pinowave.tuning")
WORKER_ATTR = "worker"  # trial user attr: "host:pid" of the process that ran it

# Called after each trial is told, with the study and the frozen trial (MLflow bookkeeping).
TrialHook = Callable[[optuna.Study, optuna.trial.FrozenTrial, TrialResult | None], None]


@dataclass
class WorkerSummary:
    """What one worker did."""

    trials: list[int] = field(default_factory=list)
    states: dict[int, str] = field(default_factory=dict)


class UnexpectedTrialError(RuntimeError):
    """A trial raised something that is neither a known failure nor an interruption."""


def run_worker(
    study: optuna.Study,
    storage: optuna.storages.BaseStorage,
    spec: StudySpec,
    objective: Objective,
    *,
    parent_run_id: str | None = None,
    after_trial: TrialHook | None = None,
    timeout: float | None = None,
) -> WorkerSummary:
    """Run trials of ``study`` until the budget is spent, the queue is empty or time is up.

    Args:
        study: the study, from :func:`pinowave.tuning.study.open_study`.
        storage: its storage (the same object).
        spec: the study file.
        objective: runs one trial (:func:`pinowave.tuning.training.train_trial`).
        parent_run_id: MLflow parent run, handed to the objective.
        after_trial: called after each trial has been recorded.
        timeout: seconds after which no new trial is started (``spec.timeout`` if ``None``).

    Raises:
        UnexpectedTrialError: a trial failed for an unknown reason; it is recorded as failed,
            and this worker stops (rerun with ``--retry_failed`` after fixing the cause).
        StudyCannotRun: no trial can run (e.g. the data is missing); the trial is queued again.
        KeyboardInterrupt: Ctrl-C or SIGTERM; the running trial is queued again first.
    """
    timeout = spec.timeout if timeout is None else timeout
    deadline = None if timeout is None else time.monotonic() + timeout
    summary = WorkerSummary()
    waiting_said = False
    while deadline is None or time.monotonic() < deadline:
        reaped = fail_stale_trials(study)
        if reaped:
            log.warning("trials %s had lost their worker; queued again", [t.number for t in reaped])
            if after_trial is not None:
                for stale in reaped:
                    after_trial(study, stale, None)  # its MLflow run, left RUNNING, becomes FAILED
        trial = claim_next_trial(study, storage, spec)
        if trial is None:
            running = study_progress(study, storage, spec).running
            if running == 0:
                break  # done, or the budget is spent (queued grid points may remain)
            if not waiting_said:  # after a kill -9 this wait is the grace period: say why
                log.info(
                    "nothing to claim while %d trials run elsewhere; waiting to rerun any whose worker stops "
                    "beating for %g s",
                    running,
                    spec.resilience.grace_period,
                )
                waiting_said = True
            time.sleep(spec.resilience.heartbeat_interval)
            continue
        state = run_trial(study, storage, spec, trial, objective, parent_run_id, after_trial)
        summary.trials.append(trial.number)
        summary.states[trial.number] = state.name
    return summary


def run_trial(
    study: optuna.Study,
    storage: optuna.storages.BaseStorage,
    spec: StudySpec,
    trial: optuna.Trial,
    objective: Objective,
    parent_run_id: str | None = None,
    after_trial: TrialHook | None = None,
) -> TrialState:
    """Run one claimed trial and record its outcome; returns the state it was told."""
    result: TrialResult | None = None
    unexpected: str | None = None
    handlers = _current_handlers()
    try:
        with heartbeat(storage, trial):
            trial.set_user_attr(WORKER_ATTR, f"{socket.gethostname()}:{os.getpid()}")
            params = spec.suggest(trial)
            log.info("trial %d: %s", trial.number, " ".join(spec.trial_overrides(params)[len(spec.overrides) :]))
            context = TrialContext(spec=spec, params=params, parent_run_id=parent_run_id)
            result = objective(trial, context)
    except optuna.TrialPruned as pruned:
        state = _tell(study, trial, TrialState.PRUNED, attrs={"pruned": str(pruned)})
    except TrialFailure as failure:
        attrs = {
            **failure.attrs,
            FAILURE_KIND_ATTR: failure.kind,
            FAILURE_REASON_ATTR: failure.reason,
        }
        log.warning("trial %d failed (%s): %s", trial.number, failure.kind, failure.reason)
        state = _tell(study, trial, TrialState.FAIL, attrs=attrs)
    except StudyCannotRun as error:
        fail_and_requeue(study, storage, trial, str(error))
        raise
    except (KeyboardInterrupt, SystemExit):
        # Lightning turns Ctrl-C during fit into SystemExit(1) (and leaves SIGINT ignored);
        # either way the trial was cut off by the user, not by its configuration: queue it
        # again, with a second Ctrl-C or SIGTERM unable to cut that short, then stop.
        with _signals_ignored(handlers):
            fail_and_requeue(study, storage, trial, "stopped by the user")
        raise KeyboardInterrupt from None
    except Exception as error:  # noqa: BLE001 - recorded, then re-raised below
        reason = f"{type(error).__name__}: {first_line(str(error))}"
        log.error("trial %d raised an unexpected error:\n%s", trial.number, traceback.format_exc())
        attrs = {FAILURE_KIND_ATTR: "error", FAILURE_REASON_ATTR: reason}
        state = _tell(study, trial, TrialState.FAIL, attrs=attrs)
        unexpected = reason
    else:
        state = _tell(
            study, trial, TrialState.COMPLETE, attrs=dict(result.attrs), value=result.value
        )
    if after_trial is not None:
        after_trial(study, storage.get_trial(trial_id(trial)), result)
    if unexpected is not None:
        raise UnexpectedTrialError(f"trial {trial.number} failed: {unexpected}")
    return state


def _tell(
    study: optuna.Study,
    trial: optuna.Trial,
    state: TrialState,
    attrs: dict[str, Any],
    value: float | None = None,
) -> TrialState:
    try:
        for key, item in attrs.items():
            trial.set_user_attr(key, item)
        told = study.tell(trial, value, state=state, skip_if_finished=True)
    except UpdateFinishedTrialError:
        told = None
    if told is None or told.state != state:
        # Our heartbeat stalled for longer than the grace period and another worker declared
        # this trial dead (and queued it again); the rerun's result will stand.
        log.warning("trial %d had been declared dead meanwhile; result discarded", trial.number)
        return TrialState.FAIL
    return state


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _current_handlers() -> dict[int, Any]:
    return {signum: signal.getsignal(signum) for signum in _STOP_SIGNALS}


def _restore(handlers: dict[int, Any]) -> None:
    for signum, handler in handlers.items():
        signal.signal(signum, handler if handler is not None else signal.SIG_DFL)


def _ignore_stop_signals() -> None:
    for stop_signal in _STOP_SIGNALS:
        signal.signal(stop_signal, signal.SIG_IGN)


@contextmanager
def _signals_ignored(restore: dict[int, Any]) -> Iterator[None]:
    """Ignore Ctrl-C and SIGTERM inside, then put back ``restore`` (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _ignore_stop_signals()
    try:
        yield
    finally:
        _restore(restore)


@contextmanager
def interrupt_on_sigterm() -> Iterator[None]:
    """SIGTERM (``kill``, ``docker stop``) acts like Ctrl-C, once, inside.

    On exit both handlers are restored (Lightning leaves SIGINT ignored after a Ctrl-C during
    ``fit``, which must not outlive a sweep called from Python). Signal handlers belong to the
    main thread; in another (a sweep started from a thread) SIGTERM keeps its default.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        _ignore_stop_signals()  # a second signal must not cut short the clean-up of the first
        raise KeyboardInterrupt

    previous = _current_handlers()
    signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        _restore(previous)
