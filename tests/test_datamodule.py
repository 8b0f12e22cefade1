"""WaveDataModule: batches, splits, subsampling, files without ground truth, bad files."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
from _training_fixtures import DT, DX, NT, NX, RADAR_STRIDE, SPLITS, write_store

from pinowave.data.datamodule import DataConfigError, WaveDataModule
from pinowave.data.layout import StoreError
from pinowave.data.reader import WaveStore


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    return write_store(tmp_path_factory.mktemp("data") / "tiny.h5")


def test_buoy_batches_follow_the_documented_layout(store_path):
    data = WaveDataModule(str(store_path), case="buoy", batch_size=4)
    data.setup("fit")
    batch = next(iter(data.val_dataloader()))
    n = min(4, SPLITS.count(1))
    assert batch["input"].shape == (n, 5, NT) and batch["input"].dtype == torch.float32
    assert torch.equal(batch["eta_cal"], batch["input"])
    assert batch["sensor_index"].shape == (n, 5)
    assert batch["eta"].shape == batch["phis"].shape == (n, NX, NT)
    # The buoy series are the ground truth at the buoy positions.
    index = batch["sensor_index"][0]
    assert torch.allclose(batch["eta"][:, index, :], batch["input"])
    assert torch.allclose(batch["dx"], torch.full((n,), DX)) and torch.allclose(batch["dt"], torch.full((n,), DT))
    # Samples come from the stored split, in file order for validation.
    assert batch["sample"].tolist() == [i for i, s in enumerate(SPLITS) if s == 1][:n]
    assert data.nx == NX and data.nt == NT and data.n_sensors == 5


def test_radar_batches_hold_snapshots_and_the_calibration_buoy(store_path):
    data = WaveDataModule(str(store_path), case="radar", batch_size=2)
    data.setup("test")
    batch = next(iter(data.test_dataloader()))
    n_snapshots = len(range(0, NT, RADAR_STRIDE))
    assert batch["input"].shape == (2, NX, n_snapshots)
    assert batch["eta_cal"].shape == (2, 1, NT)
    assert data.n_sensors == n_snapshots
    calibration = int(batch["sensor_index"][0, 0])
    assert calibration == WaveStore(store_path).calibration_index
    assert torch.allclose(batch["eta"][:, calibration, :], batch["eta_cal"][:, 0, :])


def test_time_subsampling_scales_dt_and_keeps_series_exact(store_path):
    full = WaveDataModule(str(store_path), batch_size=12)
    half = WaveDataModule(str(store_path), batch_size=12, t_stride=2)
    full.setup("fit")
    half.setup("fit")
    a, b = next(iter(full.val_dataloader())), next(iter(half.val_dataloader()))
    assert half.nt == NT // 2 and half.dt == pytest.approx(2 * DT) and half.dx == pytest.approx(DX)
    assert torch.equal(b["input"], a["input"][..., ::2])
    assert torch.equal(b["eta"], a["eta"][..., ::2])
    assert half.layout()["t_stride"] == 2


def test_space_subsampling_maps_sensor_indices_when_they_stay_on_the_grid(store_path):
    # The radar case has one calibration buoy, so a stride dividing its index keeps it.
    calibration = WaveStore(store_path).calibration_index
    stride = next(s for s in (2, 3, 5, 7) if calibration % s == 0)
    data = WaveDataModule(str(store_path), case="radar", x_stride=stride)
    assert data.sensor_index.tolist() == [calibration // stride]
    assert data.nx == len(range(0, NX, stride)) and data.dx == pytest.approx(DX * stride)
    data.setup("fit")
    batch = next(iter(data.train_dataloader()))
    assert torch.allclose(batch["eta"][:, calibration // stride, :], batch["eta_cal"][:, 0, :])


def test_space_subsampling_refuses_to_move_a_buoy(store_path):
    indices = WaveStore(store_path).buoy_index
    stride = next(s for s in (2, 3, 4, 5) if np.any(indices % s))
    with pytest.raises(DataConfigError, match=r"x_stride = \d+ drops buoy \d+ \(x index \d+\)"):
        WaveDataModule(str(store_path), x_stride=stride)


def test_file_without_ground_truth_gives_batches_without_truth(tmp_path, caplog):
    path = write_store(tmp_path / "real.h5", ground_truth=False)
    data = WaveDataModule(str(path))
    with caplog.at_level(logging.INFO):
        data.setup("fit")
    batch = next(iter(data.train_dataloader()))
    assert "eta" not in batch and "phis" not in batch
    assert not data.has_ground_truth
    assert sum("has no ground truth" in record.getMessage() for record in caplog.records) == 1


def test_workers_read_the_file_lazily(store_path):
    data = WaveDataModule(str(store_path), batch_size=3, num_workers=1)
    data.setup("fit")
    samples = sorted(s for batch in data.train_dataloader() for s in batch["sample"].tolist())
    assert samples == [i for i, s in enumerate(SPLITS) if s == 0]


def test_predict_split_all_covers_every_sample(store_path):
    data = WaveDataModule(str(store_path), predict_split="all", batch_size=5)
    data.setup("predict")
    samples = [s for batch in data.predict_dataloader() for s in batch["sample"].tolist()]
    assert samples == list(range(len(SPLITS)))


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"case": "radar"}, StoreError, "field 'radar_intensity' is missing, needed for case 'radar'"),
        ({"batch_size": 0}, DataConfigError, "data.batch_size must be a positive integer"),
        ({"case": "lidar"}, DataConfigError, "data.case must be one of .'buoy', 'radar'., got 'lidar'"),
    ],
)
def test_bad_settings_raise_one_line_errors(tmp_path, kwargs, error, message):
    path = write_store(tmp_path / "buoys.h5", radar=False)
    with pytest.raises(error, match=message) as info:
        WaveDataModule(str(path), **kwargs)
    assert "\n" not in str(info.value)


def test_nan_in_measurements_is_refused_at_construction(tmp_path):
    path = write_store(tmp_path / "nan.h5", nan_in_measurements=True)
    with pytest.raises(StoreError, match="field 'buoy_eta' of sample 4 contains NaN"):
        WaveDataModule(str(path))


def test_missing_file_without_generation_config(tmp_path):
    with pytest.raises(StoreError, match="no such file"):
        WaveDataModule(str(tmp_path / "absent.h5"))


def test_missing_file_is_generated_from_the_generation_config(tmp_path):
    config = tmp_path / "tiny_generation.yaml"
    config.write_text(
        "grid: {domain_length: 512.0, n_points: 64, saved_points: 60, dt_out: 0.5, n_steps_out: 8}\n"
        "sea_states: {peak_wavelengths: [80.0], steepnesses: [0.03], samples_per_combination: 5}\n"
        "physics: {relaxation_periods: 0.5, ramp_periods: 0.25}\n"
        "sensors: {n_buoys: 5, radar: {enabled: false}}\n"
    )
    path = tmp_path / "generated" / "data.h5"
    data = WaveDataModule(str(path), generate_config=str(config), batch_size=2)
    assert path.exists()
    assert (data.nx, data.nt) == (60, 8)
    data.setup("fit")
    assert len(data.dataset("train")) + len(data.dataset("val")) + len(data.dataset("test")) == 5
