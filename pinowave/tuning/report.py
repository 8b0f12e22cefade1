"""A study as a table in the layout of paper Tables A1/A2, beside the paper's numbers.

One row per trial that stands for a result (reruns replace the attempts they rerun): the
searched parameters, the weight count, the epochs up to the best validation loss, train and
validation loss and SSP(eta) at that epoch, the variance of the validation SSP, and the trial's
state (a failed trial shows its reason, like the paper's "-" rows). Where the study's
``paper_case`` is set and a trial's layers, modes and width match a row of the paper's table,
the paper's numbers stand beside ours.

The same rows are written as Markdown, CSV and a plot of the validation SSP against the weight
count (log x), and printed as a rich table.

The "epochs" column is, as in the paper, the number of epochs trained up to the best validation
loss (52 for the paper's selected case-A model, "minimum validation loss after 52 epochs").
"""

from __future__ import annotations

import csv
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from pinowave.optuna_internals import trial_parameters
from pinowave.tracking.studies import N_WEIGHTS, failure_of
from pinowave.tuning.errors import TuningError
from pinowave.tuning.spec import ParameterSpec
from pinowave.tuning.study import final_trials, stored_spec

# Trial user attrs written by the objective (pinowave.tuning.training) that the table shows.
EPOCHS = "epochs"
METRICS = ("loss_train", "loss_val", "ssp_train", "ssp_val", "ssp_val_variance")
RESULT_ATTRS = (N_WEIGHTS, EPOCHS, *METRICS)
TEST_METRICS = ("ssp_test", "ssp_phis_test")
"""Test SSPs of a trial's best checkpoint: shown when the study tests its trials (``--test_after_fit``)."""
PAPER_KEYS = ("layers", "modes", "width")  # what identifies a row of the paper's table

# result key -> column heading
_HEADINGS = {
    N_WEIGHTS: "#weights",
    EPOCHS: "epochs",
    "loss_train": "loss train",
    "loss_val": "loss val",
    "ssp_train": "SSP train",
    "ssp_val": "SSP val",
    "ssp_val_variance": "SSP val var",
    "ssp_test": "SSP test",
    "ssp_phis_test": "SSP(Phi^s) test",
}
_PAPER_SHOWN = (N_WEIGHTS, EPOCHS, "loss_val", "ssp_val", "ssp_val_variance")


class PaperTableError(TuningError):
    """The paper's hyperparameter table cannot be read."""


def packaged_paper_table() -> Path:
    """The copy of the paper's Tables A1/A2 shipped with pinowave."""
    return Path(str(resources.files("pinowave.tuning") / "paper_hyperparameter_tables.csv"))


@dataclass(frozen=True)
class PaperRow:
    """One row of paper Table A1 (case A) or A2 (case B); ``None`` where the paper has "-"."""

    case: str
    layers: int
    modes: int
    width: int
    results: Mapping[str, float | int | None]
    selected: bool


def read_paper_table(path: str | Path) -> dict[tuple[str, int, int, int], PaperRow]:
    """Rows of the paper's table keyed by (case, layers, modes, width)."""
    path = Path(path)
    columns = {"case", *PAPER_KEYS, "weights", "epochs", *METRICS, "selected"}
    try:
        with path.open(newline="") as handle:
            reader = csv.DictReader(handle)
            missing = sorted(columns - set(reader.fieldnames or ()))
            if missing:
                raise PaperTableError(f"{path}: missing column {missing[0]!r}")
            rows = {}
            for line, record in enumerate(reader, start=2):
                try:
                    row = _paper_row(record)
                except ValueError as error:
                    raise PaperTableError(f"{path}, line {line}: {error}") from None
                rows[(row.case, row.layers, row.modes, row.width)] = row
    except OSError as error:
        raise PaperTableError(f"{path}: cannot read the paper table ({error.strerror})") from None
    return rows


def _paper_row(record: Mapping[str, str]) -> PaperRow:
    def number(name: str, kind: type) -> Any:
        text = (record.get(name) or "").strip()
        return kind(text) if text else None

    results = {N_WEIGHTS: number("weights", int), EPOCHS: number("epochs", int)}
    results.update({name: number(name, float) for name in METRICS})
    return PaperRow(
        case=record["case"].strip(),
        layers=int(record["layers"]),
        modes=int(record["modes"]),
        width=int(record["width"]),
        results=results,
        selected=(record.get("selected") or "").strip().lower() == "yes",
    )


@dataclass(frozen=True)
class ReportRow:
    """One trial of the study as a table row."""

    trial: int
    params: Mapping[str, Any]
    results: Mapping[str, float | int | None]
    state: str
    kind: str = ""  # failure kind (config, out_of_memory, diverged, ...) or "pruned"
    reason: str = ""
    paper: PaperRow | None = None

    def state_text(self, with_reason: bool = True) -> str:
        """``COMPLETE``, ``FAIL (config)``, or with the reason ``FAIL (config: ...)``."""
        detail = f"{self.kind}: {self.reason}" if with_reason and self.reason else self.kind
        return f"{self.state} ({detail})" if detail else self.state


