"""LightningDataModule over a wave store file (HDF5, ``README.md, "Dataset file"``).

The file format belongs to :mod:`pinowave.data.layout` (read by :mod:`pinowave.data.reader`);
this module only chooses samples (the split stored in the file), optionally subsamples the
grid, and batches.

Batches are dicts of tensors (``b`` samples, the grid after subsampling):

============================  ==========================  =======================================
key                           shape, dtype                meaning
============================  ==========================  =======================================
``input``                     (b, n_buoys, nt) float32    buoy series [m] (case ``"buoy"``)
                              (b, nx, n_snap) float32     radar intensities (case ``"radar"``)
``eta_cal``                   (b, n_cal, nt) float32      sensor series of the sensor loss [m]:
                                                          all buoys (buoy), the calibration
                                                          buoy (radar, n_cal = 1)
``eta_cal_valid``             (b, n_cal, nt) bool         False where ``eta_cal`` fills a gap of
                                                          an imported record (only for files
                                                          with ``buoy_valid``)
``sensor_index``              (b, n_cal) int64            x indices of those sensors
``dx``, ``dt``, ``depth``     (b,) float32                grid spacing [m], time step [s],
                                                          water depth [m]
``sample``, ``seed``          (b,) int64                  sample index in the file, phase seed
``peak_wavelength``,          (b,) float64                Lp [m], epsilon, Hs [m]
``steepness``, ``hs``                                     (NaN for real measurements)
``eta``, ``phis``             (b, nx, nt) float32         ground truth [m], [m^2/s], only when
                                                          the file has it
``x``                         (b, nx) float32             positions [m] from the antenna
                                                          (case ``"radar"``)
``antenna_height``            (b,) float32                antenna height [m] (case ``"radar"``)
``snapshot_index``            (b, n_snap) int64           time index of each snapshot on the
                                                          (subsampled) grid (case ``"radar"``,
                                                          when every snapshot lies on it)
============================  ==========================  =======================================

Subsampling (``x_stride``, ``t_stride``) keeps every ``x_stride``-th position starting at
x[0] and every ``t_stride``-th time starting at t[0], so ``dx`` and ``dt`` grow by the strides
and nx, nt shrink to ``ceil(n / stride)``. Time subsampling is exact for every series. Along
x, the sensors must lie on kept positions: a buoy at index ``i`` becomes index
``i // x_stride`` and needs ``i % x_stride == 0``, otherwise the sensor loss would compare the
reconstruction with a series recorded elsewhere; the module refuses such a stride with an
error naming the buoy. (The paper layout on nx = 500 has buoys at 125, 187, 249, 311, 374,
whose only common divisor is 1: subsample its time axis only.) Radar snapshots are
subsampled along x only; their times are kept.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from lightning.pytorch import LightningDataModule
from lightning.pytorch.utilities.rank_zero import rank_zero_info, rank_zero_only
from torch.utils.data import DataLoader, Dataset

from pinowave.data.layout import StoreError
from pinowave.data.reader import WaveStore
from pinowave.errors import PinowaveError
from pinowave.sensors import CaseName, SensorInputError, sensor_case

__all__ = ["DataConfigError", "WaveDataModule", "WaveSamples"]

PredictSplit = Literal["train", "val", "test", "all"]

# How long a non-zero DDP rank waits for rank 0 to generate the dataset file.
_GENERATION_WAIT_S = 6 * 3600.0


class DataConfigError(PinowaveError):
    """A DataModule setting that does not fit the file (one line naming file, setting, values)."""


class WaveSamples(Dataset):
    """Samples of one split of a wave store, as the dicts described in the module docstring.

    Args:
        store: The file reader (safe to hand to DataLoader workers).
        indices: Sample indices into the file, ``(n,)`` int64.
        case: ``"buoy"`` or ``"radar"`` (:mod:`pinowave.sensors.cases`).
        x_stride: Keep every ``x_stride``-th x position.
        t_stride: Keep every ``t_stride``-th time step.
        sensor_index: x indices of the loss sensors on the subsampled grid, ``(n_cal,)``.
        ground_truth: Add ``eta`` and ``phis`` to each sample.
    """

    def __init__(
        self,
        store: WaveStore,
        indices: np.ndarray,
        *,
        case: CaseName,
        x_stride: int,
        t_stride: int,
        sensor_index: np.ndarray,
        ground_truth: bool,
    ) -> None:
        self.store = store
        self.indices = np.asarray(indices, dtype=np.int64)
        self.case = sensor_case(case)
        self.x_stride = x_stride
        self.t_stride = t_stride
        self.sensor_index = torch.as_tensor(sensor_index, dtype=torch.int64)
        self.ground_truth = ground_truth
        grid = store.grid
        self._scalars = {
            "dx": torch.tensor(grid.dx * x_stride, dtype=torch.float32),
            "dt": torch.tensor(grid.dt * t_stride, dtype=torch.float32),
            "depth": torch.tensor(grid.depth, dtype=torch.float32),
        }
        radar = store.radar if self.case.name == "radar" else None
        if radar is not None:
            # what the loss's radar-image term needs besides the intensities (PINOLoss)
            self._scalars["x"] = torch.as_tensor(grid.x[::x_stride], dtype=torch.float32)
            self._scalars["antenna_height"] = torch.tensor(radar.antenna_height, dtype=torch.float32)
            t = grid.t[::t_stride]
            index = np.rint((radar.t - t[0]) / (grid.dt * t_stride)).astype(np.int64)
            inside = bool(np.all((index >= 0) & (index < t.size)))
            if inside and np.allclose(t[index], radar.t, rtol=0.0, atol=1e-6 * grid.dt):
                self._scalars["snapshot_index"] = torch.from_numpy(index)
        self._fields = self.case.fields + (("eta", "phis") if ground_truth else ())
        self._measured = self.case.validity_field is not None and store.buoy_measured
        if self._measured:
            self._fields += (self.case.validity_field,)

    def __len__(self) -> int:
        return int(self.indices.size)

    def position(self, sample: int) -> int:
        """Position in this dataset of the file's sample index ``sample``.

        Raises:
            DataConfigError: If the sample is not part of this split.
        """
        where = np.flatnonzero(self.indices == sample)
        if where.size == 0:
            raise DataConfigError(f"{self.store.path}: sample {sample} is not in this split")
        return int(where[0])

    def __getitem__(self, position: int) -> dict[str, torch.Tensor]:
        index = int(self.indices[position])
        arrays = self.store.read(index, self._fields)
        xs, ts = slice(None, None, self.x_stride), slice(None, None, self.t_stride)
        measurements = self.case.subsample_input(arrays[self.case.input_field], self.x_stride, self.t_stride)
        if self.case.calibration_field is None:
            calibration = measurements
        else:
            calibration = arrays[self.case.calibration_field][None, ts]
        metadata = self.store.metadata
        sample = {
            "input": torch.from_numpy(np.ascontiguousarray(measurements, dtype=np.float32)),
            "eta_cal": torch.from_numpy(np.ascontiguousarray(calibration, dtype=np.float32)),
            "sensor_index": self.sensor_index,
            **self._scalars,
            "sample": torch.tensor(index, dtype=torch.int64),
            "seed": torch.tensor(int(metadata.seed[index]), dtype=torch.int64),
            "peak_wavelength": torch.tensor(float(metadata.peak_wavelength[index]), dtype=torch.float64),
            "steepness": torch.tensor(float(metadata.steepness[index]), dtype=torch.float64),
            "hs": torch.tensor(float(metadata.hs[index]), dtype=torch.float64),
        }
        if self._measured:
            valid = arrays[self.case.validity_field][:, ts] != 0
            sample["eta_cal_valid"] = torch.from_numpy(np.ascontiguousarray(valid))
        if self.ground_truth:
            for name in ("eta", "phis"):
                sample[name] = torch.from_numpy(np.ascontiguousarray(arrays[name][xs, ts], dtype=np.float32))
        return sample


class WaveDataModule(LightningDataModule):
    """Train/val/test/predict loaders over one wave store file.

    The file's stored split decides which samples train, validate and test. A file without
    ground truth (real measurements) works the same; its batches lack ``eta``/``phis`` and the
    metrics that need them are skipped.

    After construction the module exposes the sizes the model needs (``nx``, ``nt``,
    ``n_sensors``, ``dx``, ``dt``, ``depth``), which the command line links into the model.

    Args:
        path: The HDF5 wave store.
        case: ``"buoy"`` (paper case A: buoy series in) or ``"radar"`` (case B: radar
            snapshots in, one calibration buoy for the sensor loss).
        batch_size: Samples per batch (per process under DDP).
        num_workers: DataLoader worker processes (0 reads in the main process).
        x_stride: Keep every ``x_stride``-th x position (see the module docstring).
        t_stride: Keep every ``t_stride``-th time step.
        generate_config: Generation config (YAML path) used to create ``path`` first if it
            does not exist, e.g. ``conf/data/quickstart.yaml``; ``None``: the file must exist.
        predict_split: Samples of ``predict`` (and of ``pinowave reconstruct``): one split or
            ``"all"``.
        pin_memory: Pin batches in page-locked memory (faster host-to-GPU copies).

    Raises:
        StoreError: If the file is missing (and no generation config is given), malformed,
            lacks the fields of ``case``, or has NaN/inf in the measurements.
        DataConfigError: If a setting does not fit the file (stride, sensors off the grid).
    """

    def __init__(
        self,
        path: str,
        case: CaseName = "buoy",
        batch_size: int = 8,
        num_workers: int = 0,
        x_stride: int = 1,
        t_stride: int = 1,
        generate_config: str | None = None,
        predict_split: PredictSplit = "test",
        pin_memory: bool = False,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(logger=False)
        for name, value in (("batch_size", batch_size), ("x_stride", x_stride), ("t_stride", t_stride)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise DataConfigError(f"{path}: data.{name} must be a positive integer, got {value!r}")
        if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 0:
            raise DataConfigError(f"{path}: data.num_workers must be a non-negative integer, got {num_workers!r}")
        try:
            self.sensor_case = sensor_case(case)
        except SensorInputError as error:
            raise DataConfigError(f"{path}: data.{error}") from None
        self.path = Path(path)
        self.case: CaseName = case
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.x_stride = x_stride
        self.t_stride = t_stride
        self.predict_split = predict_split
        self.pin_memory = pin_memory
        if not self.path.exists() and generate_config is not None:
            _generate_once(self.path, generate_config)
        self.store = WaveStore(self.path)
        self.store.require(case)
        self.store.check_finite(self.sensor_case.fields)
        # The loss's sensors: the buoys themselves, or the radar's one calibration buoy.
        self._sensor_index_full = (
            self.store.buoy_index
            if self.sensor_case.calibration_field is None
            else np.array([self.store.calibration_index], dtype=np.int64)
        )
        self.sensor_index = self._subsampled_sensor_index()
        self._datasets: dict[str, WaveSamples] = {}
        self._ground_truth_reported = False
        self._input_statistics: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ sizes for the model
    @property
    def x(self) -> np.ndarray:
        """Positions [m] of the (subsampled) grid, ``(nx,)``."""
        return self.store.grid.x[:: self.x_stride]

    @property
    def t(self) -> np.ndarray:
        """Times [s] of the (subsampled) grid, ``(nt,)``."""
        return self.store.grid.t[:: self.t_stride]

    @property
    def t_radar(self) -> np.ndarray | None:
        """Radar snapshot times [s] ``(n_snapshots,)``, None without radar data."""
        radar = self.store.radar
        return None if radar is None else radar.t

    @property
    def nx(self) -> int:
        return int(self.x.size)

    @property
    def nt(self) -> int:
        return int(self.t.size)

    @property
    def n_sensors(self) -> int:
        """Size of the sparse input axis: buoys (case buoy) or radar snapshots (case radar)."""
        sensors = self.store.buoy_index if self.sensor_case.sparse_axis == "x" else self.store.radar.t
        return int(sensors.size)

    @property
    def dx(self) -> float:
        """Grid spacing after subsampling [m]."""
        return float(self.store.grid.dx * self.x_stride)

    @property
    def dt(self) -> float:
        """Time step after subsampling [s]."""
        return float(self.store.grid.dt * self.t_stride)

    @property
    def depth(self) -> float:
        """Water depth [m]."""
        return float(self.store.grid.depth)

    @property
    def has_ground_truth(self) -> bool:
        return self.store.has_ground_truth

    def input_statistics(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation of the training inputs per row, each ``(rows,)`` float64.

        A row is a buoy (case "buoy", rows = n_buoys) or a range bin (case "radar", rows =
        nx after subsampling); the statistics pool all training samples and all times of
        that row. They feed the PINO's ``input_normalization="standardize"``.

        Raises:
            DataConfigError: If the training split is empty.
        """
        if self._input_statistics is None:
            # the measurements only: the ground truth of the samples is not needed here
            train = self._samples(self.store.indices("train"), ground_truth=False)
            if len(train) == 0:
                raise DataConfigError(f"{self.path}: no samples in split 'train' to compute input statistics from")
            inputs = np.stack([train[i]["input"].numpy() for i in range(len(train))]).astype(np.float64)
            per_row = inputs.transpose(1, 0, 2).reshape(inputs.shape[1], -1)  # (rows, samples * columns)
            self._input_statistics = (per_row.mean(axis=1), per_row.std(axis=1, ddof=1))
        return self._input_statistics

    def measurement_settings(self) -> dict[str, Any]:
        """How a measurement file must be read to match a model trained on this module."""
        return {"case": self.case, "x_stride": self.x_stride, "t_stride": self.t_stride}

    def layout(self) -> dict[str, Any]:
        """The shapes and grid a model trained on this module expects (JSON-serialisable)."""
        return {
            **self.measurement_settings(),
            "nx": self.nx,
            "nt": self.nt,
            "n_sensors": self.n_sensors,
            "dx": self.dx,
            "dt": self.dt,
            "depth": self.depth,
            "sensor_index": [int(i) for i in self.sensor_index],
        }

    def check_layout(self, expected: Mapping[str, Any], what: str = "the model") -> None:
        """Raise :class:`DataConfigError` if this file's layout differs from ``expected``.

        Sizes must match exactly and the grid spacings and depth to 1e-6 relative.

        Args:
            expected: A :meth:`layout` dict (of the data a model was trained on).
            what: Name of the other side in the message.
        """
        mine = self.layout()
        if "n_sensors" in expected and expected["n_sensors"] != mine["n_sensors"] and expected.get("case") == self.case:
            field, axis = self.sensor_case.input_field, self.sensor_case.sensors
            raise DataConfigError(
                f"{self.path}: field {field!r} has {mine['n_sensors']} {axis} (n_sensors), "
                f"{what} expects {expected['n_sensors']!r}"
            )
        for key in ("case", "nx", "nt", "n_sensors", "sensor_index"):
            if key in expected and expected[key] != mine[key]:
                raise DataConfigError(
                    f"{self.path}: {key} is {mine[key]!r} (after subsampling), {what} expects {expected[key]!r}"
                )
        for key in ("dx", "dt", "depth"):
            if key in expected and not math.isclose(float(expected[key]), mine[key], rel_tol=1e-6):
                raise DataConfigError(f"{self.path}: {key} is {mine[key]:g}, {what} expects {float(expected[key]):g}")

    # ------------------------------------------------------------------ Lightning hooks
    def setup(self, stage: str) -> None:
        needed = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("predict",)}[stage]
        for split in needed:
            if split not in self._datasets:
                self._datasets[split] = self._make_dataset(split)
        if stage == "fit":
            for split in ("train", "val"):
                if len(self._datasets[split]) == 0:
                    raise DataConfigError(
                        f"{self.path}: no samples in split {split!r}; training needs train and val samples"
                    )
        if not self.has_ground_truth and not self._ground_truth_reported:
            rank_zero_info(f"pinowave: {self.path} has no ground truth (eta, phis): SSP metrics are skipped")
            self._ground_truth_reported = True

    def dataset(self, split: str) -> WaveSamples:
        """The samples of ``split`` ("train", "val", "test" or "predict")."""
        if split not in self._datasets:
            self._datasets[split] = self._make_dataset(split)
        return self._datasets[split]

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.dataset("train"), shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.dataset("val"), shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.dataset("test"), shuffle=False)

    def predict_dataloader(self) -> DataLoader:
        return self._loader(self.dataset("predict"), shuffle=False)

    # ------------------------------------------------------------------ helpers
    def _make_dataset(self, split: str) -> WaveSamples:
        if split == "predict":
            if self.predict_split == "all":
                indices = np.arange(len(self.store), dtype=np.int64)
            else:
                indices = self.store.indices(self.predict_split)
        else:
            indices = self.store.indices(split)
        return self._samples(indices, ground_truth=self.has_ground_truth)

    def _samples(self, indices: np.ndarray, *, ground_truth: bool) -> WaveSamples:
        """The samples of the store at ``indices`` (int64 ``(n,)``), read with this module's settings."""
        return WaveSamples(
            self.store, indices, case=self.case, x_stride=self.x_stride, t_stride=self.t_stride,
            sensor_index=self.sensor_index, ground_truth=ground_truth,
        )

    def _loader(self, dataset: WaveSamples, *, shuffle: bool) -> DataLoader:
        return DataLoader(
            dataset,
            batch_size=self.batch_size,
            shuffle=shuffle,
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
            pin_memory=self.pin_memory,
        )

    def _subsampled_sensor_index(self) -> np.ndarray:
        full = self._sensor_index_full
        off_grid = np.flatnonzero(full % self.x_stride)
        if off_grid.size:
            first = int(off_grid[0])
            label = f"buoy {first}" if self.sensor_case.calibration_field is None else "the calibration buoy"
            common = int(np.gcd.reduce(full)) if full.size else 1
            raise DataConfigError(
                f"{self.path}: data.x_stride = {self.x_stride} drops {label} (x index {int(full[first])}); "
                f"the sensors stay on the grid only for strides dividing {common}"
            )
        return full // self.x_stride


def _generate_once(path: Path, generate_config: str) -> None:
    """Create the dataset ``path`` from ``generate_config``; other DDP ranks wait for it.

    The writer renames a complete file into place, so ``path`` existing means it is done.
    """
    if rank_zero_only.rank == 0:
        from pinowave.data.generate import generate_dataset

        rank_zero_info(f"pinowave: {path} not found; generating it from {generate_config}")
        generate_dataset(generate_config, path)
        return
    deadline = time.monotonic() + _GENERATION_WAIT_S
    while not path.exists():
        if time.monotonic() > deadline:
            raise StoreError(f"{path}: not generated by rank 0 within {_GENERATION_WAIT_S:.0f} s")
        time.sleep(2.0)
