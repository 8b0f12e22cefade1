"""Fault injection, end to end (issue 12): every command run as a user runs it, in a fresh
process, against bad paths, bad files, full disks, unreachable services and ``kill -9``.

Each case asserts what the user sees and what is left on disk:

* the exit status (2: the user's input or environment; 143 / -9: interrupted);
* exactly one line on stderr naming the problem, and no traceback;
* no file at the final path unless it is complete (an existing one untouched);
* nothing lost and nothing done twice once the fault is gone (resumes are exact).

Disk-full cases use a real small tmpfs where the machine lets us mount one (root on Linux),
else an ``OSError(ENOSPC)`` injected at the h5py write layer (``tests/_fault_injection.py``).

``pytest -m faults --fault-table PATH`` also writes the table of cases and what each gave.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import yaml

from tests._training_fixtures import DT, tiny_config, trained_run, write_config, write_store  # noqa: F401
from tests.test_generate import TINY
from tests.test_import import BUOY_X, linear_elevation, write_csv

pytestmark = pytest.mark.faults

REPO = Path(__file__).resolve().parents[1]
UNREACHABLE_S = 15.0  # the bound for reporting an unreachable service


@dataclass
class Outcome:
    """What one command run gave."""

    code: int
    stdout: str
    stderr: str
    seconds: float

    @property
    def lines(self) -> list[str]:
        return [line for line in self.stderr.splitlines() if line.strip()]


INJECTION = REPO / "tests" / "_fault_injection.py"
ENV = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}


class Runner:
    """Runs ``pinowave ARGV`` as a process of its own: forked from one warm interpreter
    (``_fault_injection.py serve``, a fraction of a second per run), or with ``fresh=True``
    a new interpreter (10-15 s: imports torch, Lightning, MLflow), optionally with a fault."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.count = 0
        self.server = subprocess.Popen(
            [sys.executable, str(INJECTION), "serve"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            text=True, env=ENV, cwd=REPO,
        )
        assert json.loads(self.server.stdout.readline()) == {"ready": True}

    def __call__(
        self, argv, *, inject=None, timeout: float = 300, cwd: Path | None = None, fresh: bool = False,
        kill: dict | None = None,
    ) -> Outcome:
        argv = [str(a) for a in argv]
        if fresh:
            command = [sys.executable, str(INJECTION), *inject, "--", *argv] if inject else [
                sys.executable, "-m", "pinowave.cli", *argv]
            began = time.monotonic()
            done = subprocess.run(command, capture_output=True, text=True, timeout=timeout, cwd=cwd or REPO, env=ENV)
            return Outcome(done.returncode, done.stdout, done.stderr, time.monotonic() - began)
        self.count += 1
        out, err = self.folder / f"{self.count}.out", self.folder / f"{self.count}.err"
        request = {"argv": argv, "inject": inject, "cwd": str(cwd or REPO), "stdout": str(out), "stderr": str(err),
                   "timeout": timeout, "kill": kill}
        self.server.stdin.write(json.dumps(request) + "\n")
        self.server.stdin.flush()
        answer = json.loads(self.server.stdout.readline())
        return Outcome(answer["code"], out.read_text(), err.read_text(), answer["seconds"])

    def close(self) -> None:
        self.server.stdin.close()
        self.server.wait(timeout=30)


@pytest.fixture(scope="session")
def run(tmp_path_factory):
    runner = Runner(tmp_path_factory.mktemp("fault_runs"))
    yield runner
    runner.close()


PROGRESS_BAR = "\u2501"  # rich's bar: a progress bar's last frame may precede the error


def assert_one_line(outcome: Outcome, expected: str, code: int = 2) -> None:
    """Exit ``code``, no traceback, one line on stderr (besides a progress bar's last frame)
    that contains ``expected``."""
    assert "Traceback" not in outcome.stderr, outcome.stderr[-3000:]
    assert outcome.code == code, (outcome.code, outcome.stderr[-2000:])
    lines = [line for line in outcome.lines if PROGRESS_BAR not in line]
    assert len(lines) == 1 and outcome.lines[-1] == lines[0], outcome.stderr[-2000:]
    assert expected in lines[0], lines[0]


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ----------------------------------------------------------------------------- the world


@dataclass
class World:
    """Inputs shared by all cases (made once per session)."""

    root: Path
    store: Path
    model: Path
    tracking_uri: str
    design: Path
    train_config: Path
    record: Path
    a_file: Path  # a plain file, to be used as a parent folder
    bad_files: dict[str, Path] = field(default_factory=dict)


@pytest.fixture(scope="session")
def world(tmp_path_factory, trained_run) -> World:  # noqa: F811
    root = tmp_path_factory.mktemp("faults")
    store = write_store(root / "tiny.h5")
    design = root / "design.yaml"
    design.write_text(yaml.safe_dump(TINY))
    train_config = write_config(root / "train.yaml", tiny_config(store, root / "fit", trainer={"max_epochs": 1}))
    time_axis = np.arange(0, 120, DT)
    record = write_csv(root / "buoys.csv", time_axis, linear_elevation(BUOY_X, time_axis))
    a_file = root / "a_file"
    a_file.write_text("a plain file, not a folder\n")
    model = Path(trained_run.result.best_checkpoint)

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {root / 'payload_ran'}",))

    bad = {
        "missing": root / "missing.ckpt",
        "garbage": root / "garbage.ckpt",
        "truncated": root / "truncated.ckpt",
        "pickle": root / "payload.ckpt",
    }
    bad["garbage"].write_text("not a checkpoint\n")
    bad["truncated"].write_bytes(model.read_bytes()[:2000])
    torch.save({"state_dict": Payload()}, bad["pickle"])
    inputs = {
        "not_hdf5": root / "not_hdf5.h5",
        "no_buoys": write_store(root / "radar_only.h5", buoys=False),
        "nan": write_store(root / "nan.h5", nan_in_measurements=True),
        "wrong_grid": write_store(root / "wrong_grid.h5", nx=48),
        "with_future": write_store(root / "with_future.h5", future_steps=16),
    }
    inputs["not_hdf5"].write_text("plain text\n")
    world = World(root, store, model, trained_run.tracking_uri, design, train_config, record, a_file, {**bad, **inputs})
    yield world
    assert not (root / "payload_ran").exists(), "a pickle payload in a checkpoint was executed"


# ----------------------------------------------------------------------------- one-line cases

# (id, arguments, expected text in the one stderr line). ``{x}`` fields are filled from the
# world and the case's own folder ``{tmp}``; every case also checks that nothing was written
# at the output path.
ONE_LINE_CASES = [
    # generate
    ("generate/missing config", "generate --config {tmp}/none.yaml --out {tmp}/o.h5", "no such config file"),
    ("generate/bad yaml", "generate --config {bad_yaml} --out {tmp}/o.h5", "bad.yaml"),
    ("generate/unknown key", "generate --config {unknown_key} --out {tmp}/o.h5", "gridd"),
    ("generate/bad value", "generate --config {bad_value} --out {tmp}/o.h5", "n_points"),
    ("generate/out under a file", "generate --config {design} --out {a_file}/o.h5", "a_file"),
    ("generate/out unwritable", "generate --config {design} --out /proc/pinowave/o.h5", "folder /proc is not writable"),
    ("generate/out is a folder", "generate --config {design} --out {tmp} --overwrite", "is a folder"),
    ("generate/out exists", "generate --config {design} --out {existing}", "--overwrite"),
    ("generate/workers 0", "generate --config {design} --out {tmp}/o.h5 --workers 0", "--workers"),
    ("generate/no cuda", "generate --config {design} --out {tmp}/o.h5 --device cuda:7", "cuda:7"),
    # fit / test
    ("fit/missing config", "fit --config {tmp}/none.yaml", "none.yaml"),
    ("fit/unknown key", "fit --config {train_config} --model.nope 1", "nope"),
    ("fit/missing data", "fit --config {train_config} --data.path {tmp}/absent.h5", "absent.h5"),
    ("fit/data not hdf5", "fit --config {train_config} --data.path {not_hdf5}", "not_hdf5.h5"),
    ("fit/data lacks field", "fit --config {train_config} --data.path {no_buoys}", "buoy_eta"),
    ("fit/data with nan", "fit --config {train_config} --data.path {nan}", "NaN"),
    ("fit/missing checkpoint", "fit --config {train_config} --ckpt_path {missing}", "no such checkpoint file"),
    ("fit/garbage checkpoint", "fit --config {train_config} --ckpt_path {garbage}", "not a torch.save zip archive"),
    ("fit/pickle checkpoint", "fit --config {train_config} --ckpt_path {pickle}", "never runs code"),
    ("fit/root under a file", "fit --config {train_config} --trainer.default_root_dir {a_file}/runs", "a_file is a file"),
    ("test/truncated checkpoint", "test --config {train_config} --ckpt_path {truncated}", "not a torch.save zip archive"),
    ("test/wrong grid", "test --config {train_config} --data.path {wrong_grid} --ckpt_path {model}", "nx is 48"),
    # reconstruct
    ("reconstruct/missing model", "reconstruct --model {missing} --input {store} --out {tmp}/r.h5", "missing.ckpt"),
    ("reconstruct/garbage model", "reconstruct --model {garbage} --input {store} --out {tmp}/r.h5", "garbage.ckpt"),
    ("reconstruct/truncated model", "reconstruct --model {truncated} --input {store} --out {tmp}/r.h5", "truncated.ckpt"),
    ("reconstruct/pickle model", "reconstruct --model {pickle} --input {store} --out {tmp}/r.h5", "never runs code"),
    ("reconstruct/missing input", "reconstruct --model {model} --input {tmp}/absent.h5 --out {tmp}/r.h5", "absent.h5"),
    ("reconstruct/input not hdf5", "reconstruct --model {model} --input {not_hdf5} --out {tmp}/r.h5", "not_hdf5.h5"),
    ("reconstruct/input lacks field", "reconstruct --model {model} --input {no_buoys} --out {tmp}/r.h5", "buoy_eta"),
    ("reconstruct/input with nan", "reconstruct --model {model} --input {nan} --out {tmp}/r.h5", "NaN"),
    ("reconstruct/input of another grid", "reconstruct --model {model} --input {wrong_grid} --out {tmp}/r.h5", "48"),
    ("reconstruct/out under a file", "reconstruct --model {model} --input {store} --out {a_file}/r.h5", "a_file"),
    ("reconstruct/out unwritable", "reconstruct --model {model} --input {store} --out /proc/pinowave/r.h5", "folder /proc is not writable"),
    ("reconstruct/out is a folder", "reconstruct --model {model} --input {store} --out {tmp} --overwrite", "is a folder"),
    ("reconstruct/out exists", "reconstruct --model {model} --input {store} --out {existing}", "--overwrite"),
    # forecast
    ("forecast/missing model", "forecast --model {missing} --input {store} --out {tmp}/f.h5", "missing.ckpt"),
    ("forecast/bad horizon", "forecast --model {model} --input {store} --out {tmp}/f.h5 --horizon -5", "--horizon"),
    ("forecast/out under a file", "forecast --model {model} --input {store} --out {a_file}/f.h5", "a_file"),
    ("forecast/out exists", "forecast --model {model} --input {store} --out {existing}", "--overwrite"),
    # import
    ("import/missing record", "import --input {tmp}/absent.csv --model {model} --out {tmp}/i.h5", "absent.csv"),
    ("import/garbage record", "import --input {garbage_csv} --model {model} --out {tmp}/i.h5", "garbage.csv"),
    ("import/unknown units", "import --input {record} --model {model} --out {tmp}/i.h5 --units furlong", "furlong"),
    ("import/out under a file", "import --input {record} --model {model} --out {a_file}/i.h5", "a_file"),
    ("import/out exists", "import --input {record} --model {model} --out {existing}", "--overwrite"),
    # stream
    ("stream/bad every", "stream --model {model} --input {record} --out {tmp}/s.h5 --buoy_x {buoy_x} --every 0.3", "--every"),
    ("stream/out under a file", "stream --model {model} --input {record} --out {a_file}/s.h5 --buoy_x {buoy_x}", "a_file"),
    ("stream/garbage model", "stream --model {garbage} --input {record} --out {tmp}/s.h5 --buoy_x {buoy_x}", "garbage.ckpt"),
    # sweep
    ("sweep/missing study", "sweep --config {tmp}/none.yaml --storage {tmp}/s.log", "none.yaml"),
    ("sweep/storage under a file", "sweep --config {study} --storage {a_file}/s.log", "a_file"),
    ("sweep/unknown storage scheme", "sweep --config {study} --storage nosuchdb://x", "nosuchdb"),
    ("sweep-report/unknown study", "sweep-report tiny --storage {tmp}/empty.log --no_mlflow", "empty.log"),
]


def _fill(template: str, world: World, tmp: Path) -> list[str]:
    values = {
        "tmp": tmp, "design": world.design, "train_config": world.train_config, "store": world.store,
        "model": world.model, "record": world.record, "a_file": world.a_file,
        "buoy_x": ",".join(f"{x:g}" for x in BUOY_X), **world.bad_files,
    }
    if "{bad_yaml}" in template:
        values["bad_yaml"] = tmp / "bad.yaml"
        values["bad_yaml"].write_text("grid: [1, 2\n")
    if "{unknown_key}" in template:
        values["unknown_key"] = tmp / "unknown.yaml"
        values["unknown_key"].write_text(yaml.safe_dump({**TINY, "gridd": 1}))
    if "{bad_value}" in template:
        values["bad_value"] = tmp / "bad_value.yaml"
        values["bad_value"].write_text(yaml.safe_dump({**TINY, "grid": {**TINY["grid"], "n_points": "many"}}))
    if "{existing}" in template:
        values["existing"] = tmp / "existing.h5"
        values["existing"].write_bytes(b"an older result the user keeps\n")
    if "{garbage_csv}" in template:
        values["garbage_csv"] = tmp / "garbage.csv"
        values["garbage_csv"].write_text("this,is\nnot a,record,at all\n\x00\x01\n")
    if "{study}" in template:
        values["study"] = tmp / "study.yaml"
        values["study"].write_text(yaml.safe_dump({
            "study_name": "tiny", "base_config": str(world.train_config),
            "search_space": {"model.width": [4]}, "sampler": {"name": "grid"},
        }))
    return [part.format(**values) for part in template.split()]


@pytest.mark.parametrize(("case", "template", "expected"), ONE_LINE_CASES, ids=[c[0] for c in ONE_LINE_CASES])
def test_bad_input_is_one_line_and_leaves_nothing(world, run, tmp_path, case, template, expected, fault_table):
    argv = _fill(template, world, tmp_path)
    before = {p: digest(p) for p in tmp_path.rglob("*") if p.is_file()}
    with fault_table.case(case) as row:
        row["outcome"] = outcome = run(argv)
        assert_one_line(outcome, expected)
        after = {p: digest(p) for p in tmp_path.rglob("*") if p.is_file()}
        assert after == before, f"files appeared or changed: {sorted(set(after) ^ set(before))}"


# ----------------------------------------------------------------------------- full disks


def _generate(world: World, out: Path, *extra) -> list:
    return ["generate", "--config", world.design, "--out", out, "--quiet", "--workers", 1, *extra]


@pytest.fixture(scope="session")
def reference_store(world, run) -> Path:
    """The design generated without any fault: what every resumed run must equal."""
    out = world.root / "reference.h5"
    outcome = run(_generate(world, out))
    assert outcome.code == 0, outcome.stderr
    return out


def _finished_samples(part: Path) -> int:
    with h5py.File(part, "r") as file:
        return int((file["_progress/status"][()] == 1).sum())


def test_disk_full_during_generate_keeps_the_finished_samples_and_resumes_exactly(
    world, run, reference_store, tmp_path, fault_table
):
    from tests.test_store import assert_same_h5_content

    out = tmp_path / "o.h5"
    with fault_table.case("generate/disk full mid-write (injected), then resumed") as row:
        row["outcome"] = outcome = run(_generate(world, out), inject=["enospc-after", 40])
        assert_one_line(outcome, "No space left on device")
        assert "free space and rerun the same command to resume" in outcome.lines[-1]
        assert not out.exists() and 0 < _finished_samples(Path(f"{out}.part")) < 8
        resumed = run(_generate(world, out))
        assert resumed.code == 0, resumed.stderr
        assert not Path(f"{out}.part").exists()
        assert_same_h5_content(reference_store, out)  # nothing lost, nothing done twice
        assert digest(out) == digest(reference_store)  # byte for byte


def test_disk_full_during_generate_overwrite_keeps_the_old_file(world, run, reference_store, tmp_path, fault_table):
    out = tmp_path / "o.h5"
    out.write_bytes(reference_store.read_bytes())
    old = digest(out)
    with fault_table.case("generate --overwrite/disk full mid-write (injected)") as row:
        row["outcome"] = outcome = run(_generate(world, out, "--overwrite"), inject=["enospc-after", 40])
        assert_one_line(outcome, "No space left on device")
        assert digest(out) == old


def _tmpfs(folder: Path, size_bytes: int) -> bool:
    """Mount a tmpfs of ``size_bytes`` at ``folder``; False where the machine does not allow it."""
    folder.mkdir(parents=True, exist_ok=True)
    if not sys.platform.startswith("linux"):
        return False
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_bytes}", "tmpfs", str(folder)],
                          capture_output=True, text=True)
    return done.returncode == 0


