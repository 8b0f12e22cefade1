"""The HDF5 wave store: round trips, xarray reading, real-data files, resume, clear errors."""

from __future__ import annotations

import json
import multiprocessing
import pickle
from pathlib import Path

import h5py
import numpy as np
import pytest

from pinowave.data.layout import Grid, RadarSettings, SampleMetadata, StoreError, StoreLayout
from pinowave.data.reader import WaveStore
from pinowave.data.writer import WaveStoreWriter

NX, NT, N_SAMPLES, N_BUOYS = 24, 30, 5, 3


def assert_same_h5_content(path_a: Path, path_b: Path) -> None:
    """Every dataset (values, dtype, shape) and every attribute equal; scales compared by name."""

    def normalise(value, file):
        if isinstance(value, np.ndarray) and value.dtype == object:
            return [normalise(item, file) for item in value.ravel()]
        if isinstance(value, h5py.Reference):
            return file[value].name
        if isinstance(value, np.void):  # REFERENCE_LIST entries: (reference, axis)
            return tuple(normalise(item, file) for item in value)
        if isinstance(value, np.ndarray) and value.dtype.names:
            return [normalise(item, file) for item in value]
        return value

    def attributes(obj, file):
        return {key: normalise(obj.attrs[key], file) for key in obj.attrs}

    with h5py.File(path_a, "r") as a, h5py.File(path_b, "r") as b:
        names_a, names_b = [], []
        a.visit(names_a.append)
        b.visit(names_b.append)
        assert sorted(names_a) == sorted(names_b)
        assert attributes(a, a) == attributes(b, b)
        for name in names_a:
            assert type(a[name]) is type(b[name]), name
            if isinstance(a[name], h5py.Dataset):
                assert a[name].dtype == b[name].dtype and a[name].shape == b[name].shape, name
                np.testing.assert_array_equal(a[name][()], b[name][()], err_msg=name)
            attrs_a, attrs_b = attributes(a[name], a), attributes(b[name], b)
            assert attrs_a.keys() == attrs_b.keys(), name
            for key in attrs_a:
                np.testing.assert_equal(attrs_a[key], attrs_b[key], err_msg=f"{name}.{key}")


def _layout(
    *, ground_truth=True, radar=True, buoys=True, config='{"grid": {"n_points": 32}}', n=N_SAMPLES
) -> StoreLayout:
    grid = Grid(x=np.arange(NX) * 3.90625, t=np.arange(NT) * 0.2, depth=500.0)
    metadata = SampleMetadata(
        peak_wavelength=np.linspace(100.0, 140.0, n),
        steepness=np.full(n, 0.05),
        hs=np.linspace(1.0, 2.0, n),
        seed=np.arange(10, 10 + n, dtype=np.int64),
        split=np.resize(np.array([0, 0, 1, 2], dtype=np.int8), n),
    )
    return StoreLayout(
        grid=grid,
        metadata=metadata,
        buoy_index=np.array([6, 9, 12], dtype=np.int64) if buoys else None,
        radar=RadarSettings(t=grid.t[::10], antenna_height=30.0, c1=1.0, c2=0.0, interval=2.0) if radar else None,
        calibration_index=9 if radar else None,
        ground_truth=ground_truth,
        source="pinowave HOSM" if config else "test basin",
        generator_config=config,
    )


