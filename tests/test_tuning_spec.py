"""Study files: parsing into StudySpec and one-line errors for every kind of bad input."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pinowave.tuning.errors import StudyFileError
from pinowave.tuning.spec import ParameterSpec, check_config_keys, flatten_keys, load_study_spec

REPO = Path(__file__).resolve().parents[1]

GRID = {
    "base_config": "train.yaml",
    "overrides": ["--trainer.max_epochs=1"],
    "search_space": {
        "model.layers": [2, 3, 4],
        "model.modes": {"type": "categorical", "choices": [64, 128, 256]},
        "model.width": {"type": "int", "low": 16, "high": 64, "step": 16},
    },
    "sampler": {"name": "grid"},
}


def write_study(folder: Path, content: dict, name: str = "study.yaml") -> Path:
    (folder / "train.yaml").write_text("model: {layers: 3}\n")
    path = folder / name
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    return path


def test_paper_grid_is_36_points_in_paper_order(tmp_path):
    spec = load_study_spec(write_study(tmp_path, GRID, "buoy.yaml"))
    assert spec.study_name == "buoy"  # the file's stem by default
    assert spec.base_config == (tmp_path / "train.yaml").resolve()
    points = spec.grid_points()
    assert len(points) == spec.trial_budget == 36
    assert points[0] == {"model.layers": 2, "model.modes": 64, "model.width": 16}
    assert points[1] == {"model.layers": 2, "model.modes": 64, "model.width": 32}
    assert points[-1] == {"model.layers": 4, "model.modes": 256, "model.width": 64}
    assert spec.objective.metric == "val_loss" and spec.objective.direction == "minimize"
    assert not spec.pruning.enabled
    assert spec.trial_overrides(points[0]) == [
        "--trainer.max_epochs=1",
        "--model.layers=2",
        "--model.modes=64",
        "--model.width=16",
    ]


def test_a_stored_search_space_reads_back_as_it_was(tmp_path):
    # the report orders a grid study's rows by the search space stored with the study
    spec = load_study_spec(write_study(tmp_path, GRID))
    for parameter in spec.search_space:
        assert ParameterSpec.from_dict(parameter.key, parameter.to_dict()) == parameter
    ranged = ParameterSpec("model.lr", "float", low=1e-4, high=1e-2, log=True)
    assert ParameterSpec.from_dict("model.lr", ranged.to_dict()) == ranged


def test_cli_values_override_the_file(tmp_path):
    path = write_study(tmp_path, {**GRID, "budget": {"n_trials": 5}})
    spec = load_study_spec(path, n_trials=7, timeout=30, storage="s.log", study_name="other")
    assert (spec.n_trials, spec.timeout, spec.storage, spec.study_name) == (
        7,
        30.0,
        "s.log",
        "other",
    )


def test_open_search_with_float_range_and_pruner_options(tmp_path):
    content = {
        "base_config": "train.yaml",
        "search_space": {"model.lr": {"type": "float", "low": "1e-4", "high": 1.0e-2, "log": True}},
        "sampler": {"name": "tpe", "seed": 3, "n_startup_trials": 2},
        "pruning": {"enabled": True, "pruner": "median", "n_warmup_steps": 5},
        "objective": {"metric": "val_ssp"},
        "budget": {"n_trials": 10},
        "enqueue": [{"model.lr": 0.001}],
    }
    spec = load_study_spec(write_study(tmp_path, content))
    (parameter,) = spec.search_space
    assert parameter.low == pytest.approx(1e-4)  # "1e-4": what PyYAML reads without a dot
    assert parameter.distribution().log
    assert spec.sampler.options == {"seed": 3, "n_startup_trials": 2}
    assert spec.pruning.options == {"n_warmup_steps": 5}
    assert spec.trial_budget == 10


def _with(**changes):
    content = {**GRID, **changes}
    return {k: v for k, v in content.items() if v is not None}


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (_with(sampler={"name": "bayes"}), "sampler.name 'bayes' is unknown"),
        (_with(search_space={}), "search_space must map at least one config key"),
        (_with(search_space=None), "search_space must map at least one config key"),
        (_with(search_space={"model.layers": []}), "needs a non-empty list of choices"),
        (_with(search_space={"model.layers": [2, 2]}), "contain a value twice"),
        (
            _with(search_space={"model.lr": {"type": "float", "low": 0.1, "high": 0.01}}),
            "low (0.1) must be smaller than high (0.01)",
        ),
        (
            _with(search_space={"model.width": {"type": "int", "low": 16, "high": 60, "step": 16}}),
            "is not a multiple of step",
        ),
        (
            _with(search_space={"model.width": {"type": "int", "low": 16.5, "high": 64}}),
            "search_space.model.width.low = 16.5: expected an integer",
        ),
        (
            _with(search_space={"model.lr": {"type": "float", "low": 0, "high": 1, "log": True}}),
            "a log range needs low > 0",
        ),
        (
            _with(search_space={"model.layers": {"type": "integer", "low": 1, "high": 3}}),
            "type must be one of categorical, int, float",
        ),
        (
            _with(
                search_space={"model.layers": {"type": "int", "low": 1, "high": 3, "choices": [1]}}
            ),
            "unknown key 'search_space.model.layers.choices' (expected one of type, low, high, step, log)",
        ),
        (
            _with(search_space={"model.lr": {"type": "float", "low": 1e-4, "high": 1e-2}}),
            "grid sampler needs finite values but search_space.model.lr is a float range",
        ),
        (
            _with(overrides=["--model.layers=3"]),
            "model.layers is both fixed (overrides) and searched",
        ),
        (_with(overrides=["model.padding=4"]), "is not of the form '--key=value'"),
        (_with(budget={"n_trials": 40}), "budget.n_trials=40 exceeds the 36 grid points"),
        (_with(budget={"n_trials": 0}), "budget.n_trials = 0: must be an integer >= 1"),
        (_with(budget={"trials": 3}), "unknown key 'budget.trials'"),
        (_with(sampler={"name": "tpe"}), "a tpe search needs budget.n_trials or budget.timeout"),
        (
            _with(sampler={"name": "tpe", "n_startup": 3}, budget={"n_trials": 3}),
            "sampler.n_startup is not an option of the tpe sampler",
        ),
        (_with(pruning={"enabled": True, "pruner": "early"}), "pruning.pruner 'early' is unknown"),
        (
            _with(objective={"metric": "test_ssp"}),
            "objective.metric = 'test_ssp': expected one of val_loss, val_ssp",
        ),
        (_with(enqueue=[{"model.layers": 2}]), "enqueue does not apply to a grid study"),
        (_with(base_config="missing.yaml"), "base_config 'missing.yaml' not found"),
        (_with(paper_case="C"), "paper_case = 'C': must be A (buoys) or B (radar)"),
        (
            _with(resilience={"heartbeat_interval": 60, "grace_period": 30}),
            "grace_period (30.0) must exceed heartbeat_interval (60.0)",
        ),
        (_with(storage=""), "storage must be a URL or a journal file path"),
        ({**GRID, "trials": 3}, "unknown key 'trials'"),
    ],
)
def test_bad_study_files_fail_with_one_line(tmp_path, content, expected):
    path = write_study(tmp_path, content)
    with pytest.raises(StudyFileError) as error:
        load_study_spec(path)
    message = str(error.value)
    assert expected in message
    assert message.startswith(str(path))
    assert "\n" not in message


def test_unreadable_files(tmp_path):
    with pytest.raises(StudyFileError, match="no such study file"):
        load_study_spec(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("search_space: [unclosed\n")
    with pytest.raises(StudyFileError, match="not valid YAML at line 2"):
        load_study_spec(bad)
    bad.write_text("- just\n- a list\n")
    with pytest.raises(StudyFileError, match="expected a mapping of study settings, got list"):
        load_study_spec(bad)


def test_config_keys_are_checked_with_a_hint(tmp_path):
    content = _with(search_space={"model.layer": [2, 3]}, overrides=["--trainer.max_epochs=1"])
    spec = load_study_spec(write_study(tmp_path, content))
    known = flatten_keys({"model": {"layers": 3, "modes": 8}, "trainer": {"max_epochs": 3}})
    assert {"model", "model.layers", "trainer.max_epochs"} <= known
    with pytest.raises(StudyFileError) as error:
        check_config_keys(spec, known, "train.yaml")
    assert "search_space names 'model.layer', which is not a key of the training config" in str(
        error.value
    )
    assert "did you mean 'model.layers'?" in str(error.value)
    spec = load_study_spec(
        write_study(
            tmp_path, _with(search_space={"model.layers": [2]}, overrides=["--trainer.epochs=1"])
        )
    )
    with pytest.raises(StudyFileError, match="overrides names 'trainer.epochs'"):
        check_config_keys(spec, known, "train.yaml")


@pytest.mark.parametrize("name", ["buoy_paper", "radar_paper", "quickstart"])
def test_shipped_study_files_parse(name):
    from pinowave.tuning.training import check_training_config

    spec = load_study_spec(REPO / "sweeps" / f"{name}.yaml")
    assert spec.base_config == (REPO / "conf" / f"{name}.yaml").resolve()  # conf/ links to pinowave/conf
    check_training_config(spec)  # every key and grid value is accepted by the training config
    if name != "quickstart":
        # the paper's study: layers {2,3,4} x modes {64,128,256} x width {16,32,48,64}
        assert spec.sampler.is_grid and spec.trial_budget == 36
        assert spec.paper_case == ("A" if name == "buoy_paper" else "B")
        assert {p.label: p.grid_values() for p in spec.search_space} == {
            "layers": (2, 3, 4),
            "modes": (64, 128, 256),
            "width": (16, 32, 48, 64),
        }


def test_the_command_line_budget_obeys_the_file_rules(tmp_path):
    path = write_study(tmp_path, _with(budget={"n_trials": 4}))
    assert load_study_spec(path, n_trials=2).n_trials == 2  # the command line wins over the file
    with pytest.raises(StudyFileError, match=r"budget.n_trials = 0: must be an integer >= 1"):
        load_study_spec(path, n_trials=0)
    with pytest.raises(StudyFileError, match=r"budget.timeout = -5.0: must be a positive number"):
        load_study_spec(path, timeout=-5.0)


def test_section_values_are_typed_as_yaml_writes_them(tmp_path):
    # PyYAML reads 1e2 (no dot) as a string; a float setting accepts it, an int one does not
    spec = load_study_spec(write_study(tmp_path, _with(resilience={"heartbeat_interval": "1e1"})))
    assert spec.resilience.heartbeat_interval == 10.0
    with pytest.raises(StudyFileError, match=r"resilience.max_retries = -1: must be an integer >= 0"):
        load_study_spec(write_study(tmp_path, _with(resilience={"max_retries": -1})))
    with pytest.raises(StudyFileError, match=r"resilience.max_retries = 'two': expected an integer"):
        load_study_spec(write_study(tmp_path, _with(resilience={"max_retries": "two"})))
