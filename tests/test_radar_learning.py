"""Radar case B learns: on a small radar dataset made with the real radar model (tilt and
shadowing, paper Eqs. 3-4), the calibration-buoy term must fall by 10x within 200 steps.

With the paper's raw input (``input_normalization="none"``) the same run ends at 1.14 (measured),
so the test fails on the old behaviour: the intensity's mean falls ~10x with range, and that
trend dominates the input (docs/radar.md). With ``"standardize"`` it ends at 0.037.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _training_fixtures import DEPTH, linear_sea
from lightning.pytorch import Trainer

from pinowave.data.datamodule import WaveDataModule
from pinowave.data.layout import Grid, RadarSettings, SampleMetadata, StoreLayout
from pinowave.data.writer import WaveStoreWriter
from pinowave.models import PINO, PINOError, count_weights
from pinowave.sensors.radar import radar_snapshots
from pinowave.training.errors import TrainingConfigError
from pinowave.training.loss import PINOLoss
from pinowave.training.module import PINOModule

NX, NT, DX, DT = 64, 64, 8.0, 0.5  # the depth is linear_sea's DEPTH
STRIDE = 4  # 16 snapshots
N_TRAIN, N_VAL = 16, 4


def _radar_store(path) -> str:
    rng = np.random.default_rng(1)
    x, t = np.arange(NX) * DX, np.arange(NT) * DT
    n = N_TRAIN + 2 * N_VAL
    peak = rng.choice([64.0, 80.0, 96.0], size=n)
    steepness = rng.choice([0.03, 0.05, 0.07], size=n)
    hs = 2 * steepness / (2 * math.pi / peak)
    seas = [linear_sea(rng, x, t, peak[i], hs[i]) for i in range(n)]
    eta, phis = np.stack([sea[0] for sea in seas]), np.stack([sea[1] for sea in seas])
    intensity = radar_snapshots(torch.from_numpy(eta), torch.from_numpy(x), dt=DT, interval=STRIDE * DT).numpy()
    calibration = NX // 2
    layout = StoreLayout(
        grid=Grid(x=x, t=t, depth=DEPTH),
        metadata=SampleMetadata(
            peak_wavelength=peak, steepness=steepness, hs=hs, seed=np.arange(n, dtype=np.int64),
            split=np.array([0] * N_TRAIN + [1] * N_VAL + [2] * N_VAL, dtype=np.int8),
        ),
        buoy_index=None,
        radar=RadarSettings(t=t[::STRIDE], antenna_height=30.0, c1=1.0, c2=0.0, interval=STRIDE * DT),
        calibration_index=calibration,
        ground_truth=True,
        source="pinowave tests",
    )
    with WaveStoreWriter(path, layout) as writer:
        writer.write(
            np.arange(n), radar_intensity=intensity, calibration_eta=eta[:, calibration], eta=eta, phis=phis
        )
        writer.finalize()
    return str(path)


def _train_calibration_term(path: str, normalization: str, steps: int = 200) -> tuple[float, float]:
    """Validation calibration term before and after ``steps`` AdamW steps of the PINO loss."""
    torch.manual_seed(0)
    datamodule = WaveDataModule(path, case="radar")

    def stacked(split: str) -> dict[str, torch.Tensor]:
        items = [datamodule.dataset(split)[i] for i in range(len(datamodule.dataset(split)))]
        return {key: torch.stack([item[key] for item in items]) for key in items[0]}

    train, val = stacked("train"), stacked("val")
    network = PINO("radar", datamodule.n_sensors, NX, NT, 2, 16, 8, 4, input_normalization=normalization)
    if normalization == "standardize":
        mean, std = datamodule.input_statistics()
        network.set_input_statistics(torch.from_numpy(mean), torch.from_numpy(std))
    loss = PINOLoss(datamodule.dx, datamodule.dt, datamodule.depth)
    optimizer = torch.optim.AdamW(network.parameters(), lr=1e-2)

    def calibration_term() -> float:
        with torch.no_grad():
            return float(loss(network(val["input"]), val["eta_cal"], val["sensor_index"][0])["sensor"])

    before = calibration_term()
    for _ in range(steps):
        chosen = torch.randperm(N_TRAIN)[:4]
        terms = loss(network(train["input"][chosen]), train["eta_cal"][chosen], train["sensor_index"][0])
        optimizer.zero_grad()
        terms["loss"].backward()
        optimizer.step()
    return before, calibration_term()


@pytest.fixture(scope="module")
def radar_file(tmp_path_factory):
    return _radar_store(tmp_path_factory.mktemp("radar") / "radar.h5")


def test_calibration_term_falls_tenfold_with_standardized_input(radar_file):
    before, after = _train_calibration_term(radar_file, "standardize")
    assert before > 0.5  # eta ~ 0 at the start: the term is ~1
    assert after < before / 10, (before, after)


def test_fit_installs_training_statistics(radar_file, tmp_path):
    datamodule = WaveDataModule(radar_file, case="radar", batch_size=4)
    module = PINOModule(
        case="radar", n_sensors=datamodule.n_sensors, nx=datamodule.nx, nt=datamodule.nt,
        dx=datamodule.dx, dt=datamodule.dt, depth=datamodule.depth,
        layers=1, modes=4, width=4, padding=4, input_normalization="standardize",
    )
    trainer = Trainer(
        max_epochs=1, accelerator="cpu", logger=False, enable_checkpointing=False,
        enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path,
    )
    trainer.fit(module, datamodule=datamodule)
    mean, std = datamodule.input_statistics()
    network = module.reconstructor.network
    np.testing.assert_allclose(network.input_mean.squeeze(-1).double().numpy(), mean, rtol=1e-6)
    np.testing.assert_allclose(network.input_std.squeeze(-1).double().numpy(), std, rtol=1e-6)
    # per range bin over all training samples and snapshots, as a direct computation gives
    inputs = np.stack([datamodule.dataset("train")[i]["input"].numpy() for i in range(N_TRAIN)])
    np.testing.assert_allclose(mean, inputs.mean(axis=(0, 2)), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(std, inputs.transpose(1, 0, 2).reshape(NX, -1).std(axis=1, ddof=1), rtol=1e-4, atol=1e-7)


def test_standardization_statistics_travel_with_the_weights(radar_file):
    datamodule = WaveDataModule(radar_file, case="radar")
    network = PINO("radar", datamodule.n_sensors, NX, NT, 1, 4, 4, 4, input_normalization="standardize")
    mean, std = datamodule.input_statistics()
    network.set_input_statistics(torch.from_numpy(mean), torch.from_numpy(std))
    state = network.state_dict()
    assert {"input_mean", "input_std"} <= set(state)
    clone = PINO("radar", datamodule.n_sensors, NX, NT, 1, 4, 4, 4, input_normalization="standardize")
    clone.load_state_dict(state)
    measurements = datamodule.dataset("test")[0]["input"][None]
    torch.testing.assert_close(clone(measurements), network(measurements))
    # the raw range trend is gone from what the lifting layer sees
    standardized = (measurements - clone.input_mean) / clone.input_std
    assert float(standardized.mean(dim=-1).abs().mean()) < 1.0
    assert float(measurements.mean(dim=-1)[0, :8].mean()) > 5 * float(measurements.mean(dim=-1)[0, -8:].mean())


def test_paper_models_keep_their_state_and_weight_count():
    plain = PINO("radar", 50, 500, 500, 1, 4, 4, 12)
    assert "input_mean" not in plain.state_dict()
    standardized = PINO("radar", 50, 500, 500, 1, 4, 4, 12, input_normalization="standardize", device="meta")
    assert count_weights(standardized) == count_weights(PINO("radar", 50, 500, 500, 1, 4, 4, 12, device="meta"))


@pytest.mark.parametrize("bad", ["range", "", "Standardize"])
def test_unknown_normalization_is_one_line(bad):
    with pytest.raises(PINOError, match="input_normalization must be one of"):
        PINO("radar", 8, 16, 16, 1, 2, 2, 0, input_normalization=bad)


def test_statistics_of_the_wrong_size_are_refused():
    network = PINO("radar", 8, 16, 16, 1, 2, 2, 0, input_normalization="standardize")
    with pytest.raises(PINOError, match="mean has 15 values, expected 16"):
        network.set_input_statistics(torch.zeros(15), torch.ones(16))
    with pytest.raises(PINOError, match="need input_normalization='standardize'"):
        PINO("radar", 8, 16, 16, 1, 2, 2, 0).set_input_statistics(torch.zeros(16), torch.ones(16))


def test_snapshot_count_that_does_not_fit_the_model_names_field_and_sizes(radar_file):
    datamodule = WaveDataModule(radar_file, case="radar")
    expected = {**datamodule.layout(), "n_sensors": 50}
    with pytest.raises(ValueError, match=r"field 'radar_intensity' has 16 snapshots \(n_sensors\), the model expects 50"):
        datamodule.check_layout(expected)


def test_file_without_radar_fields_is_one_line(tmp_path):
    from pinowave.data.layout import StoreError

    path = tmp_path / "no_calibration.h5"
    x, t = np.arange(NX) * DX, np.arange(NT) * DT
    layout = StoreLayout(
        grid=Grid(x=x, t=t, depth=DEPTH), metadata=SampleMetadata.unknown([0, 1, 2]),
        buoy_index=np.array([10, 20, 30, 40, 50]), radar=None, calibration_index=None, ground_truth=False,
        source="pinowave tests",
    )
    with WaveStoreWriter(path, layout) as writer:
        writer.write(np.arange(3), buoy_eta=np.zeros((3, 5, NT), dtype=np.float32) + 0.1)
        writer.finalize()
    with pytest.raises(StoreError, match=r"field 'radar_intensity' is missing, needed for case 'radar'"):
        WaveDataModule(str(path), case="radar")


def _radar_module(datamodule: WaveDataModule, **options) -> PINOModule:
    return PINOModule(
        case="radar", n_sensors=datamodule.n_sensors, nx=datamodule.nx, nt=datamodule.nt,
        dx=datamodule.dx, dt=datamodule.dt, depth=datamodule.depth,
        layers=1, modes=4, width=4, padding=4, input_normalization="standardize", **options,
    )


def test_radar_batches_carry_what_the_radar_image_term_needs(radar_file):
    datamodule = WaveDataModule(radar_file, case="radar", batch_size=4, t_stride=2)
    batch = next(iter(datamodule.train_dataloader()))
    # snapshots every STRIDE = 4 steps of 0.5 s are every 2nd step of the subsampled 1-s grid
    assert batch["snapshot_index"][0].tolist() == list(range(0, NT // 2, STRIDE // 2))
    np.testing.assert_allclose(batch["x"][0].numpy(), np.arange(NX) * DX)
    assert float(batch["antenna_height"][0]) == 30.0
    # on a grid of 1.5 s the 2-s snapshots fall between the time steps: no index, and a clear error
    off_grid = WaveDataModule(radar_file, case="radar", batch_size=4, t_stride=3)
    batch = next(iter(off_grid.train_dataloader()))
    assert "snapshot_index" not in batch
    module = _radar_module(off_grid, radar_weight=1.0)
    with pytest.raises(TrainingConfigError, match=r"radar_weight > 0 needs every radar snapshot on the output time grid"):
        module.training_step(batch, 0)


@pytest.mark.parametrize("gate", [False, True])
def test_fit_with_the_radar_image_term_logs_it(radar_file, tmp_path, gate):
    datamodule = WaveDataModule(radar_file, case="radar", batch_size=4)
    module = _radar_module(datamodule, radar_weight=1.0, radar_amplitude_gate=gate)
    assert module.loss_fn.radar_amplitude_gate is gate
    trainer = Trainer(
        max_epochs=1, accelerator="cpu", logger=False, enable_checkpointing=False,
        enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path,
    )
    trainer.fit(module, datamodule=datamodule)
    for stage in ("train", "val"):
        value = float(trainer.callback_metrics[f"{stage}/radar_image"])
        assert 0.0 <= value <= 2.0


def test_radar_weight_needs_the_radar_case():
    with pytest.raises(TrainingConfigError, match="model.radar_weight = 1.0 needs case 'radar'"):
        PINOModule(case="buoy", nx=NX, nt=NT, layers=1, modes=4, width=4, padding=4, radar_weight=1.0)
