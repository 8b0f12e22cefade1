"""Packaged configs: found by name from any folder, shipped in the wheel; paths inside a
config found beside it; a name that is neither file nor packaged config is one line."""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Annotated

import pytest
import yaml

from pinowave.configs import (
    POSITIVE,
    ConfigNotFound,
    at_least,
    check_declared,
    one_of,
    packaged_configs,
    resolve_config,
    resolve_relative,
    show_value,
    within,
)

REPO = Path(__file__).resolve().parents[1]


def test_every_kind_has_its_packaged_configs():
    training_presets = {"quickstart", "quickstart_radar", "buoy_paper", "radar_paper", "cpu_buoy", "cpu_radar"}
    assert training_presets <= set(packaged_configs("training"))
    assert {"quickstart", "paper"} <= set(packaged_configs("generation"))
    assert {"quickstart", "buoy_paper", "radar_paper"} <= set(packaged_configs("sweep"))
    # the clone's conf/ and sweeps/ are the packaged folders, so the README's paths name them
    assert (REPO / "conf" / "quickstart.yaml").resolve() == packaged_configs("training")["quickstart"]
    assert (REPO / "sweeps" / "quickstart.yaml").resolve() == packaged_configs("sweep")["quickstart"]


def test_a_name_finds_the_packaged_config_from_an_empty_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_config("quickstart", "training") == packaged_configs("training")["quickstart"]
    assert resolve_config("paper.yaml", "generation") == packaged_configs("generation")["paper"]
    mine = tmp_path / "quickstart"
    mine.write_text("seed_everything: 1\n")
    assert resolve_config("quickstart", "training") == Path("quickstart")  # a file wins over a name


def test_fit_from_an_empty_folder_by_name(tmp_path, monkeypatch, capsys):
    from pinowave.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["fit", "--config", "quickstart", "--print_config"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["data"]["generate_config"] == "quickstart" and printed["model"]["modes"] == 64


def test_an_unknown_config_name_is_one_line(tmp_path, monkeypatch, capsys):
    from pinowave.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["fit", "--config", "quikstart"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1
    assert "quikstart: no such config file" in error and "no packaged training config" in error and "quickstart" in error
    assert main(["generate", "--config", "papr", "--out", str(tmp_path / "x.h5")]) == 2
    assert "no packaged generation config of that name (packaged: paper, quickstart)" in capsys.readouterr().err


def test_a_path_inside_a_config_is_found_beside_it(tmp_path, monkeypatch):
    folder = tmp_path / "project"
    folder.mkdir()
    (folder / "small.yaml").write_text("grid: {n_points: 64}\n")
    config = folder / "train.yaml"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert resolve_relative("small.yaml", config, "generation", "data.generate_config") == str(folder / "small.yaml")
    assert resolve_relative("paper", config, "generation", "data.generate_config").endswith("conf/data/paper.yaml")
    with pytest.raises(ConfigNotFound) as error:
        resolve_relative("missing.yaml", config, "generation", "data.generate_config")
    message = str(error.value)
    assert f"looked in {folder} and {elsewhere}" in message and "data.generate_config missing.yaml" in message


def test_a_sweep_is_found_by_name(tmp_path, monkeypatch):
    from pinowave.tuning.cli import study_file

    monkeypatch.chdir(tmp_path)
    assert study_file("quickstart") == packaged_configs("sweep")["quickstart"]
    assert study_file("nothing.yaml") == Path("nothing.yaml")  # load_study_spec reports it


def test_the_wheel_ships_the_configs(tmp_path):
    # build from a copy of the tracked files, so the clone gets no build/ folder
    listed = subprocess.run(["git", "-C", str(REPO), "ls-files", "-z"], capture_output=True, text=True)
    if listed.returncode != 0:
        pytest.skip("not a git clone")
    source = tmp_path / "source"
    for name in filter(None, listed.stdout.split("\0")):
        origin, target = REPO / name, source / name
        if not origin.exists() and not origin.is_symlink():
            continue  # deleted in the working tree
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(origin, target, follow_symlinks=False)
    built = subprocess.run(  # the same build backend and isolation as "pip install ."
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(source)],
        capture_output=True, text=True, timeout=600,
    )
    assert built.returncode == 0, built.stderr[-2000:]
    wheel = next(tmp_path.glob("pinowave-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for expected in ("pinowave/conf/quickstart.yaml", "pinowave/conf/data/paper.yaml", "pinowave/conf/trainer/ddp.yaml",
                     "pinowave/sweeps/quickstart.yaml", "pinowave/tuning/paper_hyperparameter_tables.csv"):
        assert expected in names


# ----------------------------------------------------------------------------- declared constraints


@dataclasses.dataclass(frozen=True)
class _Inner:
    ratio: Annotated[float, within(0.0, 1.0, low_open=True, high_open=True)] = 0.5
    step: Annotated[float | None, POSITIVE] = None


@dataclasses.dataclass(frozen=True)
class _Outer:
    count: Annotated[int, at_least(2)] = 2
    lengths: Annotated[tuple[float, ...], POSITIVE] = (1.0, 2.0)
    inner: _Inner = dataclasses.field(default_factory=_Inner)
    free: float = -1.0  # no constraint declared: never checked


def _first_violation(instance) -> str | None:
    found: list[str] = []

    def fail(key, value, reason):
        found.append(f"{key} = {show_value(value)}: {reason}")
        raise ValueError(found[-1])

    try:
        check_declared(instance, fail)
    except ValueError:
        return found[0]
    return None


@pytest.mark.parametrize(
    ("instance", "message"),
    [
        (_Outer(), None),
        (_Outer(count=1), "count = 1: must be an integer >= 2"),
        (_Outer(count=True), "count = True: must be an integer >= 2"),  # a bool is no integer
        (_Outer(lengths=(1.0, 0.0, -1.0)), "lengths = 0.0: must be a positive number"),  # the first bad element
        (_Outer(lengths=(1.0, float("nan"))), "lengths = nan: must be a positive number"),
        (_Outer(inner=_Inner(ratio=1.0)), "inner.ratio = 1.0: must lie in (0, 1)"),
        (_Outer(inner=_Inner(step=0.0)), "inner.step = 0.0: must be a positive number"),
        (_Outer(inner=_Inner(step=None)), None),  # None passes an optional field
    ],
)
def test_declared_constraints_name_the_dotted_key_the_value_and_the_rule(instance, message):
    assert _first_violation(instance) == message


def test_interval_constraints_keep_their_bounds():
    closed = within(2.0, 100.0)
    assert closed.holds(2.0) and closed.holds(100.0) and not closed.holds(1.999) and not closed.holds(True)
    levels = within(1, 8, integer=True)
    assert levels.holds(8) and not levels.holds(8.0) and levels.reason == "must be an integer in [1, 8]"
    assert one_of(("a", "b")).reason == "expected one of a, b" and not one_of(("a", "b")).holds("c")
