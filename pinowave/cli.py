"""The ``pinowave`` command line.

Each subcommand lives in the layer that owns it; this module only dispatches, so that
``pinowave generate`` does not pay for importing Lightning and MLflow, and so that tests can
call ``main([...])`` exactly as the shell does.
"""

from __future__ import annotations

import importlib
import sys
import warnings
from collections.abc import Sequence

# subcommand -> (module, function taking argv, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str, str]] = {
    "generate": ("pinowave.data.generate", "main", "generate a synthetic HOSM dataset (HDF5)"),
    "fit": ("pinowave.workflows.fit", "main", "train a PINO (LightningCLI)"),
    "validate": ("pinowave.workflows.fit", "main", "validate a trained PINO (LightningCLI)"),
    "test": ("pinowave.workflows.fit", "main", "test a trained PINO (LightningCLI)"),
    "predict": ("pinowave.workflows.fit", "main", "predict with a trained PINO (LightningCLI)"),
    "reconstruct": ("pinowave.workflows.reconstruct", "main", "reconstruct wave fields from a measurement file"),
    "forecast": ("pinowave.prediction.command", "main", "reconstruct, then forecast the sea after the record (HOSM)"),
    "import": ("pinowave.prediction.importing", "main", "turn a buoy record (CSV, netCDF) into a wave store"),
    "stream": ("pinowave.prediction.stream", "main", "walk a long buoy record in sliding windows, forecasting after each"),
    "sweep": ("pinowave.tuning.cli", "sweep_main", "run or join an Optuna hyperparameter study"),
    "sweep-report": ("pinowave.tuning.cli", "report_main", "tabulate a study like paper Table A1"),
}

LIGHTNING_SUBCOMMANDS = {"fit", "validate", "test", "predict"}


def _usage() -> str:
    lines = ["usage: pinowave <command> [options]", "", "commands:"]
    width = max(map(len, SUBCOMMANDS))
    for name, (_, _, help_text) in SUBCOMMANDS.items():
        lines.append(f"  {name:<{width}}  {help_text}")
    lines.append("")
    lines.append("Run 'pinowave <command> --help' for the options of one command.")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pinowave`` executable; ``argv`` excludes the program name."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in {"-h", "--help"}:
        print(_usage())
        return 0
    if args[0] in {"-V", "--version"}:
        from pinowave import __version__

        print(f"pinowave {__version__}")
        return 0
    command = args[0]
    if command not in SUBCOMMANDS:
        print(f"pinowave: unknown command {command!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    # Lightning's pytree helper trips torch's own deprecation on every fit and test: a line
    # the user can do nothing about, printed before every result and every error message.
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\)", category=FutureWarning)
    module_name, function_name, _ = SUBCOMMANDS[command]
    function = getattr(importlib.import_module(module_name), function_name)
    # LightningCLI reads the subcommand itself; the other commands get their own options only.
    result = function(args if command in LIGHTNING_SUBCOMMANDS else args[1:])
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
