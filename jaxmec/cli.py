"""The ``jaxmec`` command line.

Each subcommand lives in the module that owns the behaviour and exposes
``register(subparsers)``; that function adds its parser and sets
``func=callable(args) -> int``. Heavy imports (jax, SUMO) happen inside the
callables so that ``jaxmec --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from jaxmec.errors import JaxmecError

#: Modules that contribute subcommands, in ``--help`` order.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "jaxmec.traces.cli",
    "jaxmec.train_cli",
    "jaxmec.sweep",
    "jaxmec.reproduce.cli",
)


def build_parser() -> argparse.ArgumentParser:
    """Return the top-level parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="jaxmec",
        description=(
            "jaxmec: JAX-vectorised UAV-assisted MEC simulator and trainer "
            "(M-AGCDRL and baselines). Units are SI unless an option says otherwise."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``jaxmec`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except JaxmecError as exc:
        print(f"jaxmec: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxmec: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