def _fields(layout: StoreLayout, indices, seed=0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    b = len(indices)
    return {name: rng.normal(size=(b, *layout.field_shape(name)[1:])) for name in layout.fields}


def _write(path: Path, layout: StoreLayout, *, stop_after: int | None = None, batch=2, **kwargs) -> None:
    """Write all samples in batches; with ``stop_after``, raise after that many batches."""
    with WaveStoreWriter(path, layout, **kwargs) as writer:
        for number, start in enumerate(range(0, layout.n_samples, batch)):
            indices = np.arange(start, min(start + batch, layout.n_samples))
            if not writer.is_pending(indices).all():
                continue
            if stop_after is not None and number >= stop_after:
                raise KeyboardInterrupt("simulated interruption")
            writer.write(indices, **_fields(layout, indices, seed=start))
        writer.finalize()


# ---------------------------------------------------------------- round trips


def test_round_trip_all_fields(tmp_path):
    layout = _layout()
    path = tmp_path / "data.h5"
    _write(path, layout)
    assert not (tmp_path / "data.h5.part").exists()
    store = WaveStore(path)
    assert len(store) == N_SAMPLES
    assert store.cases == {"buoy", "radar"} and store.has_ground_truth
    assert store.fields == ("buoy_eta", "radar_intensity", "calibration_eta", "eta", "phis")
    assert store.grid.dx == pytest.approx(3.90625) and store.grid.dt == pytest.approx(0.2)
    assert store.grid.depth == 500.0
    np.testing.assert_array_equal(store.buoy_index, [6, 9, 12])
    np.testing.assert_allclose(store.buoy_x, np.array([6, 9, 12]) * 3.90625)
    assert store.calibration_index == 9 and store.calibration_x == pytest.approx(9 * 3.90625)
    np.testing.assert_allclose(store.radar.t, [0.0, 2.0, 4.0])
    assert store.radar.antenna_height == 30.0
    assert store.generator_config == {"grid": {"n_points": 32}}
    for name in ("peak_wavelength", "steepness", "hs", "seed", "split"):
        np.testing.assert_array_equal(getattr(store.metadata, name), getattr(layout.metadata, name))
    np.testing.assert_array_equal(store.indices("train"), [0, 1, 4])
    np.testing.assert_array_equal(store.indices("val"), [2])
    np.testing.assert_array_equal(store.indices(2), [3])
    for start in range(0, N_SAMPLES, 2):
        expected = _fields(layout, range(start, min(start + 2, N_SAMPLES)), seed=start)
        for offset in range(len(next(iter(expected.values())))):
            sample = store.read(start + offset)
            for name, values in expected.items():
                assert sample[name].dtype == np.float32
                np.testing.assert_array_equal(sample[name], values[offset].astype(np.float32))
    shapes = {name: values.shape for name, values in store.read(0).items()}
    assert shapes == {
        "buoy_eta": (N_BUOYS, NT),
        "radar_intensity": (NX, 3),
        "calibration_eta": (NT,),
        "eta": (NX, NT),
        "phis": (NX, NT),
    }
    stacked = store.read_many([3, 1], ("eta",))
    np.testing.assert_array_equal(stacked["eta"][0], store.read(3, "eta")["eta"])
    assert store.read(-1, "eta")["eta"].shape == (NX, NT)


def test_xarray_reads_the_store(tmp_path):
    xr = pytest.importorskip("xarray")
    path = tmp_path / "data.h5"
    _write(path, _layout())
    with xr.open_dataset(path, engine="h5netcdf") as dataset:
        assert dataset.sizes == {"sample": N_SAMPLES, "x": NX, "t": NT, "buoy": N_BUOYS, "t_radar": 3}
        assert dataset["x"].attrs["units"] == "m" and dataset["t"].attrs["units"] == "s"
        assert dataset["eta"].dims == ("sample", "x", "t") and dataset["eta"].attrs["units"] == "m"
        assert dataset["radar_intensity"].dims == ("sample", "x", "t_radar")
        assert dataset["calibration_eta"].dims == ("sample", "t")
        np.testing.assert_allclose(dataset["x"].values, np.arange(NX) * 3.90625)
        store = WaveStore(path)
        np.testing.assert_array_equal(dataset["buoy_eta"].values[2], store.read(2, "buoy_eta")["buoy_eta"])
        assert dataset.attrs["pinowave_schema"] == 2


def test_real_measurement_file_without_ground_truth(tmp_path):
    grid = Grid(x=np.arange(NX) * 5.0, t=np.arange(NT) * 0.5, depth=40.0)
    layout = StoreLayout(
        grid=grid,
        metadata=SampleMetadata.unknown(split=[0, 0, 1]),
        buoy_index=np.array([4, 11, 18], dtype=np.int64),
        source="field campaign, three wave riders",
    )
    path = tmp_path / "buoys.h5"
    series = np.random.default_rng(1).normal(size=(3, N_BUOYS, NT))
    with WaveStoreWriter(path, layout) as writer:
        writer.write([0, 1, 2], buoy_eta=series)
        writer.finalize()
    store = WaveStore(path)
    assert not store.has_ground_truth and store.cases == {"buoy"} and store.radar is None
    assert store.generator_config is None and store.calibration_index is None
    assert np.isnan(store.metadata.peak_wavelength).all() and np.isnan(store.metadata.steepness).all()
    np.testing.assert_array_equal(store.metadata.seed, [-1, -1, -1])
    np.testing.assert_array_equal(store.read(1, "buoy_eta")["buoy_eta"], series[1].astype(np.float32))
    with pytest.raises(StoreError, match=r"buoys\.h5: field 'radar_intensity' is missing, needed for case 'radar'"):
        store.require("radar")
    with pytest.raises(StoreError, match=r"field 'eta' is missing"):
        store.read(0, "eta")
    xr = pytest.importorskip("xarray")
    with xr.open_dataset(path, engine="h5netcdf") as dataset:
        assert set(dataset.data_vars) >= {"buoy_eta", "split"} and "eta" not in dataset


def test_store_survives_pickle_and_fork(tmp_path):
    path = tmp_path / "data.h5"
    _write(path, _layout())
    store = WaveStore(path)
    expected = store.read(3, "eta")["eta"]  # the parent now holds an open handle
    clone = pickle.loads(pickle.dumps(store))
    np.testing.assert_array_equal(clone.read(3, "eta")["eta"], expected)

    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    child = context.Process(target=lambda: queue.put(float(store.read(3, "eta")["eta"].sum())))
    child.start()
    result = queue.get(timeout=30)
    child.join(timeout=30)
    assert child.exitcode == 0 and result == pytest.approx(float(expected.sum()))
    np.testing.assert_array_equal(store.read(3, "eta")["eta"], expected)  # parent handle still fine


# ---------------------------------------------------------------- writer: atomic, resumable


def test_interrupted_write_resumes_to_identical_file(tmp_path):
    layout = _layout()
    reference = tmp_path / "reference.h5"
    _write(reference, layout)

    path = tmp_path / "data.h5"
    with pytest.raises(KeyboardInterrupt):
        _write(path, layout, stop_after=1)
    assert not path.exists() and (tmp_path / "data.h5.part").exists()
    with WaveStoreWriter(path, layout) as writer:
        assert writer.resumed
        np.testing.assert_array_equal(writer.pending, [2, 3, 4])
    with pytest.raises(StoreError, match="unfinished partial file"):
        WaveStore(tmp_path / "data.h5.part")
    _write(path, layout)
    assert not (tmp_path / "data.h5.part").exists()
    assert_same_h5_content(reference, path)


def test_partial_file_with_other_config_is_refused(tmp_path):
    path = tmp_path / "data.h5"
    with pytest.raises(KeyboardInterrupt):
        _write(path, _layout(), stop_after=1)
    other = _layout(config='{"grid": {"n_points": 64}}')
    with pytest.raises(StoreError, match=r"data\.h5\.part: .*generator config key grid\.n_points is 32 there, 64 now"):
        WaveStoreWriter(path, other).open()
    other_metadata = _layout(n=N_SAMPLES + 1)
    with pytest.raises(StoreError, match="peak_wavelength differs"):
        WaveStoreWriter(path, other_metadata).open()
    # overwrite discards the partial file and starts again
    _write(path, other, overwrite=True)
    assert WaveStore(path).generator_config == {"grid": {"n_points": 64}}


def test_complete_output_is_not_overwritten_silently(tmp_path):
    path = tmp_path / "data.h5"
    _write(path, _layout())
    before = path.read_bytes()
    with pytest.raises(StoreError, match=r"data\.h5: already exists; pass --overwrite"):
        WaveStoreWriter(path, _layout())
    # with overwrite the old file stays until the new one is complete
    with pytest.raises(KeyboardInterrupt):
        _write(path, _layout(config='{"v": 2}'), overwrite=True, stop_after=1)
    assert path.read_bytes() == before
    _write(path, _layout(config='{"v": 2}'), overwrite=True)
    assert WaveStore(path).generator_config == {"v": 2}


def test_dropped_samples_are_compacted_and_recorded(tmp_path):
    layout = _layout()
    path = tmp_path / "data.h5"
    with WaveStoreWriter(path, layout) as writer:
        writer.write([0, 1], **_fields(layout, [0, 1]))
        writer.drop([2], "diverged at t = 12.5 s")
        writer.write([4, 3], **_fields(layout, [4, 3], seed=7))
        with pytest.raises(StoreError, match="already written or dropped"):
            writer.drop([3], "again")
        assert [d.index for d in writer.dropped] == [2]
        writer.finalize()
    store = WaveStore(path)
    assert len(store) == 4
    np.testing.assert_array_equal(store.metadata.seed, layout.metadata.seed[[0, 1, 3, 4]])
    np.testing.assert_array_equal(store.metadata.split, layout.metadata.split[[0, 1, 3, 4]])
    fields = _fields(layout, [4, 3], seed=7)
    np.testing.assert_array_equal(store.read(2, "eta")["eta"], fields["eta"][1].astype(np.float32))
    np.testing.assert_array_equal(store.read(3, "eta")["eta"], fields["eta"][0].astype(np.float32))
    with h5py.File(path, "r") as file:
        record = json.loads(file.attrs["dropped_samples"])
        np.testing.assert_array_equal(file["sample"][()], np.arange(4))
        assert "_progress" not in file
    assert record == [{"peak_wavelength": 120.0, "steepness": 0.05, "seed": 12, "reason": "diverged at t = 12.5 s"}]
    assert not list(tmp_path.glob("*.part"))


def test_writer_rejects_bad_writes(tmp_path):
    layout = _layout()
    with WaveStoreWriter(tmp_path / "data.h5", layout) as writer:
        fields = _fields(layout, [0])
        with pytest.raises(StoreError, match="field 'phis' is missing from write"):
            writer.write([0], **{k: v for k, v in fields.items() if k != "phis"})
        with pytest.raises(StoreError, match="'wind' is not part"):
            writer.write([0], wind=np.zeros(3), **fields)
        bad = dict(fields, buoy_eta=np.zeros((1, 4, NT)))
        with pytest.raises(
            StoreError,
            match=r"field 'buoy_eta' has shape \(1, 4, 30\), expected \(n_samples, n_buoys, nt\) = \(1, 3, 30\)",
        ):
            writer.write([0], **bad)
        with pytest.raises(StoreError, match=r"outside|must lie in"):
            writer.write([N_SAMPLES], **fields)
        writer.write([0], **fields)
        with pytest.raises(StoreError, match="already written"):
            writer.write([0], **fields)
        with pytest.raises(StoreError, match="4 samples are still pending"):
            writer.finalize()
    assert not (tmp_path / "data.h5").exists()


def test_inconsistent_layout_is_refused(tmp_path):
    layout = _layout()
    bad_split = StoreLayout(
        **{
            **layout.__dict__,
            "metadata": SampleMetadata(**{**layout.metadata.__dict__, "split": np.full(N_SAMPLES, 3, np.int8)}),
        }
    )
    with pytest.raises(StoreError, match="field 'split' holds 3"):
        WaveStoreWriter(tmp_path / "a.h5", bad_split)
    bad_buoys = StoreLayout(**{**layout.__dict__, "buoy_index": np.array([3, NX], dtype=np.int64)})
    with pytest.raises(StoreError, match=r"buoy_index.*\[0, 24\)"):
        WaveStoreWriter(tmp_path / "a.h5", bad_buoys)
    no_calibration = StoreLayout(**{**layout.__dict__, "calibration_index": None})
    with pytest.raises(StoreError, match="calibration"):
        WaveStoreWriter(tmp_path / "a.h5", no_calibration)


# ---------------------------------------------------------------- reader errors


@pytest.fixture()
def store_path(tmp_path) -> Path:
    path = tmp_path / "data.h5"
    _write(path, _layout(radar=False))
    return path


def _replace_dataset(path: Path, name: str, values: np.ndarray) -> None:
    with h5py.File(path, "r+") as file:
        del file[name]
        file.create_dataset(name, data=values)


def test_wrong_field_shape_is_named(store_path):
    _replace_dataset(store_path, "buoy_eta", np.zeros((N_SAMPLES, 4, NT), np.float32))
    message = f"{store_path}: field 'buoy_eta' has shape ({N_SAMPLES}, 4, {NT}), expected (n_samples, n_buoys, nt) = ({N_SAMPLES}, 3, {NT})"
    with pytest.raises(StoreError) as error:
        WaveStore(store_path)
    assert str(error.value) == message


def test_missing_field_is_named(store_path):
    with h5py.File(store_path, "r+") as file:
        del file["steepness"]
    with pytest.raises(StoreError, match=r"data\.h5: field 'steepness' is missing$"):
        WaveStore(store_path)


def test_half_ground_truth_is_refused(store_path):
    with h5py.File(store_path, "r+") as file:
        del file["phis"]
    with pytest.raises(StoreError, match="field 'phis' is missing"):
        WaveStore(store_path)


def test_wrong_schema_version(store_path):
    with h5py.File(store_path, "r+") as file:
        file.attrs["pinowave_schema"] = 3
    with pytest.raises(StoreError, match="schema version 3, this pinowave reads versions 1, 2"):
        WaveStore(store_path)


def test_not_an_hdf5_file_and_missing_file(tmp_path):
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    with pytest.raises(StoreError, match=r"notes\.h5: not an HDF5 file"):
        WaveStore(text)
    with pytest.raises(StoreError, match=r"nothing\.h5: no such file"):
        WaveStore(tmp_path / "nothing.h5")
    with h5py.File(tmp_path / "other.h5", "w") as file:
        file["a"] = 1
    with pytest.raises(StoreError, match="not a pinowave wave store"):
        WaveStore(tmp_path / "other.h5")


def test_nan_in_measurements_found_on_request(store_path):
    with h5py.File(store_path, "r+") as file:
        file["buoy_eta"][3, 1, 7] = np.nan
    store = WaveStore(store_path)
    store.read(3, "buoy_eta")  # no check requested
    with pytest.raises(StoreError, match="field 'buoy_eta' of sample 3 contains NaN"):
        store.read(3, "buoy_eta", check_finite=True)
    with pytest.raises(StoreError, match="field 'buoy_eta' of sample 3 contains NaN"):
        store.check_finite("buoy_eta")
    store.check_finite("eta")


def test_reader_argument_errors(store_path):
    store = WaveStore(store_path)
    with pytest.raises(StoreError, match="unknown split 'training'"):
        store.indices("training")
    with pytest.raises(StoreError, match=r"sample index 5 is outside \[0, 5\)"):
        store.read(5)
    with pytest.raises(StoreError, match="unknown field 'elevation'"):
        store.read(0, "elevation")
    with pytest.raises(StoreError, match="unknown case 'lidar'"):
        store.supports("lidar")
    assert store.supports("buoy") and not store.supports("radar")


def test_corrupt_partial_file_is_reported_and_overwrite_starts_again(tmp_path):
    (tmp_path / "data.h5.part").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)
    with pytest.raises(StoreError, match=r"data\.h5\.part: (not an HDF5 file|cannot be opened).*delete it or pass --overwrite"):
        WaveStoreWriter(tmp_path / "data.h5", _layout()).open()
    reference = tmp_path / "reference.h5"
    _write(reference, _layout())
    _write(tmp_path / "data.h5", _layout(), overwrite=True)
    assert_same_h5_content(reference, tmp_path / "data.h5")


