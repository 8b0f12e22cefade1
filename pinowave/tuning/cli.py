"""``pinowave sweep`` and ``pinowave sweep-report``.

``pinowave sweep --config sweeps/buoy_paper.yaml [--workers N] [--n-trials K] [--timeout S]
[--storage URL] [--study-name NAME] [--retry-failed]`` checks the study file, creates or joins the
study and runs trials until the study is done: in this process (one worker) or in ``N`` worker
processes (``python -m pinowave.tuning.cli``, same options). Rerunning the same command
resumes an interrupted study; the same command in another shell or on another machine (with a
shared ``--storage`` and MLflow tracking URI) adds workers to it.

``pinowave sweep-report STUDY_OR_STUDY_FILE [--storage URL] [--out DIR] [--paper-table CSV]``
prints the study as a table like paper Table A1 and writes it (Markdown, CSV, plot) into
``DIR/<study>/`` and into the artifacts of the study's MLflow parent run.

Bad input (study file, storage, data) prints one line ``pinowave sweep: error: ...`` and exits
with status 2; Ctrl-C exits with 130 after queueing the interrupted trials again.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

import optuna

from pinowave.tracking.studies import StudyRuns, TrackingError, absolute_tracking_uri
from pinowave.tuning.errors import StorageError, TuningError
from pinowave.tuning.report import build_report, packaged_paper_table, print_report, write_report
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


def _sweep_parser(prog: str, *, launcher: bool) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Run or join an Optuna hyperparameter study of pinowave training runs.",
    )
    parser.add_argument("--config", required=True, type=Path, help="study file (sweeps/*.yaml)")
    parser.add_argument(
        "--n-trials", type=int, metavar="K", help="total trials over all workers (budget)"
    )
    parser.add_argument(
        "--timeout", type=float, metavar="S", help="start no new trial after this many seconds"
    )
    parser.add_argument(
        "--storage",
        metavar="URL",
        help="journal file path or database URL (default: a journal next to the MLflow store)",
    )
    parser.add_argument("--study-name", metavar="NAME", help="name of the study in the storage")
    if launcher:
        parser.add_argument(
            "--workers",
            type=int,
            default=1,
            metavar="N",
            help="worker processes on this machine (default 1)",
        )
        parser.add_argument(
            "--retry-failed",
            action="store_true",
            help="queue the failed trials again (after a fix, or on a larger machine)",
        )
        parser.add_argument(
            "--register-as",
            metavar="NAME",
            help="when the study is complete, register its best trial's model under NAME (a new version)",
        )
    return parser


def open_session(args: argparse.Namespace) -> Session:
    """Check the study file, open its storage and create or join the study."""
    from pinowave.tracking.settings import resolve_tracking_uri
    from pinowave.tuning.training import check_training_config

    spec = load_study_spec(
        args.config,
        n_trials=args.n_trials,
        timeout=args.timeout,
        storage=args.storage,
        study_name=args.study_name,
    )
    settings = check_training_config(spec)
    storage_url = spec.storage or default_storage(
        settings.tracking_uri or resolve_tracking_uri(None)
    )
    if not is_database_url(storage_url):
        # Workers and the tags of the MLflow parent run must find it from any folder.
        storage_url = str(Path(storage_url).resolve())
    storage = open_storage(storage_url)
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
    args = _parse(_sweep_parser("pinowave sweep", launcher=True), argv)
    if isinstance(args, int):
        return args
    if args.workers < 1:
        return _error("pinowave sweep", f"--workers must be at least 1, got {args.workers}")
    _configure_logging()
    with _interrupt_on_sigterm():
        try:
            session = open_session(args)
        except USER_ERRORS as error:
            return _error("pinowave sweep", str(error))
        except KeyboardInterrupt:
            return EXIT_INTERRUPTED
        if args.retry_failed:
            requeued = retry_failed_trials(session.study, session.storage)
            log.info("queued %d failed trials again: %s", len(requeued), requeued)
        progress = study_progress(session.study, session.storage, session.spec)
        where = redact(session.storage_url)
        log.info("study %s in %s: %s", session.spec.study_name, where, progress.describe())
        if progress.complete and progress.waiting == 0:
            _register_best(session, args.register_as)
            print_report(build_report(session.study))
            return 0
        if session.runs is not None and session.parent_run_id:
            try:
                session.runs.mark_running(session.parent_run_id)
            except TrackingError as error:
                log.warning("%s", error)
        try:
            if args.workers == 1:
                status = _work(session)
            else:
                status = _launch_workers(args, session)
        except KeyboardInterrupt:
            status = EXIT_INTERRUPTED
        _finish(session, args.register_as)
    return status


def worker_main(argv: Sequence[str] | None = None) -> int:
    """``python -m pinowave.tuning.cli ...``: one worker process of ``--workers N``."""
    args = _parse(_sweep_parser("pinowave sweep worker", launcher=False), argv)
    if isinstance(args, int):
        return args
    _configure_logging()
    with _interrupt_on_sigterm():
        try:
            return _work(open_session(args))
        except USER_ERRORS as error:
            return _error("pinowave sweep worker", str(error))
        except KeyboardInterrupt:
            return EXIT_INTERRUPTED


def _work(session: Session) -> int:
    """Run trials in this process until the study is done; returns the exit status."""
    from pinowave.tuning.training import train_trial
    from pinowave.tuning.worker import UnexpectedTrialError, run_worker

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
        log.error("%s; this worker stops (rerun with --retry-failed once fixed)", error)
        return 1
    except USER_ERRORS as error:
        return _error("pinowave sweep", str(error))
    log.info("worker %d ran trials %s", os.getpid(), summary.trials)
    return 0


def _launch_workers(args: argparse.Namespace, session: Session) -> int:
    """Start ``args.workers`` worker processes on the study and wait for them."""
    command = [sys.executable, "-m", "pinowave.tuning.cli", "--config", str(args.config)]
    command += ["--storage", session.storage_url, "--study-name", session.spec.study_name]
    if args.n_trials is not None:
        command += ["--n-trials", str(args.n_trials)]
    if args.timeout is not None:
        command += ["--timeout", str(args.timeout)]
    workers = [
        subprocess.Popen(command, env=_worker_environment(i, args.workers))
        for i in range(args.workers)
    ]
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


def report_main(argv: Sequence[str] | None = None) -> int:
    """``pinowave sweep-report STUDY_OR_STUDY_FILE [--storage URL] [--out DIR] ...``."""
    parser = argparse.ArgumentParser(
        prog="pinowave sweep-report",
        description="Tabulate a study like paper Table A1 (Markdown, CSV, plot, MLflow).",
    )
    parser.add_argument("study", help="study name, or the study file (sweeps/*.yaml)")
    parser.add_argument("--storage", metavar="URL", help="journal file path or database URL")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("sweep-reports"),
        metavar="DIR",
        help="folder (default sweep-reports)",
    )
    parser.add_argument(
        "--paper-table",
        type=Path,
        help=f"CSV of the paper's tables (default {packaged_paper_table().name})",
    )
    parser.add_argument(
        "--no-mlflow", action="store_true", help="do not attach the report to the parent run"
    )
    args = _parse(parser, argv)
    if isinstance(args, int):
        return args
    _configure_logging()
    try:
        study, storage_url = _open_reported_study(args.study, args.storage)
        report = build_report(study, args.paper_table)
        paths = write_report(report, args.out / study.study_name, args.paper_table)
    except USER_ERRORS as error:
        return _error("pinowave sweep-report", str(error))
    print_report(report)
    for path in paths:
        print(f"wrote {path}")
    parent, tracking_uri = (
        study.user_attrs.get(PARENT_RUN_ATTR),
        study.user_attrs.get(TRACKING_URI_ATTR),
    )
    if parent and tracking_uri and not args.no_mlflow:
        try:
            runs = StudyRuns(tracking_uri)
            runs.log_artifacts(parent, paths, folder="report")
            print(f"attached to MLflow run {parent} ({tracking_uri}) under report/")
        except TrackingError as error:
            log.warning("run %s: %s", parent, error)
    return 0


def _open_reported_study(name_or_file: str, storage: str | None) -> tuple[optuna.Study, str]:
    from pinowave.tracking.settings import resolve_tracking_uri

    path = study_file(name_or_file)
    if path.suffix in {".yaml", ".yml"} or path.is_file():
        from pinowave.tuning.training import check_training_config

        spec = load_study_spec(path, storage=storage)
        settings = check_training_config(spec)
        url = spec.storage or default_storage(settings.tracking_uri or resolve_tracking_uri(None))
        name = spec.study_name
    else:
        url = storage or default_storage(resolve_tracking_uri(None))
        name = name_or_file
    if not is_database_url(url) and not Path(url).is_file():
        raise StorageError(f"storage {url}: no such journal file (pass --storage)")
    return load_existing_study(name, open_storage(url), redact(url)), url


def _parse(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> argparse.Namespace | int:
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exit_:  # --help, or a usage error argparse has printed
        return exit_.code if isinstance(exit_.code, int) else EXIT_USAGE
    if getattr(args, "config", None) is not None:
        args.config = study_file(args.config)
    return args


def study_file(value: str | Path) -> Path:
    """A study file path, or the packaged study of that name (``pinowave.configs``); a value
    that is neither is returned as it is, for ``load_study_spec`` to report."""
    from pinowave.configs import ConfigNotFound, resolve_config

    try:
        return resolve_config(value, "sweep")
    except ConfigNotFound:
        return Path(value)


def _error(prog: str, message: str) -> int:
    print(f"{prog}: error: {message}", file=sys.stderr)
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


class _interrupt_on_sigterm:
    """Context manager: SIGTERM (``kill``, ``docker stop``) acts like Ctrl-C, once.

    On exit both handlers are restored (Lightning leaves SIGINT ignored after a Ctrl-C during
    ``fit``, which must not outlive a sweep called from Python).
    """

    def __enter__(self) -> None:
        # Signal handlers belong to the main thread; elsewhere (a sweep started from a thread)
        # SIGTERM keeps its default.
        self._active = threading.current_thread() is threading.main_thread()
        if self._active:
            self._previous_int = signal.getsignal(signal.SIGINT)
            self._previous_term = signal.signal(signal.SIGTERM, self._raise)

    def __exit__(self, *exc_info: object) -> None:
        if self._active:
            signal.signal(signal.SIGTERM, self._previous_term)
            signal.signal(signal.SIGINT, self._previous_int)

    @staticmethod
    def _raise(signum: int, frame: FrameType | None) -> None:
        # A second signal must not interrupt the clean-up that the first one started.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise KeyboardInterrupt


if __name__ == "__main__":
    # The worker processes of --workers N. Their entry point lives here, not in worker.py, so
    # that worker.py (the trial loop) never imports the command line that imports it.
    sys.exit(worker_main())
