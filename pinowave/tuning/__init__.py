"""Optuna hyperparameter studies of pinowave training runs, tracked in MLflow.

See ``docs/tuning.md``. The command line is :mod:`pinowave.tuning.cli` (``pinowave sweep``,
``pinowave sweep-report``); the layers below it, from the study file to the table:

- :mod:`~pinowave.tuning.spec`: study files parsed into a checked :class:`StudySpec`;
- :mod:`~pinowave.tuning.storage`: journal file or database storages, with Optuna's heartbeat;
- :mod:`~pinowave.tuning.study`: creating/joining a study, its trial queue, budget and reruns;
- :mod:`~pinowave.tuning.worker`: the trial loop of one worker process;
- :mod:`~pinowave.tuning.training`: checks against the training config, the objective;
- :mod:`~pinowave.tuning.report`: the study as paper Table A1, with the paper's numbers.

The MLflow side (the parent run and the child runs of the trials) is
:mod:`pinowave.tracking.studies`.
"""

from pinowave.tuning.errors import StorageError, StudyFileError, TuningError
from pinowave.tuning.spec import StudySpec, load_study_spec

__all__ = ["StorageError", "StudyFileError", "StudySpec", "TuningError", "load_study_spec"]