def test_the_partial_file_only_appears_whole(tmp_path, monkeypatch):
    """A kill while HDF5 builds the empty file must not leave a PATH.part it cannot reopen:
    the file is built under another name and renamed, and a stale one is cleared."""
    import pinowave.data.writer as writer_module

    path = tmp_path / "data.h5"
    skeleton = tmp_path / "data.h5.new.part"
    skeleton.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)  # left by a run killed mid-creation
    seen = []
    create = writer_module._create_file

    def watched_create(file, layout):
        seen.append((Path(file.filename).name, (tmp_path / "data.h5.part").exists()))
        create(file, layout)

    monkeypatch.setattr(writer_module, "_create_file", watched_create)
    reference = tmp_path / "reference.h5"
    _write(reference, _layout())
    _write(path, _layout())
    assert seen[-1] == ("data.h5.new.part", False)
    assert not skeleton.exists() and not (tmp_path / "data.h5.part").exists()
    assert_same_h5_content(reference, path)


# ---------------------------------------------------------------- schema 2: future and stabilisation record


def _future_layout(n=N_SAMPLES, n_future=4) -> StoreLayout:
    from dataclasses import replace

    base = _layout(n=n)
    return replace(base, t_future=(NT + np.arange(n_future)) * 0.2, stabilization=True)


