"""``pinowave stream``: sliding-window forecasts over a long record, readable while written,
resumable after ``kill -9`` without losing or repeating an update."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pinowave.prediction.stream import pooled_ssp, read_stream
from tests._training_fixtures import DT, NT, trained_run  # noqa: F401
from tests.test_import import BUOY_X, linear_elevation, write_csv

HORIZON, EVERY = 4.0, 2.0


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    """300 s of five buoys at 2 Hz with a 10 s hole at 150-160 s."""
    time_axis = np.arange(0, 300, DT)
    eta = linear_elevation(BUOY_X, time_axis)
    keep = (time_axis < 150) | (time_axis >= 160)
    return write_csv(tmp_path_factory.mktemp("record") / "buoys.csv", time_axis[keep], eta[:, keep])


def _argv(model, record, out, *extra):
    buoy_x = ",".join(f"{x:g}" for x in BUOY_X)
    return ["--model", str(model), "--input", str(record), "--out", str(out), "--buoy_x", buoy_x,
            "--horizon", str(HORIZON), "--every", str(EVERY), "--at", "200", *map(str, extra)]


def _stream(argv, capsys):
    from pinowave.cli import main

    code = main(["stream", *argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_stream_forecasts_every_window_and_skips_the_gap(trained_run, record, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "stream.h5"
    code, stdout, stderr = _stream(_argv(trained_run.result.best_checkpoint, record, out), capsys)
    assert code == 0, stderr
    result = read_stream(out)
    window = NT * DT  # 16 s
    expected = int((300 - DT - (window - DT)) // EVERY) + 1
    assert result["window_end"].size == expected and f"{expected} updates" in stdout
    np.testing.assert_allclose(np.diff(result["window_end"]), EVERY)
    ends = result["window_end"]
    spans_gap = (ends > 150 - DT) & (ends - window + DT < 160)
    assert (result["status"][spans_gap] == 0).all() and (result["status"][~spans_gap] == 1).all()
    done = result["status"] == 1
    assert np.isfinite(result["point_eta"][done]).all() and np.isnan(result["point_eta"][~done]).all()
    assert result["point_eta"].shape[1:] == (6, int(HORIZON / DT))  # five buoys and --at 200
    np.testing.assert_allclose(result["point_x"], [*BUOY_X, 200.0])
    # the last buoy is downstream of the others: the zone reaches it, so there is skill to score
    assert result["point_zone"][done, 4].any()
    assert np.isfinite(result["ssp"][done]).any()
    # the pooled skill is the SSP of everything scored, recomputed from the stored series
    scored = result["point_zone"][:, :5].astype(bool) & np.isfinite(result["buoy_measured"])
    forecast, measured = result["point_eta"][:, :5][scored], result["buoy_measured"][scored]
    direct = np.linalg.norm(forecast - measured) / (np.linalg.norm(forecast) + np.linalg.norm(measured))
    np.testing.assert_allclose(pooled_ssp(result["skill_sums"].sum(axis=(0, 1))), direct, rtol=1e-5)
    assert "latency per update" in stdout and "network" in stdout


def test_killed_stream_resumes_without_losing_or_repeating_updates(trained_run, record, tmp_path, capsys):  # noqa: F811
    model = trained_run.result.best_checkpoint
    reference = tmp_path / "reference.h5"
    assert _stream(_argv(model, record, reference), capsys)[0] == 0

    out = tmp_path / "stream.h5"
    argv = _argv(model, record, out, "--realtime_factor", 40)  # 2 s per update / 40 = 50 ms
    process = subprocess.Popen([sys.executable, "-m", "pinowave.cli", "stream", *argv],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=os.getcwd())
    seen = 0
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        if out.exists():
            try:
                seen = read_stream(out)["window_end"].size  # a reader opens the file while it grows
            except (OSError, KeyError):
                seen = 0
            if seen >= 5:
                break
        time.sleep(0.05)
    assert process.poll() is None, f"the stream ended before it was killed: {process.stderr.read().decode()[-500:]}"
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    interrupted = read_stream(out)["window_end"].size
    assert 5 <= interrupted < read_stream(reference)["window_end"].size

    code, stdout, stderr = _stream(argv, capsys)
    assert code == 0, stderr
    assert f"resumed at update {interrupted}" in stdout
    resumed, whole = read_stream(out), read_stream(reference)
    np.testing.assert_array_equal(resumed["window_end"], whole["window_end"])
    np.testing.assert_array_equal(resumed["status"], whole["status"])
    np.testing.assert_allclose(resumed["point_eta"], whole["point_eta"], rtol=1e-5, atol=1e-6)


def test_a_reader_that_holds_the_file_never_stops_the_writer(trained_run, record, tmp_path, capsys, monkeypatch):  # noqa: F811
    """A reader may open the output the instant it appears and keep it open, on a first run
    and on a resume: the writer must never need to reopen a path a reader holds (errno 11)."""
    import h5py

    from pinowave.prediction import stream as stream_module

    out = tmp_path / "stream.h5"
    readers = []

    def slip_in():
        if out.exists():
            readers.append(h5py.File(out, "r", swmr=True))

    for name in ("_create", "_recover", "_publish"):
        def wrapped(*args, _original=getattr(stream_module, name), **kwargs):
            result = _original(*args, **kwargs)
            slip_in()
            return result

        monkeypatch.setattr(stream_module, name, wrapped)
    argv = _argv(trained_run.result.best_checkpoint, record, out, "--stop", 60)
    try:
        code, _, stderr = _stream(argv, capsys)
        assert code == 0, stderr
        code, stdout, stderr = _stream(argv, capsys)  # the first run's reader still holds the file
        assert code == 0 and "resumed at update" in stdout, stderr
        assert len(readers) >= 2
    finally:
        for reader in readers:
            reader.close()
    assert read_stream(out)["window_end"].size > 0


def test_a_stream_of_other_settings_is_not_resumed(trained_run, record, tmp_path, capsys):  # noqa: F811
    model = trained_run.result.best_checkpoint
    out = tmp_path / "stream.h5"
    assert _stream(_argv(model, record, out, "--stop", 60), capsys)[0] == 0
    code, _, stderr = _stream(_argv(model, record, out, "--stop", 60, "--order", 2), capsys)
    assert code == 2 and len(stderr.strip().splitlines()) == 1
    assert "holds a stream with order = 3, now 2" in stderr
    code, stdout, _ = _stream(_argv(model, record, out, "--stop", 60), capsys)  # same settings: nothing left to do
    assert code == 0 and "resumed at update" in stdout


def test_a_refined_stream_forecasts_from_the_refined_reconstruction(trained_run, record, tmp_path, capsys):  # noqa: F811
    """``--refine_steps`` refines each window on its own loss (its buoys and the physics)
    before the forecast; the forecast changes with it, and a stream is resumed only with the
    refinement it was started with."""
    model = trained_run.result.best_checkpoint
    streamed = {}
    for steps in (0, 6):
        out = tmp_path / f"stream{steps}.h5"
        code, _, stderr = _stream(_argv(model, record, out, "--stop", 40, "--refine_steps", steps), capsys)
        assert code == 0, stderr
        streamed[steps] = read_stream(out)
    done = streamed[6]["status"] == 1
    assert done.any() and (streamed[0]["status"] == streamed[6]["status"]).all()
    assert np.isfinite(streamed[6]["point_eta"][done]).all()
    assert not np.allclose(streamed[0]["point_eta"][done], streamed[6]["point_eta"][done])
    code, _, stderr = _stream(_argv(model, record, tmp_path / "stream6.h5", "--stop", 40, "--refine_steps", 3), capsys)
    assert code == 2 and "refine_steps = 6, now 3" in stderr, stderr


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--every", 0.3], "--every 0.3 s is not a multiple of the record step 0.5 s"),
        (["--horizon", -1], "--horizon must be a positive number"),
        (["--start", 295], "shorter than one window"),
    ],
)
def test_bad_stream_settings_are_one_line_and_write_nothing(trained_run, record, tmp_path, capsys, extra, message):  # noqa: F811
    out = tmp_path / "stream.h5"
    code, _, stderr = _stream(_argv(trained_run.result.best_checkpoint, record, out, *extra), capsys)
    assert code == 2 and len(stderr.strip().splitlines()) == 1 and message in stderr, stderr
    assert not out.exists()


def test_with_a_time_stride_now_is_the_last_sample_the_model_saw(tmp_path, record, capsys):
    """A model trained on every 2nd time step: its window ends at the last sample it reads,
    and the leads are counted from there (forecast and measurement at the same times)."""
    from pinowave.workflows.runner import fit_from_config
    from tests._training_fixtures import tiny_config, write_store

    store = write_store(tmp_path / "tiny.h5")
    result = fit_from_config(tiny_config(store, tmp_path, trainer={"max_epochs": 1}, data={"t_stride": 2}))
    out = tmp_path / "stream.h5"
    code, _, stderr = _stream(_argv(result.best_checkpoint, record, out, "--stop", 80), capsys)
    assert code == 0, stderr
    streamed = read_stream(out)
    model_dt, span = 2 * DT, (NT // 2 - 1) * 2 + 1  # the model sees 16 samples 1 s apart
    np.testing.assert_allclose(streamed["lead"][:3], [model_dt, 2 * model_dt, 3 * model_dt])
    np.testing.assert_allclose(streamed["window_end"][0], (span - 1) * DT)
    ends = streamed["window_end"][:, None] + streamed["lead"][None, :4]  # (update, lead)
    for buoy, position in enumerate(BUOY_X):
        truth = linear_elevation(np.array([position]), ends.ravel()).reshape(ends.shape)
        np.testing.assert_allclose(streamed["buoy_measured"][:, buoy, :4], truth, atol=2e-4)
