"""Forecasts: the predictable zone, HOSM propagation of a non-periodic stretch, and the
``pinowave forecast`` command (issue 10)."""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
import torch

from _training_fixtures import DX, NX, trained_run, write_store  # noqa: F401 (fixture)
from pinowave.physics import group_velocity, linear_sea_state, simulate, wavenumber
from pinowave.prediction import ForecastError, GroupVelocityBand, energetic_band, masked_ssp, propagate, zone_bounds


# ------------------------------------------------------------------ the predictable zone
def _observed(x, t, sensors, window, speeds) -> bool:
    """The definition: every group speed's group at (x, t) passed some sensor in the window."""
    t_a, t_b = window
    return all(any(t_a <= t - (x - xs) / c <= t_b for xs in sensors) for c in speeds)


def test_zone_bounds_match_the_definition_of_observed_wave_groups():
    band = GroupVelocityBand(0.5, 1.2, 3.0, 8.0)
    sensors = np.linspace(400.0, 1000.0, 121)  # dense: spacing / c << window
    window = (0.0, 100.0)
    rng = np.random.default_rng(0)
    speeds = np.linspace(band.c_slow, band.c_fast, 41)
    x = rng.uniform(-200.0, 2500.0, 400)
    t = rng.uniform(-20.0, 250.0, 400)
    low, high = zone_bounds(t, sensor_x=(sensors[0], sensors[-1]), window=window, band=band)
    predicted = (x >= low) & (x <= high)
    expected = np.array([_observed(xi, ti, sensors, window, speeds) for xi, ti in zip(x, t)])
    # points within a sensor spacing of a boundary may differ by discretisation
    margin = np.minimum(np.abs(x - low), np.abs(x - high)) > 10.0
    assert predicted[margin].tolist() == expected[margin].tolist()
    assert 50 < predicted.sum() < 350  # both outcomes are exercised


def test_zone_after_the_window_moves_downstream_and_closes():
    band = GroupVelocityBand(0.5, 1.2, 3.0, 8.0)
    tau = np.array([0.0, 30.0, 60.0, 200.0])
    low, high = zone_bounds(100.0 + tau, sensor_x=(400.0, 1000.0), window=(0.0, 100.0), band=band)
    np.testing.assert_allclose(low, 400.0 + 8.0 * tau)
    np.testing.assert_allclose(high, 1000.0 + 3.0 * (100.0 + tau))
    closes = (1000.0 - 400.0 + 3.0 * 100.0) / (8.0 - 3.0)
    assert low[2] < high[2] and low[3] > high[3] and 60.0 < closes < 200.0


def test_the_trusted_part_of_the_snapshot_bounds_the_zone_too():
    band = GroupVelocityBand(0.5, 1.2, 3.0, 8.0)
    t = np.array([100.0, 130.0, 160.0])
    window, sensors = (0.0, 100.0), (400.0, 1000.0)
    alone = zone_bounds(t, sensor_x=sensors, window=window, band=band)
    low, high = zone_bounds(t, sensor_x=sensors, window=window, band=band, state=(70.0, (450.0, 950.0)))
    np.testing.assert_allclose(low, np.maximum(alone[0], 450.0 + 8.0 * (t - 70.0)))
    np.testing.assert_allclose(high, np.minimum(alone[1], 950.0 + 3.0 * (t - 70.0)))
    assert np.all(low >= alone[0]) and np.all(high <= alone[1]) and np.any(low > alone[0])


def test_energetic_band_of_one_wave_is_its_frequency_and_group_velocity():
    dt, depth = 0.5, 500.0
    omega = 0.8
    t = np.arange(400) * dt
    band = energetic_band(np.cos(omega * t)[None], dt, depth, energy_fraction=0.9)
    assert band.omega_low <= omega <= band.omega_high
    assert band.omega_high - band.omega_low < 0.1
    k = wavenumber(torch.tensor(omega, dtype=torch.float64), depth)
    assert band.c_slow <= float(group_velocity(k, depth)) <= band.c_fast


def test_energetic_band_refuses_flat_series():
    with pytest.raises(ForecastError, match="no wave energy"):
        energetic_band(np.zeros((2, 64)), 0.5, 500.0)