def _future_fields(layout: StoreLayout, indices, seed=0) -> dict[str, np.ndarray]:
    fields = _fields(layout, indices, seed)
    fields["stabilization_level"] = np.asarray(indices) % 3
    fields["energy_removed"] = np.asarray(indices) * 1e-3 + 1e-12
    fields["energy_drift"] = np.asarray(indices) * 1e-4
    return fields


def test_future_record_and_stabilisation_round_trip(tmp_path):
    layout = _future_layout()
    path = tmp_path / "v2.h5"
    with WaveStoreWriter(path, layout) as writer:
        for start in range(0, N_SAMPLES, 2):
            indices = np.arange(start, min(start + 2, N_SAMPLES))
            writer.write(indices, **_future_fields(layout, indices, seed=start))
        writer.finalize()
    store = WaveStore(path)
    assert store.has_future and store.fields[-5:] == (
        "eta_future",
        "phis_future",
        "stabilization_level",
        "energy_removed",
        "energy_drift",
    )
    np.testing.assert_allclose(store.t_future, [NT * 0.2, (NT + 1) * 0.2, (NT + 2) * 0.2, (NT + 3) * 0.2])
    sample = store.read(3)
    assert sample["eta_future"].shape == sample["phis_future"].shape == (NX, 4)
    assert sample["eta_future"].dtype == np.float32
    np.testing.assert_array_equal(store.stabilization_level, np.arange(N_SAMPLES) % 3)
    assert store.stabilization_level.dtype == np.int8 and store.energy_removed.dtype == np.float64
    # float64 is kept exactly (a float32 cast would lose the 1e-12)
    np.testing.assert_array_equal(store.energy_removed, np.arange(N_SAMPLES) * 1e-3 + 1e-12)
    stacked = store.read_many([4, 1], ("stabilization_level", "eta_future"))
    np.testing.assert_array_equal(stacked["stabilization_level"], [1, 1])
    with h5py.File(path, "r") as file:
        assert int(file.attrs["pinowave_schema"]) == 2
    xr = pytest.importorskip("xarray")
    with xr.open_dataset(path, engine="h5netcdf") as dataset:
        assert dataset["eta_future"].dims == ("sample", "x", "t_future")
        assert dataset["stabilization_level"].dims == ("sample",)
        assert dataset["t_future"].attrs["units"] == "s"


