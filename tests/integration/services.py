"""Real services on loopback for the integration suite: PostgreSQL and an MLflow server.

PostgreSQL comes from the distribution's packages (Debian: ``apt-get install -y postgresql``).
A fresh cluster is created with ``initdb`` in a temporary directory and served by ``postgres``
on a free loopback port, so the suite never touches the system cluster or another engineer's
server. ``initdb`` refuses to run as root, so under root the cluster belongs to the
``postgres`` user that the Debian package creates.

The MLflow tracking server runs on that PostgreSQL with ``--serve-artifacts`` and an artifact
directory, on another free loopback port. Every process started here is a child of this
process (in its own process group) and is stopped by :meth:`stop`, by its own pid.

Usable from a shell too, to debug the suite by hand::

    python tests/integration/services.py up --dir /tmp/pinowave-services   # prints the URLs
    python tests/integration/services.py down --dir /tmp/pinowave-services
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import json
import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

PG_USER = "pinowave"


class ServiceUnavailable(RuntimeError):
    """A service cannot be started on this machine (binaries or drivers missing)."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _tail(path: Path, lines: int = 20) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


def _stop_process(proc: subprocess.Popen, first_signal: int, timeout: float) -> None:
    """Stop ``proc`` (and its process group, which it leads) by pid; escalate to SIGKILL."""
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, first_signal)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    # children of a server (uvicorn workers) may outlive their parent for a moment
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)


# --------------------------------------------------------------------------- PostgreSQL


def find_postgres_bindir() -> Path | None:
    """The directory holding ``initdb`` and ``postgres``, or None if PostgreSQL is absent.

    ``$PINOWAVE_PG_BINDIR`` if set (and only it), else ``PATH``, then Debian's
    ``/usr/lib/postgresql/<version>/bin`` (newest version first).
    """
    if os.environ.get("PINOWAVE_PG_BINDIR"):
        # an explicit choice is honoured or reported, never replaced by another installation
        bindir = Path(os.environ["PINOWAVE_PG_BINDIR"])
        return bindir if (bindir / "initdb").is_file() and (bindir / "postgres").is_file() else None
    candidates: list[Path] = []
    found = shutil.which("initdb")
    if found:
        candidates.append(Path(found).resolve().parent)

    def version(path: str) -> float:
        try:
            return float(Path(path).parts[-3])
        except (ValueError, IndexError):
            return 0.0

    debian = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=version, reverse=True)
    candidates += [Path(p).parent for p in debian]
    for bindir in candidates:
        if (bindir / "initdb").is_file() and (bindir / "postgres").is_file():
            return bindir
    return None


@dataclass
class Postgres:
    """A PostgreSQL server on 127.0.0.1:``port`` with superuser ``pinowave`` (trust auth)."""

    bindir: Path
    root: Path
    port: int
    proc: subprocess.Popen | None = None
    owns_root: bool = True

    @property
    def datadir(self) -> Path:
        return self.root / "data"

    @property
    def log_path(self) -> Path:
        return self.root / "postgres.log"

    def url(self, database: str = "postgres", driver: str = "postgresql") -> str:
        """SQLAlchemy / libpq URL of ``database`` on this server."""
        return f"{driver}://{PG_USER}@127.0.0.1:{self.port}/{database}"

    def connect(self, database: str = "postgres"):
        """An autocommit ``psycopg`` (version 3) connection to ``database``."""
        import psycopg

        return psycopg.connect(
            host="127.0.0.1", port=self.port, user=PG_USER, dbname=database,
            connect_timeout=2, autocommit=True,
        )

    def create_database(self, name: str) -> str:
        """Create database ``name`` (if absent) and return its URL."""
        conn = self.connect()
        try:
            with conn.cursor() as cur:
                cur.execute("SELECT 1 FROM pg_database WHERE datname = %s", (name,))
                if cur.fetchone() is None:
                    cur.execute(f'CREATE DATABASE "{name}"')
        finally:
            conn.close()
        return self.url(name)

    def stop(self) -> None:
        """Fast shutdown (SIGINT), then remove the cluster directory."""
        if self.proc is not None:
            _stop_process(self.proc, signal.SIGINT, timeout=30)
            self.proc = None
        if self.owns_root:
            shutil.rmtree(self.root, ignore_errors=True)


