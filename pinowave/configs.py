"""The configs pinowave ships, found by name from anywhere.

The training configs (``pinowave/conf/*.yaml``), the generation configs
(``pinowave/conf/data/*.yaml``) and the study files (``pinowave/sweeps/*.yaml``) are package
data, so a wheel install has them too. A clone also has them as ``conf/`` and ``sweeps/`` at
its root (links to the package folders), where the README's commands name them.

Every ``--config`` of ``fit``/``validate``/``test``/``predict``, ``generate`` and ``sweep``
takes either a file path or a packaged name::

    pinowave fit --config quickstart            # = pinowave/conf/quickstart.yaml
    pinowave generate --config paper --out data/paper.h5
    pinowave sweep --config quickstart          # = pinowave/sweeps/quickstart.yaml

An existing file always wins over a name. A value that is neither is one line naming what
was looked for and the packaged names.

This module imports nothing of pinowave, so every layer may use it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal

import yaml

from pinowave.errors import PinowaveError

__all__ = [
    "CONFIG_FOLDERS",
    "ConfigNotFound",
    "packaged_configs",
    "read_yaml_file",
    "resolve_config",
    "resolve_relative",
]

Kind = Literal["training", "generation", "sweep"]

_PACKAGE = Path(__file__).resolve().parent
CONFIG_FOLDERS: dict[str, Path] = {
    "training": _PACKAGE / "conf",
    "generation": _PACKAGE / "conf" / "data",
    "sweep": _PACKAGE / "sweeps",
}
"""Where the packaged configs of each kind live."""


class ConfigNotFound(PinowaveError):
    """A ``--config`` (or a path inside a config) that is neither a file nor a packaged name
    (one line naming what was looked for)."""


def packaged_configs(kind: Kind) -> dict[str, Path]:
    """The packaged configs of a kind, name -> path, sorted by name."""
    folder = CONFIG_FOLDERS[kind]
    return {path.stem: path for path in sorted(folder.glob("*.yaml"))}


def _is_name(value: str) -> bool:
    return bool(value) and os.sep not in value and "/" not in value and "\n" not in value and ":" not in value


def resolve_config(value: str | os.PathLike[str], kind: Kind) -> Path:
    """The file a ``--config`` value names: an existing path, else a packaged config.

    Args:
        value: A path, or a packaged name with or without ``.yaml`` (``quickstart``).
        kind: Which packaged configs a name may refer to.

    Returns:
        The path of the file.

    Raises:
        ConfigNotFound: Neither an existing file nor a packaged name.
    """
    path = Path(value)
    if path.is_file():
        return path
    text = str(value)
    name = text[: -len(".yaml")] if text.endswith(".yaml") else text
    packaged = packaged_configs(kind)
    if _is_name(text) and name in packaged:
        return packaged[name]
    names = ", ".join(packaged) or "none"
    raise ConfigNotFound(
        f"{text}: no such config file (looked in {Path.cwd()}) and no packaged {kind} config of that name "
        f"(packaged: {names})"
    )


def resolve_relative(value: str, config_file: str | os.PathLike[str] | None, kind: Kind, what: str) -> str:
    """A file named inside a config: relative to the config file's folder, else to the
    working directory, else a packaged name.

    Args:
        value: The path (or packaged name) as written in the config.
        config_file: The config file it was written in (None: given on the command line).
        kind: Which packaged configs a name may refer to.
        what: The config key, for the message (``data.generate_config``).

    Returns:
        The path to use (unchanged when it already works from the working directory).

    Raises:
        ConfigNotFound: Found in none of these places; the message names both folders.
    """
    path = Path(value)
    if path.is_absolute():
        if path.is_file():
            return value
        raise ConfigNotFound(f"{what} {value}: no such file")
    if config_file is not None:
        beside = Path(config_file).resolve().parent / path
        if beside.is_file():
            return str(beside)
    if path.is_file():
        return value
    packaged = packaged_configs(kind)
    name = value[: -len(".yaml")] if value.endswith(".yaml") else value
    if _is_name(value) and name in packaged:
        return str(packaged[name])
    folders = [str(Path(config_file).resolve().parent)] if config_file is not None else []
    folders.append(str(Path.cwd()))
    raise ConfigNotFound(
        f"{what} {value}: no such file (looked in {' and '.join(folders)}) and no packaged {kind} config "
        f"of that name (packaged: {', '.join(packaged) or 'none'})"
    )


def read_yaml_file(path: str | os.PathLike[str], error: type[PinowaveError], what: str = "config file") -> Any:
    """The content of a YAML file (None for an empty one), with one-line errors.

    Args:
        path: The file.
        error: The error class to raise (the caller's: ``ConfigError``, ``StudyFileError``).
        what: What the file is, for the message (``"study file"``).

    Raises:
        error: The file is missing or unreadable, or not YAML (naming the line).
    """
    source = str(path)
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise error(f"{source}: no such {what}") from None
    except OSError as failure:
        raise error(f"{source}: cannot be read ({failure.strerror or failure})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as failure:
        mark = getattr(failure, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise error(f"{source}: not valid YAML{where}") from None