def test_compaction_keeps_the_stabilisation_record_with_its_samples(tmp_path):
    layout = _future_layout()
    path = tmp_path / "v2.h5"
    with WaveStoreWriter(path, layout) as writer:
        kept = [0, 2, 3]
        writer.write(kept, **_future_fields(layout, kept))
        writer.drop([1, 4], "simulation diverged")
        writer.finalize()
    store = WaveStore(path)
    np.testing.assert_array_equal(store.stabilization_level, np.array(kept) % 3)
    np.testing.assert_array_equal(store.energy_removed, np.array(kept) * 1e-3 + 1e-12)
    assert store.read(2, "eta_future")["eta_future"].shape == (NX, 4)


def test_version_1_file_still_reads(tmp_path):
    path = tmp_path / "v1.h5"
    _write(path, _layout())
    with h5py.File(path, "r+") as file:
        file.attrs["pinowave_schema"] = 1
    store = WaveStore(path)
    assert not store.has_future and store.t_future is None
    assert store.stabilization_level is None and store.energy_removed is None and store.energy_drift is None
    assert store.read(0, "eta")["eta"].shape == (NX, NT)


def test_half_future_record_is_refused(tmp_path):
    path = tmp_path / "v2.h5"
    layout = _future_layout()
    with WaveStoreWriter(path, layout) as writer:
        writer.write(np.arange(N_SAMPLES), **_future_fields(layout, np.arange(N_SAMPLES)))
        writer.finalize()
    with h5py.File(path, "r+") as file:
        del file["phis_future"]
    with pytest.raises(StoreError, match="field 'phis_future' is missing"):
        WaveStore(path)


