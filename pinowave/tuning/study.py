"""Creating, joining and querying one Optuna study shared by any number of workers.

The first worker to call :func:`open_study` creates the study (Optuna's ``create_study`` is
atomic: a second creator gets :class:`~optuna.exceptions.DuplicatedStudyError` and joins
instead). The creator alone then sets the study up, and marks it done:

1. stores the study file's description (``pinowave_spec``), so that a later run with a changed
   search space is refused instead of mixing two studies;
2. runs ``on_create`` (the MLflow parent run, whose id goes into the study's user attrs);
3. queues every grid point as a ``WAITING`` trial (grid studies) or the study file's
   ``enqueue`` list.

A grid study never samples: workers only take queued points, and Optuna's queue hands each
``WAITING`` trial to exactly one worker, so every grid point is trained exactly once however
many workers share the study. (Optuna's :class:`~optuna.samplers.GridSampler` picks points at
random among the unfinished ones and can give one point to two workers near the end of a
distributed grid; see its documentation.)
"""

from __future__ import annotations

import contextlib
import copy
import fcntl
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import optuna
from optuna.exceptions import DuplicatedStudyError, ExperimentalWarning, UpdateFinishedTrialError
from optuna.storages import RetryHeartbeatStaleTrialCallback
from optuna.trial import FrozenTrial, TrialState

from pinowave.optuna_internals import database_url, trial_id
from pinowave.tracking.studies import FAILURE_KIND_ATTR, FAILURE_REASON_ATTR
from pinowave.tuning.errors import StorageError, StudyFileError
from pinowave.tuning.spec import PRUNERS, SAMPLERS, StudySpec

SPEC_ATTR = "pinowave_spec"  # study user attr: StudySpec.to_dict() of the creating study file
PARENT_RUN_ATTR = "mlflow_parent_run_id"  # study user attr: the MLflow run of the whole study
TRACKING_URI_ATTR = "mlflow_tracking_uri"  # study user attr: where the parent run lives
HEARTBEAT_ATTR = "pinowave:heartbeat"  # journal trials' system attr: time.time() of the last beat
SETUP_ATTR = "pinowave_setup_complete"  # study user attr: True once the creator is done
# How long a joining worker waits for the creator to finish the setup before doing it itself
# (the creator only writes a few records, so only a dead creator takes this long).
SETUP_WAIT_S = 60.0
# The parts of a study file that must not change while a study runs (the budget may).
_IDENTITY_KEYS = ("search_space", "overrides", "objective", "sampler")


def build_sampler(spec: StudySpec) -> optuna.samplers.BaseSampler:
    """The sampler of an open search; grid studies draw nothing, so a random sampler stands in."""
    if spec.sampler.is_grid:
        return optuna.samplers.RandomSampler(seed=0)
    return SAMPLERS[spec.sampler.name](**spec.sampler.options)


def build_pruner(spec: StudySpec) -> optuna.pruners.BasePruner:
    """The pruner, or :class:`~optuna.pruners.NopPruner` (curves still reported) when off."""
    if not spec.pruning.enabled:
        return optuna.pruners.NopPruner()
    return PRUNERS[spec.pruning.pruner](**spec.pruning.options)


def open_study(
    spec: StudySpec,
    storage: optuna.storages.BaseStorage,
    on_create: Callable[[optuna.Study], None] = lambda study: None,
) -> optuna.Study:
    """Create the study of ``spec`` in ``storage`` or join it if it exists.

    Args:
        spec: the study file.
        storage: from :func:`pinowave.tuning.storage.open_storage`.
        on_create: called once, by the creating process only, before any trial is queued.

    Raises:
        StudyFileError: the stored study was created from a different search space, objective
            or sampler.
    """
    direction = spec.objective.direction
    sampler, pruner = build_sampler(spec), build_pruner(spec)
    try:
        study = optuna.create_study(
            storage=storage,
            study_name=spec.study_name,
            direction=direction,
            sampler=sampler,
            pruner=pruner,
        )
    except DuplicatedStudyError:
        study = optuna.load_study(
            study_name=spec.study_name, storage=storage, sampler=sampler, pruner=pruner
        )
        _wait_for_setup(study)
        _check_same_study(spec, study)
        if not study.user_attrs.get(SETUP_ATTR):
            _set_up(spec, study, on_create)  # the creator died half-way; finish its work
        return study
    _set_up(spec, study, on_create)
    return study


def _set_up(
    spec: StudySpec, study: optuna.Study, on_create: Callable[[optuna.Study], None]
) -> None:
    # Each step is idempotent, so a joiner may redo what a dead creator left unfinished.
    if SPEC_ATTR not in study.user_attrs:
        study.set_user_attr(SPEC_ATTR, spec.to_dict())
    if PARENT_RUN_ATTR not in study.user_attrs:
        on_create(study)
    points = spec.grid_points() if spec.sampler.is_grid else list(spec.enqueue)
    for params in points:
        study.enqueue_trial(dict(params), skip_if_exists=True)
    study.set_user_attr(SETUP_ATTR, True)


