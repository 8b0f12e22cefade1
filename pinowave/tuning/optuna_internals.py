"""The two places where pinowave needs what Optuna keeps private.

Optuna gives a trial's storage id no public accessor (``Trial`` and ``FrozenTrial`` hold it
as ``_trial_id``), yet the storage API that claims, heartbeats and requeues trials takes that
id; and it offers no public test of whether a value lies in a distribution (the samplers use
``BaseDistribution._contains``), which the study file needs to check its ``enqueue`` points
before any trial runs. Every use goes through this module, and
tests/test_tuning_storage.py checks both against Optuna's public behaviour, so an Optuna
release that changes them fails a test rather than a study.
"""

from __future__ import annotations

from typing import Any

import optuna
from optuna.trial import FrozenTrial


def trial_id(trial: optuna.Trial | FrozenTrial) -> int:
    """The id under which the storage knows ``trial`` (not its number within the study)."""
    return trial._trial_id


def distribution_contains(distribution: optuna.distributions.BaseDistribution, value: Any) -> bool:
    """Whether a sampler could return ``value`` from ``distribution`` (range, step, choices)."""
    try:
        return distribution._contains(distribution.to_internal_repr(value))
    except (ValueError, TypeError):
        return False
