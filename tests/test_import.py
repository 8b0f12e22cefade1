"""``pinowave import``: CSV and netCDF buoy records into a wave store; gaps never reach the
network and never count in the sensor loss."""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
import torch

from pinowave.data.reader import WaveStore
from pinowave.data.records import RecordError, read_record, resample_record
from pinowave.physics.constants import GRAVITY
from tests._training_fixtures import DEPTH, DT, DX, NT, NX, trained_run  # noqa: F401

BUOY_INDEX = np.array([8, 11, 15, 19, 23])
BUOY_X = BUOY_INDEX * DX
WAVES = ((48.0, 0.30, 0.3), (64.0, 0.20, 1.7), (36.0, 0.10, 4.0))  # (wavelength m, amplitude m, phase)


def linear_elevation(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """A few linear waves to +x: eta [m] at positions ``x`` and times ``t``, (n_x, n_t)."""
    eta = np.zeros((x.size, t.size))
    for wavelength, amplitude, phase in WAVES:
        k = 2 * math.pi / wavelength
        omega = math.sqrt(GRAVITY * k * math.tanh(k * DEPTH))
        eta += amplitude * np.cos(k * x[:, None] - omega * t[None, :] + phase)
    return eta


def grid_options() -> list[str]:
    return ["--nx", NX, "--dx", DX, "--nt", NT, "--dt", DT, "--depth", DEPTH]


def write_csv(path, time, eta, *, header=None, time_values=None):
    header = header or ["time"] + [f"b{i}" for i in range(eta.shape[0])]
    rows = [",".join(header)]
    stamps = time if time_values is None else time_values
    for column, stamp in enumerate(stamps):
        values = ["" if not np.isfinite(v) else f"{v:.9g}" for v in eta[:, column]]
        rows.append(",".join([str(stamp) if time_values is not None else f"{stamp:.6f}", *values]))
    path.write_text("\n".join(rows) + "\n")
    return path


def _import(argv, capsys):
    from pinowave.cli import main

    code = main(["import", *map(str, argv)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


# ------------------------------------------------------------------ reading and resampling
def test_upsampled_record_matches_the_sea_and_marks_its_gap(tmp_path):
    time = np.arange(0, 120, 0.78)  # a 1.28 Hz wave buoy
    eta = linear_elevation(BUOY_X, time)
    eta[2, 40:42] = np.nan  # two samples lost on buoy 2: 2.3 s between measured samples
    raw = read_record(write_csv(tmp_path / "buoys.csv", time, eta))
    record = resample_record(raw, DT, max_gap=3.0)
    truth = linear_elevation(BUOY_X, record.time)
    gap = (record.time > time[39]) & (record.time < time[42])
    assert not record.valid[2, gap].any() and record.valid[2, ~gap].all() and record.valid[[0, 1, 3, 4]].all()
    assert np.isfinite(record.eta).all()
    error = np.abs(record.eta - truth)[record.valid]
    assert error.max() < 0.02 * np.abs(truth).max()  # cubic spline through 1.28 Hz samples
    assert record.segments == ((0, record.time.size),)  # shorter than max_gap: no split
    assert len(resample_record(raw, DT, max_gap=2.0).segments) == 2


def test_downsampling_filters_what_the_new_step_cannot_hold(tmp_path):
    time = np.arange(0, 60, 0.05)
    sea = linear_elevation(BUOY_X[:1], time)
    chop = 0.05 * np.sin(2 * math.pi * 3.1 * time)  # 3.1 Hz, above the 2.5 Hz Nyquist of 0.2 s
    raw = read_record(write_csv(tmp_path / "fast.csv", time, sea + chop))
    record = resample_record(raw, 0.2, max_gap=1.0)
    truth = linear_elevation(BUOY_X[:1], record.time)
    inner = slice(25, -25)  # away from the filter's edge transients
    assert np.abs(record.eta[0, inner] - truth[0, inner]).max() < 0.1 * 0.05
    # without the filter the chop would alias to 1.9 Hz at nearly full amplitude
    aliased = np.interp(record.time, time, sea[0] + chop)
    assert np.abs(aliased[inner] - truth[0, inner]).max() > 0.5 * 0.05


def test_long_gap_splits_the_record_and_no_window_spans_it(tmp_path):
    time = np.arange(0, 200, 0.5)
    eta = linear_elevation(BUOY_X, time)
    keep = (time < 80) | (time >= 95)  # 15 s without any sample: a hole in the time axis
    record = resample_record(read_record(write_csv(tmp_path / "gap.csv", time[keep], eta[:, keep])), DT, max_gap=2.0)
    assert len(record.segments) == 2
    starts = record.window_starts(NT, NT)
    for start in starts:
        span = record.time[start], record.time[start + NT - 1]
        assert span[1] < 80 or span[0] >= 95
    assert record.valid[:, (record.time > 80) & (record.time < 95)].sum() == 0


def test_netcdf_with_cf_times_units_fill_values_and_buoy_positions(tmp_path):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    time = np.arange(0, 100, 0.25)
    eta = linear_elevation(BUOY_X, time)
    centimetres = (eta * 100).astype(np.float32).T  # (time, buoy)
    centimetres[100:103, 1] = -999.0
    stamps = np.datetime64("2026-03-01T12:00:00", "ns") + (time * 1e9).astype("timedelta64[ns]")
    dataset = xr.Dataset(
        {"displacement": (("time", "buoy"), centimetres, {"units": "cm", "_FillValue": np.float32(-999.0)})},
        coords={"time": ("time", stamps, {"standard_name": "time"}), "buoy": ("buoy", BUOY_X, {"units": "m"})},
    )
    path = tmp_path / "buoys.nc"
    dataset.to_netcdf(path, engine="h5netcdf", encoding={"time": {"units": "seconds since 2026-03-01 00:00:00", "dtype": "float64"}})
    raw = read_record(path)
    assert raw.start == "2026-03-01T12:00:00.000Z"
    np.testing.assert_allclose(raw.positions, BUOY_X)
    np.testing.assert_allclose(raw.eta[0], eta[0], atol=1e-6)  # cm -> m
    assert np.isnan(raw.eta[1, 100:103]).all() and np.isfinite(raw.eta[1, :100]).all()


# ------------------------------------------------------------------ the command
def test_import_writes_a_store_that_a_model_reads(trained_run, tmp_path, capsys):  # noqa: F811
    time = np.arange(0, 200, 0.5)
    eta = linear_elevation(BUOY_X, time)
    eta[3, 100] = np.nan  # one lost sample at t = 50 s
    record = write_csv(tmp_path / "buoys.csv", time, eta)
    out = tmp_path / "buoys.h5"
    buoy_x = ",".join(f"{x:g}" for x in BUOY_X)
    model = trained_run.result.best_checkpoint
    code, stdout, stderr = _import(["--input", record, "--out", out, "--model", model, "--buoy_x", buoy_x], capsys)
    assert code == 0, stderr
    assert "wrote 12 windows" in stdout  # 200 s / 16 s windows
    store = WaveStore(out)
    assert not store.has_ground_truth and store.buoy_measured and len(store) == 12
    assert np.array_equal(store.buoy_index, BUOY_INDEX)
    np.testing.assert_allclose(store.window_start, np.arange(12) * NT * DT)
    assert list(store.metadata.split) == [0] * 10 + [1, 2]
    sample = store.read(3, ("buoy_eta", "buoy_valid"))  # the window of 48-64 s
    assert np.isfinite(sample["buoy_eta"]).all()
    assert sample["buoy_valid"].sum() == sample["buoy_valid"].size - 1 and sample["buoy_valid"][3, 4] == 0
    truth = linear_elevation(BUOY_X, 48 + np.arange(NT) * DT)
    np.testing.assert_allclose(sample["buoy_eta"][sample["buoy_valid"] == 1], truth[sample["buoy_valid"] == 1], atol=1e-5)

    # the model reconstructs it, and the data module carries the mask to the loss
    from pinowave.workflows.reconstruct import load_model_and_data

    _, data, _ = load_model_and_data(model, out, None, batch_size=4, split="all")
    batch = next(iter(data.predict_dataloader()))
    assert batch["eta_cal_valid"].shape == (4, 5, NT) and not batch["eta_cal_valid"][3, 3, 4]
    code, _, stderr = _forecast(["--model", model, "--input", out, "--out", tmp_path / "f.h5", "--horizon", 4], capsys)
    assert code == 0, stderr


def test_a_model_trains_on_an_imported_record_with_gaps(tmp_path):
    from pinowave.workflows.runner import fit_from_config
    from tests._training_fixtures import tiny_config

    time = np.arange(0, 400, 0.5)
    eta = linear_elevation(BUOY_X, time)
    eta[1, 300:302] = np.nan
    eta[4, 500] = np.nan
    record = write_csv(tmp_path / "buoys.csv", time, eta)
    out = tmp_path / "buoys.h5"
    from pinowave.prediction.importing import import_record

    import_record(str(record), str(out), buoy_x=BUOY_X.tolist(), nx=NX, dx=DX, nt=NT, dt=DT, depth=DEPTH,
                  val_fraction=0.2, test_fraction=0.2)
    assert WaveStore(out).read(9, "buoy_valid")["buoy_valid"].min() == 0  # window 144-160 s holds the gap
    result = fit_from_config(tiny_config(out, tmp_path, trainer={"max_epochs": 1}), run_test=True)
    assert math.isfinite(result.test_metrics["test/loss"])


def _forecast(argv, capsys):
    from pinowave.cli import main

    code = main(["forecast", *map(str, argv)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_import_without_model_takes_the_grid_from_a_yaml_config(tmp_path, capsys):
    time = np.arange(0, 100, 0.5)
    record = write_csv(tmp_path / "buoys.csv", time, linear_elevation(BUOY_X[:3], time))
    config = tmp_path / "layout.yaml"
    config.write_text(f"buoy_x: [{BUOY_X[0]}, {BUOY_X[1]}, {BUOY_X[2]}]\ndepth: {DEPTH}\nnx: {NX}\ndx: {DX}\nnt: {NT}\ndt: {DT}\n")
    out = tmp_path / "buoys.h5"
    code, stdout, stderr = _import(["--config", config, "--input", record, "--out", out, "--stride", 16], capsys)
    assert code == 0, stderr
    store = WaveStore(out)
    # 200 samples: 11 windows of 32 every 16; one test, one val, and the val window and the
    # train window that would share samples with the next split are left out
    assert len(store) == 9 and list(store.metadata.split) == [0] * 7 + [1, 2]
    np.testing.assert_allclose(store.window_start, [0, 8, 16, 24, 32, 40, 48, 64, 80])
    assert store.grid.depth == DEPTH and store.buoy_index.tolist() == BUOY_INDEX[:3].tolist()
    assert "overlapping windows left out" in stdout


def test_a_gap_does_not_count_in_the_sensor_loss():
    from pinowave.training.loss import PINOLoss

    loss = PINOLoss(dx=DX, dt=DT, depth=DEPTH)
    rng = np.random.default_rng(0)
    eta = torch.tensor(rng.normal(size=(2, NX, NT)) * 0.3)
    measured = eta[:, BUOY_INDEX, :].clone() + 0.01
    valid = torch.ones_like(measured, dtype=torch.bool)
    valid[0, 2, 10:15] = False
    corrupted = measured.clone()
    corrupted[0, 2, 10:15] = 50.0
    clean = loss(eta, measured, BUOY_INDEX, valid=valid)
    masked = loss(eta, corrupted, BUOY_INDEX, valid=valid)
    for name in clean:
        torch.testing.assert_close(clean[name], masked[name])
    assert loss(eta, corrupted, BUOY_INDEX)["sensor"] > 100 * clean["sensor"]
    everything = loss(eta, measured, BUOY_INDEX, valid=torch.ones_like(valid))
    for name, value in loss(eta, measured, BUOY_INDEX).items():
        torch.testing.assert_close(value, everything[name])


# ------------------------------------------------------------------ bad records: one line, nothing written
def _bad_time_csv(tmp_path, kind):
    time = np.arange(0, 100, 0.5)
    eta = linear_elevation(BUOY_X, time)
    if kind == "duplicated":
        time[20] = time[19]
    elif kind == "backwards":
        time[20], time[21] = time[21], time[20]
    return write_csv(tmp_path / f"{kind}.csv", time, eta)


@pytest.mark.parametrize(
    ("make", "options", "message"),
    [
        (lambda p: _bad_time_csv(p, "duplicated"), [], "time axis 'time' is duplicated: 9.5 s at indices 19 and 20"),
        (lambda p: _bad_time_csv(p, "backwards"), [], "time axis 'time' is not increasing: 10 s at index 21 after 10.5 s"),
        (
            lambda p: write_csv(p / "short.csv", np.arange(0, 10, 0.5), linear_elevation(BUOY_X, np.arange(0, 10, 0.5))),
            [],
            "too few samples for one window",
        ),
        (
            lambda p: write_csv(
                p / "units.csv", np.arange(0, 50, 0.5), linear_elevation(BUOY_X, np.arange(0, 50, 0.5)),
                header=["time", "b0 [degC]", "b1", "b2", "b3", "b4"],
            ),
            [],
            "column 'b0' has units 'degC', expected a length",
        ),
        (
            lambda p: write_csv(p / "ok.csv", np.arange(0, 100, 0.5), linear_elevation(BUOY_X, np.arange(0, 100, 0.5))),
            ["--buoy_x", "64,88,121,152,184"],
            "buoy_x[2] = 121 m is 1 m from the nearest grid point 120 m",
        ),
        (
            lambda p: write_csv(p / "ok.csv", np.arange(0, 100, 0.5), linear_elevation(BUOY_X, np.arange(0, 100, 0.5))),
            ["--buoy_x", "64,88,1000,152,184"],
            "buoy_x[2] = 1000 m is off the grid",
        ),
    ],
)
def test_bad_records_are_one_line_and_write_nothing(tmp_path, capsys, make, options, message):
    source = tmp_path / "in"
    source.mkdir()
    record = make(source)
    out = tmp_path / "out" / "buoys.h5"
    out.parent.mkdir()
    buoy_x = ["--buoy_x", ",".join(f"{x:g}" for x in BUOY_X)]
    code, _, stderr = _import(["--input", record, "--out", out, *grid_options(), *buoy_x, *options], capsys)
    assert code == 2, stderr
    assert len(stderr.strip().splitlines()) == 1 and message in stderr, stderr
    assert list(out.parent.iterdir()) == []


def test_netcdf_time_without_units_is_refused(tmp_path, capsys):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    time = np.arange(0, 100, 0.5)
    dataset = xr.Dataset(
        {"z": (("time", "buoy"), linear_elevation(BUOY_X, time).T, {"units": "m"})}, coords={"time": ("time", time)}
    )
    path = tmp_path / "nounits.nc"
    dataset.to_netcdf(path, engine="h5netcdf")
    code, _, stderr = _import(["--input", path, "--out", tmp_path / "o.h5", *grid_options(), "--buoy_x", "64,88,120,152,184"], capsys)
    assert code == 2 and "time variable 'time' has no units attribute" in stderr
    assert not (tmp_path / "o.h5").exists()


def test_buoys_in_another_order_than_the_models_are_refused(trained_run, tmp_path, capsys):  # noqa: F811
    time = np.arange(0, 100, 0.5)
    order = [2, 0, 1, 3, 4]
    record = write_csv(tmp_path / "buoys.csv", time, linear_elevation(BUOY_X[order], time))
    buoy_x = ",".join(f"{x:g}" for x in BUOY_X[order])
    out = tmp_path / "buoys.h5"
    model = trained_run.result.best_checkpoint
    code, _, stderr = _import(["--input", record, "--out", out, "--model", model, "--buoy_x", buoy_x], capsys)
    assert code == 2 and "lists the model's buoys in another order" in stderr
    code, _, stderr = _import(
        ["--input", record, "--out", out, "--model", model, "--buoy_x", "64,88,128,152,184"], capsys
    )
    assert code == 2 and "buoy 2 is at 128 m, the model's buoy 2 is at 120 m" in stderr
    assert not out.exists()


def test_a_radar_model_is_refused(trained_run, tmp_path, capsys):  # noqa: F811
    from pinowave.prediction.importing import model_grid

    with pytest.raises(RecordError, match="'radar' model"):
        model_grid({"case": "radar", "nx": NX, "nt": NT, "dx": DX, "dt": DT, "depth": DEPTH, "sensor_index": [16]}, "m.ckpt")


def test_h5_file_is_closed_after_import(tmp_path, capsys):
    time = np.arange(0, 100, 0.5)
    record = write_csv(tmp_path / "buoys.csv", time, linear_elevation(BUOY_X, time))
    out = tmp_path / "buoys.h5"
    code, _, stderr = _import(["--input", record, "--out", out, *grid_options(), "--buoy_x", ",".join(f"{x:g}" for x in BUOY_X)], capsys)
    assert code == 0, stderr
    with h5py.File(out, "r") as file:  # readable by plain h5py: closed and complete
        assert file["buoy_valid"].dtype == np.int8 and file.attrs["pinowave_schema"] == 2


def test_windows_of_mostly_gaps_are_left_out_and_a_store_needs_training_windows(tmp_path):
    from pinowave.prediction.importing import import_record

    time = np.arange(0, 160, 0.5)
    eta = linear_elevation(BUOY_X, time)
    eta[1, 40:58] = np.nan  # 9 s of buoy 1 inside the window 16-32 s: more than half its centre
    record = write_csv(tmp_path / "buoys.csv", time, eta)
    grid = dict(buoy_x=BUOY_X.tolist(), nx=NX, dx=DX, nt=NT, dt=DT, depth=DEPTH)
    summary = import_record(str(record), str(tmp_path / "a.h5"), max_gap=10.0, val_fraction=0, test_fraction=0, **grid)
    assert summary.sparse == 1 and sum(summary.windows.values()) == 9
    np.testing.assert_allclose(WaveStore(tmp_path / "a.h5").window_start, [0, 32, 48, 64, 80, 96, 112, 128, 144])
    with pytest.raises(RecordError, match="leave none for training"):
        import_record(str(record), str(tmp_path / "b.h5"), val_fraction=0.4, test_fraction=0.59, **grid)  # 9 windows: 4 + 5
    assert not (tmp_path / "b.h5").exists()


def test_csv_columns_are_named_with_or_without_their_unit(tmp_path):
    time = np.arange(0, 20, 0.5)
    eta = linear_elevation(BUOY_X[:2], time)
    path = write_csv(tmp_path / "units.csv", time, eta * 100, header=["time [s]", "west [cm]", "east [cm]"])
    by_bare = read_record(path, variables=["east", "west"])
    by_header = read_record(path, time="time [s]", variables=["east [cm]", "west [cm]"])
    np.testing.assert_allclose(by_bare.eta, eta[::-1], atol=1e-7)
    np.testing.assert_allclose(by_header.eta, by_bare.eta)
    duplicated = write_csv(tmp_path / "twice.csv", time, eta, header=["time", "b [m]", "b"])
    with pytest.raises(RecordError, match="two columns are named 'b'"):
        read_record(duplicated)
