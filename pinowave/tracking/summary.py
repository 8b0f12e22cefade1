"""The one-screen summary printed at the end of ``pinowave fit`` and ``pinowave test``."""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from typing import IO, Any

from rich.console import Console
from rich.table import Table

from pinowave.tracking.settings import run_page_url, ui_command

__all__ = ["print_summary"]

_METRIC_ROWS: tuple[tuple[str, str, str], ...] = (
    ("best/val/loss", "best val loss", "{:.5f}"),
    ("best/val/ssp_eta", "val SSP(eta) at best epoch", "{:.4f}"),
    ("best/val/ssp_phis", "val SSP(Phi^s) at best epoch", "{:.4f}"),
    ("test/loss", "test loss", "{:.5f}"),
    ("test/ssp_eta", "test SSP(eta), mean", "{:.4f}"),
    ("test/ssp_eta_var", "test SSP(eta), variance", "{:.6f}"),
    ("test/ssp_phis", "test SSP(Phi^s), mean", "{:.4f}"),
    ("test/ssp_eta_operator", "test SSP(eta) before refinement", "{:.4f}"),
    ("test/ssp_phis_operator", "test SSP(Phi^s) before refinement", "{:.4f}"),
    ("test/amplitude_factor", "test amplitude factor (1: right size)", "{:.3f}"),
    ("test/inference_time_s", "reconstruction time per sample", "{:.4f} s"),
)


def print_summary(
    title: str,
    *,
    metrics: Mapping[str, float],
    facts: Mapping[str, Any],
    paths: Mapping[str, str | None] | None = None,
    tracking_uri: str | None = None,
    run_id: str | None = None,
    stream: IO[str] | None = None,
) -> None:
    """Print a compact table of a finished command.

    Args:
        title: e.g. ``"pinowave fit"``.
        metrics: Flat metric dict (``best/val/loss``, ``test/ssp_eta``, ...); missing or
            NaN entries are left out.
        facts: Further rows shown as they are (best epoch, weights).
        paths: Things to copy (checkpoint, model URI), printed unwrapped below the table.
        tracking_uri: MLflow tracking URI of the run; adds the command that opens the UI.
        run_id: MLflow run id.
        stream: Output stream (default stdout).
    """
    table = Table(title=title, show_header=False, title_justify="left", box=None, pad_edge=False)
    table.add_column(style="bold", no_wrap=True)
    table.add_column(overflow="fold")
    for name, value in facts.items():
        if value is not None:
            table.add_row(name, str(value))
    for key, label, pattern in _METRIC_ROWS:
        value = metrics.get(key)
        if value is not None and math.isfinite(float(value)):
            table.add_row(label, pattern.format(float(value)))
    if run_id:
        table.add_row("MLflow run", run_id)
    console = Console(file=stream or sys.stdout, highlight=False)
    console.print(table)
    # Paths and commands go on lines of their own, never wrapped, so they can be copied.
    lines = {name: value for name, value in (paths or {}).items() if value}
    if tracking_uri:
        lines["MLflow UI"] = ui_command(tracking_uri)
        if run_id:
            experiment_id = _experiment_of(tracking_uri, run_id)
            if experiment_id is not None:
                lines["run page"] = run_page_url(tracking_uri, experiment_id, run_id)
    for name, value in lines.items():
        console.print(f"[bold]{name}:[/] {value}", soft_wrap=True)


def _experiment_of(tracking_uri: str, run_id: str) -> str | None:
    from mlflow import MlflowClient
    from mlflow.exceptions import MlflowException

    try:
        return MlflowClient(tracking_uri).get_run(run_id).info.experiment_id
    except (MlflowException, OSError):  # the summary never fails on tracking
        return None