def _wait_for_setup(study: optuna.Study) -> None:
    deadline = time.monotonic() + SETUP_WAIT_S
    while not study.user_attrs.get(SETUP_ATTR) and time.monotonic() < deadline:
        time.sleep(0.5)


def _check_same_study(spec: StudySpec, study: optuna.Study) -> None:
    stored = study.user_attrs.get(SPEC_ATTR)
    if stored is None:
        return
    if study.direction.name.lower() != spec.objective.direction:
        raise StudyFileError(
            f"{spec.path}: study {spec.study_name!r} already exists with direction "
            f"{study.direction.name.lower()}; pick another study_name or --study_name"
        )
    current = spec.to_dict()
    for key in _IDENTITY_KEYS:
        if stored.get(key) != current[key]:
            raise StudyFileError(
                f"{spec.path}: study {spec.study_name!r} already exists with a different {key} "
                f"({stored.get(key)} instead of {current[key]}); pick another --study_name"
            )


def load_existing_study(
    study_name: str, storage: optuna.storages.BaseStorage, where: str
) -> optuna.Study:
    """Load a study for reading (the report), with a one-line error if it is not there."""
    try:
        return optuna.load_study(study_name=study_name, storage=storage)
    except KeyError:
        names = sorted(s.study_name for s in optuna.get_all_study_summaries(storage))
        known = f" (it holds: {', '.join(names)})" if names else " (it holds no study)"
        raise StorageError(f"storage {where}: no study named {study_name!r}{known}") from None


def study_id(study: optuna.Study, storage: optuna.storages.BaseStorage) -> int:
    return storage.get_study_id_from_name(study.study_name)


@contextlib.contextmanager
def optuna_experimental() -> Iterator[None]:
    """Use Optuna's heartbeat and retry API, which Optuna still marks experimental, without its
    warning on every call."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExperimentalWarning)
        yield


def rerun_history(trial: FrozenTrial) -> list[int]:
    """Numbers of the earlier attempts that ``trial`` reruns, oldest first (empty for a first
    attempt), as Optuna's retry callback records them."""
    with optuna_experimental():
        return RetryHeartbeatStaleTrialCallback.retry_history(trial)


def requeue(study: optuna.Study, trial: FrozenTrial, max_retries: int | None = None) -> None:
    """Queue a rerun of a failed trial with its parameters (Optuna's retry callback).

    Args:
        max_retries: queue nothing once the trial's parameters were tried this many times more;
            ``None``: always (a trial stopped by the user is not to blame).
    """
    rerun = copy.deepcopy(trial)
    # The rerun starts clean: no failure reason or results of the attempt, and no heartbeat of
    # the dead worker (Optuna's callback copies the system attrs), which would make it stale at once.
    rerun.user_attrs = {}
    rerun.system_attrs = {k: v for k, v in trial.system_attrs.items() if k != HEARTBEAT_ATTR}
    with optuna_experimental():
        RetryHeartbeatStaleTrialCallback(max_retry=max_retries)(study, rerun)


def fail_and_requeue(study: optuna.Study, storage: optuna.storages.BaseStorage, trial: optuna.Trial, reason: str) -> None:
    """Mark a trial cut off by the user or its environment ``FAIL`` (interrupted) and rerun it."""
    try:
        # The attrs must land while the trial is still RUNNING (finished trials are read-only).
        trial.set_user_attr(FAILURE_KIND_ATTR, "interrupted")
        trial.set_user_attr(FAILURE_REASON_ATTR, reason)
        storage.set_trial_state_values(trial_id(trial), TrialState.FAIL)
    except UpdateFinishedTrialError:
        return  # declared dead by another worker meanwhile, which queued the rerun
    requeue(study, storage.get_trial(trial_id(trial)))


def fail_stale_trials(study: optuna.Study) -> list[FrozenTrial]:
    """Fail (and, through the storage's callback, rerun) the running trials whose worker stopped
    beating; returns the trials this call failed."""
    running = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
    if not running:
        return []
    with optuna_experimental():
        optuna.storages.fail_stale_trials(study)
    # Workers record a failure kind before they fail a trial themselves; Optuna's does not.
    failed = study.get_trials(deepcopy=False, states=(TrialState.FAIL,))
    return [t for t in failed if t.number in running and FAILURE_KIND_ATTR not in t.user_attrs]


def superseded_numbers(trials: list[FrozenTrial]) -> set[int]:
    """Numbers of the trials that a rerun replaces (cut-off ones, and failed ones queued again
    by ``--retry_failed``)."""
    return {number for trial in trials for number in rerun_history(trial)}