def test_future_without_ground_truth_is_refused(tmp_path):
    from dataclasses import replace

    layout = replace(_layout(ground_truth=False), t_future=np.array([NT * 0.2]))
    with pytest.raises(StoreError, match="future record .* needs the ground truth"):
        WaveStoreWriter(tmp_path / "x.h5", layout)
    assert not list(tmp_path.iterdir())


def test_datamodule_reads_version_1_and_future_files_alike(tmp_path):
    from pinowave.data.datamodule import WaveDataModule

    v1, v2 = tmp_path / "v1.h5", tmp_path / "v2.h5"
    _write(v1, _layout())
    with h5py.File(v1, "r+") as file:
        file.attrs["pinowave_schema"] = 1
    layout = _future_layout()
    with WaveStoreWriter(v2, layout) as writer:
        for start in range(0, N_SAMPLES, 2):
            indices = np.arange(start, min(start + 2, N_SAMPLES))
            writer.write(indices, **_future_fields(layout, indices, seed=start))
        writer.finalize()
    batches = []
    for path in (v1, v2):
        data = WaveDataModule(str(path), case="buoy", batch_size=2)
        data.setup("fit")
        batches.append(next(iter(data.train_dataloader())))
    assert batches[0].keys() == batches[1].keys()
    for key, value in batches[0].items():
        if hasattr(value, "shape"):
            assert value.shape == batches[1][key].shape, key


