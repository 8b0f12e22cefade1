"""The training side of a study: checks against the training config, failure classification."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import optuna
import pytest
import torch
import yaml
from _training_fixtures import tiny_config, write_config

import pinowave.workflows.runner as runner
from pinowave.data.layout import StoreError
from pinowave.models import PINOError
from pinowave.tuning.errors import StudyFileError
from pinowave.tuning.objective import StudyCannotRun, TrialContext, TrialFailure
from pinowave.tuning.spec import load_study_spec
from pinowave.tuning.training import DivergenceGuard, check_training_config, train_trial
from pinowave.workflows.fit import FitResult


def study(tmp_path: Path, tracking_uri: str | None = None, **changes) -> Path:
    config = tiny_config(tmp_path / "tiny.h5", tmp_path, tracking_uri=tracking_uri)
    write_config(tmp_path / "train.yaml", config)
    content = {
        "base_config": "train.yaml",
        "search_space": {"model.layers": [1, 2]},
        "sampler": {"name": "grid"},
        **changes,
    }
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(content))
    return path


def test_settings_come_from_the_resolved_training_config(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    settings = check_training_config(load_study_spec(study(tmp_path, "sqlite:///runs.db")))
    assert settings.tracking_uri == "sqlite:///runs.db"
    assert settings.experiment_name == "tests"
    # keys that the YAML does not set come from the parser's defaults
    assert settings.config["model"]["lr"] == pytest.approx(1e-3)
    assert settings.config["early_stopping"]["patience"] == 50
    off = check_training_config(load_study_spec(study(tmp_path)))
    assert off.tracking_uri is None  # mlflow.enabled: false


def test_fixed_overrides_are_checked_too(tmp_path):
    path = study(tmp_path, overrides=["--trainer.max_epochs=many"])
    with pytest.raises(StudyFileError) as error:
        check_training_config(load_study_spec(path))
    assert "with the fixed overrides is rejected by the training config parser" in str(error.value)
    assert "\n" not in str(error.value)


def test_a_key_set_by_the_data_cannot_be_searched(tmp_path):
    path = study(tmp_path, search_space={"model.nx": [32, 64]})
    with pytest.raises(StudyFileError) as error:
        check_training_config(load_study_spec(path))
    message = str(error.value)
    assert "search_space names 'model.nx', which is not a key of the training config" in message
    assert "did you mean" not in message


@pytest.mark.parametrize("name", ["train/loss", "val/loss"])
def test_divergence_guard_stops_on_non_finite_losses(name):
    trainer = SimpleNamespace(
        callback_metrics={name: torch.tensor(math.nan)}, current_epoch=3, sanity_checking=False
    )
    guard = DivergenceGuard()
    hook = guard.on_train_epoch_end if name == "train/loss" else guard.on_validation_end
    with pytest.raises(TrialFailure) as failure:
        hook(trainer, None)
    assert failure.value.kind == "diverged" and failure.value.reason == f"{name} is nan at epoch 3"
    trainer.callback_metrics[name] = torch.tensor(0.5)
    hook(trainer, None)  # finite: nothing happens


def fit_result(**metrics) -> FitResult:
    return FitResult(
        best_val_loss=metrics.get("best/val/loss", math.nan),
        best_epoch=4,
        epochs_run=9,
        metrics=metrics,
        n_weights=1234,
        best_checkpoint="/ckpt/best-004.ckpt",
        mlflow_run_id="run-1",
    )


@pytest.fixture
def trial_context(tmp_path):
    spec = load_study_spec(study(tmp_path))
    trial = optuna.create_study().ask()
    return trial, TrialContext(spec=spec, params={"model.layers": 2}, parent_run_id="parent")


def test_a_trial_returns_the_best_epoch_results(trial_context, monkeypatch):
    trial, context = trial_context
    calls = []
    metrics = {
        "best/val/loss": 0.25,
        "best/train/loss": 0.2,
        "best/val/ssp_eta": 0.11,
        "best/train/ssp_eta": 0.1,
        "best/val/ssp_eta_var": 1e-4,
    }

    def fake_fit(config, overrides, **kwargs):
        calls.append((config, overrides, kwargs))
        return fit_result(**metrics)

    monkeypatch.setattr(runner, "fit_from_config", fake_fit)
    result = train_trial(trial, context)
    assert result.value == 0.25
    assert result.attrs["epochs"] == 5 and result.attrs["epochs_run"] == 9  # best epoch 4, 0-based
    assert result.attrs["ssp_val_variance"] == 1e-4 and result.attrs["n_weights"] == 1234
    ((config, overrides, kwargs),) = calls
    assert config == context.spec.base_config and overrides == ["--model.layers=2"]
    assert kwargs["mlflow_parent_run_id"] == "parent"
    assert kwargs["mlflow_tags"] == {"optuna.study_name": "study", "optuna.trial_number": "0"}
    assert [type(c).__name__ for c in kwargs["extra_callbacks"]] == [
        "PyTorchLightningPruningCallback",
        "DivergenceGuard",
    ]


@pytest.mark.parametrize(
    ("error", "kind"),
    [
        (PINOError("PINO modes=256 does not fit x"), "config"),
        (
            torch.cuda.OutOfMemoryError("CUDA out of memory. Tried to allocate 20.00 GiB"),
            "out_of_memory",
        ),
        (
            RuntimeError("DefaultCPUAllocator: can't allocate memory: you tried to allocate 8 GB"),
            "out_of_memory",
        ),
        (MemoryError(), "out_of_memory"),
    ],
)
def test_known_failures_become_trial_failures(trial_context, monkeypatch, error, kind):
    def failing_fit(*args, **kwargs):
        raise error

    monkeypatch.setattr(runner, "fit_from_config", failing_fit)
    with pytest.raises(TrialFailure) as failure:
        train_trial(*trial_context)
    assert failure.value.kind == kind and failure.value.reason


@pytest.mark.parametrize(
    ("error", "raised", "message"),
    [
        # missing data: no trial can run, so the study stops
        (StoreError("data/quickstart.h5: file not found"), StudyCannotRun, "file not found"),
        # anything unknown is a bug: it keeps its type and traceback
        (RuntimeError("index out of range"), RuntimeError, "index out of range"),
    ],
)
def test_errors_that_are_no_trial_failure(trial_context, monkeypatch, error, raised, message):
    def failing_fit(*args, **kwargs):
        raise error

    monkeypatch.setattr(runner, "fit_from_config", failing_fit)
    with pytest.raises(raised, match=message):
        train_trial(*trial_context)


def test_nan_objective_is_a_divergence(trial_context, monkeypatch):
    monkeypatch.setattr(
        runner, "fit_from_config", lambda *a, **k: fit_result(**{"best/val/loss": math.inf})
    )
    with pytest.raises(TrialFailure, match="best/val/loss of the best epoch is inf"):
        train_trial(*trial_context)
