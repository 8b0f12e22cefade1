"""The places where pinowave needs what Optuna keeps private, each checked by a test.

Optuna gives no public accessor for:

* a trial's storage id (``Trial`` and ``FrozenTrial`` hold it as ``_trial_id``), which the
  storage API that claims, heartbeats and requeues trials takes;
* whether a value lies in a distribution (the samplers use ``BaseDistribution._contains``),
  which the study file needs to check its ``enqueue`` points before any trial runs;
* the parameters that ``Study.enqueue_trial`` fixed for a trial that has not suggested them
  yet (kept in the system attr ``fixed_params``), which a trial cut off early still has;
* the database URL behind the cache that wraps an ``RDBStorage`` (``_CachedStorage._backend``),
  which the claim lock of an SQLite storage needs;
* the heartbeat interface (``optuna.storages._heartbeat``): Optuna gives it only to
  ``RDBStorage`` and runs it only inside ``Study.optimize``, while pinowave's workers drive
  trials from the queue themselves and keep studies in journal files too.

Every use goes through this module, and tests/test_tuning_storage.py checks each against
Optuna's public behaviour, so an Optuna release that changes them fails a test rather than a
study. It imports nothing of pinowave, so the study side of ``tracking/`` may use it too.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from typing import Any

import optuna
from optuna.storages._heartbeat import BaseHeartbeat, get_heartbeat_thread
from optuna.trial import FrozenTrial

__all__ = ["BaseHeartbeat", "database_url", "distribution_contains", "heartbeat", "trial_id", "trial_parameters"]


def trial_id(trial: optuna.Trial | FrozenTrial) -> int:
    """The id under which the storage knows ``trial`` (not its number within the study)."""
    return trial._trial_id


def distribution_contains(distribution: optuna.distributions.BaseDistribution, value: Any) -> bool:
    """Whether a sampler could return ``value`` from ``distribution`` (range, step, choices)."""
    try:
        return distribution._contains(distribution.to_internal_repr(value))
    except (ValueError, TypeError):
        return False


def trial_parameters(trial: FrozenTrial) -> dict[str, Any]:
    """The trial's parameters: those it suggested, and those ``enqueue_trial`` fixed for it."""
    return {**trial.system_attrs.get("fixed_params", {}), **trial.params}


def database_url(storage: optuna.storages.BaseStorage) -> str | None:
    """The database URL of an RDB storage, cached as Optuna caches it or not; else ``None``."""
    return getattr(getattr(storage, "_backend", storage), "url", None)


def heartbeat(storage: optuna.storages.BaseStorage, trial: optuna.Trial) -> AbstractContextManager[None]:
    """Optuna's heartbeat thread for ``trial`` while inside (does nothing where the storage has
    no heartbeat); what ``Study.optimize`` wraps around each objective call."""
    return get_heartbeat_thread(trial_id(trial), storage)
