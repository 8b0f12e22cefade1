"""How pinowave's commands outside LightningCLI (``generate``, ``reconstruct``, ``forecast``,
``import``, ``stream``, ``sweep``, ``sweep-report``) run: a jsonargparse parser over the
command's function (typed, documented options from its signature and docstring, ``--config``
YAML, ``--print_config``), and bad input as one line on stderr with exit status 2.
``fit``/``test`` use LightningCLI, which is jsonargparse too, and the same exit statuses
(:func:`command_status`).

The module sits at the package's top level, beside :mod:`pinowave.errors`, so that every layer's
command can use it; it imports jsonargparse only when a command runs."""

from __future__ import annotations

import inspect
import re
import sys
from collections.abc import Callable, Collection, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, get_type_hints

__all__ = ["command_status", "run_command", "sample_progress"]


def _parser(
    function: Callable[..., Any], prog: str, description: str, skip: Collection[str], options_file: bool, positional: bool
):
    from jsonargparse import ActionConfigFile, ArgumentParser

    parser = ArgumentParser(prog=prog, description=description, exit_on_error=False)
    if options_file:
        parser.add_argument("--config", action=ActionConfigFile, help="YAML file with any of the options below")
    parser.add_function_arguments(function, as_positional=positional, skip=set(skip))
    return parser


def _flags_as_switches(function: Callable[..., Any], argv: list[str]) -> list[str]:
    """``--overwrite`` alone means ``--overwrite true``, as on any shell command (jsonargparse
    wants a value after every option); ``--overwrite false`` still works."""
    hints = get_type_hints(function)
    flags = {f"--{name}" for name in inspect.signature(function).parameters if hints.get(name) is bool}
    expanded = []
    for position, token in enumerate(argv):
        expanded.append(token)
        following = argv[position + 1] if position + 1 < len(argv) else None
        if token in flags and (following is None or following.startswith("--")):
            expanded.append("true")
    return expanded


def _argument_message(error: BaseException, positional: bool = False) -> str:
    """jsonargparse's several-line type error as one line naming the option, the value and why:
    ``--workers = 0: not of type PositiveInt: does not conform to restriction v>0``."""
    from pinowave.errors import one_line

    text = str(error)
    required = re.match(r"the following arguments are required: (.+)", text.strip())
    if required:
        names = [name.strip() for name in required.group(1).split(",")]
        return "the following arguments are required: " + ", ".join(
            name if name.startswith("-") or positional else f"--{name}" for name in names
        )
    key = re.match(r'\s*Parser key "([^"]+)":', text)
    value = re.search(r"Given value: (.*)$", text.strip())
    reasons = [line.strip(" -") for line in text.splitlines() if re.match(r"\s*-?\s*(Not of type|Expected a)", line)]
    reasons = [reason for reason in reasons if "NoneType" not in reason] or reasons
    if key and reasons:
        shown = f" = {value.group(1)}" if value else ""
        reason = re.sub(r"<class '(?:[\w.]+\.)?(\w+)'>", r"\1", reasons[0])  # <class 'float'> -> float
        return f"--{key.group(1)}{shown}: {reason[0].lower()}{reason[1:]}"
    return one_line(error)


def run_command(
    function: Callable[..., Any],
    argv: Sequence[str] | None,
    *,
    prog: str,
    description: str | None = None,
    report: Callable[[Any, dict[str, Any]], None] | None = None,
    skip: Collection[str] = (),
    options_file: bool = True,
    positional: bool = False,
) -> int:
    """Parse ``argv`` into ``function``'s arguments, call it, and ``report(result, options)``.

    ``description`` defaults to the first paragraph of ``function``'s docstring; without
    ``report`` the command prints its own output.

    ``options_file=False`` is for a command whose ``--config`` is its own input (``generate``'s
    generation config): that command then has no YAML of options, and ``--print_config`` is
    passed to it as ``print_config=True`` (it prints its resolved input). jsonargparse keeps
    that option name for itself, so the parser never sees it. ``positional=True`` makes the
    function's required parameters positional (``pinowave sweep-report STUDY``).

    Returns:
        0; the code of a ``SystemExit`` that ``function`` raises (an interruption); or 2
        after printing ``pinowave: error: <one line>`` for a bad option or input (any
        :class:`pinowave.errors.PinowaveError`).
    """
    outcome: dict[str, Any] = {}

    def call() -> None:
        tokens = list(sys.argv[1:] if argv is None else argv)
        takes_print_config = "print_config" in inspect.signature(function).parameters
        print_config = not options_file and takes_print_config and "--print_config" in tokens
        skipped = set(skip)
        if not options_file and takes_print_config:
            tokens = [token for token in tokens if token != "--print_config"]
            skipped.add("print_config")
        about = description if description is not None else (function.__doc__ or "").split("\n\n")[0]
        parser = _parser(function, prog, about, skipped, options_file, positional)
        args = parser.parse_args(_flags_as_switches(function, tokens))
        options = {key: value for key, value in vars(args).items() if not (options_file and key == "config")}
        if print_config:
            options["print_config"] = True
        outcome["options"], outcome["result"] = options, function(**options)

    status = command_status(call, lambda error: _argument_message(error, positional))
    if report is not None and status == 0 and "result" in outcome:  # not after --help or --print_config
        report(outcome["result"], outcome["options"])
    return status


def command_status(call: Callable[[], object], describe: Callable[[BaseException], str] | None = None) -> int:
    """Run one command and turn how it ended into its exit status: 0 when ``call`` returns;
    2 after printing ``pinowave: error: <one line>`` for bad input (an option jsonargparse
    rejects, described by ``describe``, default :func:`pinowave.errors.one_line`; or any
    :class:`pinowave.errors.PinowaveError`); the code of a ``SystemExit`` (``--help``,
    ``--print_config``, an interruption)."""
    from argparse import ArgumentError

    from pinowave.errors import PinowaveError, one_line

    try:
        call()
    except ArgumentError as error:
        print(f"pinowave: error: {(describe or one_line)(error)}", file=sys.stderr)
        return 2
    except PinowaveError as error:
        print(f"pinowave: error: {one_line(error)}", file=sys.stderr)
        return 2
    except SystemExit as exit_:
        return exit_.code if isinstance(exit_.code, int) else 0
    return 0


@contextmanager
def sample_progress(label: str, total: int, *, enabled: bool = True) -> Iterator[Callable[[int], None]]:
    """A progress bar on stderr over ``total`` samples (rich); yields ``advance(n_done)``."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(
        TextColumn(f"[bold]{label}[/]"), BarColumn(), MofNCompleteColumn(), TextColumn("samples"), TimeElapsedColumn(),
        console=Console(file=sys.stderr, highlight=False), disable=not enabled,
    )
    with bar:
        task = bar.add_task(label, total=total)
        yield lambda n: bar.advance(task, n)