# ------------------------------------------------------------------ propagation
@pytest.fixture(scope="module")
def nonlinear_sea():
    """A steep-ish periodic HOSM sea on 512 points and its future (the truth)."""
    dx, depth, nx = 4.0, 500.0, 512
    eta0, phis0 = linear_sea_state(100.0, 0.08, nx=nx, dx=dx, depth=depth, seed=3, dtype=torch.float64)
    t = torch.arange(0.0, 60.0, 0.5, dtype=torch.float64)
    eta, phis = simulate(eta0, phis0, dx=dx, depth=depth, order=4, t_out=t, ramp_time=10.0)
    return {"dx": dx, "depth": depth, "eta": eta, "phis": phis, "t": t.numpy()}


def test_hosm_propagation_of_a_stretch_reproduces_the_truth_inside_the_zone(nonlinear_sea):
    sea = nonlinear_sea
    stretch = slice(0, 300)  # 1200 m of the 2048 m periodic sea: not periodic itself
    start = 60  # t = 30 s: the nonlinear ramp is over
    eta = sea["eta"][stretch, start]
    phis = sea["phis"][stretch, start]
    lead = torch.tensor(sea["t"][start + 1 :] - sea["t"][start])
    predicted, _, diverged = propagate(eta[None], phis[None], dx=sea["dx"], depth=sea["depth"], t_out=lead, order=4)
    truth = sea["eta"][stretch, start + 1 :].numpy()[None]
    x = np.arange(300) * sea["dx"]
    # waves that were inside the central part of the stretch at the start, moving at c_g
    c = float(group_velocity(torch.tensor(2 * math.pi / 100.0), sea["depth"]))
    zone = (x[:, None] > 300.0 + 1.6 * c * lead.numpy()[None]) & (x[:, None] < 900.0 + 0.6 * c * lead.numpy()[None])
    score = np.nanmean(masked_ssp(predicted.numpy(), truth, zone[None]))
    assert not diverged.any()
    assert score < 0.03
    # linear propagation of the same state misses the nonlinear dynamics
    linear, _, _ = propagate(eta[None], phis[None], dx=sea["dx"], depth=sea["depth"], t_out=lead, order=1)
    assert np.nanmean(masked_ssp(linear.numpy(), truth, zone[None])) > 2 * score
    # waves sent the wrong way (Phi^s of the opposite sign) are no forecast
    backwards, _, _ = propagate(eta[None], -phis[None], dx=sea["dx"], depth=sea["depth"], t_out=lead, order=4)
    assert np.nanmean(masked_ssp(backwards.numpy(), truth, zone[None])) > 0.3


def test_propagate_refuses_bad_padding():
    field = torch.zeros(1, 16, dtype=torch.float64)
    with pytest.raises(ForecastError, match="pad_factor"):
        propagate(field, field, dx=1.0, depth=10.0, t_out=[1.0], pad_factor=0.5)


# ------------------------------------------------------------------ the command
def _forecast(argv, capsys):
    from pinowave.cli import main

    code = main(["forecast", *map(str, argv)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_forecast_command_writes_fields_zone_and_point_series(trained_run, tmp_path, capsys):  # noqa: F811
    model = trained_run.result.best_checkpoint
    out = tmp_path / "forecast.h5"
    at = f"{40 * DX / 4:g},{NX * DX / 2:g}"
    code, stdout, stderr = _forecast(
        ["--model", model, "--input", trained_run.store, "--out", out, "--horizon", 5, "--at", at, "--split", "test"], capsys
    )
    assert code == 0, stderr
    assert "wrote 3 forecasts" in stdout
    with h5py.File(out, "r") as file:
        assert file["eta"].shape == (3, NX, 10)  # 5 s at dt 0.5
        assert file["zone"].shape == (3, NX, 10) and file["zone"][()].any()
        assert file["point_eta"].shape == (3, 2, 10)
        np.testing.assert_allclose(file["point_x"][()], [80.0, 128.0])
        assert np.isfinite(file["eta"][()]).all()
        assert file.attrs["order"] == 3  # DEFAULT_FORECAST_ORDER
    assert not out.with_name(out.name + ".part").exists()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--horizon", -5], "--horizon must be a positive"),
        (["--at", "1e5"], "--at 100000 m is off the grid"),
        (["--score", "true"], "eta_future"),
        (["--state_time", 3.3], "--state_time 3.3 s is not a time of the model's grid"),
        (["--experiment", "x"], "--experiment logs the forecast scores"),
        (["--horizon", "soon"], "--horizon: expected a float. Got value: soon"),
    ],
)
def test_bad_forecast_input_is_one_line_and_writes_nothing(trained_run, tmp_path, capsys, options, message):  # noqa: F811
    out = tmp_path / "forecast.h5"
    code, _, stderr = _forecast(
        ["--model", trained_run.result.best_checkpoint, "--input", trained_run.store, "--out", out, *options], capsys
    )
    assert code == 2
    assert len(stderr.strip().splitlines()) == 1 and message in stderr
    assert list(tmp_path.iterdir()) == []


