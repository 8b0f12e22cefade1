"""The trial loop on real Optuna storages, with stand-in objectives (no training, fast).

What is tested here is the part of a study that training would make slow: every grid point
exactly once (one worker, two processes, after a dead worker or a Ctrl-C), failures recorded with
their reason, reruns, budgets, and joining a study race-free.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import optuna
import pytest
import yaml
from optuna.trial import TrialState

from pinowave.tracking.studies import FAILURE_KIND_ATTR, FAILURE_REASON_ATTR, failure_of
from pinowave.tuning.errors import StudyFileError
from pinowave.tuning.objective import StudyCannotRun, TrialFailure, TrialResult
from pinowave.tuning.report import build_report
from pinowave.tuning.spec import load_study_spec
from pinowave.tuning.storage import HEARTBEAT_ATTR, open_storage
from pinowave.tuning.study import (
    PARENT_RUN_ATTR,
    claim_next_trial,
    fail_stale_trials,
    final_trials,
    open_study,
    rerun_history,
    retry_failed_trials,
    study_progress,
)
from pinowave.tuning.worker import UnexpectedTrialError, run_worker

GRID = {"model.layers": [1, 2, 3], "model.width": [4, 8]}
TOO_BIG = {"model.layers": 3, "model.width": 8}


def study_file(folder: Path, **changes) -> Path:
    (folder / "train.yaml").write_text("model: {layers: 1, width: 4}\n")
    content = {
        "base_config": "train.yaml",
        "search_space": GRID,
        "sampler": {"name": "grid"},
        "resilience": {"heartbeat_interval": 0.2, "grace_period": 1.0},
        **changes,
    }
    path = folder / "study.yaml"
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    return path


def objective(trial, context):
    """Stand-in for training: a value from the parameters; the largest point does not fit."""
    if dict(context.params) == TOO_BIG:
        raise TrialFailure("config", "modes too large for the grid", {"n_weights": 99})
    value = context.params["model.layers"] + context.params["model.width"] / 100
    return TrialResult(value=value, attrs={"n_weights": 10 * context.params["model.width"]})


@pytest.fixture(params=["journal", "sqlite"])
def storage_url(request, tmp_path):
    """Both kinds of storage (for the tests of the queue itself; SQLite costs a few seconds)."""
    return (
        str(tmp_path / "studies.log")
        if request.param == "journal"
        else f"sqlite:///{tmp_path}/studies.db"
    )


@pytest.fixture
def journal_url(tmp_path):
    return str(tmp_path / "studies.log")


def open_test_study(path: Path, storage_url: str, **overrides):
    spec = load_study_spec(path, **overrides)
    storage = open_storage(storage_url, spec.resilience)
    study = open_study(spec, storage, on_create=lambda s: s.set_user_attr(PARENT_RUN_ATTR, None))
    return spec, storage, study


def grid_points():
    return sorted((a, b) for a in GRID["model.layers"] for b in GRID["model.width"])


def finished_params(study, state=TrialState.COMPLETE):
    trials = final_trials(study.get_trials(deepcopy=False))
    return sorted(
        (t.params["model.layers"], t.params["model.width"]) for t in trials if t.state == state
    )


def test_grid_runs_every_point_once_and_records_failures(tmp_path, storage_url):
    spec, storage, study = open_test_study(study_file(tmp_path), storage_url)
    summary = run_worker(study, storage, spec, objective)
    assert sorted(summary.trials) == list(range(6))
    assert finished_params(study) == [p for p in grid_points() if p != (3, 8)]
    (failed,) = study.get_trials(states=(TrialState.FAIL,))
    assert failed.params == TOO_BIG
    assert failed.user_attrs[FAILURE_KIND_ATTR] == "config"
    assert failed.user_attrs[FAILURE_REASON_ATTR] == "modes too large for the grid"
    assert failed.user_attrs["n_weights"] == 99
    assert study.best_trial.params == {"model.layers": 1, "model.width": 4}
    assert study_progress(study, storage, spec).complete
    # Running the same study again trains nothing.
    assert run_worker(study, storage, spec, objective).trials == []
    assert len(study.trials) == 6


def test_trial_of_a_dead_worker_is_rerun(tmp_path, storage_url):
    spec, storage, study = open_test_study(study_file(tmp_path), storage_url)
    # A worker claimed the first grid point, beat once and died (kill -9).
    cut_off = claim_next_trial(study, storage, spec)
    storage.record_heartbeat(cut_off._trial_id)
    spec.suggest(cut_off)

    # The live worker runs the other points, then stays until the grace period has passed and
    # reruns the cut-off point too.
    run_worker(study, storage, spec, objective)
    attempt = study.trials[cut_off.number]
    assert attempt.state == TrialState.FAIL
    assert failure_of(attempt) == ("interrupted", "its worker stopped sending heartbeats")
    (rerun,) = [t for t in study.trials if rerun_history(t) == [cut_off.number]]
    assert rerun.state == TrialState.COMPLETE and rerun.params == attempt.params
    # Every grid point exactly once among the trials that stand; the report leaves the
    # superseded attempt out.
    assert finished_params(study) + finished_params(study, TrialState.FAIL) == grid_points()
    assert cut_off.number not in [row.trial for row in build_report(study).rows]
    assert len(build_report(study).rows) == 6


def test_only_a_stale_heartbeat_fails_a_running_trial(tmp_path, journal_url):
    spec, storage, study = open_test_study(study_file(tmp_path), journal_url)
    trial = claim_next_trial(study, storage, spec)
    storage.record_heartbeat(trial._trial_id)
    assert fail_stale_trials(study) == []  # a fresh heartbeat: alive, on whatever machine
    storage.set_trial_system_attr(trial._trial_id, HEARTBEAT_ATTR, time.time() - 600)
    (stale,) = fail_stale_trials(study)
    assert stale.number == trial.number and failure_of(stale)[0] == "interrupted"
    (rerun,) = [t for t in study.get_trials(states=(TrialState.WAITING,)) if rerun_history(t)]
    assert rerun_history(rerun) == [trial.number] and rerun.user_attrs == {}
    assert HEARTBEAT_ATTR not in rerun.system_attrs  # else claimed, it would be stale at once
    assert fail_stale_trials(study) == []  # failed once, rerun once


def test_a_worker_killed_before_its_first_beat_is_judged_by_the_trial_start(tmp_path, journal_url):
    path = study_file(tmp_path, resilience={"heartbeat_interval": 0.1, "grace_period": 0.3})
    spec, storage, study = open_test_study(path, journal_url)
    trial = claim_next_trial(study, storage, spec)  # and the worker died: no beat at all
    assert fail_stale_trials(study) == []  # just started
    time.sleep(0.5)
    assert [t.number for t in fail_stale_trials(study)] == [trial.number]


def test_heartbeat_keeps_a_long_trial_alive(tmp_path, journal_url):
    spec, storage, study = open_test_study(study_file(tmp_path), journal_url)
    beats = []

    def slow(trial, context):
        time.sleep(0.6)  # three heartbeat intervals
        beats.append(storage.get_trial(trial._trial_id).system_attrs[HEARTBEAT_ATTR])
        return objective(trial, context)

    started = time.time()
    run_worker(study, storage, spec, slow, timeout=0.1)  # one trial, then the time is up
    assert len(study.get_trials(states=(TrialState.COMPLETE,))) == 1
    assert beats[0] > started + 0.3  # refreshed while the trial ran, not only at its start


def test_ctrl_c_queues_the_trial_again_and_the_rerun_completes_the_grid(tmp_path, journal_url):
    spec, storage, study = open_test_study(study_file(tmp_path), journal_url)
    calls = []

    def interrupted_second_trial(trial, context):
        calls.append(trial.number)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return objective(trial, context)

    handler = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        run_worker(study, storage, spec, interrupted_second_trial)
    assert signal.getsignal(signal.SIGINT) is handler  # Ctrl-C works again afterwards
    cut = study.trials[1]
    assert (
        cut.state == TrialState.FAIL
        and cut.user_attrs[FAILURE_REASON_ATTR] == "stopped by the user"
    )
    assert study_progress(study, storage, spec).waiting == 5  # 4 grid points + the rerun

    run_worker(study, storage, spec, objective)
    assert finished_params(study) + finished_params(study, TrialState.FAIL) == grid_points()
    assert calls == [0, 1]  # the first worker ran two trials; the second worker the rest


def test_cut_off_trials_are_rerun_at_most_max_retries_times(tmp_path, journal_url):
    path = study_file(
        tmp_path,
        search_space={"model.layers": [1], "model.width": [4]},
        resilience={"heartbeat_interval": 0.1, "grace_period": 0.2, "max_retries": 1},
    )
    spec, storage, study = open_test_study(path, journal_url)
    for _ in range(2):  # the first point is cut off twice by a worker that stops beating
        trial = claim_next_trial(study, storage, spec)
        spec.suggest(trial)
        storage.set_trial_system_attr(trial._trial_id, HEARTBEAT_ATTR, time.time() - 10)
        assert [t.number for t in fail_stale_trials(study)] == [trial.number]
    # One rerun, then no more: the point ends failed, and the one-point grid is done.
    assert [t.state for t in study.trials] == [TrialState.FAIL, TrialState.FAIL]
    assert rerun_history(study.trials[1]) == [0]
    assert study_progress(study, storage, spec).complete
    assert run_worker(study, storage, spec, objective).trials == []


def test_a_study_that_cannot_run_stops_without_losing_the_trial(tmp_path, journal_url):
    spec, storage, study = open_test_study(study_file(tmp_path), journal_url)

    def no_data(trial, context):
        raise StudyCannotRun("data/quickstart.h5: no such file")

    with pytest.raises(StudyCannotRun):
        run_worker(study, storage, spec, no_data)
    run_worker(study, storage, spec, objective)
    assert finished_params(study) + finished_params(study, TrialState.FAIL) == grid_points()


def test_unexpected_errors_fail_the_trial_and_stop_the_worker(tmp_path, journal_url):
    spec, storage, study = open_test_study(study_file(tmp_path), journal_url)

    def buggy(trial, context):
        raise ZeroDivisionError("division by zero\nsecond line")

    with pytest.raises(
        UnexpectedTrialError, match="trial 0 failed: ZeroDivisionError: division by zero$"
    ):
        run_worker(study, storage, spec, buggy)
    (failed,) = study.get_trials(states=(TrialState.FAIL,))
    assert failed.user_attrs[FAILURE_KIND_ATTR] == "error"
    # Once fixed: --retry_failed queues it again.
    assert retry_failed_trials(study, storage) == [0]
    run_worker(study, storage, spec, objective)
    assert finished_params(study) + finished_params(study, TrialState.FAIL) == grid_points()


def test_a_partial_grid_stops_at_its_budget_and_extends_later(tmp_path, journal_url):
    spec, storage, study = open_test_study(study_file(tmp_path), journal_url, n_trials=2)
    assert run_worker(study, storage, spec, objective).trials == [0, 1]
    assert (
        study_progress(study, storage, spec).describe() == "2 of 2 trials done, 0 running, 4 queued"
    )
    spec, storage, study = open_test_study(study_file(tmp_path), journal_url)  # whole grid
    assert run_worker(study, storage, spec, objective).trials == [2, 3, 4, 5]


def test_open_search_spends_its_budget_queued_points_first(tmp_path, journal_url):
    path = study_file(
        tmp_path,
        search_space={"model.layers": {"type": "int", "low": 1, "high": 3}, "model.width": [4, 8]},
        sampler={"name": "tpe", "seed": 0},
        enqueue=[{"model.layers": 2, "model.width": 8}],
        budget={"n_trials": 4},
    )
    spec, storage, study = open_test_study(path, journal_url)
    run_worker(study, storage, spec, objective)
    assert len(study.trials) == 4
    assert study.trials[0].params == {"model.layers": 2, "model.width": 8}


def test_joining_checks_the_study_is_the_same(tmp_path, journal_url):
    path = study_file(tmp_path)
    created = []
    spec = load_study_spec(path)
    storage = open_storage(journal_url)
    first = open_study(
        spec,
        storage,
        on_create=lambda s: (created.append(1), s.set_user_attr(PARENT_RUN_ATTR, "p")),
    )
    second = open_study(spec, storage, on_create=lambda s: created.append(2))
    assert created == [1] and second.user_attrs[PARENT_RUN_ATTR] == "p"
    assert len(first.get_trials(states=(TrialState.WAITING,))) == 6  # the grid, queued once
    changed = load_study_spec(study_file(tmp_path, search_space={"model.layers": [1, 2]}))
    with pytest.raises(StudyFileError, match="already exists with a different search_space"):
        open_study(changed, storage)


WORKER_SCRIPT = textwrap.dedent(
    """
    import sys, time
    from pinowave.tuning.objective import TrialResult
    from pinowave.tuning.spec import load_study_spec
    from pinowave.tuning.storage import open_storage
    from pinowave.tuning.study import PARENT_RUN_ATTR, open_study
    from pinowave.tuning.worker import run_worker

    def objective(trial, context):
        time.sleep(0.3)
        return TrialResult(value=float(context.params["model.layers"]))

    def create_parent_run(study):
        with open(sys.argv[3], "a") as log:  # stands for the MLflow parent run
            log.write("created\\n")
        study.set_user_attr(PARENT_RUN_ATTR, "parent")

    spec = load_study_spec(sys.argv[1])
    storage = open_storage(sys.argv[2])
    study = open_study(spec, storage, on_create=create_parent_run)
    assert study.user_attrs[PARENT_RUN_ATTR] == "parent"
    print(run_worker(study, storage, spec, objective).trials)
    """
)


def test_two_worker_processes_share_one_grid_exactly_once(tmp_path, storage_url):
    path = study_file(tmp_path, search_space={"model.layers": [1, 2, 3, 4], "model.width": [4, 8]})
    script = tmp_path / "worker.py"
    script.write_text(WORKER_SCRIPT)
    created = tmp_path / "parent_runs.txt"
    command = [sys.executable, str(script), str(path), storage_url, str(created)]
    workers = [subprocess.Popen(command, stdout=subprocess.PIPE, text=True) for _ in range(2)]
    try:
        outputs = [w.communicate(timeout=120)[0] for w in workers]
    finally:
        for worker in workers:
            if worker.poll() is None:
                worker.kill()
                worker.wait()
    assert [w.returncode for w in workers] == [0, 0], outputs
    ran = [yaml.safe_load(out.strip().splitlines()[-1]) for out in outputs]
    assert sorted(ran[0] + ran[1]) == list(range(8))  # no trial twice, none left out
    assert created.read_text() == "created\n"  # one parent run, made by the creator only
    study = optuna.load_study(study_name="study", storage=open_storage(storage_url))
    completed = sorted(
        tuple(t.params.values()) for t in study.get_trials(states=(TrialState.COMPLETE,))
    )
    assert completed == sorted((a, b) for a in [1, 2, 3, 4] for b in [4, 8])