@dataclass(frozen=True)
class StudyReport:
    """The table of a study, ready to print or write."""

    study_name: str
    parameter_keys: tuple[str, ...]
    objective: str
    rows: tuple[ReportRow, ...]
    paper_case: str | None = None
    best_trial: int | None = None

    @property
    def parameter_labels(self) -> tuple[str, ...]:
        labels = [key.rsplit(".", 1)[-1] for key in self.parameter_keys]
        # Two keys ending alike (model.width, data.width) keep their full names.
        return tuple(
            label if labels.count(label) == 1 else key
            for key, label in zip(self.parameter_keys, labels, strict=True)
        )


def build_report(study: optuna.Study, paper_table: str | Path | None = None) -> StudyReport:
    """Tabulate ``study``.

    Args:
        study: a study created by ``pinowave sweep`` (its search space and paper case are read
            from the study's user attrs).
        paper_table: CSV of the paper's tables (default: the packaged copy).
    """
    spec = stored_spec(study)
    trials = study.get_trials(deepcopy=False)
    keys = tuple(spec.get("search_space") or _param_keys(trials))
    paper_case = spec.get("paper_case")
    paper = read_paper_table(paper_table or packaged_paper_table()) if paper_case else {}
    labels = [key.rsplit(".", 1)[-1] for key in keys]
    rows = [_row(t, keys, labels, paper_case, paper) for t in final_trials(trials)]
    if (spec.get("sampler") or {}).get("name") == "grid":
        order = {
            key: {repr(value): i for i, value in enumerate(ParameterSpec.from_dict(key, stored).grid_values())}
            for key, stored in spec["search_space"].items()
        }
        rows.sort(key=lambda r: tuple(order[k].get(repr(r.params.get(k)), math.inf) for k in keys))
    try:
        best = study.best_trial.number
    except ValueError:
        best = None
    return StudyReport(
        study_name=study.study_name,
        parameter_keys=keys,
        objective=(spec.get("objective") or {}).get("metric", "value"),
        rows=tuple(rows),
        paper_case=paper_case,
        best_trial=best,
    )


def _param_keys(trials: Sequence[FrozenTrial]) -> list[str]:
    keys: list[str] = []
    for trial in trials:
        keys += [k for k in trial.params if k not in keys]
    return keys


def _row(
    trial: FrozenTrial,
    keys: Sequence[str],
    labels: Sequence[str],
    paper_case: str | None,
    paper: Mapping[tuple[str, int, int, int], PaperRow],
) -> ReportRow:
    params = trial_parameters(trial)
    results = {name: trial.user_attrs.get(name) for name in RESULT_ATTRS}
    results.update({name: trial.user_attrs[name] for name in TEST_METRICS if trial.user_attrs.get(name) is not None})
    kind, reason = "", ""
    if trial.state == TrialState.FAIL:
        kind, reason = failure_of(trial)
    elif trial.state == TrialState.PRUNED:
        kind, reason = "pruned", trial.user_attrs.get("pruned", "")
    match = None
    if paper_case:
        by_label = {label: params.get(key) for key, label in zip(keys, labels, strict=True)}
        try:
            match = paper.get((paper_case, *(int(by_label[k]) for k in PAPER_KEYS)))
        except (KeyError, TypeError, ValueError):
            match = None
    return ReportRow(trial.number, params, results, trial.state.name, kind, reason, match)


# -- output ------------------------------------------------------------------------------------


def _shows_paper(report: StudyReport) -> bool:
    return bool(report.paper_case) and any(row.paper is not None for row in report.rows)


def result_keys(report: StudyReport) -> tuple[str, ...]:
    """The result columns: :data:`RESULT_ATTRS`, and the test SSPs when a trial was tested."""
    tested = any(row.results.get(k) is not None for row in report.rows for k in TEST_METRICS)
    return (*RESULT_ATTRS, *TEST_METRICS) if tested else RESULT_ATTRS


def table_columns(report: StudyReport) -> list[str]:
    """Headings of the printed and Markdown tables (paper columns when a row matches)."""
    columns = ["trial", *report.parameter_labels, *(_HEADINGS[k] for k in result_keys(report)), "state"]
    if _shows_paper(report):
        columns += [f"paper {_HEADINGS[k]}" for k in _PAPER_SHOWN]
    return columns


def table_cells(report: StudyReport, row: ReportRow, with_reason: bool = True) -> list[str]:
    """The formatted cells of one row, in the order of :func:`table_columns`."""
    cells = [str(row.trial) + (" *" if row.trial == report.best_trial else "")]
    cells += [_format_param(row.params.get(k)) for k in report.parameter_keys]
    cells += [_format(k, row.results.get(k)) for k in result_keys(report)]
    cells.append(row.state_text(with_reason))
    if _shows_paper(report):
        if row.paper is None:
            cells += [""] * len(_PAPER_SHOWN)
        else:
            cells += [_format(k, row.paper.results.get(k)) for k in _PAPER_SHOWN]
    return cells