@contextlib.contextmanager
def small_disk(folder: Path, size_bytes: int):
    if not _tmpfs(folder, size_bytes):
        pytest.skip("cannot mount a tmpfs here (needs root on Linux); the injected cases cover the write path")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def test_a_too_small_real_disk_is_refused_before_any_work(world, run, reference_store, tmp_path, fault_table):
    size = reference_store.stat().st_size
    with fault_table.case("generate/real tmpfs smaller than the output") as row, small_disk(tmp_path / "disk", size // 2) as disk:
        row["outcome"] = outcome = run(_generate(world, disk / "o.h5"))
        assert_one_line(outcome, "free")
        assert list(disk.iterdir()) == []
    with fault_table.case("generate --overwrite/real tmpfs too small for a second copy") as row, small_disk(
        tmp_path / "disk2", size + size // 2
    ) as disk:
        out = disk / "o.h5"
        out.write_bytes(reference_store.read_bytes())
        row["outcome"] = outcome = run(_generate(world, out, "--overwrite"))
        assert_one_line(outcome, "free")
        assert digest(out) == digest(reference_store) and sorted(p.name for p in disk.iterdir()) == ["o.h5"]


@pytest.mark.parametrize(
    ("case", "template", "writes", "leaves_part"),
    [
        ("reconstruct", "reconstruct --model {model} --input {store} --out {out}", 3, False),
        ("forecast", "forecast --model {model} --input {store} --out {out} --horizon 4", 3, False),
        ("import", "import --model {model} --input {record} --buoy_x {buoy_x} --out {out}", 15, True),
    ],
)
def test_disk_full_while_writing_leaves_no_output(world, run, tmp_path, fault_table, case, template, writes, leaves_part):
    out = tmp_path / "out.h5"
    argv = _fill(template.replace("{out}", str(out)), world, tmp_path)
    with fault_table.case(f"{case}/disk full while writing (injected)") as row:
        row["outcome"] = outcome = run(argv, inject=["enospc-after", writes])
        assert_one_line(outcome, "No space left on device")
        assert not out.exists()
        part = Path(f"{out}.part")
        assert part.exists() == leaves_part, "a .part is kept exactly where rerunning resumes it"
        if leaves_part:  # import: the rerun resumes and gives the file of an undisturbed run
            from tests.test_store import assert_same_h5_content

            assert run(argv).code == 0
            clean = tmp_path / "clean.h5"
            assert run(_fill(template.replace("{out}", str(clean)), world, tmp_path)).code == 0
            assert_same_h5_content(clean, out)


STREAM = "stream --model {model} --input {record} --buoy_x {buoy_x} --horizon 4 --every 2 --out {out}"


@pytest.fixture(scope="session")
def reference_stream(world, run) -> Path:
    out = world.root / "reference_stream.h5"
    outcome = run(_fill(STREAM.replace("{out}", str(out)), world, world.root))
    assert outcome.code == 0, outcome.stderr
    return out


def _same_stream(a: Path, b: Path) -> None:
    from pinowave.prediction.stream import read_stream

    first, second = read_stream(a), read_stream(b)
    np.testing.assert_array_equal(first["window_end"], second["window_end"])
    np.testing.assert_array_equal(first["status"], second["status"])
    np.testing.assert_allclose(first["point_eta"], second["point_eta"], rtol=1e-5, atol=1e-6)


def test_disk_full_during_a_stream_keeps_the_finished_updates_and_resumes(world, run, reference_stream, tmp_path, fault_table):
    out = tmp_path / "s.h5"
    argv = _fill(STREAM.replace("{out}", str(out)), world, tmp_path)
    with fault_table.case("stream/disk full at an update (injected), then resumed") as row:
        row["outcome"] = outcome = run(argv, inject=["enospc-after", 100])
        assert_one_line(outcome, "No space left on device")
        assert "finished updates are kept" in outcome.lines[-1]
        resumed = run(argv)
        assert resumed.code == 0 and "resumed at update" in resumed.stdout, resumed.stderr
        _same_stream(reference_stream, out)


# ----------------------------------------------------------------------------- services


@pytest.fixture(scope="session")
def silent_port():
    """A port that accepts connections and never answers (a hung server or a firewall)."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(64)
    yield server.getsockname()[1]
    server.close()


@pytest.fixture(scope="session")
def closed_port():
    """A port nobody listens on (connection refused)."""
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    return port


SERVICE_CASES = [
    ("fit/tracking server silent", "fit --config {train_config} --mlflow.enabled true --mlflow.tracking_uri {silent}", "no MLflow server answers"),
    ("fit/tracking server refuses", "fit --config {train_config} --mlflow.enabled true --mlflow.tracking_uri {closed}", "no MLflow server answers"),
    ("test/tracking server silent", "test --config {train_config} --ckpt_path {model} --mlflow.enabled true --mlflow.tracking_uri {silent}", "no MLflow server answers"),
    ("reconstruct/model on a silent server", "reconstruct --model runs:/0123456789abcdef/model --tracking_uri {silent} --input {store} --out {tmp}/r.h5", "no MLflow server answers"),
    ("forecast/tracking server silent", "forecast --model {model} --input {with_future} --out {tmp}/f.h5 --tracking_uri {silent} --experiment e --score true", "no MLflow server answers"),
    ("stream/tracking server silent", f"{STREAM.replace('{out}', '{tmp}/s.h5')} --tracking_uri {{silent}} --experiment e", "no MLflow server answers"),
    ("sweep/PostgreSQL silent", "sweep --config {study} --storage postgresql://u:p@127.0.0.1:{silent_port}/db", "storage"),
    ("sweep/PostgreSQL refuses", "sweep --config {study} --storage postgresql://u:p@127.0.0.1:{closed_port}/db", "storage"),
]


@pytest.mark.parametrize(("case", "template", "expected"), SERVICE_CASES, ids=[c[0] for c in SERVICE_CASES])
def test_an_unreachable_service_is_one_line_within_seconds(
    world, run, tmp_path, silent_port, closed_port, fault_table, case, template, expected
):
    template = template.replace("{silent}", f"http://127.0.0.1:{silent_port}").replace(
        "{closed}", f"http://127.0.0.1:{closed_port}"
    ).replace("{silent_port}", str(silent_port)).replace("{closed_port}", str(closed_port))
    argv = _fill(template, world, tmp_path)
    before = {p for p in tmp_path.rglob("*")}
    with fault_table.case(case) as row:
        row["outcome"] = outcome = run(argv, timeout=120)
        assert_one_line(outcome, expected)
        assert outcome.seconds <= UNREACHABLE_S, f"took {outcome.seconds:.1f} s"
        assert {p for p in tmp_path.rglob("*")} == before
        assert not list((world.root / "fit").glob("checkpoints/*/*.ckpt")) or case.startswith("test")


# ----------------------------------------------------------------------------- kill -9


@pytest.mark.parametrize("point", range(2))
def test_generate_killed_at_a_random_point_resumes_to_the_same_file(world, run, reference_store, tmp_path, fault_table, point):
    delay = random.Random().uniform(0.0, 1.5)
    out = tmp_path / "o.h5"
    with fault_table.case(f"generate/kill -9 {delay:.2f} s into the run, then resumed") as row:
        outcome = run(_generate(world, out), kill={"when": f"{out}.part", "after": delay})
        row["outcome"] = outcome
        if outcome.code == 0:  # finished before the kill: nothing to resume, still the same file
            assert digest(out) == digest(reference_store)
            return
        assert outcome.code == -signal.SIGKILL and not out.exists(), (delay, outcome.stderr)
        resumed = run(_generate(world, out))
        assert resumed.code == 0 and "Traceback" not in resumed.stderr, (delay, resumed.stderr)
        assert digest(out) == digest(reference_store), delay  # byte for byte


def _history(checkpoint: Path) -> list[float]:
    state = torch.load(checkpoint, weights_only=True)
    rows = next(v for k, v in state["callbacks"].items() if k.startswith("FitHistory"))["rows"]
    return [loss for row in rows for loss in (row["train/loss"], row["val/loss"])]


def test_fit_killed_at_a_random_point_resumes_to_the_uninterrupted_run(world, run, tmp_path, fault_table):
    epochs = 16  # tiny epochs take about 0.2 s: the kill lands well before the end
    whole_root, split_root = tmp_path / "whole", tmp_path / "split"

    def fit(root: Path, **kwargs) -> Outcome:
        return run(["fit", "--config", world.train_config, "--trainer.max_epochs", epochs,
                    "--trainer.default_root_dir", root, *kwargs.pop("extra", [])], **kwargs)

    assert fit(whole_root).code == 0
    (whole,) = whole_root.glob("checkpoints/*/last.ckpt")
    delay = random.Random().uniform(0.0, 1.0)
    for _ in range(4):
        outcome = fit(split_root, kill={"when": f"{split_root}/checkpoints/*/last.ckpt", "after": delay})
        if outcome.code != 0:
            break
        # a fast (or, while the uninterrupted run was slowed, a suddenly idle) machine ran the
        # remaining epochs before the kill came: try again at a quarter of the delay
        shutil.rmtree(split_root)
        delay /= 4
    with fault_table.case(f"fit/kill -9 {delay:.2f} s after the first checkpoint, then resumed") as row:
        row["outcome"] = outcome
        (last,) = split_root.glob("checkpoints/*/last.ckpt")
        assert outcome.code == -signal.SIGKILL, f"the fit ended (exit {outcome.code}) before the kill at {delay:.2f} s"
        killed_at = len(_history(last)) // 2  # last.ckpt survives whole (written by rename)
        resumed = fit(split_root, extra=["--ckpt_path", last])
        assert resumed.code == 0, resumed.stderr
        assert 1 <= killed_at < epochs
        assert _history(last) == pytest.approx(_history(whole), rel=1e-6), f"killed after epoch {killed_at}"


def test_sweep_killed_at_a_random_point_never_reruns_a_complete_trial(world, run, tmp_path, fault_table):
    import optuna
    from mlflow.tracking import MlflowClient
    from optuna.trial import TrialState

    from pinowave.tuning.storage import open_storage
    from pinowave.tuning.study import final_trials, rerun_history

    tracking = f"sqlite:///{tmp_path / 'mlflow.db'}"
    config = tiny_config(world.store, tmp_path, tracking_uri=tracking, trainer={"max_epochs": 1})
    write_config(tmp_path / "train.yaml", config)
    study = tmp_path / "study.yaml"
    study.write_text(yaml.safe_dump({
        "study_name": "tiny", "base_config": "train.yaml", "search_space": {"model.width": [4, 5, 6, 7]},
        "sampler": {"name": "grid"}, "paper_case": "A", "resilience": {"heartbeat_interval": 1, "grace_period": 4},
    }))
    argv = ["sweep", "--config", study, "--storage", "studies.log"]
    delay = random.Random().uniform(0.0, 3.0)
    with fault_table.case(f"sweep/kill -9 {delay:.2f} s after the first trial's checkpoint, then resumed") as row:
        row["outcome"] = outcome = run(argv, cwd=tmp_path, kill={"when": f"{tmp_path}/checkpoints/*/*.ckpt", "after": delay})
        storage = open_storage(str(tmp_path / "studies.log"))
        before = optuna.load_study(study_name="tiny", storage=storage).trials
        complete_before = {t.number for t in before if t.state == TrialState.COMPLETE}
        resumed = run(argv, cwd=tmp_path)
        assert resumed.code == 0, resumed.stderr
        trials = optuna.load_study(study_name="tiny", storage=open_storage(str(tmp_path / "studies.log"))).trials
        done = sorted(t.params["model.width"] for t in final_trials(trials))
        assert done == [4, 5, 6, 7] and all(t.state == TrialState.COMPLETE for t in final_trials(trials))
        # a trial that was COMPLETE before the kill is never trained again
        retried = {number for t in trials for number in rerun_history(t)}
        assert not (retried & complete_before), (outcome.code, retried, complete_before)
        assert len(trials) - len(before) <= 4 - len(complete_before) + len(retried)
        client = MlflowClient(tracking)
        runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
        assert all(r.info.status != "RUNNING" for r in runs), [(r.info.run_name, r.info.status) for r in runs]
