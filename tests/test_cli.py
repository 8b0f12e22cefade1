"""``pinowave fit|test ...`` (LightningCLI) and ``fit_from_config``: runs, resume, errors."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from _training_fixtures import SPLITS, tiny_config, write_config, write_store
from lightning.pytorch import Callback

from pinowave.cli import main as pinowave_main
from pinowave.training.errors import TrainingConfigError
from pinowave.workflows.runner import FitResult, fit_from_config

N_TRAIN_BATCHES = 2  # 6 training samples in batches of 3


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_store(tmp_path_factory.mktemp("data") / "tiny.h5")


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    code = pinowave_main(args)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_fast_dev_run_fits_one_batch(store, tmp_path, capsys):
    config = write_config(tmp_path / "c.yaml", tiny_config(store, tmp_path))
    code, _, err = run_cli(["fit", "--config", str(config), "--trainer.fast_dev_run", "true"], capsys)
    assert code == 0, err


def test_print_config_shows_linked_sizes_and_the_defaults(store, tmp_path, capsys):
    config = write_config(tmp_path / "c.yaml", tiny_config(store, tmp_path))
    code, out, _ = run_cli(["fit", "--config", str(config), "--print_config"], capsys)
    assert code == 0
    printed = yaml.safe_load(out)
    assert printed["model"]["layers"] == 1 and printed["data"]["case"] == "buoy"
    assert printed["early_stopping"]["patience"] == 50 and printed["early_stopping"]["monitor"] == "val/loss"
    assert printed["checkpoint"]["monitor"] == "val/loss" and printed["checkpoint"]["save_last"] is True
    assert printed["mlflow"]["experiment_name"] == "tests"


def test_fit_from_config_matches_the_cli_and_reports_the_best_epoch(store, tmp_path):
    calls = []

    class Spy(Callback):
        def on_validation_end(self, trainer, pl_module):
            if not trainer.sanity_checking:
                calls.append(float(trainer.callback_metrics["val/loss"]))

    config = tiny_config(store, tmp_path, trainer={"max_epochs": 3})
    result = fit_from_config(config, ["--model.width=3"], extra_callbacks=[Spy()])
    assert isinstance(result, FitResult)
    assert result.epochs_run == 3 and len(calls) == 3
    assert result.best_val_loss == pytest.approx(min(calls))
    assert result.best_epoch == calls.index(min(calls))
    assert result.metrics["best/val/loss"] == pytest.approx(min(calls))
    assert result.metrics["val/loss"] == pytest.approx(calls[-1])
    for key in ("train/loss", "val/ssp_eta", "val/ssp_eta_var", "train/ssp_eta", "best/val/ssp_eta"):
        assert key in result.metrics
    checkpoint = torch.load(result.best_checkpoint, weights_only=True)
    assert checkpoint["epoch"] == result.best_epoch
    assert checkpoint["hyper_parameters"]["width"] == 3
    assert result.n_weights > 0 and result.mlflow_run_id is None


def test_fit_from_config_turns_config_errors_into_project_errors(store, tmp_path):
    config = tiny_config(store, tmp_path)
    with pytest.raises(TrainingConfigError, match="model.nope"):
        fit_from_config(config, ["--model.nope=1"])
    with pytest.raises(TrainingConfigError, match="does not exist"):
        fit_from_config(tmp_path / "absent.yaml")


def test_resume_continues_at_the_next_epoch(store, tmp_path, capsys):
    config = write_config(tmp_path / "c.yaml", tiny_config(store, tmp_path, trainer={"max_epochs": 2}))
    first = fit_from_config(config)
    last = Path(first.best_checkpoint).parent / "last.ckpt"
    assert torch.load(last, weights_only=True)["epoch"] == 1
    code, _, err = run_cli(["fit", "--config", str(config), "--trainer.max_epochs", "3", "--ckpt_path", str(last)], capsys)
    assert code == 0, err
    resumed = torch.load(last, weights_only=True)
    # One more epoch (index 2), on top of the two before: 3 epochs of optimiser steps in all.
    assert resumed["epoch"] == 2
    assert resumed["global_step"] == 3 * N_TRAIN_BATCHES
    history = next(v for k, v in resumed["callbacks"].items() if k.startswith("FitHistory"))
    assert [row["epoch"] for row in history["rows"]] == [0.0, 1.0, 2.0]


def test_training_and_testing_without_ground_truth(tmp_path, caplog):
    real = write_store(tmp_path / "real.h5", ground_truth=False)
    config = tiny_config(real, tmp_path, trainer={"max_epochs": 1})
    with caplog.at_level(logging.INFO):
        result = fit_from_config(config, run_test=True)
    assert result.epochs_run == 1
    assert "val/loss" in result.metrics and "val/ssp_eta" not in result.metrics
    assert "test/loss" in result.test_metrics and "test/ssp_eta" not in result.test_metrics
    # One clear line for the whole command (fit and test share the data module).
    assert sum("has no ground truth (eta, phis): SSP metrics are skipped" in r.getMessage() for r in caplog.records) == 1


@pytest.mark.parametrize(
    ("problem", "expected"),
    [
        ("unknown key", "model.nope"),
        ("missing file", "absent.h5: no such file"),
        ("wrong case", "field 'radar_intensity' is missing, needed for case 'radar'"),
        ("nan", "contains NaN or inf"),
        ("bad value", "data.batch_size"),
    ],
)
def test_bad_input_fails_with_one_line_and_exit_code_2(store, tmp_path, capsys, problem, expected):
    data = store
    overrides: list[str] = []
    config = tiny_config(data, tmp_path)
    if problem == "unknown key":
        config["model"]["nope"] = 1
    elif problem == "missing file":
        config["data"]["path"] = str(tmp_path / "absent.h5")
    elif problem == "wrong case":
        config["data"]["path"] = str(write_store(tmp_path / "buoys_only.h5", radar=False))
        config["data"]["case"] = "radar"
    elif problem == "nan":
        config["data"]["path"] = str(write_store(tmp_path / "nan.h5", nan_in_measurements=True))
    elif problem == "bad value":
        overrides = ["--data.batch_size", "zero"]
    path = write_config(tmp_path / "c.yaml", config)
    code, _, err = run_cli(["fit", "--config", str(path), *overrides], capsys)
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("pinowave: error: "), err
    assert expected in lines[0]
    assert "Traceback" not in err
    assert not (tmp_path / "checkpoints").exists()


@pytest.mark.slow  # a fresh interpreter importing torch, Lightning and MLflow: 20-30 s here
def test_the_executable_prints_one_line_for_a_bad_config(store, tmp_path):
    config = tiny_config(store, tmp_path)
    config["trainer"]["max_epochz"] = 3
    path = write_config(tmp_path / "c.yaml", config)
    done = subprocess.run(
        [sys.executable, "-m", "pinowave.cli", "fit", "--config", str(path)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert lines[-1].startswith("pinowave: error: ") and "max_epochz" in lines[-1]
    assert "Traceback" not in done.stderr


@pytest.mark.slow
def test_two_process_ddp_spawn_run_logs_one_mlflow_run(store, tmp_path):
    from mlflow import MlflowClient

    uri = f"sqlite:///{tmp_path / 'ddp.db'}"
    config = tiny_config(store, tmp_path, tracking_uri=uri, trainer={"max_epochs": 2})
    config["trainer"].update({"strategy": "ddp_spawn", "devices": 2, "accelerator": "cpu"})
    result = fit_from_config(config, run_test=True)
    client = MlflowClient(uri)
    runs = client.search_runs([client.get_experiment_by_name("tests").experiment_id])
    assert len(runs) == 1 and runs[0].info.run_id == result.mlflow_run_id
    run = runs[0]
    assert run.info.status == "FINISHED"
    assert [m.step for m in client.get_metric_history(run.info.run_id, "val/loss")] == [0, 1]
    assert "test/ssp_eta" in run.data.metrics
    assert result.epochs_run == 2 and result.best_epoch in (0, 1)
    test_samples = sum(1 for s in SPLITS if s == 2)
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id, "test")}
    assert "test/per_sample.csv" in artifacts
    table = Path(client.download_artifacts(run.info.run_id, "test/per_sample.csv", str(tmp_path))).read_text()
    assert len(table.splitlines()) == 1 + test_samples


@pytest.mark.parametrize("config", sorted(p.name for p in (Path(__file__).parents[1] / "conf").glob("*.yaml")))
def test_shipped_training_configs_parse(config, monkeypatch):
    """Every shipped training config parses completely; the CPU radar presets standardise their input."""
    import contextlib
    import io

    import yaml

    from pinowave.cli import main as pinowave_main

    monkeypatch.chdir(Path(__file__).parents[1])
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = pinowave_main(["fit", "--config", f"conf/{config}", "--print_config"])
    assert code == 0, err.getvalue()[-800:]
    parsed = yaml.safe_load(out.getvalue())
    expected = "standardize" if parsed["data"]["case"] == "radar" and config != "radar_paper.yaml" else None
    if expected:
        assert parsed["model"]["input_normalization"] == expected


def test_bad_checkpoints_are_one_line_errors_before_any_run(store, tmp_path, capsys):
    """Missing, foreign, truncated files and pickle payloads: one line, exit 2, no MLflow run."""
    import os

    import mlflow

    config_dict = tiny_config(store, tmp_path, tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}", trainer={"max_epochs": 1})
    config = write_config(tmp_path / "c.yaml", config_dict)
    first = fit_from_config(config)
    good = Path(first.best_checkpoint)
    capsys.readouterr()

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'executed'}",))

    files = {
        "missing": (tmp_path / "missing.ckpt", "no such checkpoint file"),
        "garbage": (tmp_path / "garbage.ckpt", "not a torch.save zip archive"),
        "truncated": (tmp_path / "truncated.ckpt", "not a torch.save zip archive"),
        "pickle payload": (tmp_path / "payload.ckpt", "not a readable checkpoint"),
        "foreign": (tmp_path / "foreign.ckpt", "not a pinowave checkpoint"),
    }
    files["garbage"][0].write_text("not a checkpoint")
    files["truncated"][0].write_bytes(good.read_bytes()[:2000])
    torch.save({"state_dict": Payload()}, files["pickle payload"][0])
    torch.save({"state_dict": {}}, files["foreign"][0])
    tracking_uri = config_dict["mlflow"]["tracking_uri"]
    runs_before = len(mlflow.MlflowClient(tracking_uri).search_runs(
        [e.experiment_id for e in mlflow.MlflowClient(tracking_uri).search_experiments()]))
    capsys.readouterr()
    for name, (path, expected) in files.items():
        for subcommand in ("test", "fit"):
            code, _, err = run_cli([subcommand, "--config", str(config), "--ckpt_path", str(path)], capsys)
            assert code == 2, (name, err)
            lines = err.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("pinowave: error: ") and expected in lines[0], (name, err)
    assert not (tmp_path / "executed").exists()
    client = mlflow.MlflowClient(tracking_uri)
    assert len(client.search_runs([e.experiment_id for e in client.search_experiments()])) == runs_before


def test_a_setting_that_contradicts_the_checkpoint_is_named(store, tmp_path, capsys):
    config = write_config(tmp_path / "c.yaml", tiny_config(store, tmp_path, trainer={"max_epochs": 1}))
    checkpoint = fit_from_config(config).best_checkpoint
    capsys.readouterr()
    stored_width = torch.load(checkpoint, weights_only=True)["hyper_parameters"]["width"]
    code, _, err = run_cli(
        ["test", "--config", str(config), "--ckpt_path", str(checkpoint), "--model.width", str(stored_width + 3)], capsys
    )
    assert code == 0, err
    assert (
        f"pinowave: warning: model.width = {stored_width + 3} differs from the checkpoint's {stored_width}" in err
    )


def test_resumed_fit_equals_the_uninterrupted_one(store, tmp_path, capsys):
    """Issue 12: every random state is restored, so from the resume epoch on the losses are
    those of the run that was never interrupted (to float rounding on CPU)."""

    def history(result):
        last = torch.load(Path(result.best_checkpoint).parent / "last.ckpt", weights_only=True)
        rows = next(v for k, v in last["callbacks"].items() if k.startswith("FitHistory"))["rows"]
        return [loss for row in rows for loss in (row["train/loss"], row["val/loss"])]

    whole = history(fit_from_config(tiny_config(store, tmp_path / "whole", trainer={"max_epochs": 4})))
    config = write_config(tmp_path / "c.yaml", tiny_config(store, tmp_path / "split", trainer={"max_epochs": 2}))
    first = fit_from_config(config)
    last = Path(first.best_checkpoint).parent / "last.ckpt"
    code, _, err = run_cli(["fit", "--config", str(config), "--trainer.max_epochs", "4", "--ckpt_path", str(last)], capsys)
    assert code == 0, err
    resumed = torch.load(last, weights_only=True)  # loads with weights only: no pickled numpy state
    rows = next(v for k, v in resumed["callbacks"].items() if k.startswith("FitHistory"))["rows"]
    split = [loss for row in rows for loss in (row["train/loss"], row["val/loss"])]
    # last.ckpt is written at the end of the last validation, before that epoch's history row
    assert len(split) == len(whole) == 6
    assert split == pytest.approx(whole, rel=1e-6)
    # without the saved random states (a checkpoint of the old behaviour) the resume differs
    first_again = fit_from_config(tiny_config(store, tmp_path / "old", trainer={"max_epochs": 2}))
    old = torch.load(Path(first_again.best_checkpoint).parent / "last.ckpt", weights_only=True)
    del old["callbacks"]["RandomStates"]
    torch.save(old, tmp_path / "old.ckpt")
    old_config = write_config(tmp_path / "old.yaml", tiny_config(store, tmp_path / "old", trainer={"max_epochs": 4}))
    code, _, err = run_cli(["fit", "--config", str(old_config), "--ckpt_path", str(tmp_path / "old.ckpt")], capsys)
    assert code == 0, err
    rows = next(v for k, v in torch.load(Path(first_again.best_checkpoint).parent / "last.ckpt", weights_only=True)["callbacks"].items() if k.startswith("FitHistory"))["rows"]
    assert [loss for row in rows for loss in (row["train/loss"], row["val/loss"])][4:] != pytest.approx(whole[4:], rel=1e-6)


def test_fit_without_checkpointing_trains_and_tests_its_last_weights(store, tmp_path, capsys):
    config = write_config(tmp_path / "c.yaml", tiny_config(store, tmp_path, trainer={"max_epochs": 1}, test_after_fit=True))
    code, out, err = run_cli(["fit", "--config", str(config), "--trainer.enable_checkpointing", "false"], capsys)
    assert code == 0, err
    assert "Traceback" not in err and "test SSP(eta), mean" in out
    assert not list(tmp_path.rglob("*.ckpt"))