def test_scores_against_the_recorded_future_and_the_baselines(trained_run, tmp_path, capsys):  # noqa: F811
    store = write_store(tmp_path / "future.h5", future_steps=20)
    out = tmp_path / "results" / "scored.h5"  # a folder that does not exist yet
    code, stdout, stderr = _forecast(
        ["--model", trained_run.result.best_checkpoint, "--input", store, "--out", out, "--horizon", 8,
         "--split", "test", "--score", "true", "--tracking_uri", trained_run.tracking_uri, "--experiment", "forecasts"],
        capsys,
    )
    assert code == 0, stderr
    assert "reconstruction SSP(eta) of the same samples" in stdout
    table = np.genfromtxt(out.with_name(out.name + ".skill.csv"), delimiter=",", names=True)
    assert table["horizon_s"][0] == pytest.approx(0.5) and table["horizon_s"][-1] == pytest.approx(8.0)
    early = table["samples_in_zone"] > 0
    # the seas are linear and the stretch short: from the true state, the zone is predicted
    assert np.nanmax(table["ssp_true_state"][early][:4]) < 0.1
    # a frozen snapshot is no forecast
    assert np.nanmean(table["ssp_persistence"][early]) > 3 * np.nanmean(table["ssp_true_state"][early][:4])
    for suffix in (".skill.png", ".panel.png"):
        assert out.with_name(out.name + suffix).stat().st_size > 1000

    from mlflow import MlflowClient

    client = MlflowClient(trained_run.tracking_uri)
    experiment = client.get_experiment_by_name("forecasts")
    (run,) = client.search_runs([experiment.experiment_id])
    history = client.get_metric_history(run.info.run_id, "forecast/ssp_true_state")
    assert [m.step for m in history][:3] == [0, 1, 2] or [m.step for m in history][:3] == [1, 2, 3]
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"
    assert {a.path for a in client.list_artifacts(run.info.run_id)} >= {"scored.h5.skill.csv", "scored.h5.panel.png"}

    # a skill table left from an earlier run is refused before any work, in one line
    out.unlink()
    code, _, stderr = _forecast(
        ["--model", trained_run.result.best_checkpoint, "--input", store, "--out", out, "--horizon", 8,
         "--split", "test", "--score", "true"],
        capsys,
    )
    assert code == 2 and len(stderr.strip().splitlines()) == 1
    assert "scored.h5.skill.csv: already exists" in stderr and not out.exists()


def test_a_refined_forecast_propagates_the_refined_reconstruction(trained_run, tmp_path, capsys):  # noqa: F811
    """``--refine_steps`` refines each reconstruction on its own loss before the HOSM run, so
    the forecast changes with it (the refinement itself: tests/test_refinement.py)."""
    model = trained_run.result.best_checkpoint
    outputs = {}
    for steps in (0, 8):
        out = tmp_path / f"forecast{steps}.h5"
        code, _, stderr = _forecast(
            ["--model", model, "--input", trained_run.store, "--out", out, "--horizon", 2, "--split", "test",
             "--refine_steps", steps], capsys,
        )
        assert code == 0, stderr
        with h5py.File(out, "r") as file:
            outputs[steps] = file["eta"][()]
    assert not np.allclose(outputs[0], outputs[8]) and np.isfinite(outputs[8]).all()