def _service_user() -> dict:
    """``subprocess`` keyword arguments to run PostgreSQL as a non-root user."""
    if os.geteuid() != 0:
        return {}
    try:
        entry = pwd.getpwnam("postgres")
    except KeyError as exc:
        raise ServiceUnavailable(
            "running as root but there is no 'postgres' user to own the cluster "
            "(initdb refuses root); install Debian's postgresql package"
        ) from exc
    return {"user": entry.pw_uid, "group": entry.pw_gid, "extra_groups": []}


def start_postgres(root: Path | None = None, timeout: float = 60.0) -> Postgres:
    """Create a fresh cluster (``initdb``) in ``root`` (a new temp dir by default) and start it.

    Raises:
        ServiceUnavailable: PostgreSQL binaries or the psycopg driver are missing.
        RuntimeError: the server did not start (the message holds the end of its log).
    """
    bindir = find_postgres_bindir()
    if bindir is None:
        raise ServiceUnavailable(
            "PostgreSQL binaries (initdb, postgres) not found"
            + (f" in PINOWAVE_PG_BINDIR={os.environ['PINOWAVE_PG_BINDIR']}"
               if os.environ.get("PINOWAVE_PG_BINDIR") else "")
            + ": apt-get install -y postgresql, or set PINOWAVE_PG_BINDIR"
        )
    try:
        # SQLAlchemy 2.1 maps postgresql:// URLs (MLflow, Optuna) to psycopg version 3
        import psycopg  # noqa: F401
    except ImportError as exc:
        raise ServiceUnavailable("psycopg is not installed: pip install 'psycopg[binary]'") from exc
    as_user = _service_user()
    owns_root = root is None
    # /tmp, not pytest's tmp_path: the postgres user must be able to enter the directory
    root = Path(tempfile.mkdtemp(prefix="pinowave-pg-")) if root is None else Path(root)
    root.mkdir(parents=True, exist_ok=True)
    if as_user:
        os.chown(root, as_user["user"], as_user["group"])
    server = Postgres(bindir=bindir, root=root, port=free_port(), owns_root=owns_root)
    try:
        init = subprocess.run(
            [str(bindir / "initdb"), "-D", str(server.datadir), "-U", PG_USER, "--auth=trust",
             "-E", "UTF8", "--locale=C", "--no-sync"],
            capture_output=True, text=True, timeout=120, **as_user,
        )
        if init.returncode != 0:
            raise RuntimeError(f"initdb failed: {init.stderr.strip() or init.stdout.strip()}")
        log = open(server.log_path, "ab")  # noqa: SIM115 (closed with the process)
        if as_user:
            os.chown(server.log_path, as_user["user"], as_user["group"])
        server.proc = subprocess.Popen(
            [str(bindir / "postgres"), "-D", str(server.datadir), "-p", str(server.port),
             "-k", str(root), "-c", "listen_addresses=127.0.0.1",
             # a throw-away cluster: durability off, small memory
             "-c", "fsync=off", "-c", "synchronous_commit=off", "-c", "full_page_writes=off",
             "-c", "shared_buffers=32MB", "-c", "max_connections=200"],
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True, **as_user,
        )
        log.close()
        deadline = time.monotonic() + timeout
        while True:
            if server.proc.poll() is not None:
                raise RuntimeError(
                    f"postgres exited with code {server.proc.returncode}:\n{_tail(server.log_path)}"
                )
            try:
                server.connect().close()
                return server
            except Exception as exc:  # psycopg.OperationalError while it starts
                if time.monotonic() > deadline:
                    raise RuntimeError(
                        f"postgres not ready after {timeout:.0f} s ({exc}):\n{_tail(server.log_path)}"
                    ) from exc
                time.sleep(0.3)
    except BaseException:
        server.stop()
        raise