# ---------------------------------------------------------------- durable writes (issue 12)


def test_data_that_never_reached_the_disk_are_found_before_the_rename(tmp_path, monkeypatch):
    """A write that HDF5 reports as done but that is lost (a full disk) never becomes PATH.

    The lost sample is marked pending again, an existing PATH stays as it was, and the next
    run rewrites exactly the lost sample into a file equal to an undisturbed one.
    """
    layout = _layout()
    reference = tmp_path / "reference.h5"
    _write(reference, layout)
    path = tmp_path / "data.h5"
    _write(path, layout, batch=5)  # an existing good file, to be overwritten
    good = path.read_bytes()

    real_write = WaveStoreWriter.write

    def write_then_lose_sample_2(self, indices, **fields):
        real_write(self, indices, **fields)
        if 2 in np.atleast_1d(indices):
            self._file["eta"][2] = 0.0  # what a failed flush leaves: the chunk's fill value

    monkeypatch.setattr(WaveStoreWriter, "write", write_then_lose_sample_2)
    with pytest.raises(StoreError, match=r"data.h5.part: 1 samples did not reach the disk .*first: 2.*untouched"):
        _write(path, layout, overwrite=True)
    assert path.read_bytes() == good
    monkeypatch.setattr(WaveStoreWriter, "write", real_write)
    with WaveStoreWriter(path, layout, overwrite=True) as writer:  # the same command resumes
        np.testing.assert_array_equal(writer.pending, [2])
        # the batch of the reference run that held sample 2 started at 2
        writer.write([2], **{name: values[:1] for name, values in _fields(layout, [2, 3], seed=2).items()})
        writer.finalize()
    assert_same_h5_content(reference, path)


def test_an_io_error_while_writing_is_one_line_and_keeps_the_finished_samples(tmp_path, monkeypatch):
    layout = _layout()
    path = tmp_path / "data.h5"
    real_setitem = h5py.Dataset.__setitem__

    def full_disk(self, key, value):
        if self.name == "/eta" and key == slice(2, 4):
            raise OSError(28, "No space left on device")
        return real_setitem(self, key, value)

    monkeypatch.setattr(h5py.Dataset, "__setitem__", full_disk)
    with pytest.raises(StoreError) as caught:
        _write(path, layout)
    message = str(caught.value)
    assert "\n" not in message
    assert "data.h5.part: writing samples [2, 3]" in message and "No space left on device" in message
    assert " free; " in message and "rerun the same command to resume" in message
    assert not path.exists()
    monkeypatch.setattr(h5py.Dataset, "__setitem__", real_setitem)
    with WaveStoreWriter(path, layout) as writer:
        np.testing.assert_array_equal(writer.pending, [2, 3, 4])


def test_output_paths_are_checked_before_any_work(tmp_path):
    layout = _layout()
    (tmp_path / "folder.h5").mkdir()
    with pytest.raises(StoreError, match="folder.h5: is a folder, expected a file path"):
        WaveStoreWriter(tmp_path / "folder.h5", layout, overwrite=True)
    (tmp_path / "plain").write_text("x")
    with pytest.raises(StoreError, match="plain is a file, not a folder"):
        WaveStoreWriter(tmp_path / "plain" / "data.h5", layout)


def test_too_little_free_space_is_refused_before_any_work(tmp_path, monkeypatch):
    from pinowave.data import writer as writer_module

    layout = _layout()
    monkeypatch.setattr(writer_module, "free_bytes", lambda folder: 1000)
    with pytest.raises(StoreError, match=r"needs about [\d.]+ [kMG]?B more on disk, .* has 1000 B free"):
        WaveStoreWriter(tmp_path / "data.h5", layout).open()
    assert not (tmp_path / "data.h5.part").exists()
