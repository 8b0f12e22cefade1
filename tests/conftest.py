"""Shared pytest setup: deterministic, CPU-only, quiet."""

import contextlib
import os
from pathlib import Path

import pytest
import torch

os.environ.setdefault("MPLBACKEND", "Agg")

# The tests' tensors are small: one intra-op thread is as fast on an idle machine and keeps
# the suite from oversubscribing a shared 2-core CI machine (measured 5-13x slower with two
# threads under load).
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    yield


def pytest_addoption(parser):
    parser.addoption("--fault-table", default=None, metavar="PATH",
                     help="write the fault-injection cases and what each gave as a markdown table")


class FaultTable:
    """Rows of the ``faults`` suite: case, exit status, the stderr line, seconds, verdict."""

    def __init__(self) -> None:
        self.rows: list[dict] = []

    @contextlib.contextmanager
    def case(self, name: str):
        row = {"case": name, "outcome": None, "verdict": "ok"}
        self.rows.append(row)
        try:
            yield row
        except pytest.skip.Exception:
            row["verdict"] = "skipped"
            raise
        except BaseException:
            row["verdict"] = "FAILED"
            raise

    def markdown(self) -> str:
        lines = ["| case | exit | stderr (last line) | s | verdict |", "|---|---|---|---|---|"]
        for row in self.rows:
            outcome = row["outcome"]
            if outcome is None:
                lines.append(f"| {row['case']} | | | | {row['verdict']} |")
                continue
            last = (outcome.lines[-1] if outcome.lines else "").replace("|", "\\|")
            lines.append(f"| {row['case']} | {outcome.code} | {last} | {outcome.seconds:.1f} | {row['verdict']} |")
        return "\n".join(lines) + "\n"


@pytest.fixture(scope="session")
def fault_table(request):
    table = FaultTable()
    yield table
    path = request.config.getoption("--fault-table")
    if path and table.rows:
        Path(path).write_text(table.markdown())
