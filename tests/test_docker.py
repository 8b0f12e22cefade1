"""Static checks of docker/: the compose stack and the Dockerfile agree with the repository.

No Docker engine is needed: the files are parsed (YAML, Dockerfile instructions) and every
command they run is checked against the real command-line parsers (``pinowave``'s
subcommands, ``mlflow server``), every host name against the services, every image against
a pinned version, every volume and config file against its declaration.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import io
import os
import re
import shlex
import shutil
import subprocess
from pathlib import Path
from urllib.parse import urlsplit

import pytest
import yaml
from _training_fixtures import merged

from pinowave.cli import SUBCOMMANDS
from pinowave.cli import main as pinowave_main

ROOT = Path(__file__).resolve().parents[1]
DOCKER = ROOT / "docker"
COMPOSE_FILES = [DOCKER / "compose.yaml", DOCKER / "compose.gpu.yaml"]
DOCKERFILE = DOCKER / "Dockerfile"
CONSTRAINTS = DOCKER / "constraints.txt"
# where the image puts the repository and where runs start (docker/Dockerfile)
IMAGE_REPO = "/opt/pinowave"
IMAGE_WORKDIR = "/workspace"
SELF_HOSTS = {"localhost", "127.0.0.1", "0.0.0.0"}
SHELLS = {"/bin/sh", "/bin/bash", "sh", "bash"}
SHELL_TESTS = {"test", "["}  # conditions in a service's shell script (test -f FILE || ...)


# --------------------------------------------------------------------------- helpers


def interpolate(value: str) -> str:
    """Compose variable interpolation with the defaults (``${VAR:-default}``, ``${VAR}``)."""

    def repl(match: re.Match) -> str:
        default = match.group(3)
        return default if default is not None else ""

    return re.sub(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(:?-([^}]*))?\}", repl, value)


def resolve(obj):
    if isinstance(obj, str):
        return interpolate(obj)
    if isinstance(obj, list):
        return [resolve(v) for v in obj]
    if isinstance(obj, dict):
        return {k: resolve(v) for k, v in obj.items()}
    return obj


def load_compose(*files: Path) -> dict:
    project: dict = {}
    for path in files:
        project = merged(project, yaml.safe_load(path.read_text()))
    return resolve(project)


def as_list(command) -> list[str]:
    if command is None:
        return []
    return shlex.split(command) if isinstance(command, str) else [str(c) for c in command]


def env_dict(environment) -> dict[str, str]:
    if environment is None:
        return {}
    if isinstance(environment, list):
        return dict(item.split("=", 1) for item in environment)
    return {k: str(v) for k, v in environment.items()}


def build_target(service: dict) -> str | None:
    build = service.get("build")
    return build.get("target") if isinstance(build, dict) else None


def commands_of(service: dict) -> list[list[str]]:
    """The command lines a service runs: entrypoint + command, shell scripts split on && ; ||."""
    entrypoint = as_list(service.get("entrypoint"))
    command = as_list(service.get("command"))
    if build_target(service) == "pinowave" and not entrypoint:
        entrypoint = ["pinowave"]  # the image's ENTRYPOINT
    argv = entrypoint + command
    if argv and argv[0] in SHELLS:
        script = " ".join(a for a in argv[1:] if not a.startswith("-"))
        return [shlex.split(part) for part in re.split(r"&&|\|\||;", script) if part.strip()]
    return [argv] if argv else []


def uri_hosts(text: str) -> list[tuple[str, int | None]]:
    """(host, port) of every scheme://[user@]host[:port] URI in ``text``."""
    found = []
    for match in re.finditer(r"\b[a-z][a-z0-9+.-]*://[^\s'\"]+", text):
        parts = urlsplit(match.group(0))
        if parts.hostname:
            found.append((parts.hostname, parts.port))
    return found


def text_of(service: dict, *keys: str) -> str:
    chunks = []
    for key in keys:
        value = service.get(key)
        if key == "environment":
            chunks += env_dict(value).values()
        elif key == "healthcheck":
            chunks += as_list((value or {}).get("test"))
        else:
            chunks += as_list(value)
    return " ".join(chunks)