# --------------------------------------------------------------------------- MLflow server


@dataclass
class MlflowServer:
    """``mlflow server`` on a SQL backend with proxied artifacts, on 127.0.0.1:``port``."""

    backend_uri: str
    artifacts_dir: Path
    log_path: Path
    port: int = field(default_factory=free_port)
    proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def command(self) -> list[str]:
        return [
            sys.executable, "-m", "mlflow", "server",
            "--backend-store-uri", self.backend_uri,
            "--serve-artifacts", "--artifacts-destination", str(self.artifacts_dir),
            "--host", "127.0.0.1", "--port", str(self.port), "--workers", "1",
            "--allowed-hosts", f"127.0.0.1:{self.port},localhost:{self.port}",
        ]

    def healthy(self) -> bool:
        try:
            with urllib.request.urlopen(f"{self.url}/health", timeout=2) as response:
                return response.status == 200
        except (urllib.error.URLError, OSError):
            return False

    def start(self, timeout: float = 180.0) -> MlflowServer:
        """Start (or restart, on the same port) and wait for ``/health``."""
        if self.proc is not None and self.proc.poll() is None:
            return self
        self.artifacts_dir.mkdir(parents=True, exist_ok=True)
        env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
        # the GenAI job runner (huey) is not needed and costs a process per server
        env["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] = "false"
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(
                self.command(), stdout=log, stderr=subprocess.STDOUT, env=env,
                start_new_session=True,
            )
        deadline = time.monotonic() + timeout
        while not self.healthy():
            if self.proc.poll() is not None:
                code = self.proc.returncode
                self.proc = None
                raise RuntimeError(f"mlflow server exited with code {code}:\n{_tail(self.log_path)}")
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(
                    f"mlflow server not healthy after {timeout:.0f} s:\n{_tail(self.log_path)}"
                )
            time.sleep(0.5)
        return self

    def stop(self) -> None:
        if self.proc is not None:
            _stop_process(self.proc, signal.SIGTERM, timeout=20)
            self.proc = None


# --------------------------------------------------------------------------- shell use


def _cli(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=["up", "down"])
    parser.add_argument("--dir", type=Path, required=True, help="state directory")
    args = parser.parse_args(argv)
    state = args.dir / "services.json"
    if args.action == "up":
        args.dir.mkdir(parents=True, exist_ok=True)
        pg = start_postgres()
        try:
            for name in ("mlflow", "optuna"):
                pg.create_database(name)
            server = MlflowServer(
                backend_uri=pg.url("mlflow"), artifacts_dir=args.dir / "artifacts",
                log_path=args.dir / "mlflow.log",
            ).start()
        except BaseException:
            pg.stop()
            raise
        info = {"postgres_pid": pg.proc.pid, "postgres_root": str(pg.root),
                "mlflow_pid": server.proc.pid, "mlflow": server.url,
                "optuna": pg.url("optuna"), "mlflow_db": pg.url("mlflow")}
        # detach: the processes stay up until 'down'
        pg.proc = None
        server.proc = None
        state.write_text(json.dumps(info, indent=2))
        print(json.dumps(info, indent=2))
        return 0
    info = json.loads(state.read_text())
    for key, sig in (("mlflow_pid", signal.SIGTERM), ("postgres_pid", signal.SIGINT)):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(info[key], sig)
    deadline = time.monotonic() + 30
    for key in ("mlflow_pid", "postgres_pid"):
        while time.monotonic() < deadline:
            try:
                os.kill(info[key], 0)
            except ProcessLookupError:
                break
            time.sleep(0.2)
    shutil.rmtree(info["postgres_root"], ignore_errors=True)
    state.unlink()
    return 0


if __name__ == "__main__":
    sys.exit(_cli())
