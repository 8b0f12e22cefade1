"""The sensor cases are declared once (pinowave.sensors.cases); every layer reads them there."""

from typing import get_args

import pytest
import torch

from pinowave.data.layout import CASE_FIELDS
from pinowave.models import PINO
from pinowave.models.errors import PINOError
from pinowave.sensors import BUOY, CASE_NAMES, RADAR, SENSOR_CASES, CaseName, SensorInputError, sensor_case


def test_the_config_type_lists_every_case():
    assert get_args(CaseName) == CASE_NAMES == ("buoy", "radar")
    assert {name: case.fields for name, case in SENSOR_CASES.items()} == CASE_FIELDS


def test_unknown_case_is_one_line():
    with pytest.raises(SensorInputError, match=r"^case must be one of \('buoy', 'radar'\), got 'sonar'$"):
        sensor_case("sonar")
    with pytest.raises(PINOError, match="^PINO case must be one of"):
        PINO("sonar", n_sensors=3, nx=16, nt=12, layers=1, modes=4, width=2, padding=2)
    assert sensor_case(RADAR) is RADAR


@pytest.mark.parametrize("case", [BUOY, RADAR], ids=lambda case: case.name)
def test_input_shape_and_lifting_follow_the_sparse_axis(case):
    nx, nt, n_sensors = 16, 12, 3
    shape = case.input_shape(nx, nt, n_sensors)
    assert shape[case.sensor_dim] == n_sensors
    dense = shape[1 - case.sensor_dim]
    assert dense == (nt if case.sparse_axis == "x" else nx)
    measurements = torch.randn(2, *shape)
    last = case.sensors_last(measurements)
    assert last.shape[-1] == n_sensors and torch.equal(case.sensors_last(last), measurements)
    # lifting the sensor axis to its grid axis gives a field on (nx, nt)
    lifted = torch.randn(2, dense, case.lifted_length(nx, nt))
    assert case.sensors_last(lifted).shape == (2, nx, nt)
    model = PINO(case.name, n_sensors=n_sensors, nx=nx, nt=nt, layers=1, modes=4, width=2, padding=2)
    assert model.input_shape == shape and model(measurements).shape == (2, nx, nt)


@pytest.mark.parametrize("case", [BUOY, RADAR], ids=lambda case: case.name)
def test_subsampling_keeps_every_sensor(case):
    nx, nt, n_sensors = 20, 12, 4
    full = torch.arange(nx * nt * n_sensors, dtype=torch.float32)
    sample = full[: n_sensors * (nt if case.sparse_axis == "x" else nx)].reshape(case.input_shape(nx, nt, n_sensors))
    kept = case.subsample_input(sample, 2, 3)
    assert kept.shape[case.sensor_dim] == n_sensors
    assert kept.shape == case.input_shape(nx // 2, nt // 3, n_sensors)


def test_the_radar_case_is_calibrated_by_a_buoy_and_the_buoy_case_by_its_input():
    assert BUOY.calibration_field is None and RADAR.calibration_field in RADAR.fields
    assert BUOY.input_field == "buoy_eta" and RADAR.input_field == "radar_intensity"
    assert (BUOY.paper_case, RADAR.paper_case) == ("A", "B")