def repo_path(path: str) -> Path:
    """A path as a pinowave container sees it, mapped onto this checkout."""
    if path.startswith(IMAGE_REPO + "/"):
        return ROOT / path[len(IMAGE_REPO) + 1 :]
    if path.startswith(IMAGE_WORKDIR + "/"):
        path = path[len(IMAGE_WORKDIR) + 1 :]
    return ROOT / path


@contextlib.contextmanager
def _wide_terminal():
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "250"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old


_HELP_CACHE: dict[str, set[str]] = {}


def pinowave_options(subcommand: str) -> set[str]:
    """Every ``--option`` that ``pinowave <subcommand> --help`` lists (the real parser)."""
    if subcommand not in _HELP_CACHE:
        out, err = io.StringIO(), io.StringIO()
        with _wide_terminal(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = pinowave_main([subcommand, "--help"])
            except SystemExit as exc:  # argparse / LightningCLI exit after printing help
                code = exc.code
        assert code in (0, None), f"pinowave {subcommand} --help failed: {err.getvalue()[-500:]}"
        _HELP_CACHE[subcommand] = set(re.findall(r"(--[A-Za-z][\w.-]*)", out.getvalue()))
    return _HELP_CACHE[subcommand]


def option_accepted(option: str, accepted: set[str]) -> bool:
    """``--a.b.c`` is accepted if it, or a group prefix (``--a.b``, ``--a``), is listed.

    LightningCLI lists the init arguments of subclass-mode groups (``--model``, ``--data``)
    only under ``--model.help``; the group itself is then what can be checked.
    """
    name = option.split("=", 1)[0]
    while True:
        if name in accepted:
            return True
        if "." not in name:
            return False
        name = name.rsplit(".", 1)[0]


def dockerfile_instructions(path: Path = DOCKERFILE) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with line continuations joined and comments dropped."""
    lines, current = [], ""
    for raw in path.read_text().splitlines():
        stripped = raw.strip()
        if not current and (not stripped or stripped.startswith("#")):
            continue
        if stripped.startswith("#"):
            continue
        if stripped.endswith("\\"):
            current += stripped[:-1] + " "
            continue
        current += stripped
        lines.append(current)
        current = ""
    out = []
    for line in lines:
        instruction, _, rest = line.partition(" ")
        out.append((instruction.upper(), rest.strip()))
    return out


def dockerfile_stages() -> dict[str, list[tuple[str, str]]]:
    stages: dict[str, list[tuple[str, str]]] = {}
    args: dict[str, str] = {}
    current = None
    for instruction, rest in dockerfile_instructions():
        if instruction == "ARG" and current is None:
            name, _, default = rest.partition("=")
            args[name] = default
        if instruction == "FROM":
            tokens = rest.split()
            current = tokens[2] if len(tokens) >= 3 and tokens[1].upper() == "AS" else f"#{len(stages)}"
            image = re.sub(r"\$\{?(\w+)\}?", lambda m: args.get(m.group(1), ""), tokens[0])
            stages[current] = [("FROM", image)]
            continue
        if current is not None:
            stages[current].append((instruction, rest))
    return stages


def constraint_pins() -> dict[str, str]:
    pins = {}
    for line in CONSTRAINTS.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        match = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([0-9][A-Za-z0-9.+!_-]*)", line)
        assert match, f"{CONSTRAINTS.name}: not an exact pin: {line!r}"
        pins[canonical(match.group(1))] = match.group(2)
    return pins


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def image_pinned(image: str) -> bool:
    """A repository with an explicit version tag (major.minor at least) or a digest."""
    if "@sha256:" in image:
        return True
    name, _, tag = image.rpartition(":")
    if not name or "/" in tag:
        return False
    return tag != "latest" and re.match(r"\d+\.\d+", tag) is not None


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module", params=["base", "gpu"])
def project(request) -> dict:
    files = COMPOSE_FILES[:1] if request.param == "base" else COMPOSE_FILES
    return load_compose(*files)


@pytest.fixture(scope="module")
def services(project) -> dict[str, dict]:
    return project["services"]


# --------------------------------------------------------------------------- compose


def test_override_only_touches_existing_services():
    base = yaml.safe_load(COMPOSE_FILES[0].read_text())["services"]
    gpu = yaml.safe_load(COMPOSE_FILES[1].read_text())["services"]
    assert set(gpu) <= set(base), f"compose.gpu.yaml adds unknown services {set(gpu) - set(base)}"


def test_the_stack_has_its_services(services):
    for name in ("postgres", "mlflow", "optuna-dashboard", "worker", "trainer"):
        assert name in services, f"docker/compose.yaml lacks service {name!r}"
    worker = services["worker"]
    # --scale worker=N needs replicas without a fixed name or a published host port
    assert "container_name" not in worker and "ports" not in worker


def test_images_are_pinned(services):
    from pinowave import __version__ as version

    for name, service in services.items():
        image = service.get("image")
        assert image, f"service {name!r} has no image"
        if "build" in service:
            # our own images carry the package version in their tag
            tag = image.rpartition(":")[2]
            assert tag.startswith(version), f"service {name!r}: image {image!r} not tagged {version}"
        else:
            assert image_pinned(image), f"service {name!r}: image {image!r} is not pinned"


def test_build_targets_exist():
    stages = dockerfile_stages()
    for path in COMPOSE_FILES:
        for name, service in load_compose(path)["services"].items():
            build = service.get("build")
            if not isinstance(build, dict):
                continue
            assert (DOCKER / build["context"] / build["dockerfile"]).resolve() == DOCKERFILE
            assert build.get("target") in stages, f"{name}: unknown build target {build.get('target')!r}"


def test_depends_on_and_health_checks(services):
    for name, service in services.items():
        one_shot = str(service.get("restart", "no")) == "no"
        if not one_shot:
            assert "healthcheck" in service, f"long-running service {name!r} has no healthcheck"
        if "healthcheck" in service:
            assert as_list(service["healthcheck"].get("test")), f"{name}: empty healthcheck"
        depends = service.get("depends_on", {})
        if isinstance(depends, list):
            depends = {d: {"condition": "service_started"} for d in depends}
        for dependency, spec in depends.items():
            assert dependency in services, f"{name} depends on unknown service {dependency!r}"
            condition = spec.get("condition", "service_started")
            if condition == "service_healthy":
                assert "healthcheck" in services[dependency], (
                    f"{name} waits for {dependency} to be healthy, but it has no healthcheck"
                )
            if condition == "service_completed_successfully":
                assert str(services[dependency].get("restart", "no")) == "no", (
                    f"{name} waits for {dependency} to complete, but it restarts"
                )


def test_hosts_in_uris_are_services_it_waits_for(services):
    for name, service in services.items():
        depends = set(service.get("depends_on", {}))
        for host, _ in uri_hosts(text_of(service, "entrypoint", "command", "environment")):
            # a container's localhost is the container itself: another service is a bug
            assert host not in SELF_HOSTS or host == "0.0.0.0", (
                f"service {name!r} refers to {host}: use the service's name"
            )
            if host == "0.0.0.0":
                continue
            assert host in services, f"service {name!r} refers to unknown host {host!r}"
            assert host in depends, f"service {name!r} uses {host!r} but does not depend on it"
        for host, _ in uri_hosts(text_of(service, "healthcheck")):
            assert host in SELF_HOSTS or host in services, f"{name}: healthcheck host {host!r}"


def test_postgres_urls_name_created_databases(services):
    env = env_dict(services["postgres"].get("environment"))
    created = {env.get("POSTGRES_DB", env.get("POSTGRES_USER", "postgres"))}
    for volume in services["postgres"].get("volumes", []):
        source = volume.split(":", 1)[0]
        if source.startswith(".") and source.endswith(".sql"):
            sql = (DOCKER / source).read_text()
            created |= set(re.findall(r"CREATE DATABASE\s+\"?(\w+)", sql, flags=re.I))
    for name, service in services.items():
        text = text_of(service, "command", "environment")
        for match in re.finditer(r"postgresql(?:\+\w+)?://[^\s'\"]+", text):
            url = urlsplit(match.group(0))
            assert url.username == env["POSTGRES_USER"], f"{name}: user of {url.geturl()}"
            assert url.password == env["POSTGRES_PASSWORD"], f"{name}: password of {url.geturl()}"
            assert url.port in (None, 5432)
            assert url.path.lstrip("/") in created, f"{name}: database {url.path} is never created"


def test_volumes_are_declared(project, services):
    declared = set(project.get("volumes") or {})
    used = set()
    for name, service in services.items():
        for volume in service.get("volumes", []):
            source = volume["source"] if isinstance(volume, dict) else volume.split(":", 1)[0]
            if source.startswith((".", "/", "~")):
                assert (DOCKER / source).exists(), f"{name}: bind mount {source} not in the repo"
            else:
                assert source in declared, f"{name}: volume {source!r} is not declared"
                used.add(source)
    assert used == declared, f"declared but unused volumes: {declared - used}"
    pg_volumes = [v for v in services["postgres"]["volumes"] if v.startswith("pgdata:")]
    assert pg_volumes, "PostgreSQL data is not on a named volume"


def test_ports_are_published_on_loopback_only(services):
    for name, service in services.items():
        for port in service.get("ports", []):
            assert str(port).startswith("127.0.0.1:"), f"{name}: port {port} open to the network"


def test_pinowave_commands_are_real(services):
    checked = 0
    for name, service in services.items():
        if build_target(service) != "pinowave":
            continue
        lines = commands_of(service)
        assert lines, f"service {name!r} runs no command"
        assert any(argv[0] == "pinowave" for argv in lines), f"service {name!r} runs no pinowave"
        for argv in lines:
            if argv[0] in SHELL_TESTS:
                continue
            assert argv[0] == "pinowave", f"service {name!r} runs {argv[0]!r}, not pinowave"
            assert len(argv) > 1 and argv[1] in SUBCOMMANDS, f"{name}: not a subcommand: {argv[1:2]}"
            accepted = pinowave_options(argv[1])
            for token in argv[2:]:
                if token.startswith("--"):
                    assert option_accepted(token, accepted), (
                        f"service {name!r}: 'pinowave {argv[1]}' has no option {token}"
                    )
            checked += 1
    assert checked >= 3


def test_training_commands_parse_completely(services, monkeypatch):
    """The LightningCLI commands parse with their config files (``--print_config``)."""
    from pinowave.cli import LIGHTNING_SUBCOMMANDS

    monkeypatch.chdir(ROOT)  # the container's /workspace: conf/ and sweeps/ as in the repo
    checked = 0
    for name, service in services.items():
        for argv in commands_of(service):
            if argv[:1] != ["pinowave"] or argv[1] not in LIGHTNING_SUBCOMMANDS:
                continue
            out, err = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                code = pinowave_main([*argv[1:], "--print_config"])
            assert code == 0, f"service {name!r}: {' '.join(argv)}: {err.getvalue()[-800:]}"
            config = yaml.safe_load(out.getvalue())
            if "conf/trainer/ddp.yaml" in argv:
                strategy = config["trainer"]["strategy"]
                assert "DDPStrategy" in str(strategy), f"{name}: strategy {strategy!r}"
            checked += 1
    assert checked >= 1


def test_referenced_config_files_exist(services):
    missing, checked = [], 0
    for name, service in services.items():
        for argv in commands_of(service):
            for previous, token in zip(["", *argv], argv):
                if token.endswith((".yaml", ".yml")) or previous in {"--config", "--trainer"}:
                    checked += 1
                    if not repo_path(token).is_file():
                        missing.append(f"{name}: {token}")
    assert checked >= 3
    assert not missing, f"config files the services use but the repo lacks: {missing}"


def test_mlflow_server_accepts_its_command_and_its_clients(services):
    import click
    from mlflow.cli import server
    from mlflow.server.security_utils import is_allowed_host_header

    argv = commands_of(services["mlflow"])[0]
    assert argv[:2] == ["mlflow", "server"]
    try:
        ctx = server.make_context("server", argv[2:])
    except click.UsageError as exc:  # pragma: no cover - the assertion message
        pytest.fail(f"mlflow server rejects the compose command: {exc}")
    params = ctx.params
    assert params["serve_artifacts"] and params["artifacts_destination"]
    assert urlsplit(params["backend_store_uri"]).hostname == "postgres"
    allowed = [h.strip() for h in params["allowed_hosts"].split(",")]
    volumes = {v.split(":")[1] for v in services["mlflow"]["volumes"]}
    assert params["artifacts_destination"] in volumes, "artifact store is not on a volume"
    clients = 0
    for name, service in services.items():
        uri = env_dict(service.get("environment")).get("MLFLOW_TRACKING_URI")
        if not uri:
            continue
        parts = urlsplit(uri)
        assert parts.hostname == "mlflow" and parts.port == params["port"], f"{name}: {uri}"
        assert is_allowed_host_header(allowed, parts.netloc), (
            f"mlflow server would refuse Host {parts.netloc!r} of service {name!r}"
        )
        clients += 1
    assert clients >= 2
    published = [p.split(":") for p in services["mlflow"]["ports"]]
    for _, host_port, _ in published:
        assert is_allowed_host_header(allowed, f"localhost:{host_port}")


def test_dashboard_and_workers_share_the_study_database(services):
    dashboard = commands_of(services["optuna-dashboard"])[0]
    assert dashboard[0] == "optuna-dashboard"
    storage = dashboard[1]
    worker = commands_of(services["worker"])[0]
    assert worker[:2] == ["pinowave", "sweep"]
    assert worker[worker.index("--storage") + 1] == storage


# --------------------------------------------------------------------------- Dockerfile


def test_dockerfile_stages_and_entrypoint():
    stages = dockerfile_stages()
    assert list(stages)[-1] == "pinowave", "the default (last) stage must be the pinowave image"
    for name, instructions in stages.items():
        image = instructions[0][1]
        assert image in stages or image_pinned(image), f"stage {name}: base {image!r} not pinned"
    pinowave = dict(stages["pinowave"])
    assert pinowave["ENTRYPOINT"] == '["pinowave"]'


def test_dockerfile_copies_files_that_exist():
    for instruction, rest in dockerfile_instructions():
        if instruction in {"COPY", "ADD"} and "--from" not in rest:
            sources = [t for t in rest.split() if not t.startswith("--")][:-1]
            for source in sources:
                assert (ROOT / source).exists(), f"Dockerfile copies {source}, absent from the repo"


def test_every_installed_package_is_pinned():
    pins = constraint_pins()
    text = DOCKERFILE.read_text()
    assert "PIP_CONSTRAINT=/opt/pinowave-constraints.txt" in text
    assert "COPY docker/constraints.txt /opt/pinowave-constraints.txt" in text
    for instruction, rest in dockerfile_instructions():
        if instruction != "RUN":
            continue
        for command in re.split(r"&&", rest):
            tokens = shlex.split(command)
            if "pip" not in tokens or "install" not in tokens:
                continue
            for token in tokens[tokens.index("install") + 1 :]:
                if token.startswith(("-", "http", "/", "$")) or "download.pytorch.org" in token:
                    continue
                name = canonical(re.split(r"[\[=<>!]", token)[0])
                if name == "pip":
                    assert token == "pip==26.3" or "==" in token
                    continue
                assert name in pins or "==" in token, f"Dockerfile installs {token} unpinned"


def test_constraints_satisfy_pyproject():
    from packaging.requirements import Requirement

    pins = constraint_pins()
    for spec in importlib.metadata.requires("pinowave") or []:
        req = Requirement(spec)
        if req.marker is not None:  # extras (test, ...) are not installed in the image
            continue
        name = canonical(req.name)
        assert name in pins, f"{req.name} (pyproject dependency) is not pinned in constraints.txt"
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"constraints.txt pins {req.name}=={pins[name]}, outside pyproject's {req.specifier}"
        )


@pytest.mark.skipif(shutil.which("docker") is None, reason="docker client not installed")
def test_docker_compose_config_validates():
    """The real Compose parser, where the compose plugin is installed (no engine needed)."""
    probe = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip("the docker compose plugin is not installed")
    args = ["docker", "compose"] + [a for f in COMPOSE_FILES for a in ("-f", str(f))]
    result = subprocess.run([*args, "config", "--quiet"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_helpers_catch_bad_files():
    """The checks above fail on the mistakes they exist for."""
    assert not image_pinned("postgres:latest") and not image_pinned("postgres")
    assert not image_pinned("postgres:15") and image_pinned("postgres:15.18-bookworm")
    assert interpolate("a${X:-b}c${Y}") == "abc"
    assert uri_hosts("postgresql://u:p@db:5432/x http://mlflow:5000") == [("db", 5432), ("mlflow", 5000)]
    assert not option_accepted("--no-such-option", {"--config"})
    assert option_accepted("--data.init_args.path", {"--data"})
    bad = {"command": ["pinowave fit --config a.yaml && pinowave test"], "entrypoint": ["/bin/sh", "-ec"]}
    assert commands_of(bad) == [["pinowave", "fit", "--config", "a.yaml"], ["pinowave", "test"]]