def final_trials(trials: list[FrozenTrial]) -> list[FrozenTrial]:
    """The trials that stand for the study's results: every attempt except superseded ones."""
    superseded = superseded_numbers(trials)
    return [t for t in trials if t.number not in superseded]


def started_count(trials: list[FrozenTrial]) -> int:
    """Trials that count against the budget: started or finished, not superseded."""
    return sum(t.state != TrialState.WAITING for t in final_trials(trials))


def claim_next_trial(
    study: optuna.Study, storage: optuna.storages.BaseStorage, spec: StudySpec
) -> optuna.Trial | None:
    """Take the next trial for this worker, or ``None`` when there is nothing to run now.

    Queued trials (grid points, reruns, ``enqueue``) come first, lowest number first. An open
    search then asks its sampler for a new trial while the budget lasts; a grid study never
    does. Several workers may race for the last budget slots of an open search, so its trial
    count may exceed ``n_trials`` by at most the number of workers minus one.
    """
    with _exclusive_claim(storage):
        trials = storage.get_all_trials(study_id(study, storage), deepcopy=False)
        budget = spec.trial_budget
        if budget is not None and started_count(trials) >= budget:
            return None
        for waiting in (t for t in trials if t.state == TrialState.WAITING):
            try:
                # The storage lets exactly one caller move a WAITING trial to RUNNING.
                if storage.set_trial_state_values(trial_id(waiting), TrialState.RUNNING):
                    return optuna.Trial(study, trial_id(waiting))
            except UpdateFinishedTrialError:
                continue
        if spec.sampler.is_grid:
            return None
        with warnings.catch_warnings():
            # "Heartbeat ... supposed to be used with Study.optimize": run_trial keeps it beating.
            warnings.simplefilter("ignore", UserWarning)
            return study.ask()


def _sqlite_database(storage: optuna.storages.BaseStorage) -> str | None:
    """The database file of an SQLite-backed RDB storage (possibly cached), else ``None``."""
    url = database_url(storage)
    if isinstance(url, str) and url.startswith("sqlite:///") and len(url) > len("sqlite:///"):
        return url[len("sqlite:///") :]
    return None


@contextlib.contextmanager
def _exclusive_claim(storage: optuna.storages.BaseStorage) -> Iterator[None]:
    """Serialise claims on an SQLite storage across the processes of this machine.

    PostgreSQL and MySQL lock the trial row (``SELECT ... FOR UPDATE``) so that exactly one
    worker moves a WAITING trial to RUNNING. SQLite ignores ``FOR UPDATE``: two workers can both
    read WAITING and both write RUNNING (seen in CI: one grid point trained twice, another
    never). An SQLite file is only shared by processes of one machine, so an advisory file
    lock next to it restores the guarantee. The journal file storage has its own lock.
    """
    database = _sqlite_database(storage)
    if database is None:
        yield
        return
    with open(f"{database}.claim.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@dataclass(frozen=True)
class StudyProgress:
    """Counts of a study's trials (reruns replace the attempts they rerun)."""

    finished: int
    running: int
    waiting: int
    budget: int | None

    @property
    def complete(self) -> bool:
        """No trial runs and the budget (the whole grid, for a grid study) is spent."""
        return self.running == 0 and (self.budget is None or self.finished >= self.budget)

    def describe(self) -> str:
        total = "" if self.budget is None else f" of {self.budget}"
        return f"{self.finished}{total} trials done, {self.running} running, {self.waiting} queued"


def study_progress(
    study: optuna.Study, storage: optuna.storages.BaseStorage, spec: StudySpec
) -> StudyProgress:
    """How far the study is."""
    trials = final_trials(storage.get_all_trials(study_id(study, storage), deepcopy=False))
    return StudyProgress(
        finished=sum(t.state.is_finished() for t in trials),
        running=sum(t.state == TrialState.RUNNING for t in trials),
        waiting=sum(t.state == TrialState.WAITING for t in trials),
        budget=spec.trial_budget,
    )


def retry_failed_trials(study: optuna.Study, storage: optuna.storages.BaseStorage) -> list[int]:
    """Queue a rerun of every failed trial (after a fix, or on a machine with more memory).

    Returns:
        The numbers of the failed trials that were queued again.
    """
    trials = final_trials(storage.get_all_trials(study_id(study, storage)))
    failed = [t for t in trials if t.state == TrialState.FAIL]
    for trial in failed:
        requeue(study, trial)
    return [t.number for t in failed]


def stored_spec(study: optuna.Study) -> Mapping[str, Any]:
    """The study file description stored at creation (empty for foreign studies)."""
    return study.user_attrs.get(SPEC_ATTR, {})
