"""The ``rfc-gym`` command. Each command group lives in its own module that defines
``register(subparsers)``; this file only wires them together."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# Command-group modules, in the order ``rfc-gym --help`` lists them.
_COMMAND_MODULES = [
    "rfc_gym.cli.data_cmd",
    "rfc_gym.cli.model_cmd",
    "rfc_gym.cli.train_cmd",
    "rfc_gym.cli.results_cmd",
    "rfc_gym.cli.cvae_cmd",
    "rfc_gym.cli.view_cmd",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rfc-gym",
        description="Residual Force Control humanoids: data, models, training, evaluation, viewing.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


#: Set to 1 to get the traceback of an unexpected error instead of its one-line message.
TRACEBACK_ENV = "RFC_GYM_TRACEBACK"


def error_message(exc: BaseException) -> str:
    """One line for an error: our ValueError / FileNotFoundError messages as they are (they name
    the problem and the fix), other types with their type name (a bare KeyError prints 'n_envs')."""
    text = str(exc).strip()
    if isinstance(exc, (ValueError, FileNotFoundError)) and not isinstance(exc, UnicodeError) and text:
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    """Run ``rfc-gym``; returns the exit status (0 success, 2 an error, 130 interrupted).

    Every error ends as one ``rfc-gym: error: ...`` line on stderr, never a traceback (set
    ``RFC_GYM_TRACEBACK=1`` to see one for an unexpected error).
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse printed its usage error (or --help): return its status
        return int(exc.code) if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("rfc-gym: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - every error becomes a one-line message
        if os.environ.get(TRACEBACK_ENV, "").strip() not in ("", "0"):
            raise
        known = isinstance(exc, (OSError, ValueError, KeyError, RuntimeError, ImportError, ArithmeticError))
        hint = "" if known else f" (unexpected; set {TRACEBACK_ENV}=1 for the traceback and report it)"
        print(f"rfc-gym: error: {error_message(exc)}{hint}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
