"""``pinowave sweep`` and ``pinowave sweep-report``.

``pinowave sweep --config sweeps/buoy_paper.yaml [--workers N] [--n_trials K] [--timeout S]
[--storage URL] [--study_name NAME] [--retry_failed] [--register_as NAME]`` checks the study
file, creates or joins the study and runs trials until the study is done: in this process
(one worker) or in ``N`` worker processes (``python -m pinowave.tuning.cli``, same options).
Rerunning the same command resumes an interrupted study; the same command in another shell or on another machine (with a
shared ``--storage`` and MLflow tracking URI) adds workers to it.

``pinowave sweep-report STUDY_OR_STUDY_FILE [--storage URL] [--out DIR] [--paper_table CSV]
[--no_mlflow]``
prints the study as a table like paper Table A1 and writes it (Markdown, CSV, plot) into
``DIR/<study>/`` and into the artifacts of the study's MLflow parent run.

Both run on jsonargparse like every pinowave command (``--help`` lists the typed options).
Bad input (study file, storage, data) prints one line ``pinowave: error: ...`` and exits
with status 2; Ctrl-C exits with 130 after queueing the interrupted trials again.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import optuna
from jsonargparse.typing import PositiveFloat, PositiveInt

from pinowave.errors import one_line
from pinowave.tracking.studies import StudyRuns, TrackingError, absolute_tracking_uri
from pinowave.tuning.errors import StorageError, TuningError
from pinowave.tuning.report import build_report, print_report, write_report
from pinowave.tuning.spec import StudySpec, load_study_spec
from pinowave.tuning.storage import default_storage, is_database_url, open_storage, redact
from pinowave.tuning.study import (
    PARENT_RUN_ATTR,
    TRACKING_URI_ATTR,
    load_existing_study,
    open_study,
    retry_failed_trials,
    study_progress,
)
from pinowave.tuning.worker import UnexpectedTrialError, interrupt_on_sigterm, run_worker

log = logging.getLogger("pinowave.tuning")

# What a user can fix: printed as one line, exit status 2 (MLflow's side is tracking's error).
USER_ERRORS = (TuningError, TrackingError)
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
# How long the launcher waits for interrupted workers to queue their trials again.
_STOP_GRACE_S = 60.0


@dataclass
class Session:
    """One process's handle on a study: the study file, its storage and its MLflow runs."""

    spec: StudySpec
    storage_url: str
    storage: optuna.storages.BaseStorage
    study: optuna.Study
    runs: StudyRuns | None
    parent_run_id: str | None


@dataclass(frozen=True)
class SweepOptions:
    """What ``pinowave sweep`` was told; its workers get the same, less the launcher's own."""

    config: Path
    n_trials: int | None = None
    timeout: float | None = None
    storage: str | None = None
    study_name: str | None = None


def sweep(
    config: str,
    workers: PositiveInt = 1,
    n_trials: Optional[PositiveInt] = None,
    timeout: Optional[PositiveFloat] = None,
    storage: Optional[str] = None,
    study_name: Optional[str] = None,
    retry_failed: bool = False,
    register_as: Optional[str] = None,
) -> None:
    """Run or join an Optuna hyperparameter study of pinowave training runs.

    Args:
        config: Study file (sweeps/*.yaml), or a packaged study's name (quickstart, buoy_paper, ...).
        workers: Worker processes on this machine.
        n_trials: Total trials over all workers (the budget); overrides the study file.
        timeout: Start no new trial after this many seconds.
        storage: Journal file path or database URL (default: a journal next to the MLflow store).
        study_name: Name of the study in the storage.
        retry_failed: Queue the failed trials again (after a fix, or on a larger machine).
        register_as: When the study is complete, register its best trial's model under this
            name (a new version).

    Raises:
        SystemExit: With the exit status when it is not 0 (130 interrupted, 1 a failed worker).
    """
    options = SweepOptions(study_file(config), n_trials, timeout, storage, study_name)
    status = _sweep(options, workers, retry_failed, register_as)
    if status:
        raise SystemExit(status)


