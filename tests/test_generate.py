"""Generation config validation, the design (seeds, split), and ``pinowave generate`` end to end."""

from __future__ import annotations

import collections
import io
import json
import math
import re
from pathlib import Path
from typing import NamedTuple

import h5py
import numpy as np
import pytest
import torch
import yaml
from _training_fixtures import merged
from test_store import assert_same_h5_content

from pinowave.cli import main as cli_main
from pinowave.data import generate
from pinowave.data.config import ConfigError, GenerationConfig
from pinowave.data.generate import (
    generate_dataset,
    load_config,
    plan_batches,
    plan_samples,
    sample_seeds,
    stratified_split,
)
from pinowave.data.layout import StoreError
from pinowave.data.reader import WaveStore
from pinowave.metrics import ssp
from pinowave.sensors import buoy_indices, shadow_mask

# A tiny but physical design: 640 m periodic domain of 64 points (dx = 10 m), 60 saved,
# 40 steps of 0.5 s, 2 Lp x 2 epsilon x 2 samples = 8 samples in batches of 2.
TINY = {
    "grid": {"domain_length": 640.0, "n_points": 64, "saved_points": 60, "dt_out": 0.5, "n_steps_out": 40},
    "sea_states": {"peak_wavelengths": [100.0, 150.0], "steepnesses": [0.03, 0.08], "samples_per_combination": 2},
    "physics": {"relaxation_periods": 2.0, "ramp_periods": 0.5},
    "sensors": {"n_buoys": 3, "radar": {"antenna_height": 25.0, "interval": 2.0}},
    "batch_size": 2,
}


