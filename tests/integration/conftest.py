"""The integration suite: pinowave against real PostgreSQL and a real MLflow tracking server.

Run it with ``python -m pytest -m integration tests/integration`` (see docs/scaleout.md, "CI").
It is left out of the ordinary test run: its tests are collected only when ``-m`` names the
``integration`` marker or a path inside ``tests/integration`` is given on the command line.

The services are started once per session, on loopback ports, from the machine's PostgreSQL
binaries (``apt-get install -y postgresql``) and the ``mlflow`` package, and are always stopped
at the end, whether the tests pass or fail. Without PostgreSQL (or the psycopg driver) the
suite skips with the reason; with ``CI=true`` in the environment it fails instead, so that a
CI machine that lost its PostgreSQL cannot pass silently.
"""

from __future__ import annotations

import os
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from services import MlflowServer, Postgres, ServiceUnavailable, start_postgres  # noqa: E402

HERE = Path(__file__).resolve().parent


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in {"1", "true", "yes"}


def _requested(config: pytest.Config) -> bool:
    if "integration" in (config.option.markexpr or ""):
        return True
    for arg in config.args:
        path = Path(arg.split("::", 1)[0]).resolve()
        if path == HERE or HERE in path.parents:
            return True
    return False


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    mine = [item for item in items if HERE in Path(str(item.path)).resolve().parents]
    for item in mine:
        item.add_marker(pytest.mark.integration)
    if mine and not _requested(config):
        config.hook.pytest_deselected(items=mine)
        items[:] = [item for item in items if item not in mine]


@dataclass
class Stack:
    """The running services of one test session."""

    postgres: Postgres
    mlflow: MlflowServer
    optuna_url: str
    root: Path

    @property
    def tracking_uri(self) -> str:
        return self.mlflow.url


def _unavailable(reason: str) -> None:
    if in_ci():
        pytest.fail(f"integration services unavailable in CI: {reason}", pytrace=False)
    pytest.skip(f"integration services unavailable: {reason}")


@pytest.fixture(scope="session")
def stack(tmp_path_factory: pytest.TempPathFactory):
    """PostgreSQL (databases ``mlflow`` and ``optuna``) and an MLflow server on it."""
    root = tmp_path_factory.mktemp("services")
    # SIGTERM (a CI runner cancelling the job) unwinds like Ctrl-C, so the finalisers below run
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    postgres = server = None
    try:
        try:
            postgres = start_postgres()
        except ServiceUnavailable as exc:
            _unavailable(str(exc))
        postgres.create_database("mlflow")
        optuna_url = postgres.create_database("optuna")
        server = MlflowServer(
            backend_uri=postgres.url("mlflow"),
            artifacts_dir=root / "mlartifacts",
            log_path=root / "mlflow-server.log",
        )
        server.start()
        yield Stack(postgres=postgres, mlflow=server, optuna_url=optuna_url, root=root)
    finally:
        if server is not None:
            server.stop()
        if postgres is not None:
            postgres.stop()
        signal.signal(signal.SIGTERM, previous)
