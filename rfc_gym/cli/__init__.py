"""The ``rfc-gym`` command. Each command group lives in its own module that defines
``register(subparsers)``; this file only wires them together."""

from __future__ import annotations

import argparse
import importlib
import sys

# Command-group modules, in the order ``rfc-gym --help`` lists them.
_COMMAND_MODULES = [
    "rfc_gym.cli.data_cmd",
    "rfc_gym.cli.model_cmd",
    "rfc_gym.cli.train_cmd",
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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        # Our errors carry the fix in their message; a traceback would bury it.
        print(f"rfc-gym: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