def sweep_worker(
    config: str,
    n_trials: Optional[PositiveInt] = None,
    timeout: Optional[PositiveFloat] = None,
    storage: Optional[str] = None,
    study_name: Optional[str] = None,
) -> None:
    """One worker process of ``pinowave sweep --workers N`` (options as there).

    Args:
        config: Study file.
        n_trials: Total trials over all workers.
        timeout: Start no new trial after this many seconds.
        storage: Journal file path or database URL.
        study_name: Name of the study in the storage.
    """
    _configure_logging()
    with interrupt_on_sigterm():
        try:
            status = _work(open_session(SweepOptions(study_file(config), n_trials, timeout, storage, study_name)))
        except KeyboardInterrupt:
            status = EXIT_INTERRUPTED
    if status:
        raise SystemExit(status)


def open_session(args: SweepOptions) -> Session:
    """Check the study file, open its storage and create or join the study."""
    from pinowave.tuning.training import check_training_config

    spec = load_study_spec(
        args.config,
        n_trials=args.n_trials,
        timeout=args.timeout,
        storage=args.storage,
        study_name=args.study_name,
    )
    settings = check_training_config(spec)
    storage_url = _storage_url(spec.storage, settings.tracking_uri)
    if not is_database_url(storage_url):
        # Workers and the tags of the MLflow parent run must find it from any folder.
        storage_url = str(Path(storage_url).resolve())
    storage = open_storage(storage_url, spec.resilience)
    runs = None
    if settings.tracking_uri is not None:
        runs = StudyRuns(absolute_tracking_uri(settings.tracking_uri), settings.experiment_name)
        runs.experiment_id()  # an unreachable tracking store fails here, before any trial

    def create_parent_run(study: optuna.Study) -> None:
        if runs is not None:
            study.set_user_attr(TRACKING_URI_ATTR, runs.tracking_uri)
        parent = None
        if runs is not None:
            tags = {
                "optuna.storage": redact(storage_url),
                "optuna.sampler": spec.sampler.name,
                "optuna.direction": spec.objective.direction,
            }
            parent = runs.create_parent(spec.study_name, spec.to_dict(), tags)
        study.set_user_attr(PARENT_RUN_ATTR, parent)

    study = open_study(spec, storage, on_create=create_parent_run)
    return Session(spec, storage_url, storage, study, runs, study.user_attrs.get(PARENT_RUN_ATTR))


def sweep_main(argv: Sequence[str] | None = None) -> int:
    """``pinowave sweep ...``; returns the exit status."""
    from pinowave.commands import run_command

    return run_command(sweep, argv, prog="pinowave sweep", options_file=False)


def worker_main(argv: Sequence[str] | None = None) -> int:
    """``python -m pinowave.tuning.cli ...``: one worker process of ``--workers N``."""
    from pinowave.commands import run_command

    return run_command(sweep_worker, argv, prog="pinowave sweep worker", options_file=False)


def _sweep(args: SweepOptions, workers: int, retry_failed: bool, register_as: str | None) -> int:
    _configure_logging()
    with interrupt_on_sigterm():
        try:
            session = open_session(args)
        except KeyboardInterrupt:
            return EXIT_INTERRUPTED
        if retry_failed:
            requeued = retry_failed_trials(session.study, session.storage)
            log.info("queued %d failed trials again: %s", len(requeued), requeued)
        progress = study_progress(session.study, session.storage, session.spec)
        where = redact(session.storage_url)
        log.info("study %s in %s: %s", session.spec.study_name, where, progress.describe())
        if progress.complete and progress.waiting == 0:
            # A run killed after its last trial but before it closed the parent run: close it now.
            _finish(session, register_as)
            return 0
        if session.runs is not None and session.parent_run_id:
            try:
                session.runs.mark_running(session.parent_run_id)
            except TrackingError as error:
                log.warning("%s", error)
        try:
            status = _work(session) if workers == 1 else _launch_workers(args, workers, session)
        except KeyboardInterrupt:
            status = EXIT_INTERRUPTED
        _finish(session, register_as)
    return status


