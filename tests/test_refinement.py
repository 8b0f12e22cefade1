"""Instance-wise refinement: each sample's fields after Adam steps on its own loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _training_fixtures import write_store
from test_module import quiet_trainer, tiny_module

from pinowave.data.datamodule import WaveDataModule
from pinowave.training.errors import TrainingConfigError
from pinowave.training.refinement import refine_fields


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    module = WaveDataModule(str(write_store(tmp_path_factory.mktemp("data") / "tiny.h5")), batch_size=3)
    module.setup("test")
    return module


def test_refinement_lowers_each_samples_own_loss_and_leaves_the_trained_weights_alone(data):
    torch.manual_seed(0)
    module = tiny_module(data).eval()
    batch = next(iter(data.test_dataloader()))
    before = {name: value.clone() for name, value in module.state_dict().items()}

    def loss(eta, phis, sample):
        return module._loss_terms(eta, phis, sample)["loss"]

    eta0, phis0 = module.reconstructor.fields(batch["input"])
    initial = [float(loss(eta0[i : i + 1], phis0[i : i + 1], {k: v[i : i + 1] for k, v in batch.items()})) for i in range(3)]
    eta, phis, final = refine_fields(module.reconstructor, loss, batch, steps=30, lr=1e-2)
    assert eta.shape == phis.shape == eta0.shape and not eta.requires_grad
    refined = [float(loss(eta[i : i + 1], phis[i : i + 1], {k: v[i : i + 1] for k, v in batch.items()})) for i in range(3)]
    assert all(after < 0.9 * start for after, start in zip(refined, initial)), (initial, refined)
    assert final.shape == (3,) and torch.isfinite(final).all()
    for name, value in module.state_dict().items():
        torch.testing.assert_close(value, before[name], rtol=0, atol=0, msg=name)


def test_each_sample_is_refined_on_its_own(data):
    """A sample's refined fields do not depend on the other samples of its batch."""
    module = tiny_module(data).eval()
    batch = next(iter(data.test_dataloader()))

    def loss(eta, phis, sample):
        return module._loss_terms(eta, phis, sample)["loss"]

    together, _, _ = refine_fields(module.reconstructor, loss, batch, steps=5, lr=1e-2)
    alone, _, _ = refine_fields(module.reconstructor, loss, {k: v[1:2] for k, v in batch.items()}, steps=5, lr=1e-2)
    torch.testing.assert_close(together[1:2], alone, rtol=1e-5, atol=1e-7)


def test_a_refined_test_never_sees_the_truth_and_reports_the_operator_beside_it(data, tmp_path):
    """Under Lightning's inference mode the refinement still trains, on the loss alone: the
    truth of the file enters only the scores, so scrambling it leaves the fields unchanged."""
    torch.manual_seed(0)
    module = tiny_module(data, refine_steps=10, refine_lr=1e-2)
    results = quiet_trainer(tmp_path).test(module, datamodule=data, verbose=False)[0]
    table = module.test_table
    assert np.isfinite(table["ssp_eta"]).all() and np.isfinite(table["ssp_eta_operator"]).all()
    assert not np.allclose(table["ssp_eta"], table["ssp_eta_operator"])
    assert results["test/ssp_eta_operator"] == pytest.approx(table["ssp_eta_operator"].mean(), rel=1e-5)

    batch = next(iter(data.test_dataloader()))
    scrambled = {**batch, "eta": torch.randn_like(batch["eta"]), "phis": torch.randn_like(batch["phis"])}
    torch.testing.assert_close(module.refined_fields(batch)[0], module.refined_fields(scrambled)[0])


def test_without_refinement_the_operator_columns_are_the_scores(data, tmp_path):
    module = tiny_module(data)
    results = quiet_trainer(tmp_path).test(module, datamodule=data, verbose=False)[0]
    np.testing.assert_array_equal(module.test_table["ssp_eta_operator"], module.test_table["ssp_eta"])
    assert "test/ssp_eta_operator" not in results


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"refine_steps": -1}, "model.refine_steps = -1: must be an integer >= 0"),
        ({"refine_steps": 2.5}, "model.refine_steps = 2.5: must be an integer >= 0"),
        ({"refine_lr": 0.0}, "model.refine_lr = 0.0: must be a positive number"),
        ({"refine_lr": float("nan")}, "model.refine_lr = nan: must be a positive number"),
    ],
)
def test_refinement_settings_out_of_range_fail_in_one_line(data, overrides, message):
    with pytest.raises(TrainingConfigError, match=message.replace(".", r"\.")):
        tiny_module(data, **overrides)