def _write_yaml(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module", autouse=True)
def _one_torch_thread():
    # Tiny FFTs only lose from intra-op threads, badly so on a shared machine.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def tiny_config() -> GenerationConfig:
    return GenerationConfig.from_dict(TINY, "tiny")


@pytest.fixture(scope="module")
def tiny_reference(tmp_path_factory, tiny_config) -> Path:
    """One uninterrupted run, shared by the tests that compare against it."""
    path = tmp_path_factory.mktemp("reference") / "tiny.h5"
    generate_dataset(tiny_config, path, progress=False)
    return path


# ---------------------------------------------------------------- config


def test_paper_config_is_the_paper_design():
    config = load_config("paper")
    assert config == load_config(generate.CONFIG_DIR / "paper.yaml")
    assert config.n_samples == 1056
    assert config.sea_states.peak_wavelengths == tuple(float(v) for v in range(100, 201, 10))
    assert config.sea_states.steepnesses == (0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09, 0.1, 0.11, 0.12, 0.13)
    assert config.grid.dx == pytest.approx(3.90625)
    assert config.buoy_grid_indices() == buoy_indices(500).tolist()
    assert config.calibration_grid_index() == 249
    assert config.calibration_grid_index() * config.grid.dx == pytest.approx(973.61, abs=1.0)
    assert GenerationConfig.from_json(config.to_json()) == config


def test_quickstart_config_fits_the_pino_padding():
    config = load_config("quickstart")
    layout = generate.store_layout(config, plan_samples(config))
    assert 116 <= layout.grid.nx <= 244 and 116 <= layout.grid.nt <= 244
    assert 10 <= config.n_samples <= 100


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"depth": -5.0}, "depth = -5.0: must be a positive number"),
        ({"depth": 0}, "depth = 0.0: must be a positive"),
        ({"sea_states": {"steepnesses": [0.05, 0.25]}}, r"sea_states.steepnesses = 0.25: must lie in \(0, 0.2\]"),
        ({"sea_states": {"steepnesses": [0.0]}}, r"sea_states.steepnesses = 0.0: must lie in \(0, 0.2\]"),
        (
            {"sea_states": {"peak_wavelengths": [60.0]}},
            "peak_wavelengths = 60.0: not resolved by the grid: fewer than 8 points",
        ),
        ({"sea_states": {"peak_wavelengths": [700.0]}}, "peak_wavelengths = 700.0: longer than the domain"),
        ({"sea_states": {"peak_wavelengths": {"start": 100, "stop": 150, "step": 20}}}, "not a whole number of steps"),
        (
            {"sensors": {"buoy_positions": [100.0, 900.0]}},
            r"sensors.buoy_positions = 900.0: outside the saved window \[0, 590\] m",
        ),
        ({"sensors": {"buoy_positions": [-1.0]}}, "sensors.buoy_positions = -1.0: outside the saved window"),
        ({"sensors": {"n_buoys": 40}}, "sensors.n_buoys = 40: more buoys than points in the central region"),
        (
            {"sensors": {"radar": {"interval": 0.75}}},
            "sensors.radar.interval = 0.75: not a multiple of the output step grid.dt_out = 0.5 s",
        ),
        ({"physics": {"max_wavenumber_factor": 0.5}}, "physics.max_wavenumber_factor = 0.5: must be a number > 1"),
        ({"physics": {"dt": 0.3}}, "grid.dt_out = 0.5: not a multiple of the HOSM step physics.dt = 0.3 s"),
        ({"physics": {"steep_dt": 0.25}}, "physics.steep_from = None: must be set together with physics.steep_dt"),
        ({"physics": {"steep_from": 0.1}}, "physics.steep_dt = None: must be set together with physics.steep_from"),
        ({"physics": {"steep_order": 6}}, "physics.steep_from = None: must be set together with physics.steep_order"),
        ({"physics": {"steep_order": 0, "steep_from": 0.1}}, "physics.steep_order = 0: must be an integer >= 1"),
        (
            {"physics": {"steep_order_from": 0.05}},
            "physics.steep_order = None: must be set together with physics.steep_order_from",
        ),
        (
            {"physics": {"steep_order": 6, "steep_order_from": 0.05, "steep_from": 0.1}},
            "physics.steep_dt = None: must be set together with physics.steep_from",
        ),
        (
            {"physics": {"steep_order": 6, "steep_order_from": 0.0}},
            r"physics.steep_order_from = 0.0: must lie in \(0, 1\)",
        ),
        (
            {"physics": {"steep_dt": 0.3, "steep_from": 0.05}},
            "physics.steep_dt = 0.3: does not divide grid.dt_out = 0.5 s",
        ),
        (
            {"physics": {"dt": 0.25, "steep_dt": 0.5, "steep_from": 0.05}},
            "physics.steep_dt = 0.5: longer than physics.dt = 0.25 s",
        ),
        ({"physics": {"steep_dt": 0.25, "steep_from": 1.5}}, r"physics.steep_from = 1.5: must lie in \(0, 1\)"),
        ({"physics": {"steep_dt": -0.25, "steep_from": 0.1}}, "physics.steep_dt = -0.25: must be a positive number"),
        ({"grid": {"saved_points": 65}}, "grid.saved_points = 65: more than grid.n_points = 64"),
        ({"split": {"train": 0.7}}, "split = .*: fractions sum to 1.1, not 1"),
        (
            {"sensors": {"radar": {"antena_height": 30.0}}},
            "unknown key 'sensors.radar.antena_height'; did you mean 'antenna_height'",
        ),
        ({"batchsize": 4}, "unknown key 'batchsize'; did you mean 'batch_size'"),
        ({"grid": {"n_points": "many"}}, "grid.n_points = 'many': expected an integer"),
        ({"sensors": {"radar": {"antenna_height": 5.0}}}, "sensors.radar.antenna_height = 5.0: not above 2 Hs"),
        ({"physics": {"truncation": "fast"}}, "physics.truncation = 'fast': expected one of consistent, full"),
        ({"dtype": "float16"}, "dtype = 'float16': expected one of float32, float64"),
        ({"device": "toaster"}, "device = 'toaster': not a torch device"),
        ({"batch_size": 0}, "batch_size = 0: must be an integer >= 1"),
        ({"grid": {"future_horizon": -10.0}}, "grid.future_horizon = -10.0: must be a non-negative number"),
        (
            {"grid": {"future_horizon": 1.25}},
            "grid.future_horizon = 1.25: cannot be saved: not a multiple of the output step grid.dt_out = 0.5 s",
        ),
        (
            {"physics": {"stabilization": {"filter_strength": 0.0}}},
            r"physics.stabilization.filter_strength = 0.0: must lie in \(0, 700\]",
        ),
        (
            {"physics": {"stabilization": {"filter_order": 1.0}}},
            r"physics.stabilization.filter_order = 1.0: must lie in \[2, 100\]",
        ),
        (
            {"physics": {"stabilization": {"cutoff_ratio": 1.5}}},
            r"physics.stabilization.cutoff_ratio = 1.5: must lie in \(0, 1\)",
        ),
        (
            {"physics": {"stabilization": {"growth_tolerance": 0.0}}},
            r"physics.stabilization.growth_tolerance = 0.0: must lie in \(0, 1\] or be null",
        ),
        (
            {"physics": {"stabilization": {"levels": 0}}},
            r"physics.stabilization.levels = 0: must be an integer in \[1, 8\]",
        ),
        (
            {"physics": {"stabilization": {"enabled": "yes"}}},
            "physics.stabilization.enabled = 'yes': expected true or false",
        ),
        ({"physics": {"stabilization": {"strength": 3.0}}}, "unknown key 'physics.stabilization.strength'"),
    ],
)
def test_bad_config_is_refused_before_any_work(tmp_path, capsys, changes, message):
    config_path = _write_yaml(tmp_path / "bad.yaml", merged(TINY, changes))
    with pytest.raises(ConfigError, match=message):
        GenerationConfig.from_yaml(config_path)
    out = tmp_path / "out.h5"
    assert generate.main(["--config", str(config_path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and f"{config_path}: " in err
    assert not list(tmp_path.glob("out.h5*")), "nothing may be written for a bad config"


def test_bad_yaml_and_arguments(tmp_path, capsys):
    broken = tmp_path / "broken.yaml"
    broken.write_text("grid: [1, 2\n")
    assert generate.main(["--config", str(broken), "--out", str(tmp_path / "a.h5")]) == 2
    assert "not valid YAML" in capsys.readouterr().err
    assert generate.main(["--config", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "a.h5")]) == 2
    assert "no such config file" in capsys.readouterr().err
    assert generate.main(["--config", "paper"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err
    assert generate.main(["--config", "paper", "--out", "x.h5", "--batch_size", "zero"]) == 2
    assert "--batch_size = zero: not of type PositiveInt" in capsys.readouterr().err
    assert generate.main(["--help"]) == 0
    assert "--overwrite" in capsys.readouterr().out


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_unavailable_device_is_a_config_error(tmp_path, capsys):
    config_path = _write_yaml(tmp_path / "tiny.yaml", TINY)
    assert generate.main(["--config", str(config_path), "--out", str(tmp_path / "a.h5"), "--device", "cuda"]) == 2
    assert "CUDA is not available" in capsys.readouterr().err
    assert not list(tmp_path.glob("a.h5*"))


# ---------------------------------------------------------------- design: split, seeds, batches


def test_paper_split_is_stratified_634_211_211():
    samples = plan_samples(load_config("paper"))
    assert collections.Counter(s.split for s in samples) == {0: 634, 1: 211, 2: 211}
    per_stratum = collections.defaultdict(collections.Counter)
    for sample in samples:
        per_stratum[(sample.peak_wavelength, sample.steepness)][sample.split] += 1
    assert len(per_stratum) == 132
    for counts in per_stratum.values():
        assert 4 <= counts[0] <= 5 and 1 <= counts[1] <= 2 and 1 <= counts[2] <= 2


@pytest.mark.parametrize("sizes", [[8] * 13, [5, 7, 3, 10, 1, 1, 6], [20]])
@pytest.mark.parametrize("fractions", [(0.6, 0.2, 0.2), (0.5, 0.5, 0.0), (0.34, 0.33, 0.33)])
def test_stratified_split_properties(sizes, fractions):
    strata = [label for label, size in enumerate(sizes) for _ in range(size)]
    split = stratified_split(strata, fractions, seed=3)
    n = len(strata)
    totals = np.bincount(split, minlength=3)
    assert totals.sum() == n
    np.testing.assert_array_less(np.abs(totals - np.asarray(fractions) * n), 1.0 + 1e-9)
    for label, size in enumerate(sizes):
        counts = np.bincount(split[np.asarray(strata) == label], minlength=3)
        # each stratum within one sample of its share (at most one extra per split and stratum)
        assert np.all(counts >= np.floor(np.asarray(fractions) * size + 1e-9) - 1e-9)
        assert np.all(counts <= np.ceil(np.asarray(fractions) * size - 1e-9) + 1)
    assert np.array_equal(split, stratified_split(strata, fractions, seed=3))


def test_split_seed_changes_assignment_not_counts():
    strata = [i // 8 for i in range(96)]
    a, b = stratified_split(strata, (0.6, 0.2, 0.2), 0), stratified_split(strata, (0.6, 0.2, 0.2), 1)
    assert not np.array_equal(a, b)
    assert np.array_equal(np.bincount(a), np.bincount(b))


def test_seeds_are_distinct_and_independent_of_the_rest_of_the_design():
    paper = plan_samples(load_config("paper"))
    seeds = [s.seed for s in paper]
    assert len(set(seeds)) == len(seeds)
    smaller = GenerationConfig.from_dict({"sea_states": {"peak_wavelengths": [150.0], "steepnesses": [0.05]}})
    for sample in plan_samples(smaller):
        twin = next(
            s for s in paper if (s.peak_wavelength, s.steepness, s.replicate) == (150.0, 0.05, sample.replicate)
        )
        assert (sample.seed, sample.noise_seed) == (twin.seed, twin.noise_seed)
    assert sample_seeds(0, 150.0, 0.05, 0) != sample_seeds(1, 150.0, 0.05, 0)


def test_batches_share_a_peak_wavelength(tiny_config):
    samples = plan_samples(tiny_config)
    batches = plan_batches(tiny_config, samples)
    assert sorted(s.index for batch in batches for s in batch) == list(range(len(samples)))
    for batch in batches:
        assert len(batch) <= tiny_config.batch_size and len({s.peak_wavelength for s in batch}) == 1


def test_steep_seas_take_their_own_step_and_the_others_are_untouched(tiny_config, tiny_reference, tmp_path):
    # TINY's steps: the default 0.5 / 3 s for every sea; here eps >= 0.05 takes 0.125 s.
    config = GenerationConfig.from_dict(merged(TINY, {"physics": {"steep_dt": 0.125, "steep_from": 0.05}}), "steep")
    samples = plan_samples(config)
    batches = plan_batches(config, samples)
    assert sorted(s.index for batch in batches for s in batch) == list(range(len(samples)))
    for batch in batches:
        assert len({config.physics.time_step(s.steepness) for s in batch}) == 1
    assert config.physics.time_step(0.08) == 0.125 and config.physics.time_step(0.03) is None
    with pytest.raises(ValueError, match="one HOSM step"):
        generate.simulate_periodic(config, [s for s in samples if s.peak_wavelength == 100.0])

    path = generate_dataset(config, tmp_path / "steep.h5", progress=False).path
    finer, reference = WaveStore(path), WaveStore(tiny_reference)
    for sample in samples:
        eta, eta_reference = finer.read(sample.index, "eta")["eta"], reference.read(sample.index, "eta")["eta"]
        if sample.steepness < 0.05:
            np.testing.assert_array_equal(eta, eta_reference)
        else:
            # another step, the same sea: they differ by the time-stepping error only
            difference = float(ssp(torch.from_numpy(eta).double(), torch.from_numpy(eta_reference).double()))
            assert 0 < difference < 1e-4


def test_steep_seas_take_their_own_order_as_a_run_of_that_order_would(tiny_reference, tmp_path):
    # eps >= 0.05 at HOSM order 6, the others at the default 4
    config = GenerationConfig.from_dict(merged(TINY, {"physics": {"steep_order": 6, "steep_from": 0.05}}), "order")
    assert config.physics.hosm_order(0.08) == 6 and config.physics.hosm_order(0.03) == 4
    assert config.physics.time_step(0.08) is None  # the step stays the default
    samples = plan_samples(config)
    for batch in plan_batches(config, samples):
        assert len({config.physics.hosm_order(s.steepness) for s in batch}) == 1
    with pytest.raises(ValueError, match="one HOSM step and one order"):
        generate.simulate_periodic(config, [s for s in samples if s.peak_wavelength == 100.0])

    mixed = WaveStore(generate_dataset(config, tmp_path / "mixed.h5", progress=False).path)
    all_six = GenerationConfig.from_dict(merged(TINY, {"physics": {"order": 6}}), "six")
    sixth, fourth = WaveStore(generate_dataset(all_six, tmp_path / "six.h5", progress=False).path), WaveStore(tiny_reference)
    for sample in samples:
        eta = mixed.read(sample.index, "eta")["eta"]
        same_order = sixth if sample.steepness >= 0.05 else fourth
        np.testing.assert_array_equal(eta, same_order.read(sample.index, "eta")["eta"])
        if sample.steepness >= 0.05:  # and the order changed the steep sea
            assert not np.array_equal(eta, fourth.read(sample.index, "eta")["eta"])


def test_the_order_and_the_step_take_their_own_steepness_thresholds():
    # the paper config's split: order 6 from eps 0.08, the finer step only from 0.10
    physics = {"dt": 0.25, "steep_dt": 0.125, "steep_from": 0.10, "steep_order": 6, "steep_order_from": 0.08}
    config = GenerationConfig.from_dict(
        merged(TINY, {"physics": physics, "sea_states": {"steepnesses": [0.03, 0.08, 0.12]}}), "split"
    )
    assert [config.physics.batch_key(eps) for eps in (0.03, 0.07, 0.08, 0.09, 0.10, 0.12)] == [
        (0.25, 4), (0.25, 4), (0.25, 6), (0.25, 6), (0.125, 6), (0.125, 6)
    ]  # fmt: skip
    # 0.02 + 6 * 0.01 is 0.07999999999999999 in floating point, and still counts as 0.08
    assert config.physics.hosm_order(0.02 + 6 * 0.01) == 6
    batches = plan_batches(config, plan_samples(config))
    assert len(batches) == 6  # 2 Lp x 3 (step, order) pairs
    for batch in batches:
        assert len({config.physics.batch_key(s.steepness) for s in batch}) == 1
    # the worker pool starts the longest batch first: a finer step and a higher order cost
    # more, and so does the longer relaxation (20 Tp) of the longer waves
    cost = {
        (b[0].peak_wavelength, config.physics.batch_key(b[0].steepness)): generate.estimated_batch_cost(config, b)
        for b in batches
    }
    assert cost[150.0, (0.125, 6)] > cost[150.0, (0.25, 6)] > cost[150.0, (0.25, 4)]
    assert cost[150.0, (0.25, 4)] > cost[100.0, (0.25, 4)]
    # without its own threshold the order follows the step's
    shared = GenerationConfig.from_dict(
        merged(TINY, {"physics": {"steep_dt": 0.125, "steep_from": 0.10, "steep_order": 6}}), "shared"
    )
    assert shared.physics.hosm_order(0.09) == 4 and shared.physics.hosm_order(0.10) == 6


# ---------------------------------------------------------------- end to end


def test_generated_file_contents(tiny_config, tiny_reference):
    store = WaveStore(tiny_reference)
    samples = plan_samples(tiny_config)
    assert len(store) == len(samples) == 8
    assert store.cases == {"buoy", "radar"} and store.has_ground_truth
    assert store.grid.nx == 60 and store.grid.nt == 40 and store.grid.dx == pytest.approx(10.0)
    assert store.radar.t.tolist() == [2.0 * j for j in range(10)]
    np.testing.assert_array_equal(store.metadata.seed, [s.seed for s in samples])
    np.testing.assert_array_equal(store.metadata.split, [s.split for s in samples])
    np.testing.assert_allclose(store.metadata.hs, [s.steepness * s.peak_wavelength / math.pi for s in samples])
    assert (
        np.bincount(store.metadata.split, minlength=3).tolist()
        == np.bincount([s.split for s in samples], minlength=3).tolist()
    )
    assert store.generator_config == json.loads(tiny_config.to_json())
    x = torch.as_tensor(store.grid.x)
    for i in range(len(store)):
        sample = store.read(i, check_finite=True)
        eta = sample["eta"]
        np.testing.assert_array_equal(sample["buoy_eta"], eta[store.buoy_index])
        np.testing.assert_array_equal(sample["calibration_eta"], eta[store.calibration_index])
        xi = sample["radar_intensity"]
        assert xi.shape == (60, 10) and xi.min() >= 0.0 and xi.max() <= 1.0
        dark = shadow_mask(torch.as_tensor(eta[:, ::4], dtype=torch.float64), x, antenna_height=25.0).numpy()
        assert (xi[dark] == 0).all()
        # Hs of the saved, nonlinearly evolved field stays close to the requested one
        hs_saved = 4.0 * eta.std()
        assert hs_saved == pytest.approx(store.metadata.hs[i], rel=0.15)
        k_p = 2 * math.pi / store.metadata.peak_wavelength[i]
        assert k_p * hs_saved / 2 == pytest.approx(store.metadata.steepness[i], rel=0.15)


def test_xarray_reads_generated_file(tiny_reference):
    xr = pytest.importorskip("xarray")
    with xr.open_dataset(tiny_reference, engine="h5netcdf") as dataset:
        assert dataset["x"].attrs["units"] == "m" and dataset["t"].attrs["units"] == "s"
        assert dataset["eta"].dims == ("sample", "x", "t")
        np.testing.assert_array_equal(dataset["eta"].values[3], WaveStore(tiny_reference).read(3, "eta")["eta"])


def test_generation_is_deterministic(tmp_path, tiny_config, tiny_reference):
    again = tmp_path / "again.h5"
    torch.set_num_threads(2)
    try:
        generate_dataset(tiny_config, again, progress=False, threads=1)
        assert torch.get_num_threads() == 2, "the caller's thread setting is restored"
    finally:
        torch.set_num_threads(1)
    assert_same_h5_content(tiny_reference, again)


def test_interrupted_run_resumes_to_identical_file(tmp_path, monkeypatch, tiny_config, tiny_reference):
    real_simulate = generate.simulate
    calls = []

    def crash_on_third_batch(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt("simulated Ctrl-C")
        return real_simulate(*args, **kwargs)

    config_path = _write_yaml(tmp_path / "tiny.yaml", TINY)
    out = tmp_path / "tiny.h5"
    monkeypatch.setattr(generate, "simulate", crash_on_third_batch)
    assert cli_main(["generate", "--config", str(config_path), "--out", str(out), "--quiet", "--workers", "1"]) == 130
    assert not out.exists() and Path(f"{out}.part").exists()
    monkeypatch.setattr(generate, "simulate", real_simulate)
    report = generate_dataset(config_path, out, progress=False)
    assert report.n_resumed == 4 and report.n_written == 8
    assert not Path(f"{out}.part").exists()
    assert_same_h5_content(tiny_reference, out)
    assert out.read_bytes() == tiny_reference.read_bytes()  # byte for byte, not only in content


def test_partial_file_of_another_config_is_refused(tmp_path, monkeypatch, capsys):
    out = tmp_path / "tiny.h5"

    def crash(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(generate, "simulate", crash)
    first = _write_yaml(tmp_path / "a.yaml", TINY)
    assert generate.main(["--config", str(first), "--out", str(out), "--quiet", "--workers", "1"]) == 130
    second = _write_yaml(tmp_path / "b.yaml", merged(TINY, {"sea_states": {"base_seed": 7}}))
    capsys.readouterr()
    assert generate.main(["--config", str(second), "--out", str(out), "--quiet", "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert "generator config key sea_states.base_seed is 0 there, 7 now" in err and err.count("\n") == 1
    assert generate.main(["--config", str(first), "--out", str(out), "--quiet", "--batch_size", "4"]) == 2
    assert "batch_size is 2 there, 4 now" in capsys.readouterr().err


def test_existing_output_needs_overwrite(tmp_path, capsys, tiny_reference):
    out = tmp_path / "tiny.h5"
    out.write_bytes(tiny_reference.read_bytes())
    config_path = _write_yaml(tmp_path / "tiny.yaml", TINY)
    assert generate.main(["--config", str(config_path), "--out", str(out), "--quiet", "--workers", "1"]) == 2
    assert "already exists; pass --overwrite" in capsys.readouterr().err
    with pytest.raises(StoreError, match="already exists"):
        generate_dataset(config_path, out, progress=False)


def _initial_elevation(sample):
    """The linear sea ``simulate`` starts ``sample`` of the TINY config from (64 points of 10 m)."""
    eta0, _ = generate.linear_sea_state(
        sample.peak_wavelength, sample.steepness, nx=64, dx=10.0, depth=500.0, seed=sample.seed
    )
    return eta0


def _diverge_at_levels(monkeypatch, victim, levels):
    """Make ``simulate`` report ``victim`` as diverged (at t = 12.5 s) at the given stabilisation levels.

    The level of a call is read off its spectral filter (None: level 0, then decreasing cutoffs).
    """
    real_simulate = generate.simulate
    victim_eta0 = _initial_elevation(victim)
    cutoffs = []

    def diverge_victim(eta0, phis0, **kwargs):
        run = real_simulate(eta0, phis0, **kwargs)
        spectral_filter = kwargs.get("spectral_filter")
        if spectral_filter is not None and spectral_filter.cutoff not in cutoffs:
            cutoffs.append(spectral_filter.cutoff)
        level = 0 if spectral_filter is None else 1 + sorted(cutoffs, reverse=True).index(spectral_filter.cutoff)
        matches = [i for i in range(eta0.shape[0]) if torch.allclose(eta0[i], victim_eta0)]
        if matches and level in levels:
            run.diverged[matches] = True
            run.divergence_time[matches] = 12.5
            run.eta[matches] = math.nan
        return run

    monkeypatch.setattr(generate, "simulate", diverge_victim)


def test_diverged_sample_is_stabilised_and_recorded(tmp_path, monkeypatch, tiny_config, tiny_reference):
    samples = plan_samples(tiny_config)
    victim = samples[5]
    _diverge_at_levels(monkeypatch, victim, levels={0})
    out = tmp_path / "tiny.h5"
    report = generate_dataset(tiny_config, out, progress=False)
    assert report.n_written == 8 and not report.dropped
    store, reference = WaveStore(out), WaveStore(tiny_reference)
    expected_levels = np.zeros(8, dtype=np.int8)
    expected_levels[victim.index] = 1
    np.testing.assert_array_equal(store.stabilization_level, expected_levels)
    np.testing.assert_array_equal(reference.stabilization_level, np.zeros(8, dtype=np.int8))
    assert store.energy_removed[victim.index] > 0
    assert np.all(np.delete(store.energy_removed, victim.index) == 0)
    for i in range(8):
        ours, theirs = store.read(i, "eta")["eta"], reference.read(i, "eta")["eta"]
        if i == victim.index:
            # the filtered re-run differs from the all-mode run (on this tiny grid the largest
            # wavenumber is only 7 k_p, so the filter reaches into the spectral tail)
            assert 0 < np.abs(ours - theirs).max() < 0.15 * np.abs(theirs).max()
        else:
            # every other sample, its batch partner included, is the all-mode run bit for bit
            np.testing.assert_array_equal(ours, theirs)


class _SimulateCall(NamedTuple):
    filtered: bool
    start_time: float
    n_outputs: int
    batch: int
    filter_start: torch.Tensor | None


def _blow_up_all_mode_runs(monkeypatch, blow_ups):
    """Make the all-mode (unfiltered) run of each sample in ``blow_ups`` blow up at that output.

    Args:
        blow_ups: PlannedSample -> index of the first non-finite output of its all-mode run,
            counted in the ``t_out`` of the call (the record's start on, relaxation excluded).

    Returns:
        The list that every later ``simulate`` call is appended to, as a ``_SimulateCall``.
    """
    real_simulate = generate.simulate
    initial = [(_initial_elevation(sample), output) for sample, output in blow_ups.items()]
    calls = []

    def blow_up(eta0, phis0, **kwargs):
        run = real_simulate(eta0, phis0, **kwargs)
        filtered = kwargs.get("spectral_filter") is not None
        batch = eta0.shape[0]
        start_time, n_outputs = kwargs["start_time"], len(kwargs["t_out"])
        calls.append(_SimulateCall(filtered, start_time, n_outputs, batch, kwargs.get("filter_start")))
        for row in range(batch) if not filtered else ():
            for eta, output in initial:
                if torch.allclose(eta0[row], eta):
                    run.diverged[row] = True
                    run.divergence_time[row] = float(kwargs["t_out"][output])
                    run.eta[row, :, output:] = math.nan
        return run

    monkeypatch.setattr(generate, "simulate", blow_up)
    return calls


def test_samples_that_diverge_in_their_record_are_the_all_mode_run_up_to_their_last_passed_check(
    tmp_path, monkeypatch, tiny_config, tiny_reference
):
    samples = plan_samples(tiny_config)
    victim = samples[5]
    batch = next(batch for batch in plan_batches(tiny_config, samples) if victim in batch)
    partner = next(s for s in batch if s is not victim)
    # blow-ups at outputs 20 and 30 of the record (both samples of one batch)
    calls = _blow_up_all_mode_runs(monkeypatch, {victim: 20, partner: 30})
    out = tmp_path / "tiny.h5"
    report = generate_dataset(tiny_config, out, progress=False)
    assert report.n_written == 8 and not report.dropped
    relaxation = tiny_config.physics.relaxation_periods * generate.peak_period(150.0, 500.0)
    # energy checks every 4 s = 8 outputs: the last ones before the blow-ups are outputs 16 and 24
    assert round(generate.ENERGY_CHECK_INTERVAL / tiny_config.grid.dt_out) == 8
    last_sound = {victim.index: 16, partner.index: 24}
    # one filtered re-run of the two, from output 16, each filtered from its own last check on
    filtered = [call for call in calls if call.filtered]
    assert len(filtered) == 1
    start_time, n_outputs, filter_start = filtered[0].start_time, filtered[0].n_outputs, filtered[0].filter_start
    assert start_time == pytest.approx(relaxation + 16 * 0.5) and n_outputs == 40 - 16
    assert sorted(filter_start.tolist()) == pytest.approx(sorted(relaxation + 0.5 * k for k in last_sound.values()))
    store, reference = WaveStore(out), WaveStore(tiny_reference)
    for index, last in last_sound.items():
        assert store.stabilization_level[index] == 1 and store.energy_removed[index] > 0
        ours, theirs = store.read(index, "eta")["eta"], reference.read(index, "eta")["eta"]
        scale = np.abs(theirs).max()
        # the all-mode run up to its last passed check, bit for bit; the filter's effect grows from there
        np.testing.assert_array_equal(ours[:, : last + 1], theirs[:, : last + 1])
        assert np.abs(ours[:, last + 1 : last + 3] - theirs[:, last + 1 : last + 3]).max() < np.abs(
            ours[:, -2:] - theirs[:, -2:]
        ).max()
        assert 0 < np.abs(ours - theirs).max() < 0.15 * scale
    for i in range(8):
        if i not in last_sound:
            np.testing.assert_array_equal(store.read(i, "eta")["eta"], reference.read(i, "eta")["eta"])


def test_a_sample_that_diverges_in_its_future_keeps_its_all_mode_record(tmp_path, monkeypatch):
    config = GenerationConfig.from_dict(merged(TINY, {"grid": {"future_horizon": 5.0}}), "future")
    reference_path = tmp_path / "all_modes.h5"
    generate_dataset(config, reference_path, progress=False)
    samples = plan_samples(config)
    victim = samples[5]
    n_record = config.grid.n_steps_out
    calls = _blow_up_all_mode_runs(monkeypatch, {victim: n_record + 3})
    out = tmp_path / "future.h5"
    report = generate_dataset(config, out, progress=False)
    assert report.n_written == 8 and not report.dropped
    relaxation = config.physics.relaxation_periods * generate.peak_period(150.0, 500.0)
    # one filtered re-run, of the victim alone, from its last energy check before the blow-up
    # at output 43 (checks every 8 outputs): output 40, the future's first
    filtered = [call for call in calls if call.filtered]
    assert [(call.start_time, call.n_outputs, call.batch) for call in filtered] == [
        (pytest.approx(relaxation + 40 * 0.5), 10, 1)
    ]
    store, reference = WaveStore(out), WaveStore(reference_path)
    assert store.stabilization_level[victim.index] == 1 and store.energy_removed[victim.index] > 0
    ours, theirs = store.read(victim.index), reference.read(victim.index)
    for name in ("eta", "phis", "buoy_eta", "radar_intensity", "calibration_eta"):
        np.testing.assert_array_equal(ours[name], theirs[name], err_msg=name)  # the all-mode record
    future, all_modes = ours["eta_future"], theirs["eta_future"]
    scale = np.abs(all_modes).max()
    np.testing.assert_array_equal(future[:, 0], all_modes[:, 0])
    assert np.abs(future[:, 1:3] - all_modes[:, 1:3]).max() < np.abs(future[:, -2:] - all_modes[:, -2:]).max()
    assert 0 < np.abs(future - all_modes).max() < 0.15 * scale
    for i in range(8):
        if i != victim.index:
            for name, values in store.read(i).items():
                np.testing.assert_array_equal(values, reference.read(i)[name], err_msg=f"{i} {name}")


def test_diverged_samples_are_dropped_and_reported(tmp_path, monkeypatch, capsys, tiny_config, tiny_reference):
    samples = plan_samples(tiny_config)
    victim = samples[5]
    _diverge_at_levels(monkeypatch, victim, levels=set(range(9)))
    out = tmp_path / "tiny.h5"
    report = generate_dataset(tiny_config, out, progress=True)
    assert [s.index for s, _ in report.dropped] == [victim.index]
    err = capsys.readouterr().err
    assert f"dropped sample Lp = 150 m, epsilon = {victim.steepness:g}, seed = {victim.seed}" in err
    store, reference = WaveStore(out), WaveStore(tiny_reference)
    assert len(store) == 7 and victim.seed not in store.metadata.seed
    kept = [s.index for s in samples if s.index != victim.index]
    np.testing.assert_array_equal(store.metadata.split, reference.metadata.split[kept])
    levels = tiny_config.physics.stabilization_levels(tiny_config.grid, 150.0)
    assert levels == 3
    with h5py.File(out, "r") as file:
        record = json.loads(file.attrs["dropped_samples"])
    assert record == [
        {
            "peak_wavelength": 150.0,
            "steepness": victim.steepness,
            "seed": victim.seed,
            "reason": "simulation diverged at t = 12.50 s of simulated time (relaxation included), "
            "also with stabilisation levels 1 to 3",
        }
    ]
    # the others of the victim's batch are untouched (the victim was frozen, not re-run around)
    partner = next(s for s in plan_batches(tiny_config, samples) if victim in s)
    for sample in partner:
        if sample is not victim:
            new_index = kept.index(sample.index)
            np.testing.assert_array_equal(store.read(new_index, "eta")["eta"], reference.read(sample.index, "eta")["eta"])
    np.testing.assert_array_equal(store.stabilization_level, np.zeros(7, dtype=np.int8))


@pytest.mark.parametrize(
    ("level", "by_series_of_order_8", "confirmed", "expected_diverged"),
    [
        (0, [5e-4, 2e-3], 8e-4, [False, False]),  # the 8th-order series' own error: untouched
        (0, [5e-4, 2e-3], 3e-3, [False, True]),  # the run's drift: stabilised
        (1, [5e-3, 2e-2], 3e-2, [False, True]),  # a filtered run: only a growth above 1e-2 counts
    ],
)
def test_an_energy_drift_is_confirmed_with_the_converged_series_before_it_counts(
    monkeypatch, tiny_config, level, by_series_of_order_8, confirmed, expected_diverged
):
    batch = plan_batches(tiny_config, plan_samples(tiny_config))[0]
    calls = []

    def measured(eta, phis, *, order=generate.ENERGY_SERIES_ORDER, **kwargs):
        calls.append((order, eta.shape[0]))
        values = by_series_of_order_8 if order == generate.ENERGY_SERIES_ORDER else [confirmed]
        # the change at each energy check: 0 at the first, then half of the largest, then it
        n_checks = len(range(0, eta.shape[-1], kwargs["stride"]))
        profile = torch.linspace(0.0, 1.0, n_checks, dtype=torch.float64)
        return torch.tensor(values[: eta.shape[0]], dtype=torch.float64)[:, None] * profile

    monkeypatch.setattr(generate, "energy_change", measured)
    run = generate.simulate_samples(tiny_config, batch, level=level)
    fields, diverged = run.fields, run.diverged
    assert diverged.tolist() == expected_diverged
    # only the sample above the tolerance pays for the converged series, and its value is recorded
    assert calls == [(generate.ENERGY_SERIES_ORDER, 2), (generate.ENERGY_CONFIRM_ORDER, 1)]
    np.testing.assert_allclose(fields["energy_drift"], [by_series_of_order_8[0], confirmed])
    if level == 0 and expected_diverged[1]:
        # a stabilised re-run goes on from the last energy check still within the tolerance
        checks = np.arange(0, 40, 8)
        passing = checks[confirmed * np.linspace(0.0, 1.0, checks.size) <= 1e-3]
        assert run.sound_until.tolist() == [-1, passing[-1]]


def test_the_last_passed_check_of_a_blown_up_run_is_judged_by_the_converged_series(monkeypatch, tiny_config):
    batch = plan_batches(tiny_config, plan_samples(tiny_config))[0][:2]
    real_simulate = generate.simulate
    blow_up = 30  # outputs from the record's start; energy checks at 0, 8, 16, 24, 32

    def blow_up_the_second(eta0, phis0, **kwargs):
        run = real_simulate(eta0, phis0, **kwargs)
        run.diverged[1] = True
        run.divergence_time[1] = float(kwargs["t_out"][blow_up])
        run.eta[1, :, blow_up:] = math.nan
        return run

    # the 8th-order series sees the tolerance (1e-3) crossed at the check of output 16, the
    # converged one only after the blow-up
    by_order = {
        generate.ENERGY_SERIES_ORDER: [0.0, 5e-4, 2e-3, 3e-3, 0.5],
        generate.ENERGY_CONFIRM_ORDER: [0.0, 2e-4, 5e-4, 8e-4, 0.5],
    }
    calls = []

    def measured(eta, phis, *, order=generate.ENERGY_SERIES_ORDER, **kwargs):
        calls.append((order, eta.shape[0]))
        profile = torch.tensor(by_order[order], dtype=torch.float64)
        rows = [torch.zeros_like(profile)] * (eta.shape[0] - 1) + [profile]
        return torch.stack(rows)

    monkeypatch.setattr(generate, "simulate", blow_up_the_second)
    monkeypatch.setattr(generate, "energy_change", measured)
    run = generate.simulate_samples(tiny_config, batch, level=0)
    assert run.diverged.tolist() == [False, True]
    assert calls == [(generate.ENERGY_SERIES_ORDER, 2), (generate.ENERGY_CONFIRM_ORDER, 1)]
    # the last check before the blow-up within the tolerance of the converged series
    assert run.sound_until.tolist() == [-1, 24]


def test_generated_samples_conserve_energy_untouched(tiny_reference):
    # the tiny design is gentle (epsilon <= 0.08): no stabilisation acts and the energy of
    # every sample is an invariant of its saved record
    store = WaveStore(tiny_reference)
    np.testing.assert_array_equal(store.stabilization_level, np.zeros(len(store), dtype=np.int8))
    np.testing.assert_array_equal(store.energy_removed, np.zeros(len(store)))
    assert np.all(store.energy_drift < 1e-3), store.energy_drift


def test_future_record_continues_the_record(tmp_path, tiny_config, tiny_reference):
    future = merged(TINY, {"grid": {"future_horizon": 5.0}})
    out = tmp_path / "future.h5"
    generate_dataset(GenerationConfig.from_dict(future, "future"), out, progress=False)
    longer = merged(TINY, {"grid": {"n_steps_out": 50}})
    longer_out = tmp_path / "longer.h5"
    generate_dataset(GenerationConfig.from_dict(longer, "longer"), longer_out, progress=False)
    store, reference, extended = WaveStore(out), WaveStore(tiny_reference), WaveStore(longer_out)
    assert store.has_future and not reference.has_future
    np.testing.assert_allclose(store.t_future, 20.0 + 0.5 * np.arange(10))
    for i in range(len(store)):
        sample = store.read(i)
        assert sample["eta_future"].shape == (60, 10)
        # the record is unchanged by simulating on, and the future is the continuation
        np.testing.assert_array_equal(sample["eta"], reference.read(i, "eta")["eta"])
        np.testing.assert_array_equal(sample["eta_future"], extended.read(i, "eta")["eta"][:, 40:])
        np.testing.assert_array_equal(sample["phis_future"], extended.read(i, "phis")["phis"][:, 40:])


def test_cli_uses_every_available_core_by_default(tmp_path, monkeypatch, tiny_config):
    seen = []

    def record_workers(config, jobs, workers, save):
        seen.append(workers)
        raise KeyboardInterrupt

    monkeypatch.setattr(generate, "_run_in_workers", record_workers)
    monkeypatch.setattr(generate, "available_cores", lambda: 3)
    config_path = _write_yaml(tmp_path / "tiny.yaml", TINY)
    assert generate.main(["--config", str(config_path), "--out", str(tmp_path / "a.h5"), "--quiet"]) == 130
    assert seen == [3]
    assert generate.main(["--config", str(config_path), "--out", str(tmp_path / "b.h5"), "--workers", "0"]) == 2
    assert not list(tmp_path.glob("b.h5*"))


def test_stabilisation_disabled_drops_at_once(tmp_path, monkeypatch, tiny_config):
    samples = plan_samples(tiny_config)
    _diverge_at_levels(monkeypatch, samples[5], levels={0})
    off = merged(TINY, {"physics": {"stabilization": {"enabled": False}}})
    report = generate_dataset(GenerationConfig.from_dict(off, "off"), tmp_path / "off.h5", progress=False)
    assert [s.index for s, _ in report.dropped] == [5]
    assert report.dropped[0][1] == "simulation diverged at t = 12.50 s of simulated time (relaxation included)"


@pytest.mark.slow
def test_worker_processes_give_the_same_file(tmp_path, tiny_config, tiny_reference):
    out = tmp_path / "parallel.h5"
    report = generate_dataset(tiny_config, out, progress=False, workers=2)
    assert report.n_written == 8
    store, reference = WaveStore(out), WaveStore(tiny_reference)
    for i in range(len(store)):
        for name, values in reference.read(i).items():
            np.testing.assert_allclose(
                store.read(i, name)[name], values, rtol=0, atol=1e-5 * max(1.0, np.abs(values).max())
            )


def test_workers_argument_is_checked(tmp_path, tiny_config, capsys):
    with pytest.raises(ConfigError, match="workers = 0: must be an integer >= 1"):
        generate_dataset(tiny_config, tmp_path / "a.h5", workers=0)
    with pytest.raises(ConfigError, match="threads = 0: must be an integer >= 1 or None"):
        generate_dataset(tiny_config, tmp_path / "a.h5", threads=0)
    config_path = _write_yaml(tmp_path / "tiny.yaml", TINY)
    assert generate.main(["--config", str(config_path), "--out", str(tmp_path / "a.h5"), "--threads", "0"]) == 2
    assert "--threads: not of type PositiveInt: 0 does not conform" in capsys.readouterr().err
    assert not list(tmp_path.glob("a.h5*"))


@pytest.mark.slow
def test_quickstart_generates(tmp_path):
    report = generate_dataset("quickstart", tmp_path / "quickstart.h5", progress=False)
    store = WaveStore(report.path)
    assert len(store) == load_config("quickstart").n_samples and not report.dropped
    store.check_finite()


def _children(pid: int) -> list[int]:
    """Live processes whose parent is ``pid`` (Linux /proc)."""
    children = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                children.append(int(entry.name))
    return children


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_sigterm_stops_the_workers_keeps_the_partial_file_and_resumes_exactly(tmp_path):
    """`kill PID` (what a batch scheduler sends) is an interruption like Ctrl-C."""
    import signal
    import subprocess
    import sys
    import time

    design = merged(TINY, {"grid": {"n_steps_out": 80}})
    config_path = _write_yaml(tmp_path / "design.yaml", design)
    reference, out = tmp_path / "reference.h5", tmp_path / "out.h5"
    command = [sys.executable, "-m", "pinowave.cli", "generate", "--config", str(config_path), "--quiet", "--workers", "2"]
    subprocess.run([*command, "--out", str(reference)], check=True, capture_output=True, timeout=600)

    process = subprocess.Popen([*command, "--out", str(out)], stderr=subprocess.PIPE, text=True)
    part = Path(f"{out}.part")
    workers: list[int] = []
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and process.poll() is None:
        # the two workers (and multiprocessing's resource tracker) are running
        workers = _children(process.pid)
        if part.exists() and len(workers) >= 3:
            break
        time.sleep(0.1)
    else:
        pytest.fail("the generation never started its workers")
    time.sleep(1.0)  # into the first batches
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 143, stderr
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1].startswith("pinowave generate: interrupted; ")
    assert part.exists() and not out.exists()
    with h5py.File(part, "r") as file:
        assert int((file["_progress/status"][()] == 1).sum()) < 8
    # the workers were terminated and joined; the resource tracker follows its parent
    deadline = time.monotonic() + 10
    alive = workers
    while alive and time.monotonic() < deadline:
        alive = [pid for pid in workers if Path(f"/proc/{pid}").exists()]
        time.sleep(0.2)
    assert not alive, [Path(f"/proc/{pid}/cmdline").read_bytes()[:120] for pid in alive]
    subprocess.run([*command, "--out", str(out)], check=True, capture_output=True, timeout=600)
    assert_same_h5_content(reference, out)


def test_a_log_file_gets_plain_progress_lines():
    from rich.console import Console

    from pinowave.data.generate import _ProgressLines

    log = io.StringIO()
    lines = _ProgressLines(Console(file=log), total=4, interval=3600.0)
    lines.update(2, 0.5)  # within the interval: nothing yet
    lines.update(4, 1.0)  # the end: always
    assert re.fullmatch(r"pinowave generate: 4 of 4 samples after \d+ s\n", log.getvalue())
    frequent = _ProgressLines(Console(file=log), total=4, interval=0.0)
    frequent.started -= 30.0
    # the time left follows the share of the work, not of the samples (steep batches first)
    frequent.update(2, 0.75)
    seconds_left = int(re.search(r"2 of 4 samples after \d+ s, about (\d+) s left\n$", log.getvalue()).group(1))
    assert 9 <= seconds_left <= 11
