"""PINOModule: steps, optimiser, test table, predictions, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lightning.pytorch import Trainer
from lightning.pytorch.callbacks import Callback

from _training_fixtures import DEPTH, DT, DX, NT, NX, SPLITS, write_store
from pinowave.data.datamodule import WaveDataModule
from pinowave.metrics import ssp
from pinowave.models import count_weights
from pinowave.physics.regions import central_slices
from pinowave.physics.residuals import linear_potential
from pinowave.training.errors import CheckpointError, TrainingConfigError
from pinowave.training.loss import LOSS_TERMS
from pinowave.training.module import DATA_LAYOUT_KEY, TEST_TABLE_COLUMNS, PINOModule, load_checkpoint

TINY = {"layers": 1, "modes": 4, "width": 4, "padding": 4}


def tiny_module(data: WaveDataModule, **overrides) -> PINOModule:
    sizes = {name: getattr(data, name) for name in ("case", "n_sensors", "nx", "nt", "dx", "dt", "depth")}
    return PINOModule(**sizes, **{**TINY, **overrides})


def quiet_trainer(tmp_path, **kwargs) -> Trainer:
    options = {
        "accelerator": "cpu",
        "devices": 1,
        "logger": False,
        "enable_progress_bar": False,
        "enable_model_summary": False,
        "enable_checkpointing": False,
        "default_root_dir": str(tmp_path),
    }
    return Trainer(**{**options, **kwargs})


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return WaveDataModule(str(write_store(tmp_path_factory.mktemp("data") / "tiny.h5")), batch_size=3)


@pytest.mark.filterwarnings("ignore:You are trying to `self.log\\(\\)`")
@pytest.mark.parametrize("case", ["buoy", "radar"])
def test_training_step_gives_a_finite_loss_and_gradients_everywhere(data, case):
    data = WaveDataModule(str(data.path), case=case, batch_size=3)
    data.setup("fit")
    module = tiny_module(data)
    batch = next(iter(data.train_dataloader()))
    assert module(batch["input"]).shape == (3, NX, NT)
    loss = module._step(batch, "train")
    assert torch.isfinite(loss)
    loss.backward()
    for name, parameter in module.reconstructor.named_parameters():
        assert parameter.grad is not None and torch.isfinite(parameter.grad).all(), name
    assert module.n_weights == count_weights(module.reconstructor.network)


def test_optimizer_is_adamw_halving_every_25_epochs(data):
    module = tiny_module(data)
    configured = module.configure_optimizers()
    optimizer, scheduler = configured["optimizer"], configured["lr_scheduler"]["scheduler"]
    assert isinstance(optimizer, torch.optim.AdamW)
    assert optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    assert configured["lr_scheduler"]["interval"] == "epoch"
    learning_rates = []
    for _ in range(60):
        learning_rates.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert learning_rates[24] == pytest.approx(1e-3) and learning_rates[25] == pytest.approx(5e-4)
    assert learning_rates[50] == pytest.approx(2.5e-4)


class _LearningRates(Callback):
    def __init__(self) -> None:
        self.values: list[float] = []

    def on_train_batch_start(self, trainer, pl_module, *args) -> None:
        self.values.append(trainer.optimizers[0].param_groups[0]["lr"])


def test_budget_schedule_decays_linearly_to_zero_over_the_step_budget(data, tmp_path):
    recorder = _LearningRates()
    trainer = quiet_trainer(tmp_path, max_steps=12, limit_val_batches=0, callbacks=[recorder])
    trainer.fit(tiny_module(data, lr_schedule="budget", lr=1e-2), datamodule=data)
    expected = [1e-2 * (1 - step / 12) for step in range(12)]
    assert recorder.values == pytest.approx(expected, rel=1e-6)


def test_budget_schedule_follows_the_time_budget_when_that_ends_first(data, tmp_path, monkeypatch):
    # A fake clock: every read advances 1 s, so the 60 s budget ends long before 10,000 steps.
    clock = iter(range(10**6))
    monkeypatch.setattr("lightning.pytorch.callbacks.timer.time.monotonic", lambda: float(next(clock)))
    recorder = _LearningRates()
    trainer = quiet_trainer(tmp_path, max_steps=10_000, max_time={"seconds": 60}, limit_val_batches=0, callbacks=[recorder])
    trainer.fit(tiny_module(data, lr_schedule="budget", lr=1e-2), datamodule=data)
    values = recorder.values
    assert 3 <= len(values) < 100
    assert values[0] == pytest.approx(1e-2, rel=0.1)
    assert all(later < earlier for earlier, later in zip(values, values[1:]))
    assert values[-1] < 0.5e-2


def test_an_unknown_learning_rate_schedule_fails_in_one_line(data):
    with pytest.raises(TrainingConfigError, match="model.lr_schedule must be one of .*'cosine'"):
        tiny_module(data, lr_schedule="cosine")


def test_test_table_holds_per_sample_ssps_that_match_the_metric(data, tmp_path):
    module = tiny_module(data)
    trainer = quiet_trainer(tmp_path)
    results = trainer.test(module, datamodule=data, verbose=False)[0]
    table = module.test_table
    assert set(table) == set(TEST_TABLE_COLUMNS)
    test_samples = [i for i, s in enumerate(SPLITS) if s == 2]
    assert table["sample"].tolist() == test_samples
    # Recompute the SSPs of each test sample from the reconstructor's own fields.
    batch = next(iter(torch.utils.data.DataLoader(data.dataset("test"), batch_size=len(test_samples))))
    eta, phis = module.reconstructor.fields(batch["input"])
    xs, ts = central_slices(NX, NT)
    expected_eta = ssp(eta[:, xs, ts], batch["eta"][:, xs, ts]).numpy()
    expected_phis = ssp(phis[:, xs, ts], batch["phis"][:, xs, ts]).numpy()
    np.testing.assert_allclose(table["ssp_eta"], expected_eta, rtol=1e-5)
    np.testing.assert_allclose(table["ssp_phis"], expected_phis, rtol=1e-5)
    assert results["test/ssp_eta"] == pytest.approx(expected_eta.mean(), rel=1e-5)
    assert results["test/ssp_eta_var"] == pytest.approx(expected_eta.var(), rel=1e-4, abs=1e-12)
    np.testing.assert_allclose(table["peak_wavelength"], batch["peak_wavelength"].numpy())
    assert (table["inference_time_s"] > 0).all()
    for term in LOSS_TERMS:
        assert np.isfinite(results[f"test/{term}"])


def test_without_ground_truth_the_table_has_nan_ssps_and_no_ssp_metric(tmp_path):
    data = WaveDataModule(str(write_store(tmp_path / "real.h5", ground_truth=False)), batch_size=3)
    module = tiny_module(data)
    results = quiet_trainer(tmp_path).test(module, datamodule=data, verbose=False)[0]
    assert np.isnan(module.test_table["ssp_eta"]).all() and np.isnan(module.test_table["ssp_phis"]).all()
    assert "test/ssp_eta" not in results and np.isfinite(results["test/loss"])


def test_predict_returns_eta_and_its_linear_potential(data, tmp_path):
    module = tiny_module(data)
    predictions = quiet_trainer(tmp_path).predict(module, datamodule=data)
    first = predictions[0]
    assert first["eta"].shape == first["phis"].shape == (3, NX, NT)
    expected = linear_potential(first["eta"], dx=DX, depth=DEPTH, dim=-2, window_alpha=0.05)
    torch.testing.assert_close(first["phis"], expected)
    assert torch.cat([p["sample"] for p in predictions]).tolist() == [i for i, s in enumerate(SPLITS) if s == 2]


def test_checkpoint_round_trip_keeps_weights_and_data_layout(data, tmp_path):
    module = tiny_module(data, time_padding=2)
    trainer = quiet_trainer(tmp_path, max_epochs=1, limit_val_batches=1)
    trainer.fit(module, datamodule=data)
    path = tmp_path / "model.ckpt"
    trainer.save_checkpoint(path, weights_only=True)
    loaded, layout = load_checkpoint(str(path))
    assert layout == data.layout()
    assert torch.load(path, weights_only=True)[DATA_LAYOUT_KEY]["dt"] == pytest.approx(DT)
    for (name, a), (_, b) in zip(module.state_dict().items(), loaded.state_dict().items()):
        torch.testing.assert_close(a, b, msg=name)
    assert not loaded.training
    assert (loaded.reconstructor.network.padding, loaded.reconstructor.network.time_padding) == (4, 2)


def test_loading_something_else_as_a_checkpoint_fails_in_one_line(tmp_path):
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.ckpt: not a readable checkpoint") as info:
        load_checkpoint(str(junk))
    assert "\n" not in str(info.value)
    plain = tmp_path / "plain.ckpt"
    torch.save({"state_dict": {}}, plain)
    with pytest.raises(CheckpointError, match="not a pinowave checkpoint"):
        load_checkpoint(str(plain))