def _format_param(value: Any) -> str:
    return "" if value is None else f"{value:g}" if isinstance(value, float) else str(value)


def _format(key: str, value: float | int | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if key == N_WEIGHTS:
        return f"{int(value):,}"
    if key == EPOCHS:
        return str(int(value))
    if key == "ssp_val_variance":
        return f"{value:.6f}"
    if key.startswith("ssp"):
        return f"{value:.4f}"
    return f"{value:.5f}"


def to_markdown(report: StudyReport) -> str:
    """The table as GitHub Markdown (``*`` marks the best trial)."""
    columns = table_columns(report)
    lines = [
        f"Study `{report.study_name}` (objective: {report.objective}; * best trial"
        + (f"; paper columns: case {report.paper_case})" if report.paper_case else ")"),
        "",
        "| " + " | ".join(columns) + " |",
        "|" + "|".join("---" for _ in columns) + "|",
    ]
    for row in report.rows:
        cells = [c.replace("|", "\\|") for c in table_cells(report, row)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_csv(report: StudyReport, path: str | Path) -> Path:
    """Full-precision rows: parameters, results, state, reason, and the paper's results."""
    path = Path(path)
    header = ["trial", *report.parameter_keys, *result_keys(report), "state", "failure_kind", "reason"]
    if report.paper_case:
        header += [f"paper_{k}" for k in RESULT_ATTRS]
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in report.rows:
            line = [row.trial, *(row.params.get(k) for k in report.parameter_keys)]
            line += [row.results.get(k) for k in result_keys(report)]
            line += [row.state, row.kind, row.reason]
            if report.paper_case:
                line += [
                    None if row.paper is None else row.paper.results.get(k) for k in RESULT_ATTRS
                ]
            writer.writerow(["" if v is None else v for v in line])
    return path


def print_report(report: StudyReport, console: Any = None) -> None:
    """Print the table on the terminal (rich), failure reasons listed below it."""
    from rich.console import Console
    from rich.table import Table

    # Not a terminal (a log file, CI): wide enough for the table instead of rich's 80 columns.
    console = console or Console(width=None if sys.stdout.isatty() else 200)
    table = Table(title=f"study {report.study_name} (* best {report.objective})")
    for column in table_columns(report):
        table.add_column(column, justify="left" if column == "state" else "right")
    for row in report.rows:
        table.add_row(*table_cells(report, row, with_reason=False))
    console.print(table)
    for row in report.rows:
        if row.reason:
            console.print(f"trial {row.trial}: {row.kind}: {row.reason}", highlight=False)


def plot_ssp_against_weights(
    report: StudyReport, path: str | Path, paper_table: str | Path | None = None
) -> Path | None:
    """Validation SSP against the weight count (log x), the paper's case beside ours.

    Returns:
        ``path``, or ``None`` (nothing written) when no trial has both numbers.
    """
    from matplotlib.figure import Figure

    ours = [
        (r.results[N_WEIGHTS], r.results["ssp_val"])
        for r in report.rows
        if _finite(r.results.get(N_WEIGHTS)) and _finite(r.results.get("ssp_val"))
    ]
    if not ours:
        return None
    figure = Figure(figsize=(6.0, 4.0), layout="constrained")
    axes = figure.add_subplot()
    if report.paper_case:
        rows = read_paper_table(paper_table or packaged_paper_table()).values()
        paper = [
            (r.results[N_WEIGHTS], r.results["ssp_val"])
            for r in rows
            if r.case == report.paper_case
            and _finite(r.results.get(N_WEIGHTS))
            and _finite(r.results.get("ssp_val"))
        ]
        axes.scatter(
            *zip(*paper, strict=True),
            facecolors="none",
            edgecolors="tab:gray",
            label=f"paper, case {report.paper_case}",
        )
    axes.scatter(*zip(*ours, strict=True), color="tab:blue", label=f"study {report.study_name}")
    axes.set_xscale("log")
    axes.set_xlabel("#weights")
    axes.set_ylabel("validation SSP(η)")
    axes.grid(True, which="both", alpha=0.3)
    axes.legend()
    path = Path(path)
    figure.savefig(path, dpi=110)
    return path


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def write_report(
    report: StudyReport, folder: str | Path, paper_table: str | Path | None = None
) -> list[Path]:
    """Write ``<study>.md``, ``<study>.csv`` and ``<study>_ssp_vs_weights.png`` into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    markdown = folder / f"{report.study_name}.md"
    markdown.write_text(to_markdown(report))
    paths = [markdown, write_csv(report, folder / f"{report.study_name}.csv")]
    plot = plot_ssp_against_weights(
        report, folder / f"{report.study_name}_ssp_vs_weights.png", paper_table
    )
    if plot is not None:
        paths.append(plot)
    return paths
