"""The contract between the worker loop and an objective: what a trial returns or raises.

An objective is ``objective(trial, context) -> TrialResult``. The objective of every
``pinowave sweep``, :func:`pinowave.tuning.training.train_trial`, calls
:func:`pinowave.workflows.runner.fit_from_config` with the study's fixed overrides plus the
trial's parameters, a pruning callback and a divergence guard, and turns what can go wrong into
a :class:`TrialFailure` with a kind and a one-line reason:

* ``config``: the configuration cannot be built (e.g. more Fourier modes than the grid has);
* ``out_of_memory``: the model or a batch does not fit (the paper's "-" rows);
* ``diverged``: a loss became NaN or infinite.

The worker records a failure in the trial's user attrs and goes on with the next trial. A
problem that no trial can overcome (the data cannot be read) is a :class:`StudyCannotRun`
instead: the worker queues the trial again and stops.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import optuna

from pinowave.tuning.errors import TuningError
from pinowave.tuning.spec import ParamValue, StudySpec


class TrialFailure(Exception):
    """A trial ended without a result for a known reason; the study goes on.

    Args:
        kind: ``config``, ``out_of_memory`` or ``diverged``.
        reason: one line for the report and the trial's user attrs.
        attrs: what is known about the trial anyway (e.g. its weight count).
    """

    def __init__(self, kind: str, reason: str, attrs: Mapping[str, Any] | None = None):
        super().__init__(reason)
        self.kind = kind
        self.reason = reason
        self.attrs = dict(attrs or {})


class StudyCannotRun(TuningError):
    """No trial can run (e.g. the data file is missing): the trial is queued again and the
    worker stops, so that fixing the cause and rerunning the same command resumes the study."""


@dataclass(frozen=True)
class TrialContext:
    """What an objective needs besides the Optuna trial."""

    spec: StudySpec
    params: Mapping[str, ParamValue]
    parent_run_id: str | None = None


@dataclass(frozen=True)
class TrialResult:
    """The outcome of a trial that trained to the end.

    Attributes:
        value: the objective (``objective.metric`` of the study file).
        attrs: JSON-friendly results stored in the trial's user attrs (report columns).
        checkpoint: local path of the best weights, if any.
        mlflow_run_id: the MLflow run of this trial (a child of the study's parent run).
    """

    value: float
    attrs: Mapping[str, Any] = field(default_factory=dict)
    checkpoint: str | None = None
    mlflow_run_id: str | None = None


Objective = Callable[[optuna.Trial, TrialContext], TrialResult]


def check_finite(value: float, what: str) -> float:
    """``value``, or a ``diverged`` :class:`TrialFailure` when it is NaN or infinite."""
    if not math.isfinite(value):
        raise TrialFailure("diverged", f"{what} is {value}")
    return value
