"""The MLflow side of a study: one parent run, one nested child run per trial.

The child runs are the training runs themselves, created by
:func:`pinowave.workflows.runner.fit_from_config` under the parent's id (tag
``mlflow.parentRunId``) and tagged with the study name and trial number. After each trial this
module adds what only the study knows to the child (objective, Optuna state, failure reason),
creates a small failed child for a trial that failed before its training run existed (so the
paper's "-" rows show in MLflow too), and keeps the parent's view of the study current: the
objective of every trial as a metric stepped by trial number, and the best trial's parameters,
value and model URI as tags. When the study is complete, the best trial's parameters become
params of the parent and its model is copied into the parent's artifacts (``best_model``).

Only the client API is used (no fluent ``mlflow.start_run``), so nothing here depends on or
disturbs the active run of the training code in the same process. The study itself is
``pinowave.tuning``'s; this module reads its trials (Optuna's ``FrozenTrial``) and the user
attributes named below, and imports nothing of the tuning layer.
"""

from __future__ import annotations

import functools
import json
import logging
import tempfile
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import optuna
from mlflow.entities import Metric, Param, RunStatus, RunTag
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from optuna.trial import FrozenTrial, TrialState

from pinowave.errors import PinowaveError, first_line
from pinowave.optuna_internals import trial_parameters
from pinowave.tracking.logger import flatten_config
from pinowave.tracking.models import MODEL_ARTIFACT_PATH
from pinowave.tracking.settings import create_experiment

log = logging.getLogger("pinowave.tuning")

# Trial user attributes that the tuning layer writes and the runs show.
FAILURE_KIND_ATTR = "failure_kind"  # config | out_of_memory | diverged | interrupted | error
FAILURE_REASON_ATTR = "failure_reason"  # one line
N_WEIGHTS = "n_weights"


def failure_of(trial: FrozenTrial) -> tuple[str, str]:
    """(kind, one-line reason) of a failed trial. Workers record both before they fail a trial;
    a trial without them was failed by Optuna's heartbeat check on behalf of a dead worker."""
    if FAILURE_KIND_ATTR not in trial.user_attrs:
        return "interrupted", "its worker stopped sending heartbeats"
    return trial.user_attrs[FAILURE_KIND_ATTR], trial.user_attrs.get(FAILURE_REASON_ATTR, "")

STUDY_TAG = "optuna.study_name"
TRIAL_TAG = "optuna.trial_number"
STATE_TAG = "optuna.trial_state"
ROLE_TAG = "pinowave.role"  # "study" on the parent run
MLFLOW_RUN_ATTR = "mlflow_run_id"  # trial user attr: the child run
BEST_MODEL_ARTIFACT = "best_model"
_BATCH = 100
_RUN_STATUS = {
    TrialState.COMPLETE: RunStatus.to_string(RunStatus.FINISHED),
    TrialState.PRUNED: RunStatus.to_string(RunStatus.KILLED),
    TrialState.FAIL: RunStatus.to_string(RunStatus.FAILED),
}


class TrackingError(PinowaveError):
    """The MLflow tracking store cannot be reached or refuses a run."""


def _tracked(action: str):
    """Turn MLflow's errors in a ``StudyRuns`` method into one-line :class:`TrackingError`,
    so that callers handle the tracking store without importing MLflow."""

    def wrap(method):
        @functools.wraps(method)
        def call(self, *args, **kwargs):
            try:
                return method(self, *args, **kwargs)
            except MlflowException as error:
                raise TrackingError(f"MLflow {self.tracking_uri}: cannot {action} ({first_line(error.message)})") from None

        return call

    return wrap