def _work(session: Session) -> int:
    """Run trials in this process until the study is done; returns the exit status."""
    from pinowave.tuning.training import train_trial

    def record(study: optuna.Study, trial: optuna.trial.FrozenTrial, _result: object) -> None:
        if session.runs is None or not session.parent_run_id:
            return
        try:
            session.runs.record_trial(session.parent_run_id, study, trial)
        except TrackingError as error:
            # The study matters more than its bookkeeping; the report can be logged later.
            log.warning("trial %d: %s", trial.number, error)

    try:
        summary = run_worker(
            session.study,
            session.storage,
            session.spec,
            train_trial,
            parent_run_id=session.parent_run_id,
            after_trial=record,
        )
    except UnexpectedTrialError as error:
        log.error("%s; this worker stops (rerun with --retry_failed once fixed)", error)
        return 1
    except USER_ERRORS as error:
        return _error(one_line(error))
    log.info("worker %d ran trials %s", os.getpid(), summary.trials)
    return 0


def _launch_workers(args: SweepOptions, n_workers: int, session: Session) -> int:
    """Start ``n_workers`` worker processes on the study and wait for them."""
    command = [sys.executable, "-m", "pinowave.tuning.cli", "--config", str(args.config)]
    command += ["--storage", session.storage_url, "--study_name", session.spec.study_name]
    if args.n_trials is not None:
        command += ["--n_trials", str(args.n_trials)]
    if args.timeout is not None:
        command += ["--timeout", str(args.timeout)]
    workers = [subprocess.Popen(command, env=_worker_environment(i, n_workers)) for i in range(n_workers)]
    log.info("started workers %s", [w.pid for w in workers])
    try:
        codes = [w.wait() for w in workers]
    except KeyboardInterrupt:
        _stop_workers(workers)
        raise
    finally:
        for worker in workers:
            if worker.poll() is None:
                worker.kill()
                worker.wait()
    log.info("workers exited with %s", codes)
    for status in (EXIT_INTERRUPTED, EXIT_USAGE):
        if status in codes:
            return status
    return 1 if any(codes) else 0


