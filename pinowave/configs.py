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

The config dataclasses of every layer declare their value constraints with their types
(``Annotated[float, POSITIVE]``, :class:`Constraint`); :func:`check_declared` applies them, so
only the checks that relate several fields are written by hand.

This module imports nothing of pinowave but its error base, so every layer may use it.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import os
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml

from pinowave.errors import PinowaveError

T = typing.TypeVar("T")

__all__ = [
    "BOOLEAN",
    "CONFIG_FOLDERS",
    "FINITE",
    "NON_NEGATIVE",
    "POSITIVE",
    "WATER_DEPTH",
    "ConfigNotFound",
    "Constraint",
    "at_least",
    "build_section",
    "check_declared",
    "is_number",
    "one_of",
    "require",
    "show_value",
    "within",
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


# ----------------------------------------------------------------------------- constraints


def is_number(value: Any) -> bool:
    """An int or a float, not a bool (YAML's ``true`` is no number)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def show_value(value: Any) -> str:
    """A value as a config message shows it: floats rounded to 12 digits, lists as JSON."""
    if isinstance(value, float):
        return repr(round(value, 12))
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return repr(value)


@dataclass(frozen=True)
class Constraint:
    """A check on one config value, declared with the field's type::

        domain_length: Annotated[float, POSITIVE] = 2000.0

    Attributes:
        holds: True when the value is acceptable.
        reason: The end of the one-line message when it is not (``"must be a positive number"``).
    """

    holds: Callable[[Any], bool]
    reason: str


def _finite(value: Any) -> bool:
    return is_number(value) and math.isfinite(value)


POSITIVE = Constraint(lambda value: _finite(value) and value > 0, "must be a positive number")
NON_NEGATIVE = Constraint(lambda value: _finite(value) and value >= 0, "must be a non-negative number")
FINITE = Constraint(_finite, "must be a finite number")
BOOLEAN = Constraint(lambda value: isinstance(value, bool), "expected true or false")
WATER_DEPTH = Constraint(
    lambda value: is_number(value) and value > 0,  # NaN fails, inf passes
    "must be a positive number of metres (.inf in YAML, math.inf in Python, for deep water)",
)


def at_least(minimum: int) -> Constraint:
    """An integer (not a bool) of at least ``minimum``."""
    return Constraint(
        lambda value: isinstance(value, int) and not isinstance(value, bool) and value >= minimum,
        f"must be an integer >= {minimum}",
    )


def within(
    low: float, high: float, *, low_open: bool = False, high_open: bool = False, integer: bool = False, note: str = ""
) -> Constraint:
    """A finite number (an integer with ``integer``) in the interval from ``low`` to ``high``.

    The message writes the interval as (low, high], [low, high), ... and ends with ``note``.
    """

    def holds(value: Any) -> bool:
        if not _finite(value) or (integer and not isinstance(value, int)):
            return False
        return (low < value if low_open else low <= value) and (value < high if high_open else value <= high)

    interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    kind = "be an integer in" if integer else "lie in"
    return Constraint(holds, f"must {kind} {interval}{note}")


def one_of(choices: typing.Iterable[str]) -> Constraint:
    """One of the given strings."""
    options = tuple(choices)
    return Constraint(lambda value: value in options, f"expected one of {', '.join(options)}")


def require(value: Any, constraint: Constraint, name: str, error: type[PinowaveError], where: str = "") -> None:
    """Raise ``error("{where}: {name} = {value}: {reason}")`` unless ``value`` meets ``constraint``.

    For arguments of a class or function that Python code (not only a config file) may call
    with anything; ``where`` names it (``"PINOLoss"``).
    """
    if not constraint.holds(value):
        raise error(f"{where + ': ' if where else ''}{name} = {show_value(value)}: {constraint.reason}")


def check_declared(instance: Any, fail: Callable[[str, Any, str], typing.NoReturn], prefix: str = "") -> None:
    """Apply the constraints declared on a dataclass's fields, recursing into nested ones.

    A field annotated ``Annotated[T, constraint]`` is checked; one whose value is None passes
    (an optional field); the constraint applies to every element of a tuple.

    Args:
        instance: A dataclass instance.
        fail: Called with (dotted key, value, reason) at the first violation; must raise.
        prefix: Dotted path of ``instance`` in the whole config (``"physics."``).
    """
    hints = typing.get_type_hints(type(instance), include_extras=True)
    for item in dataclasses.fields(instance):
        value = getattr(instance, item.name)
        key = prefix + item.name
        if dataclasses.is_dataclass(value):
            check_declared(value, fail, key + ".")
            continue
        constraints = [m for m in getattr(hints[item.name], "__metadata__", ()) if isinstance(m, Constraint)]
        if value is None or not constraints:
            continue
        for element in value if isinstance(value, tuple) else (value,):
            for constraint in constraints:
                if not constraint.holds(element):
                    fail(key, element, constraint.reason)


def build_section(
    cls: type[T],
    data: Any,
    source: str,
    error: type[PinowaveError],
    prefix: str = "",
    parsers: Mapping[str, Callable[[Any, str], Any]] | None = None,
) -> T:
    """A config dataclass from a mapping as read from YAML, checked key by key.

    Unknown keys are errors with a suggestion (a typo never falls back to a default), nested
    dataclass fields recurse, scalars are checked against their annotation (int, float, bool,
    str, optionally None), then the declared constraints apply (:func:`check_declared`).
    Every problem is one line ``{source}: {key} = {value}: {reason}``.

    Args:
        cls: The dataclass; every field needs a default.
        data: Its mapping (None: all defaults).
        source: Where it came from, for the message (a file name).
        error: The error class to raise.
        prefix: Dotted path of this section (``"physics."``).
        parsers: Field name -> ``parse(value, dotted_key)`` for fields that take more than a
            scalar (ranges, lists, a section with free-form options); they take precedence over the
            field's type and raise ``error`` themselves.
    """

    def fail(key: str, value: Any, reason: str) -> typing.NoReturn:
        raise error(f"{source}: {key} = {show_value(value)}: {reason}")

    instance = _build_fields(cls, {} if data is None else data, source, error, prefix, parsers or {})
    check_declared(instance, fail, prefix)
    return instance


def _build_fields(cls, data, source, error, prefix, parsers):
    if not isinstance(data, Mapping):
        raise error(f"{source}: {prefix.rstrip('.') or 'config'} must be a mapping, got {show_value(data)}")
    hints = typing.get_type_hints(cls)
    names = [item.name for item in dataclasses.fields(cls)]
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f" (expected one of {', '.join(names)})"
            raise error(f"{source}: unknown key {prefix + str(key)!r}{hint}")
        full_key = prefix + key
        if key in parsers:
            values[key] = parsers[key](value, full_key)
        elif dataclasses.is_dataclass(hints[key]):
            values[key] = _build_fields(
                hints[key], {} if value is None else value, source, error, full_key + ".", parsers
            )
        else:
            values[key] = _scalar(value, hints[key], full_key, source, error)
    return cls(**values)


def _scalar(value: Any, hint: Any, key: str, source: str, error: type[PinowaveError]) -> Any:
    optional = type(None) in typing.get_args(hint)
    base = next((arg for arg in typing.get_args(hint) if arg is not type(None)), hint) if optional else hint
    if value is None and optional:
        return None
    if base is float and isinstance(value, str):
        # YAML 1.1 (PyYAML) reads 1e-4 without a dot as a string; accept what float() accepts
        try:
            value = float(value)
        except ValueError:
            pass
    if base is float and is_number(value):
        return float(value)
    if base is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if base is int and isinstance(value, float) and value.is_integer():
        return int(value)
    if (base is bool and isinstance(value, bool)) or (base is str and isinstance(value, str)):
        return value
    expected = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(base, str(base))
    raise error(f"{source}: {key} = {show_value(value)}: expected {expected}{' or null' if optional else ''}")
