"""How the prediction layer's commands (``forecast``, ``import``, ``stream``) run: a
jsonargparse parser over the command's function (typed, documented options, ``--config`` YAML,
``--print_config``), and bad input as one line on stderr with exit status 2."""

from __future__ import annotations

import sys
from collections.abc import Callable, Collection, Sequence
from typing import Any

__all__ = ["run_command"]


def _parser(function: Callable[..., Any], prog: str, description: str, skip: Collection[str]):
    from jsonargparse import ActionConfigFile, ArgumentParser

    parser = ArgumentParser(prog=prog, description=description, exit_on_error=False)
    parser.add_argument("--config", action=ActionConfigFile, help="YAML file with any of the options below")
    parser.add_function_arguments(function, as_positional=False, skip=set(skip))
    return parser


def run_command(
    function: Callable[..., Any],
    argv: Sequence[str] | None,
    *,
    prog: str,
    description: str,
    report: Callable[[Any, dict[str, Any]], None],
    skip: Collection[str] = (),
) -> int:
    """Parse ``argv`` into ``function``'s arguments, call it, and ``report(result, options)``.

    Returns:
        0, or 2 after printing ``pinowave: error: <one line>`` for a bad option or input
        (any :class:`pinowave.errors.PinowaveError`).
    """
    from argparse import ArgumentError

    from pinowave.errors import PinowaveError, one_line

    try:
        args = _parser(function, prog, description, skip).parse_args(list(sys.argv[1:] if argv is None else argv))
        options = {key: value for key, value in vars(args).items() if key != "config"}
        result = function(**options)
    except (ArgumentError, PinowaveError) as error:
        print(f"pinowave: error: {one_line(error)}", file=sys.stderr)
        return 2
    except SystemExit as exit_:  # --help, --print_config
        return exit_.code if isinstance(exit_.code, int) else 0
    report(result, options)
    return 0
