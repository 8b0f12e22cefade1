"""``pinowave reconstruct``: same fields from checkpoint and MLflow model, schema, bad inputs."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch
from _training_fixtures import SPLITS, trained_run, write_store  # noqa: F401 (fixture)

from pinowave.cli import main as pinowave_main
from pinowave.data.datamodule import WaveDataModule
from pinowave.data.reader import WaveStore
from pinowave.training.module import load_checkpoint


def reconstruct(args: list[str], capsys) -> tuple[int, str]:
    code = pinowave_main(["reconstruct", *args])
    captured = capsys.readouterr()
    return code, captured.err


def outputs(path):
    return [path, path.with_name(path.name + ".part"), path.with_name(path.name + ".times.csv")]


def test_checkpoint_and_mlflow_model_give_the_same_fields(trained_run, tmp_path, capsys):  # noqa: F811
    measurements = write_store(tmp_path / "measurements.h5", ground_truth=False, seed=3)
    from_checkpoint, from_mlflow = tmp_path / "a.h5", tmp_path / "b.h5"
    code, err = reconstruct(
        ["--model", trained_run.result.best_checkpoint, "--input", str(measurements), "--out", str(from_checkpoint)], capsys
    )
    assert code == 0, err
    code, err = reconstruct(
        [
            "--model", trained_run.result.model_uri,
            "--tracking_uri", trained_run.tracking_uri,
            "--input", str(measurements),
            "--out", str(from_mlflow),
            "--batch_size", "5",
        ],
        capsys,
    )
    assert code == 0, err
    a, b = WaveStore(from_checkpoint), WaveStore(from_mlflow)
    n = len(SPLITS)
    assert len(a) == len(b) == n and a.has_ground_truth and a.cases == {"buoy"}
    fields_a = a.read_many(range(n), ("eta", "phis", "buoy_eta"))
    fields_b = b.read_many(range(n), ("eta", "phis", "buoy_eta"))
    for name in ("eta", "phis"):
        np.testing.assert_allclose(fields_a[name], fields_b[name], rtol=1e-5, atol=1e-7)
    # The fields are the model's reconstruction of every sample of the input, in file order.
    module, _ = load_checkpoint(trained_run.result.best_checkpoint)
    data = WaveDataModule(str(measurements), predict_split="all", batch_size=n)
    batch = next(iter(data.predict_dataloader()))
    eta, phis = module.reconstructor.fields(batch["input"])
    np.testing.assert_allclose(fields_a["eta"], eta.numpy(), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(fields_a["phis"], phis.numpy(), rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(fields_a["buoy_eta"], batch["input"].numpy())
    assert "checkpoint" in a.layout.source and trained_run.result.model_uri in b.layout.source
    np.testing.assert_array_equal(a.metadata.split, np.array(SPLITS))
    with open(from_checkpoint.with_name("a.h5.times.csv")) as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["sample"]) for r in rows] == list(range(n))
    assert all(float(r["reconstruction_time_s"]) > 0 for r in rows)


@pytest.mark.parametrize("problem", ["missing input", "wrong case", "wrong shapes", "nan", "missing model", "output exists"])
def test_bad_input_is_one_line_and_leaves_no_output(trained_run, tmp_path, capsys, problem):  # noqa: F811
    model = trained_run.result.best_checkpoint
    source = tmp_path / "input.h5"
    out = tmp_path / "out.h5"
    expected = {
        "missing input": "input.h5: no such file",
        "wrong case": "field 'buoy_eta' is missing, needed for case 'buoy'",
        "wrong shapes": "nx is 48 (after subsampling), the model",
        "nan": "contains NaN or inf",
        "missing model": "no such checkpoint file or MLflow model URI",
        "output exists": "out.h5: already exists",
    }[problem]
    if problem == "wrong case":
        write_store(source, buoys=False, radar=True)
    elif problem == "wrong shapes":
        write_store(source, nx=48)
    elif problem == "nan":
        write_store(source, nan_in_measurements=True)
    elif problem == "missing model":
        write_store(source)
        model = str(tmp_path / "absent.ckpt")
    elif problem == "output exists":
        write_store(source)
        out.write_bytes(b"keep me")
    code, err = reconstruct(["--model", model, "--input", str(source), "--out", str(out)], capsys)
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("pinowave: error: ") and expected in lines[0], err
    if problem == "output exists":
        assert out.read_bytes() == b"keep me"
    else:
        assert not any(path.exists() for path in outputs(out))


def test_missing_required_option_is_one_line(capsys):
    code, err = reconstruct(["--input", "x.h5"], capsys)
    assert code == 2 and err.strip().startswith("pinowave: error: the following arguments are required: --model, --out")


def test_radar_model_reconstructs_a_radar_file(tmp_path, capsys):
    from _training_fixtures import tiny_config

    from pinowave.workflows.runner import fit_from_config

    store = write_store(tmp_path / "radar.h5")
    result = fit_from_config(tiny_config(store, tmp_path, case="radar", trainer={"max_epochs": 1}))
    out = tmp_path / "fields.h5"
    code, err = reconstruct(["--model", result.best_checkpoint, "--input", str(store), "--out", str(out)], capsys)
    assert code == 0, err
    written = WaveStore(out)
    assert written.cases == {"radar"} and written.calibration_index == WaveStore(store).calibration_index
    assert torch.isfinite(torch.from_numpy(written.read(0, "eta")["eta"])).all()


def test_a_model_reconstructs_on_a_finer_time_grid_than_it_was_trained_on(tmp_path, capsys):
    from _training_fixtures import tiny_config

    from pinowave.workflows.runner import fit_from_config

    store = write_store(tmp_path / "tiny.h5")
    config = tiny_config(store, tmp_path / "run", trainer={"max_epochs": 1}, data={"t_stride": 2})
    checkpoint = fit_from_config(config, run_test=False).best_checkpoint
    trained_grid, finer_grid = tmp_path / "dt1.h5", tmp_path / "dt05.h5"
    for out, extra in ((trained_grid, []), (finer_grid, ["--t_stride", "1"])):
        code, err = reconstruct(["--model", checkpoint, "--input", str(store), "--out", str(out), *extra], capsys)
        assert code == 0, err
    coarse, fine = WaveStore(trained_grid), WaveStore(finer_grid)
    assert (coarse.layout.grid.nt, fine.layout.grid.nt) == (16, 32)
    np.testing.assert_allclose(fine.layout.grid.dt, coarse.layout.grid.dt / 2)
    n = len(SPLITS)
    eta_coarse = coarse.read_many(range(n), ("eta",))["eta"]
    eta_fine = fine.read_many(range(n), ("eta",))["eta"]
    # The instants both grids share: the finer reconstruction is the trained one there.
    error = np.linalg.norm(eta_fine[..., ::2] - eta_coarse) / np.linalg.norm(eta_coarse)
    assert error < 2e-3

    code, err = reconstruct(
        ["--model", checkpoint, "--input", str(store), "--out", str(tmp_path / "x.h5"), "--t_stride", "3"], capsys
    )
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "t_stride = 3 must divide the t_stride of the model" in err
    assert not any(path.exists() for path in outputs(tmp_path / "x.h5"))


def test_refined_reconstruction_is_the_same_from_checkpoint_and_mlflow_model(trained_run, tmp_path, capsys):  # noqa: F811
    """``--refine_steps`` rebuilds the training loss from the model's own hyperparameters,
    which a checkpoint and a logged model both carry; the refined fields fit that loss better."""
    measurements = write_store(tmp_path / "measurements.h5", ground_truth=False, seed=3)
    plain, from_checkpoint, from_mlflow = tmp_path / "plain.h5", tmp_path / "a.h5", tmp_path / "b.h5"
    refine = ["--refine_steps", "8", "--input", str(measurements)]
    checkpoint = trained_run.result.best_checkpoint
    assert reconstruct(["--model", checkpoint, "--input", str(measurements), "--out", str(plain)], capsys)[0] == 0
    code, err = reconstruct(["--model", checkpoint, *refine, "--out", str(from_checkpoint)], capsys)
    assert code == 0, err
    code, err = reconstruct(
        ["--model", trained_run.result.model_uri, "--tracking_uri", trained_run.tracking_uri, *refine, "--out", str(from_mlflow)],
        capsys,
    )
    assert code == 0, err
    n = len(SPLITS)
    fields = {path.name: WaveStore(path).read_many(range(n), ("eta", "phis")) for path in (plain, from_checkpoint, from_mlflow)}
    for name in ("eta", "phis"):
        np.testing.assert_allclose(fields["a.h5"][name], fields["b.h5"][name], rtol=1e-4, atol=1e-6)
    assert not np.allclose(fields["a.h5"]["eta"], fields["plain.h5"]["eta"])

    module, _ = load_checkpoint(checkpoint)
    batch = next(iter(WaveDataModule(str(measurements), predict_split="all", batch_size=n).predict_dataloader()))

    def losses(eta, phis):
        return [
            float(module._loss_terms(torch.from_numpy(eta[i : i + 1]), torch.from_numpy(phis[i : i + 1]), {k: v[i : i + 1] for k, v in batch.items()})["loss"])
            for i in range(n)
        ]

    before, after = losses(**fields["plain.h5"]), losses(**fields["a.h5"])
    assert all(b < a for a, b in zip(before, after)), (before, after)


@pytest.mark.parametrize(("option", "value"), [("--refine_steps", "-1"), ("--refine_lr", "0")])
def test_refinement_options_out_of_range_are_one_line(trained_run, tmp_path, capsys, option, value):  # noqa: F811
    measurements = write_store(tmp_path / "measurements.h5", ground_truth=False, seed=3)
    out = tmp_path / "out.h5"
    code, err = reconstruct(["--model", trained_run.result.best_checkpoint, "--input", str(measurements), "--out", str(out), option, value], capsys)
    assert code == 2 and option.lstrip("-") in err and len(err.strip().splitlines()) == 1, err
    assert not any(path.exists() for path in outputs(out))
