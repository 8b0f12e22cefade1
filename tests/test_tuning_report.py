"""The study report: rows and columns of paper Table A1, the paper's numbers beside ours."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import yaml

from pinowave.tuning.objective import TrialFailure, TrialResult
from pinowave.tuning.report import (
    PaperTableError,
    build_report,
    packaged_paper_table,
    print_report,
    read_paper_table,
    table_cells,
    table_columns,
    to_markdown,
    write_csv,
    write_report,
)
from pinowave.tuning.spec import load_study_spec
from pinowave.tuning.storage import open_storage
from pinowave.tuning.study import PARENT_RUN_ATTR, open_study
from pinowave.tuning.worker import run_worker

REFERENCE = Path("/work/shared/reference/paper_hyperparameter_tables.csv")
A1_COLUMNS = ["#weights", "epochs", "loss train", "loss val", "SSP train", "SSP val", "SSP val var"]


def results(params):
    """Made-up results of a trial, distinct per configuration."""
    layers, width = params["model.layers"], params["model.width"]
    return {
        "n_weights": 1000 * layers + width,
        "epochs": 10 * layers,
        "loss_train": 0.01 * layers,
        "loss_val": 0.02 * layers + width / 1e4,
        "ssp_train": 0.1 + 0.001 * width,
        "ssp_val": 0.11 + 0.001 * width,
        "ssp_val_variance": 1e-4 * layers,
    }


def objective(trial, context):
    if context.params["model.width"] == 64 and context.params["model.layers"] == 4:
        raise TrialFailure("out_of_memory", "CUDA out of memory. Tried to allocate 2.00 GiB")
    attrs = results(context.params)
    return TrialResult(value=attrs["loss_val"], attrs=attrs)


def run_study_file(tmp_path, content, objective_function, train_config="model: {}\n", name="study.yaml"):
    """Write ``content`` as the study file ``name`` (the study's name is its stem; the base
    config ``train.yaml`` beside it) and run the study to the end in this process."""
    (tmp_path / "train.yaml").write_text(train_config)
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"base_config": "train.yaml", **content}))
    spec = load_study_spec(path)
    storage = open_storage(str(tmp_path / "studies.log"))
    study = open_study(spec, storage, on_create=lambda s: s.set_user_attr(PARENT_RUN_ATTR, None))
    run_worker(study, storage, spec, objective_function)
    return study


@pytest.fixture
def study(tmp_path):
    content = {
        "search_space": {"model.layers": [4, 3], "model.modes": [128], "model.width": [32, 64]},
        "sampler": {"name": "grid"},
        "paper_case": "A",
    }
    return run_study_file(tmp_path, content, objective, train_config="model: {layers: 3}\n", name="paper_like.yaml")


def test_rows_follow_the_grid_with_paper_numbers_beside(study):
    report = build_report(study)
    assert table_columns(report) == [
        "trial",
        "layers",
        "modes",
        "width",
        *A1_COLUMNS,
        "state",
        *(f"paper {c}" for c in ["#weights", "epochs", "loss val", "SSP val", "SSP val var"]),
    ]
    # Grid order of the study file (layers 4 before 3), then width.
    assert [(r.params["model.layers"], r.params["model.width"]) for r in report.rows] == [
        (4, 32),
        (4, 64),
        (3, 32),
        (3, 64),
    ]
    by_config = {(r.params["model.layers"], r.params["model.width"]): r for r in report.rows}
    assert by_config[(3, 32)].results == results({"model.layers": 3, "model.width": 32})
    failed = by_config[(4, 64)]
    assert failed.state == "FAIL" and failed.kind == "out_of_memory"
    assert failed.results["n_weights"] is None
    # Paper Table A1: n_F=3, n_m=128, n_w=32 is the selected model (52 epochs, 201,341,209).
    paper = by_config[(3, 32)].paper
    assert paper.selected and paper.results["n_weights"] == 201_341_209
    assert paper.results["epochs"] == 52 and paper.results["loss_val"] == pytest.approx(0.03803)
    # The paper could not fit n_F=4, n_m=128, n_w=64 either: its row has no numbers.
    assert by_config[(4, 64)].paper.results["loss_val"] is None
    assert report.best_trial == study.best_trial.number


def test_markdown_csv_and_plot(study, tmp_path):
    paths = write_report(build_report(study), tmp_path / "out")
    assert [p.name for p in paths] == [
        "paper_like.md",
        "paper_like.csv",
        "paper_like_ssp_vs_weights.png",
    ]
    markdown = paths[0].read_text().splitlines()
    header = markdown[2]
    assert header.startswith("| trial | layers | modes | width | #weights | epochs | loss train |")
    rows = markdown[4:]
    assert len(rows) == 4
    selected = next(r for r in rows if "| 3 | 128 | 32 |" in r)
    # ours (3,032 weights, 30 epochs, loss val 0.06320), then the paper's (201,341,209, 52, 0.03803)
    assert "| 3,032 | 30 | 0.03000 | 0.06320 | 0.1320 | 0.1420 | 0.000300 | COMPLETE |" in selected
    assert selected.endswith("| 201,341,209 | 52 | 0.03803 | 0.1049 | 0.000501 |")
    oom = next(r for r in rows if "| 4 | 128 | 64 |" in r)
    assert "FAIL (out_of_memory: CUDA out of memory. Tried to allocate 2.00 GiB)" in oom
    assert "| - | - | - | - | - |" in oom  # the paper's "-" row too

    with paths[1].open() as handle:
        table = list(csv.DictReader(handle))
    assert len(table) == 4
    assert set(table[0]) >= {"model.layers", "n_weights", "ssp_val_variance", "state", "reason"}
    assert {r["state"] for r in table} == {"COMPLETE", "FAIL"}
    assert (
        float(next(r for r in table if r["model.width"] == "32" and r["model.layers"] == "3")["paper_ssp_val"])
        == 0.1049
    )
    assert paths[2].stat().st_size > 1000


def test_terminal_table_lists_failure_reasons(study, capsys):
    from rich.console import Console

    print_report(build_report(study), Console(width=250, force_terminal=False))
    out = capsys.readouterr().out
    assert "FAIL (out_of_memory)" in out
    assert "trial 1: out_of_memory: CUDA out of memory" in out
    assert "201,341,209" in out


def test_packaged_paper_table_is_the_reference_copy():
    packaged = read_paper_table(packaged_paper_table())
    assert len(packaged) == 72
    if REFERENCE.is_file():
        assert packaged == read_paper_table(REFERENCE)
    assert packaged[("B", 3, 128, 64)].selected
    assert packaged[("B", 4, 256, 64)].results["n_weights"] is None


def test_bad_paper_table(tmp_path):
    path = tmp_path / "table.csv"
    path.write_text("case,layers,modes\nA,2,64\n")
    with pytest.raises(PaperTableError, match="table.csv: missing column 'epochs'"):
        read_paper_table(path)
    with pytest.raises(PaperTableError, match="cannot read the paper table"):
        read_paper_table(tmp_path / "missing.csv")


def run_small_study(tmp_path, sampler, objective_function, **extra):
    """A 2-trial study over model.layers [1, 2], run to the end with ``objective_function``."""
    content = {"search_space": {"model.layers": [1, 2], "model.width": [4]}, "sampler": sampler, **extra}
    return run_study_file(tmp_path, content, objective_function)


def test_markdown_without_paper_case(tmp_path):
    study = run_small_study(tmp_path, {"name": "random", "seed": 1}, objective, budget={"n_trials": 2})
    text = to_markdown(build_report(study))
    assert "paper" not in text.splitlines()[2]
    assert len(text.splitlines()) == 4 + 2


def test_tested_trials_show_their_test_ssps(tmp_path):
    def tested(trial, context):
        test_ssps = {"ssp_test": 0.2 + 0.01 * context.params["model.layers"], "ssp_phis_test": 0.15}
        attrs = {**results(context.params), **test_ssps}
        return TrialResult(value=attrs["loss_val"], attrs=attrs)

    report = build_report(run_small_study(tmp_path, {"name": "grid"}, tested))
    assert table_columns(report)[-3:] == ["SSP test", "SSP(Phi^s) test", "state"]
    assert [table_cells(report, row)[-3] for row in report.rows] == ["0.2100", "0.2200"]
    header = write_csv(report, tmp_path / "r.csv").read_text().splitlines()[0].split(",")
    assert "ssp_test" in header and "ssp_phis_test" in header