class StudyRuns:
    """Parent and child runs of one study in one MLflow experiment.

    Args:
        tracking_uri: MLflow tracking URI (the training config's, resolved).
        experiment_name: the experiment of the training runs; the parent run joins it.
    """

    def __init__(self, tracking_uri: str, experiment_name: str = "pinowave") -> None:
        self.tracking_uri = tracking_uri
        self.experiment_name = experiment_name
        self.client = MlflowClient(tracking_uri=tracking_uri)

    def experiment_id(self) -> str:
        """Id of the experiment, created if missing (by whichever worker comes first)."""
        try:
            experiment = self.client.get_experiment_by_name(self.experiment_name)
            if experiment is not None:
                return experiment.experiment_id
            try:
                return create_experiment(self.client, self.experiment_name)
            except MlflowException:
                experiment = self.client.get_experiment_by_name(self.experiment_name)
                if experiment is None:
                    raise
                return experiment.experiment_id
        except MlflowException as error:
            raise TrackingError(
                f"MLflow {self.tracking_uri}: cannot use experiment {self.experiment_name!r} "
                f"({first_line(error.message)})"
            ) from None

    # -- the parent run -------------------------------------------------------------------------

    @_tracked("create the study's parent run")
    def create_parent(self, study_name: str, settings: dict, tags: dict[str, str]) -> str:
        """Create the parent run of a study; returns its id.

        Args:
            study_name: The study's name (the run's name).
            settings: The study file's settings, logged as params ``study.<key>``.
            tags: More tags (storage, sampler, direction), with secrets already redacted.
        """
        run = self.client.create_run(
            self.experiment_id(),
            run_name=study_name,
            tags={STUDY_TAG: study_name, ROLE_TAG: "study", **tags},
        )
        params = [Param(k, v[:6000]) for k, v in flatten_config({"study": settings}).items()]
        for start in range(0, len(params), _BATCH):  # MLflow takes 100 params per call
            self._log_batch(run.info.run_id, params=params[start : start + _BATCH])
        return run.info.run_id

    @_tracked("reopen the parent run")
    def mark_running(self, parent_run_id: str) -> None:
        """Reopen the parent run when a worker (re)starts on the study."""
        self.client.update_run(parent_run_id, status=RunStatus.to_string(RunStatus.RUNNING))

    @_tracked("close the parent run")
    def close_parent(self, parent_run_id: str, study: optuna.Study, complete: bool) -> None:
        """Close the parent run: ``FINISHED`` once every trial is done, else ``KILLED``.

        A complete study also gets its best trial's parameters as params and its model in the
        parent's artifacts.
        """
        best = _best_trial(study)
        if complete and best is not None:
            self._log_best_params(parent_run_id, best)
            self._copy_best_model(parent_run_id, best)
        status = RunStatus.FINISHED if complete else RunStatus.KILLED
        self.client.set_terminated(parent_run_id, RunStatus.to_string(status))

    @_tracked("register the best trial's model")
    def register_best_model(self, study: optuna.Study, name: str) -> str | None:
        """Register the LoggedModel of the study's best trial under ``name``; returns the new
        version, None if the best trial logged no model."""
        best = _best_trial(study)
        child = best.user_attrs.get(MLFLOW_RUN_ATTR) if best is not None else None
        if not child:
            log.warning("the study has no best trial with an MLflow run; nothing registered")
            return None
        models = self.client.search_logged_models(
            experiment_ids=[self.experiment_id()], filter_string=f"source_run_id = '{child}'"
        )
        if not models:
            log.warning("best trial %d logged no model; nothing registered", best.number)
            return None
        model = max(models, key=lambda found: found.creation_timestamp or 0)
        try:
            self.client.create_registered_model(name)
        except MlflowException:
            pass  # already registered: add a version
        version = self.client.create_model_version(
            name, source=f"models:/{model.model_id}", run_id=child, model_id=model.model_id,
            tags={"optuna.study_name": study.study_name, "optuna.trial_number": str(best.number)},
        )
        return str(version.version)

    @_tracked("attach files to the parent run")
    def log_artifacts(self, parent_run_id: str, paths: Iterable[Path], folder: str) -> None:
        """Attach files (the report) to the parent run under ``folder``."""
        for path in paths:
            self.client.log_artifact(parent_run_id, str(path), artifact_path=folder)

    # -- after each trial -----------------------------------------------------------------------

    @_tracked("record the trial")
    def record_trial(self, parent_run_id: str, study: optuna.Study, trial: FrozenTrial) -> None:
        """Bring the trial's child run and the parent's summary up to date."""
        child = trial.user_attrs.get(MLFLOW_RUN_ATTR) or self._find_child(
            study.study_name, trial.number
        )
        tags = {STATE_TAG: trial.state.name}
        if trial.state == TrialState.FAIL:
            kind, reason = failure_of(trial)
            tags["failure_reason"] = f"{kind}: {reason}"[:5000]
        if child is None:
            child = self._create_child(parent_run_id, study.study_name, trial)
        else:
            self._log_comparison_params(child, trial)
        child_metrics, parent_metrics = [], []
        best_val_ssp = trial.user_attrs.get("ssp_val")
        if isinstance(best_val_ssp, (int, float)) and best_val_ssp == best_val_ssp:
            # the chart columns: the validation SSP of the checkpoint the trial keeps
            child_metrics.append(Metric("best/val/ssp_eta", float(best_val_ssp), _now_ms(), 0))
        if trial.value is not None:
            child_metrics.append(Metric("objective", float(trial.value), _now_ms(), 0))
            # On the parent, one point per trial: the objective against the trial number.
            parent_metrics.append(Metric("objective", float(trial.value), _now_ms(), trial.number))
        self._log_batch(child, metrics=child_metrics, tags=[RunTag(k, v) for k, v in tags.items()])
        if trial.state in _RUN_STATUS:
            self.client.set_terminated(child, _RUN_STATUS[trial.state])
        self._log_batch(parent_run_id, metrics=parent_metrics)
        self._tag_best(parent_run_id, study)

    def _log_comparison_params(self, child: str, trial: FrozenTrial) -> None:
        """Give a trial's training run the short params MLflow's parallel-coordinates and
        scatter charts compare (``layers``, ``modes``, ``width``, ``n_weights``); the run
        itself has them only under their config keys (``model.layers``)."""
        params = {str(k): str(v) for k, v in trial.params.items()}
        n_weights = trial.user_attrs.get(N_WEIGHTS)
        if n_weights is not None:
            params["n_weights"] = str(int(n_weights))
        existing = self.client.get_run(child).data.params
        new = [Param(k, v) for k, v in params.items() if k not in existing]
        if new:
            self._log_batch(child, params=new)

    def _find_child(self, study_name: str, number: int) -> str | None:
        query = f"tags.`{STUDY_TAG}` = '{study_name}' and tags.`{TRIAL_TAG}` = '{number}'"
        found = self.client.search_runs([self.experiment_id()], filter_string=query, max_results=1)
        return found[0].info.run_id if found else None

    def _create_child(self, parent_run_id: str, study_name: str, trial: FrozenTrial) -> str:
        run = self.client.create_run(
            self.experiment_id(),
            run_name=trial_run_name(study_name, trial.number),
            tags={"mlflow.parentRunId": parent_run_id, **trial_tags(study_name, trial.number)},
        )
        params = trial_parameters(trial)
        if trial.user_attrs.get(N_WEIGHTS) is not None:
            params["n_weights"] = int(trial.user_attrs[N_WEIGHTS])
        self._log_batch(run.info.run_id, params=[Param(k, str(v)) for k, v in params.items()])
        return run.info.run_id

    def _tag_best(self, parent_run_id: str, study: optuna.Study) -> None:
        best = _best_trial(study)
        if best is None:
            return
        tags = {"best.trial": str(best.number), "best.value": repr(best.value)}
        tags.update({f"best.{k}": str(v) for k, v in best.params.items()})
        child = best.user_attrs.get(MLFLOW_RUN_ATTR)
        if child:
            tags["best.run_id"] = child
            tags["best.model_uri"] = f"runs:/{child}/{MODEL_ARTIFACT_PATH}"
        self._log_batch(parent_run_id, tags=[RunTag(k, v) for k, v in tags.items()])

    def _log_best_params(self, parent_run_id: str, best: FrozenTrial) -> None:
        params = [Param(f"best.{k}", str(v)) for k, v in best.params.items()]
        params.append(Param("best.trial", str(best.number)))
        try:
            self._log_batch(parent_run_id, params=params)
        except MlflowException:
            # Params cannot change; a study extended after completion keeps the first best's
            # params and shows the current best in the best.* tags.
            log.warning(
                "parent run %s already has other best.* params; see its tags", parent_run_id
            )
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "best_trial.json"
            summary = {
                "number": best.number,
                "value": best.value,
                "params": best.params,
                "user_attrs": best.user_attrs,
            }
            path.write_text(json.dumps(summary, indent=2, default=str))
            self.client.log_artifact(parent_run_id, str(path))

    def _copy_best_model(self, parent_run_id: str, best: FrozenTrial) -> None:
        child = best.user_attrs.get(MLFLOW_RUN_ATTR)
        if not child:
            return
        with tempfile.TemporaryDirectory() as folder:
            try:
                local = self.client.download_artifacts(child, MODEL_ARTIFACT_PATH, folder)
            except (MlflowException, OSError):
                log.warning("best trial %d has no logged model to copy", best.number)
                return
            self.client.log_artifacts(parent_run_id, local, artifact_path=BEST_MODEL_ARTIFACT)

    def _log_batch(
        self,
        run_id: str,
        *,
        metrics: Sequence[Metric] = (),
        params: Sequence[Param] = (),
        tags: Sequence[RunTag] = (),
    ) -> None:
        if metrics or params or tags:
            self.client.log_batch(
                run_id, metrics=list(metrics), params=list(params), tags=list(tags)
            )


def absolute_tracking_uri(tracking_uri: str) -> str:
    """``sqlite:///mlflow.db`` made absolute, so that the study can find its runs from anywhere."""
    prefix = "sqlite:///"
    if tracking_uri.startswith(prefix) and not tracking_uri.startswith(prefix + "/"):
        database = tracking_uri[len(prefix) :]
        if database and database != ":memory:":
            return prefix + str(Path(database).resolve())
    return tracking_uri


def trial_tags(study_name: str, number: int) -> dict[str, str]:
    """Tags that identify a trial's child run."""
    return {STUDY_TAG: study_name, TRIAL_TAG: str(number)}


def trial_run_name(study_name: str, number: int) -> str:
    return f"{study_name}-trial-{number:03d}"


def _best_trial(study: optuna.Study) -> FrozenTrial | None:
    try:
        return study.best_trial
    except ValueError:
        return None


def _now_ms() -> int:
    return int(time.time() * 1000)


