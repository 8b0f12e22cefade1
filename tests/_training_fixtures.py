"""Tiny wave stores and training configs for the training, CLI, tracking and reconstruct tests.

The stores hold linear long-crested seas on a 32 x 32 grid, written with the data engineer's
``WaveStoreWriter``, so they follow the real schema; they take milliseconds to make.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from pinowave.data.layout import Grid, RadarSettings, SampleMetadata, StoreLayout
from pinowave.data.writer import WaveStoreWriter
from pinowave.physics.constants import GRAVITY
from pinowave.sensors import buoy_indices

NX = NT = 32
DX, DT, DEPTH = 8.0, 0.5, 500.0
SPLITS = (0, 0, 0, 0, 0, 0, 1, 1, 1, 2, 2, 2)  # 6 train, 3 val, 3 test
RADAR_STRIDE = 4  # one snapshot every 4 time steps: 8 snapshots


def linear_sea(rng: np.random.Generator, x: np.ndarray, t: np.ndarray, peak_wavelength: float, hs: float):
    """A few linear waves travelling to +x: eta [m] and Phi^s [m^2/s], each (nx, nt)."""
    eta = np.zeros((x.size, t.size))
    phis = np.zeros_like(eta)
    for factor, share in ((1.0, 0.7), (0.75, 0.2), (1.4, 0.1)):
        k = 2 * math.pi / (peak_wavelength * factor)
        omega = math.sqrt(GRAVITY * k * math.tanh(k * DEPTH))
        amplitude = hs / 2 * math.sqrt(share)
        phase = k * x[:, None] - omega * t[None, :] + rng.uniform(0, 2 * math.pi)
        eta += amplitude * np.cos(phase)
        phis += amplitude * GRAVITY / omega * np.sin(phase)
    return eta, phis


def write_store(
    path: Path,
    *,
    ground_truth: bool = True,
    buoys: bool = True,
    radar: bool = True,
    nan_in_measurements: bool = False,
    nx: int = NX,
    nt: int = NT,
    seed: int = 0,
    future_steps: int = 0,
) -> Path:
    """Write a 12-sample store (6 train, 3 val, 3 test) and return its path; with
    ``future_steps`` the linear seas continue into a recorded future of that many steps."""
    rng = np.random.default_rng(seed)
    x, t = np.arange(nx) * DX, np.arange(nt) * DT
    t_all = np.arange(nt + future_steps) * DT
    n = len(SPLITS)
    peak_wavelength = np.array([48.0, 64.0] * (n // 2))
    steepness = np.array([0.02, 0.02, 0.04, 0.04] * (n // 4))
    k_p = 2 * math.pi / peak_wavelength
    hs = 2 * steepness / k_p
    metadata = SampleMetadata(
        peak_wavelength=peak_wavelength,
        steepness=steepness,
        hs=hs,
        seed=np.arange(n, dtype=np.int64),
        split=np.array(SPLITS, dtype=np.int8),
    )
    index = buoy_indices(nx, 5).numpy()
    t_radar = t[::RADAR_STRIDE]
    layout = StoreLayout(
        grid=Grid(x=x, t=t, depth=DEPTH),
        metadata=metadata,
        buoy_index=index if buoys else None,
        radar=RadarSettings(t=t_radar, antenna_height=30.0, c1=1.0, c2=0.0, interval=DT * RADAR_STRIDE) if radar else None,
        calibration_index=int(index[2]) if radar else None,
        ground_truth=ground_truth,
        source="pinowave tests",
        t_future=t_all[nt:] if future_steps else None,
    )
    fields: dict[str, list[np.ndarray]] = {name: [] for name in layout.fields}
    for i in range(n):
        eta, phis = linear_sea(rng, x, t_all, peak_wavelength[i], hs[i])
        if future_steps:
            fields["eta_future"].append(eta[:, nt:])
            fields["phis_future"].append(phis[:, nt:])
        eta, phis = eta[:, :nt], phis[:, :nt]
        if buoys:
            fields["buoy_eta"].append(eta[index])
        if radar:
            slope = np.gradient(eta[:, ::RADAR_STRIDE], DX, axis=0)
            fields["radar_intensity"].append(np.clip(0.5 + 5.0 * slope, 0.0, None))
            fields["calibration_eta"].append(eta[index[2]])
        if ground_truth:
            fields["eta"].append(eta)
            fields["phis"].append(phis)
    arrays = {name: np.stack(values) for name, values in fields.items()}
    if nan_in_measurements:
        arrays["buoy_eta" if buoys else "radar_intensity"][4, 0, 3] = np.nan
    with WaveStoreWriter(path, layout) as writer:
        writer.write(np.arange(n), **arrays)
        writer.finalize()
    return path


def tiny_config(data_path: Path, root: Path, *, case: str = "buoy", tracking_uri: str | None = None, **sections: Any) -> dict[str, Any]:
    """A training config for the tiny stores: 1 Fourier layer, 4 modes, width 4, CPU."""
    config: dict[str, Any] = {
        "seed_everything": 0,
        "trainer": {
            "max_epochs": 2,
            "accelerator": "cpu",
            "devices": 1,
            "default_root_dir": str(root),
            "enable_progress_bar": False,
            "enable_model_summary": False,
            "log_every_n_steps": 1,
        },
        "model": {"layers": 1, "modes": 4, "width": 4, "padding": 4},
        "data": {"path": str(data_path), "case": case, "batch_size": 3},
        "mlflow": {"enabled": tracking_uri is not None, "tracking_uri": tracking_uri, "experiment_name": "tests"},
    }
    for name, values in sections.items():
        if isinstance(values, dict) and isinstance(config.get(name), dict):
            config[name].update(values)
        else:
            config[name] = values
    return config


def merged(base: dict, changes: dict) -> dict:
    """``base`` with ``changes`` merged in: mappings merged key by key, lists and scalars
    replaced (as Docker Compose merges an override file); neither input is modified."""
    out = dict(base)
    for key, value in changes.items():
        out[key] = merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def write_config(path: Path, config: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


@dataclass
class TrainedRun:
    """A tiny fit + test logged to its own SQLite MLflow store."""

    store: Path
    root: Path
    tracking_uri: str
    result: Any  # pinowave.workflows.runner.FitResult


# Test modules import the fixture below, which makes one fixture per module; this cache makes
# them share one training run per pytest session (keyed by the session's temporary folder).
_TRAINED: dict[str, TrainedRun] = {}


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory) -> TrainedRun:
    """Fit 2 epochs, test, log everything (model registered as ``tiny-pino``); shared by modules."""
    key = str(tmp_path_factory.getbasetemp())
    if key not in _TRAINED:
        _TRAINED[key] = _train(tmp_path_factory)
    return _TRAINED[key]


def _train(tmp_path_factory) -> TrainedRun:
    from pinowave.workflows.runner import fit_from_config

    root = tmp_path_factory.mktemp("trained")
    store = write_store(root / "tiny.h5")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    config = tiny_config(
        store, root, tracking_uri=uri, trainer={"max_epochs": 2},
        mlflow={"register_as": "tiny-pino", "panel_samples": [9, 11]},
    )
    result = fit_from_config(config, run_test=True, mlflow_run_name="tiny", mlflow_tags={"purpose": "tests"})
    return TrainedRun(store=store, root=root, tracking_uri=uri, result=result)