def _worker_environment(index: int, n_workers: int) -> dict[str, str]:
    """Share the CPU threads (and the GPUs, if several) of this machine among the workers."""
    environment = dict(os.environ)
    threads = max(1, (os.cpu_count() or 1) // n_workers)
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        environment.setdefault(name, str(threads))
    if "CUDA_VISIBLE_DEVICES" not in environment:
        import torch

        n_gpus = torch.cuda.device_count()
        if n_gpus > 1:
            environment["CUDA_VISIBLE_DEVICES"] = str(index % n_gpus)
    return environment


def _stop_workers(workers: list[subprocess.Popen]) -> None:
    # On Ctrl-C the terminal already sent SIGINT to every worker; SIGTERM covers a launcher
    # that alone was signalled. Workers queue their trial again, then exit.
    for worker in workers:
        if worker.poll() is None:
            worker.send_signal(signal.SIGTERM)
    for worker in workers:
        try:
            worker.wait(timeout=_STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            worker.kill()
            worker.wait()


def _register_best(session: Session, name: str | None) -> None:
    if not name or session.runs is None:
        return
    try:
        version = session.runs.register_best_model(session.study, name)
    except TrackingError as error:
        log.warning("%s, as %s", error, name)
        return
    if version is not None:
        log.info("registered the best trial's model as models:/%s/%s", name, version)


def _finish(session: Session, register_as: str | None = None) -> None:
    """Close the parent run when no trial is left running, register the best model if asked,
    and print the table."""
    progress = study_progress(session.study, session.storage, session.spec)
    log.info("study %s: %s", session.spec.study_name, progress.describe())
    report = build_report(session.study)
    if session.runs is not None and session.parent_run_id and progress.running == 0:
        try:
            if progress.complete:  # the Table-A1 table and plot, as sweep-report writes them
                with tempfile.TemporaryDirectory(prefix="pinowave-report-") as folder:
                    paths = write_report(report, Path(folder) / session.spec.study_name)
                    session.runs.log_artifacts(session.parent_run_id, paths, folder="report")
            session.runs.close_parent(session.parent_run_id, session.study, progress.complete)
        except TrackingError as error:
            log.warning("%s", error)
        if progress.complete:
            _register_best(session, register_as)
    print_report(report)


def sweep_report(
    study: str,
    storage: Optional[str] = None,
    out: str = "sweep-reports",
    paper_table: Optional[str] = None,
    no_mlflow: bool = False,
) -> None:
    """Tabulate a study like paper Table A1 (Markdown, CSV, plot, MLflow).

    Args:
        study: Study name, or the study file (sweeps/*.yaml).
        storage: Journal file path or database URL.
        out: Folder; the report goes to OUT/<study>/.
        paper_table: CSV of the paper's tables (default: the packaged copy of Tables A1/A2).
        no_mlflow: Do not attach the report to the study's MLflow parent run.
    """
    _configure_logging()
    reported, _ = _open_reported_study(study, storage)
    table = Path(paper_table) if paper_table else None
    report = build_report(reported, table)
    paths = write_report(report, Path(out) / reported.study_name, table)
    print_report(report)
    for path in paths:
        print(f"wrote {path}")
    parent, tracking_uri = reported.user_attrs.get(PARENT_RUN_ATTR), reported.user_attrs.get(TRACKING_URI_ATTR)
    if parent and tracking_uri and not no_mlflow:
        try:
            StudyRuns(tracking_uri).log_artifacts(parent, paths, folder="report")
            print(f"attached to MLflow run {parent} ({tracking_uri}) under report/")
        except TrackingError as error:
            log.warning("run %s: %s", parent, error)


def report_main(argv: Sequence[str] | None = None) -> int:
    """``pinowave sweep-report STUDY_OR_STUDY_FILE [--storage URL] [--out DIR] ...``."""
    from pinowave.commands import run_command

    return run_command(sweep_report, argv, prog="pinowave sweep-report", positional=True)


def _storage_url(storage: str | None, tracking_uri: str | None) -> str:
    """The storage given, else the default journal beside the (configured or default) MLflow store."""
    from pinowave.tracking.settings import resolve_tracking_uri

    return storage or default_storage(tracking_uri or resolve_tracking_uri(None))


def _open_reported_study(name_or_file: str, storage: str | None) -> tuple[optuna.Study, str]:
    path = study_file(name_or_file)
    if path.suffix in {".yaml", ".yml"} or path.is_file():
        from pinowave.tuning.training import check_training_config

        spec = load_study_spec(path, storage=storage)
        url, name = _storage_url(spec.storage, check_training_config(spec).tracking_uri), spec.study_name
    else:
        url, name = _storage_url(storage, None), name_or_file
    if not is_database_url(url) and not Path(url).is_file():
        raise StorageError(f"storage {url}: no such journal file (pass --storage)")
    return load_existing_study(name, open_storage(url), redact(url)), url


def study_file(value: str | Path) -> Path:
    """A study file path, or the packaged study of that name (``pinowave.configs``); a value
    that is neither is returned as it is, for ``load_study_spec`` to report."""
    from pinowave.configs import ConfigNotFound, resolve_config

    try:
        return resolve_config(value, "sweep")
    except ConfigNotFound:
        return Path(value)


def _error(message: str) -> int:
    print(f"pinowave: error: {message}", file=sys.stderr)
    return EXIT_USAGE


def _configure_logging() -> None:
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(
            logging.Formatter("%(asctime)s [sweep %(process)d] %(message)s", "%H:%M:%S")
        )
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False
    optuna.logging.set_verbosity(optuna.logging.WARNING)


if __name__ == "__main__":
    # The worker processes of --workers N. Their entry point lives here, not in worker.py, so
    # that worker.py (the trial loop) never imports the command line that imports it.
    sys.exit(worker_main())
